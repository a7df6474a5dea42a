"""Why a trial ended (events), the environment's rewards, and event terms in the real cost."""

import gymnasium as gym
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrl_approx import Policy
from jaxrl_approx.systems import EVENTS, BlackBoxSystem, GymnasiumSystem, JaxSystem, TrialRecorder

H = 10


def hold(u=0.0, n=1):
    return Policy.open_loop(jnp.full((H, 1), u), jnp.zeros((H + 1, n)))


class Walk(gym.Env):
    """x <- x + u; reward -|x - 3|; terminated with success when x >= 3."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,))
    action_space = gym.spaces.Box(-1.0, 1.0, (1,))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = 0.0
        return np.array([self.x]), {}

    def step(self, action):
        self.x += float(action[0])
        done = self.x >= 3.0
        return np.array([self.x]), -abs(self.x - 3.0), done, False, ({"event": "success"} if done else {})


def gym_system(env, horizon=H):
    return GymnasiumSystem(env, lambda obs: obs, lambda u: u, horizon)


def test_gymnasium_maps_termination_success_and_rewards():
    (out,) = gym_system(Walk()).run([hold(1.0)])
    assert out.done_at == 3 and out.event == "success"
    np.testing.assert_allclose(out.rewards[:3], [-2.0, -1.0, 0.0])
    assert np.all(np.isnan(out.rewards[3:]))  # nothing after the end
    np.testing.assert_allclose(out.xs[:, 0], [0, 1, 2, 3] + [3] * (H - 3))


def test_gymnasium_truncation_is_its_own_event():
    env = gym.wrappers.TimeLimit(Walk(), max_episode_steps=4)
    (out,) = gym_system(env).run([hold(0.5)])
    assert out.done_at == 4 and out.event == "truncated"
    np.testing.assert_allclose(out.rewards[:4], [-2.5, -2.0, -1.5, -1.0])


def test_black_box_info_events_rewards_and_caught_errors():
    state = {}

    def reset():
        state["x"] = np.zeros(1)
        return state["x"]

    def step(u):
        state["x"] = state["x"] + u
        if state["x"][0] > 2.5:
            raise RuntimeError("the robot fell over")
        return state["x"], bool(state["x"][0] >= 2.0), {"reward": 1.0, "event": "at_rest"}

    (out,) = BlackBoxSystem(reset, step, H).run([hold(1.0)])
    assert out.done_at == 2 and out.event == "at_rest" and np.nansum(out.rewards) == 2.0
    with pytest.raises(RuntimeError, match="fell over"):  # errors propagate unless asked
        BlackBoxSystem(reset, step, H).run([hold(3.0)])
    (caught,) = BlackBoxSystem(reset, step, H, catch=(RuntimeError,)).run([hold(3.0)])
    assert caught.done_at == 1 and caught.event == "raised"
    np.testing.assert_allclose(caught.xs[1:], 0.0)  # the last good state is held


def test_raw_gymnasium_calls_and_unknown_events_are_clear_errors():
    env = Walk()
    with pytest.raises(ValueError, match="GymnasiumSystem"):
        BlackBoxSystem(lambda: env.reset(), lambda u: env.step(u), H).run([hold(1.0)])
    env.reset()
    with pytest.raises(ValueError, match="tuple of 5.*GymnasiumSystem"):
        BlackBoxSystem(lambda: np.zeros(1), lambda u: env.step(u), H).run([hold(1.0)])
    with pytest.raises(ValueError, match="info\\['event'\\] must be one of"):
        BlackBoxSystem(lambda: np.zeros(1), lambda u: (np.ones(1), True, {"event": "exploded"}), H).run([hold()])
    assert EVENTS == ("crash", "success", "at_rest", "terminated", "truncated", "raised")


def falling(x, u, t):
    return jnp.stack([x[0] + 0.1 * x[1], x[1] + 0.1 * (u[0] - 9.81)])


def test_event_costs_are_added_to_the_real_cost_and_survive_resume(tmp_path):
    system = JaxSystem(falling, jnp.array([0.2, 0.0]), H, crashed=lambda x: x[0] < 0.0)
    cost = lambda xs, us: float(np.sum(np.asarray(us) ** 2))  # noqa: E731
    rec = TrialRecorder(system, cost, 2, run_dir=tmp_path, progress=False, event_costs={"crash": 1000.0})
    crash, hover = rec.run([hold(0.0, 2), hold(9.81, 2)])
    assert crash.event == "crash" and crash.cost == pytest.approx(1000.0)
    assert hover.event is None and hover.cost == pytest.approx(H * 9.81**2)
    rec.close()  # one writer at a time: the run directory is locked until the recorder closes
    again = TrialRecorder(system, cost, 2, run_dir=tmp_path, resume=True, progress=False, event_costs={"crash": 1e3})
    replayed = again.run([hold(0.0, 2), hold(9.81, 2)])
    assert [t.event for t in replayed] == ["crash", None] and replayed[0].cost == crash.cost


def test_event_costs_are_checked_against_what_the_system_reports():
    no_crash_test = JaxSystem(falling, jnp.array([0.2, 0.0]), H)
    with pytest.raises(ValueError, match="never reports"):
        TrialRecorder(no_crash_test, lambda xs, us: 0.0, 1, event_costs={"crash": 10.0})
    with pytest.raises(ValueError, match="event_costs key must be one of"):
        TrialRecorder(no_crash_test, lambda xs, us: 0.0, 1, event_costs={"boom": 10.0})
    with pytest.raises(ValueError, match="event_costs\\['crash'\\]"):
        TrialRecorder(JaxSystem(falling, jnp.zeros(2), H, crashed=lambda x: x[0] < 0), lambda xs, us: 0.0, 1,
                      event_costs={"crash": float("nan")})


def test_a_horizon_beyond_the_time_limit_is_refused_unless_allowed():
    env = gym.make("Pendulum-v1")  # time limit 200 steps
    with pytest.raises(ValueError, match="beyond the environment's time limit of 200"):
        GymnasiumSystem(env, lambda o: o, lambda u: u, 250)
    system = GymnasiumSystem(env, lambda o: o, lambda u: u, 250, allow_truncation=True)
    (out,) = system.run([Policy.open_loop(jnp.zeros((250, 1)), jnp.zeros((251, 3)))])
    assert out.done_at == 200 and out.event == "truncated"
    assert GymnasiumSystem(env, lambda o: o, lambda u: u, 200).horizon == 200


def test_learn_charges_event_costs_to_every_trial_it_flies(tmp_path):
    import jaxrl_approx as ja

    system = JaxSystem(falling, jnp.array([0.2, 0.0]), H, crashed=lambda x: x[0] < 0.0)
    weak_gravity = lambda x, u, t: jnp.stack([x[0] + 0.1 * x[1], x[1] + 0.1 * (u[0] - 5.0)])  # noqa: E731
    problem = ja.ControlProblem(weak_gravity, lambda x, u, t: (x[0] - 0.2) ** 2 + 1e-3 * u @ u,
                                lambda x: 10 * x[1] ** 2, jnp.array([0.2, 0.0]), jnp.zeros((H, 1)))
    res = ja.learn(problem, system, budget=6, progress=False, event_costs={"crash": 500.0}, run_dir=tmp_path)
    assert res.trials[0].event == "crash"  # the model's plan holds 5 N against 9.81: it falls onto the ground
    for t in res.trials:
        assert t.cost == pytest.approx(float(problem.cost(t.xs, t.us)) + 500.0 * (t.event == "crash"), rel=1e-12)
    with pytest.raises(ja.systems.RunDirectoryError, match="another problem or other solver settings"):
        ja.learn(problem, system, budget=6, progress=False, event_costs={"crash": 1.0}, run_dir=tmp_path, resume=True)
    with pytest.raises(ValueError, match="never reports"):
        ja.learn(problem, JaxSystem(falling, jnp.array([0.2, 0.0]), H), budget=2, progress=False,
                 event_costs={"crash": 1.0})


def test_an_ended_trial_records_what_its_policy_gives_at_the_frozen_state():
    # the documented convention of Outcome: after the end the state is held and the controls recorded (and
    # charged by the real cost) are the policy's at that state; a feedback gain makes them differ from the plan
    us = jnp.concatenate([jnp.full((3, 1), 1.0), jnp.full((H - 3, 1), 0.5)])
    policy = Policy(us=us, xs=jnp.zeros((H + 1, 1)), K=jnp.full((H, 1, 1), -0.1))
    cost = lambda xs, us: float(np.sum(np.asarray(us) ** 2))  # noqa: E731
    rec = TrialRecorder(gym_system(Walk()), cost, 1, progress=False)
    (t,) = rec.run([policy])
    # u = u_bar + K x: x = 0, 1, 1.9, 2.71, 2.939, then 3.1451 >= 3 ends it after five steps
    np.testing.assert_allclose(t.us[:5, 0], [1.0, 0.9, 0.81, 0.229, 0.2061], rtol=1e-12)
    assert t.done_at == 5 and t.xs[5, 0] == pytest.approx(3.1451, rel=1e-12)
    np.testing.assert_allclose(t.us[5:, 0], 0.5 - 0.31451, rtol=1e-12)  # the policy at the frozen x = 3.1451
    np.testing.assert_allclose(t.xs[5:, 0], 3.1451, rtol=1e-12)
    assert t.cost == pytest.approx(float(np.sum(t.us ** 2)), rel=1e-12)
