"""dm_control's swing-ups as problems in ``jaxrl_approx.envs``: the problem from a seeded start, the success
test, bad input, and (slow) the receding-horizon pilot swinging the pendulum up on MuJoCo."""

import os

import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("dm_control")
os.environ.setdefault("MUJOCO_GL", "disable")

from jaxrl_approx.envs import SWINGUPS, TextbookPendulum  # noqa: E402
from jaxrl_approx.learning import learn_receding  # noqa: E402


def test_the_problem_starts_where_the_seeded_task_starts_in_the_crude_model():
    task = SWINGUPS["pendulum"]
    p = task.problem(3)
    system = task.system(3, horizon=5)
    np.testing.assert_array_equal(np.asarray(p.x0), system.start_state())
    assert p.horizon == 500 and p.dynamics is task.models["textbook_off"]
    np.testing.assert_array_equal(np.asarray(p.lower), [-1.0])
    np.testing.assert_array_equal(np.asarray(p.upper), [1.0])
    assert [float(v) for v in p.learnable(p.dynamics)] == [1.25, 0.4, 1.0, 0.0]
    assert not np.allclose(np.asarray(task.problem(4).x0), np.asarray(p.x0))  # another seed, another start
    with pytest.raises(ValueError, match="textbook_off"):
        task.problem(3, "exact")


def test_the_textbook_pendulum_is_the_point_mass_by_explicit_euler():
    m = TextbookPendulum(1.0, 0.5, 2.0, 0.1, dt=0.02)
    x = m(jnp.array([0.3, 1.0]), jnp.array([0.5]), 0)
    thdd = 9.81 / 0.5 * np.sin(0.3) + (2.0 * 0.5 - 0.1 * 1.0) / 0.25
    np.testing.assert_allclose(np.asarray(x), [0.3 + 0.02 * 1.0, 1.0 + 0.02 * thdd], rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", list(SWINGUPS))
def test_the_success_test_wants_the_last_second_upright(name):
    task = SWINGUPS[name]

    class Flight:
        done_at = None

    up = Flight()
    up.xs = np.zeros((task.horizon + 1, 2 if name == "pendulum" else 4))
    assert task.success(up)
    angle = 1 if name == "cartpole" else 0
    down = Flight()
    down.xs = up.xs.copy()
    down.xs[-1, angle] = 0.4  # cos 0.92 < 0.95 at the very last step
    assert not task.success(down)
    earlier = Flight()
    earlier.xs = up.xs.copy()
    earlier.xs[-task.last - 1, angle] = np.pi  # before the last second: allowed
    assert task.success(earlier)
    short = Flight()
    short.xs, short.done_at = up.xs, task.horizon - 1
    assert not task.success(short)
    assert task.last == round(1.0 / task.dt)


@pytest.mark.slow
def test_the_pilot_swings_the_pendulum_up_and_holds_it_on_mujoco():
    task = SWINGUPS["pendulum"]
    res = learn_receding(task.problem(0), task.system(0), budget=4, success=task.success, progress=False)
    assert res.stop_reason == "success" and res.trials_used <= 3
    assert not task.success(res.trials[0])  # pi_0, planned in the crude model, does not
    last = np.asarray(res.trials[-1].xs)[-task.last:]
    assert np.all(np.cos(last[:, 0]) > 0.95)
    g_over_l = 9.81 / float(res.leaves[1])
    np.testing.assert_allclose(g_over_l, 9.81 / 0.5, rtol=0.05)  # the fit finds g / l (the crude model: 0.4 m)


def test_the_semi_implicit_pendulum_steps_the_angle_with_the_new_speed_and_keeps_a_swing_s_energy():
    explicit = TextbookPendulum(1.0, 0.5, 1.0, 0.0, dt=0.02)
    semi = TextbookPendulum(1.0, 0.5, 1.0, 0.0, dt=0.02, semi_implicit=True)
    x, u = jnp.array([3.0, 0.5]), jnp.zeros(1)
    w = 0.5 + 0.02 * 9.81 / 0.5 * np.sin(3.0)
    np.testing.assert_allclose(np.asarray(semi(x, u, 0)), [3.0 + 0.02 * w, w], rtol=0, atol=1e-12)

    def energy(x):  # above the bottom, per unit m l^2 (angle 0 upright)
        return 0.5 * x[1] ** 2 + 9.81 / 0.5 * (1.0 + np.cos(x[0]))

    swings = {}
    for name, model in (("explicit", explicit), ("semi", semi)):
        xs = [jnp.array([np.pi - 0.5, 0.0])]
        for _ in range(50):  # one second of free swing near the bottom
            xs.append(model(xs[-1], u, 0))
        swings[name] = energy(np.asarray(xs[-1])) / energy(np.asarray(xs[0]))
    assert swings["explicit"] > 1.4  # explicit Euler pumps the swing by itself: 45 % in a second
    assert abs(swings["semi"] - 1.0) < 0.05, swings


def test_the_gymnasium_inverted_pendulum_problem_and_its_system():
    pytest.importorskip("gymnasium")
    from jaxrl_approx.envs import INVERTED_PENDULUM as task

    p = task.problem(2)
    system = task.system(2, horizon=30)
    np.testing.assert_array_equal(np.asarray(p.x0), task.start_state(2))
    assert p.x0.shape == (4,) and np.all(np.abs(np.asarray(p.x0)) <= 0.01)  # Gymnasium's reset noise
    np.testing.assert_array_equal(np.asarray(p.upper), [3.0])
    x = jnp.array([0.1, 0.3, 1.0, 0.0])
    np.testing.assert_allclose(float(p.running_cost(x, jnp.array([1.0]), 0)), 0.09 + 0.001 + 0.001 + 0.01, rtol=1e-12)
    turned = x.at[1].add(2 * np.pi)  # a pole that spun round once costs more, not the same (as with 1 - cos)
    assert float(p.running_cost(turned, jnp.zeros(1), 0)) > 40.0
    import jaxrl_approx as ja

    (pushed,) = system.run([ja.Policy.open_loop(jnp.full((30, 1), 3.0), jnp.zeros((31, 4)))])
    np.testing.assert_array_equal(pushed.xs[0], np.asarray(p.x0))
    assert pushed.done_at is not None and pushed.done_at < 30 and abs(pushed.xs[-1][1]) > 0.2  # the pole fell
    assert not task.success(pushed)
