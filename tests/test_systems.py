"""Real systems: JAX simulator (batched, crash-aware), black box, Gymnasium adapter."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxrl_approx import ControlProblem, Policy, learn, rollout_policy
from jaxrl_approx.systems import BlackBoxSystem, GymnasiumSystem, JaxSystem


def falling(x, u, t):
    # height, vertical speed; u pushes up against gravity
    return jnp.stack([x[0] + 0.1 * x[1], x[1] + 0.1 * (u[0] - 9.81)])


def policy(thrust, H=20):
    return Policy.open_loop(jnp.full((H, 1), thrust), jnp.zeros((H + 1, 2)))


def test_jax_system_batch_equals_single_rollouts_and_clips():
    sys_ = JaxSystem(falling, jnp.array([10.0, 0.0]), 20, lower=[0.0], upper=[12.0])
    outs = sys_.run([policy(9.81), policy(20.0), policy(5.0)])
    for thrust, out in zip((9.81, 20.0, 5.0), outs):
        ref = rollout_policy(falling, jnp.array([10.0, 0.0]), policy(thrust), jnp.array([0.0]), jnp.array([12.0]))
        np.testing.assert_allclose(out.xs, ref.xs, atol=1e-12)
        assert out.done_at is None
    np.testing.assert_allclose(outs[1].us, 12.0)  # clipped to the box


def test_crash_freezes_the_state_and_reports_when():
    crashed = lambda x: x[0] < 0.0  # noqa: E731
    sys_ = JaxSystem(falling, jnp.array([1.0, 0.0]), 20, crashed=crashed)
    (out,) = sys_.run([policy(0.0)])
    # free fall from 1 m: below ground first at step 4 (h = 1 - 0.981*(0+1+2+... )*0.1)
    h = [1.0]
    v = 0.0
    for _ in range(20):
        h.append(h[-1] + 0.1 * v)
        v -= 0.981
        if h[-1] < 0:
            break
    assert out.done_at == len(h) - 1
    np.testing.assert_allclose(out.xs[out.done_at:], np.tile(out.xs[out.done_at], (21 - out.done_at, 1)))


def test_black_box_runs_one_at_a_time_and_ends_early():
    log = []
    state = {}

    def reset():
        state["x"] = np.array([1.0, 0.0])
        log.append("reset")
        return state["x"]

    def step(u):
        x = state["x"]
        state["x"] = np.array([x[0] + 0.1 * x[1], x[1] + 0.1 * (u[0] - 9.81)])
        return state["x"], bool(state["x"][0] < 0)

    box = BlackBoxSystem(reset, step, 20)
    jax_sys = JaxSystem(falling, jnp.array([1.0, 0.0]), 20, crashed=lambda x: x[0] < 0.0)
    (b,) = box.run([policy(0.0)])
    (j,) = jax_sys.run([policy(0.0)])
    assert b.done_at == j.done_at
    np.testing.assert_allclose(b.xs, j.xs, atol=1e-12)
    assert log == ["reset"]
    outs = box.run([policy(9.81), policy(10.0)])
    assert log.count("reset") == 3 and outs[0].done_at is None


def test_black_box_input_errors():
    with pytest.raises(TypeError, match="callables"):
        BlackBoxSystem(None, lambda u: u, 5)
    box = BlackBoxSystem(lambda: np.zeros(3), lambda u: np.zeros(3), 20)
    with pytest.raises(ValueError, match="reset"):
        box.run([policy(0.0)])
    with pytest.raises(ValueError, match="horizon"):
        JaxSystem(falling, jnp.zeros(2), 10).run([policy(0.0)])
    with pytest.raises(ValueError, match="x0"):
        JaxSystem(falling, jnp.array([jnp.nan, 0.0]), 10)


def _pendulum_model(gravity, mass, dt=0.05):
    # Gymnasium's Pendulum-v1 in its own observation coordinates (cos, sin, theta_dot).
    def f(x, u, t):
        th = jnp.arctan2(x[1], x[0])
        w = x[2] + (3 * gravity / 2 * jnp.sin(th) + 3.0 / mass * u[0]) * dt
        th = th + w * dt
        return jnp.stack([jnp.cos(th), jnp.sin(th), w])

    return f


def test_gymnasium_adapter_learns_the_classic_pendulum():
    gym = pytest.importorskip("gymnasium")
    env = gym.make("Pendulum-v1")
    seed, H = 3, 100
    obs, _ = env.reset(seed=seed)
    system = GymnasiumSystem(env, lambda o: np.asarray(o, float), lambda u: np.asarray(u, np.float32), H,
                             seed=seed, lower=[-2.0], upper=[2.0])
    # Reset with the same seed gives the same start every trial.
    np.testing.assert_allclose(system._reset(), obs, atol=0)
    model = _pendulum_model(gravity=9.0, mass=1.4)  # the real one: g = 10, m = 1

    def running(x, u, t):
        return 2 * (1 - x[0]) + 0.1 * x[2] ** 2 + 0.001 * u @ u

    def terminal(x):
        return 10 * (2 * (1 - x[0]) + 0.1 * x[2] ** 2)

    lo, hi = jnp.array([-2.0]), jnp.array([2.0])
    problem = ControlProblem(model, running, terminal, jnp.asarray(obs, float), jnp.zeros((H, 1)), lower=lo, upper=hi)
    res = learn(problem, system, budget=10, progress=False)
    assert res.trials_used <= 10
    assert res.cost < 0.8 * res.pi0_cost  # measured: 511 -> ~380 in 10 trials
    # the learned flight, replayed on the environment, has the cost the loop recorded
    (again,) = system.run([res.policy])
    np.testing.assert_allclose(again.xs, res.trajectory.xs, atol=1e-6)


def test_fly_a_controller_matches_running_the_same_policy():
    crashed = lambda x: x[0] < 0.0  # noqa: E731
    sys_ = JaxSystem(falling, jnp.array([2.0, 0.0]), 20, lower=[0.0], upper=[12.0], crashed=crashed)
    pol = Policy(us=jnp.full((20, 1), 9.0), xs=jnp.zeros((21, 2)).at[:, 0].set(2.0), K=jnp.tile(jnp.array([[[-3.0, -2.0]]]), (20, 1, 1)))
    flown = sys_.fly(pol)  # a Policy is also a controller u = pi(x, t)
    (ran,) = sys_.run([pol])
    np.testing.assert_allclose(flown.xs, ran.xs, atol=1e-12)
    np.testing.assert_allclose(flown.us, ran.us, atol=1e-12)
    assert flown.done_at == ran.done_at
