"""GymnasiumSystem(..., vector=n): trials flown at once on a Gymnasium vector environment, each
sub-environment episode one recorded trial, equal to the sequential system on the same seed."""

import gymnasium as gym
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrl_approx as ja
from jaxrl_approx import Policy
from jaxrl_approx.learning import NoiseCheck
from jaxrl_approx.systems import GymnasiumSystem, TrialRecorder

H = 12
GOAL = 3.0


class Drift(gym.Env):
    """x <- x + a + 0.01 noise from the seeded generator; random start; success when x >= GOAL.

    Every instance logs its episodes (the seed it was reset with and the actions it took)."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), dtype=np.float64)
    action_space = gym.spaces.Box(-2.0, 2.0, (1,), dtype=np.float64)

    def __init__(self):
        self.log = []

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = float(self.np_random.uniform(-0.5, 0.5)), 0
        self.log.append({"seed": seed, "actions": []})
        return self._obs(), {}

    def _obs(self):
        return np.array([self.x, self.t / H])

    def step(self, action):
        self.log[-1]["actions"].append(float(action[0]))
        self.x += float(action[0]) + 0.01 * float(self.np_random.normal())
        self.t += 1
        done = self.x >= GOAL
        info = {"event": "success", "steps": self.t} if done else {"steps": self.t}
        return self._obs(), -abs(self.x - GOAL), done, False, info


class Unseeded(Drift):
    """Ignores the seed: every reset draws a new start."""

    count = 0

    def reset(self, *, seed=None, options=None):
        Unseeded.count += 1
        self.x, self.t = 0.1 * Unseeded.count, 0
        self.log.append({"seed": seed, "actions": []})
        return self._obs(), {}


def make_drift():
    return gym.wrappers.TimeLimit(Drift(), max_episode_steps=20)


def system(vector=None, make=make_drift, seed=7, **kw):
    env = make if vector is not None else make()
    return GymnasiumSystem(env, lambda o: np.asarray(o, float), lambda u: np.asarray(u, np.float64), H, seed=seed,
                           lower=[-2.0], upper=[2.0], vector=vector, **kw)


def policies():
    """Constant pushes that reach the goal at different steps (or never), one with feedback."""
    out = [Policy.open_loop(jnp.full((H, 1), a), jnp.zeros((H + 1, 2))) for a in (0.1, 1.0, 0.5, 2.0)]
    fb = Policy(us=jnp.full((H, 1), 0.3), xs=jnp.zeros((H + 1, 2)).at[:, 0].set(jnp.linspace(0, 4, H + 1)),
                K=jnp.tile(jnp.array([[[0.8, 0.0]]]), (H, 1, 1)))
    return out + [fb]


def assert_same(a, b):
    np.testing.assert_allclose(a.xs, b.xs, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.us, b.us, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.rewards, b.rewards, rtol=0, atol=1e-12)  # NaN after the end on both
    assert (a.done_at, a.event, a.info) == (b.done_at, b.event, b.info)


@pytest.mark.parametrize("vector", [2, 5, 8])
def test_vector_outcomes_equal_the_sequential_system_on_the_same_seed(vector):
    sequential = system().run(policies())
    together = system(vector, asynchronous=False)
    out = together.run(policies())
    assert together.parallel and len(out) == 5
    for a, b in zip(out, sequential):
        assert_same(a, b)
    # episodes of different lengths: never, at step 3, 6 and 2, and the feedback policy's own
    assert [o.done_at for o in out[:4]] == [None, 3, 6, 2] and out[4].done_at is not None
    assert [o.event for o in out[:4]] == [None, "success", "success", "success"]
    assert out[1].info == {"steps": 3, "event": "success", "reward": pytest.approx(-abs(out[1].xs[3, 0] - GOAL))}


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # the workers run the environment only, never JAX
def test_async_vector_env_equals_the_sequential_system():
    sequential = system().run(policies()[:3])
    together = system(3)  # AsyncVectorEnv: one sub-process per copy
    try:
        for a, b in zip(together.run(policies()[:3]), sequential):
            assert_same(a, b)
    finally:
        together.close()


def test_every_sub_environment_episode_is_one_recorded_trial_in_order_and_resumes(tmp_path):
    vec = system(2, asynchronous=False)
    cost = lambda xs, us: float(np.sum((np.asarray(xs)[:, 0] - GOAL) ** 2))  # noqa: E731
    rec = TrialRecorder(vec, cost, 5, run_dir=tmp_path, progress=False)
    trials = rec.run(policies(), alphas=[1.0, 0.5, 0.25, 0.125, 0.0625], label="line_search")
    rec.close()
    assert rec.used == 5 and [t.index for t in trials] == [0, 1, 2, 3, 4]
    assert [t.alpha for t in trials] == [1.0, 0.5, 0.25, 0.125, 0.0625]
    # batches (0, 1), (2, 3), (4 and a spare copy of 4): sub-environment i flew trials i, i + 2, ...
    logs = [e.unwrapped.log for e in vec.vector_env.envs]
    flown = {0: [0, 2, 4], 1: [1, 3]}
    for env, indices in flown.items():
        seeded = [ep for ep in logs[env] if ep["seed"] == 7]
        for ep, i in zip(seeded, indices):
            ended = trials[i].done_at or H
            np.testing.assert_allclose(ep["actions"], trials[i].us[:ended, 0], atol=1e-12)
    assert sum(ep["seed"] == 7 for ep in logs[0] + logs[1]) == 6  # 5 trials and one spare, not recorded
    steps = sum(len(ep["actions"]) for log in logs for ep in log)
    again = TrialRecorder(vec, cost, 5, run_dir=tmp_path, resume=True, progress=False)
    replayed = again.run(policies())
    again.close()
    assert [t.cost for t in replayed] == [t.cost for t in trials]
    assert sum(len(ep["actions"]) for log in logs for ep in log) == steps  # replayed from disk, nothing flown


def test_learn_on_a_vector_env_flies_each_line_search_at_once_and_counts_every_trial():
    def model(x, u, t):  # the crude model: no noise, a weaker push
        return jnp.stack([x[0] + 0.8 * u[0], x[1] + 1.0 / H])

    running = lambda x, u, t: (x[0] - 2.0) ** 2 + 0.1 * u @ u  # noqa: E731
    terminal = lambda x: 10 * (x[0] - 2.0) ** 2  # noqa: E731
    vec = system(3, asynchronous=False)
    x0 = jnp.asarray(make_drift().reset(seed=7)[0])
    problem = ja.ControlProblem(model, running, terminal, x0, jnp.zeros((H, 1)), jnp.array([-2.0]),
                                jnp.array([2.0]))
    result = ja.learn(problem, vec, budget=10, progress=False)
    assert result.trials_used == len(result.trials) <= 10 and result.cost < result.pi0_cost
    per_iteration = np.bincount([t.iteration for t in result.trials])
    # pi_0 twice (the default NoiseCheck; the seeded resets make the env deterministic), then each search at once
    assert per_iteration[0] == 2 and not NoiseCheck().noisy_in(result.trials)
    assert np.all(per_iteration[1:] >= 1) and per_iteration[1:].max() > 1
    seeded = sum(ep["seed"] == 7 for e in vec.vector_env.envs for ep in e.unwrapped.log)
    assert seeded == vec.vector * len(per_iteration)  # pi0's batch, then one batch per iteration (not per trial)
    (again,) = system().run([result.policy])  # the sequential system flies the learned policy alike
    np.testing.assert_allclose(again.xs, result.trajectory.xs, atol=1e-12)


def test_bad_vector_input_is_a_clear_error():
    with pytest.raises(ValueError, match="vector must be an integer number of sub-environments >= 1, got 0"):
        system(0, asynchronous=False)
    with pytest.raises(ValueError, match="needs seed= an integer"):
        system(2, seed=None, asynchronous=False)
    with pytest.raises(TypeError, match="pass make_env"):
        GymnasiumSystem(make_drift(), lambda o: o, lambda u: u, H, vector=2)
    with pytest.raises(ValueError, match="does not follow its seed"):
        system(2, make=lambda: gym.wrappers.TimeLimit(Unseeded(), 20), asynchronous=False).run(policies()[:2])
    one = system(1, make=lambda: gym.wrappers.TimeLimit(Unseeded(), 20), asynchronous=False)
    one.run(policies()[:1])
    with pytest.raises(ValueError, match="this batch and the first"):  # caught across batches too
        one.run(policies()[:1])
    with pytest.raises(ValueError, match="beyond the environment's time limit of 200"):  # read from a copy's spec
        GymnasiumSystem(lambda: gym.make("Pendulum-v1"), lambda o: o, lambda u: u, 250, vector=2, asynchronous=False)
