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


def _acrobot_step_by_hand(x, u, m1, m2, l1, l2, gain, damping):
    """``(q1', q2')`` of two uniform rods, written from the mass matrix: ``M q'' = tau - C - dV/dq``."""
    q1, q2, w1, w2 = x
    c2 = l2 / 2
    m12 = m2 * (l2 ** 2 / 3 + l1 * c2 * np.cos(q2))
    mass = np.array([[m1 * l1 ** 2 / 3 + m2 * (l1 ** 2 + l2 ** 2 / 3 + l1 * l2 * np.cos(q2)), m12],
                     [m12, m2 * l2 ** 2 / 3]])
    h = m2 * l1 * c2 * np.sin(q2)
    coriolis = np.array([-h * (2 * w1 * w2 + w2 ** 2), h * w1 ** 2])
    dv = -9.81 * np.array([(m1 / 2 + m2) * l1 * np.sin(q1) + m2 * c2 * np.sin(q1 + q2), m2 * c2 * np.sin(q1 + q2)])
    return np.linalg.solve(mass, np.array([-damping * w1, gain * u - damping * w2]) - coriolis - dv)


_ACRO = (1.25, 0.75, 1.2, 0.8, 2.0, 0.05)
_X, _U = np.array([2.5, -1.0, 3.0, -4.0]), 0.7


def test_the_textbook_acrobot_steps_by_explicit_or_semi_implicit_euler_and_by_sub_steps():
    from jaxrl_approx.envs import TextbookAcrobot

    x, u = jnp.asarray(_X), jnp.array([_U])
    a = _acrobot_step_by_hand(_X, _U, *_ACRO)
    explicit = np.concatenate([_X[:2] + 0.01 * _X[2:], _X[2:] + 0.01 * a])
    np.testing.assert_allclose(np.asarray(TextbookAcrobot(*_ACRO)(x, u, 0)), explicit, rtol=0, atol=1e-12)
    semi = np.concatenate([_X[:2] + 0.01 * (_X[2:] + 0.01 * a), _X[2:] + 0.01 * a])  # angles step with new speeds
    np.testing.assert_allclose(np.asarray(TextbookAcrobot(*_ACRO, semi_implicit=True)(x, u, 0)), semi, rtol=0,
                               atol=1e-12)
    by_hand = _X.copy()
    for _ in range(3):  # three explicit steps of dt / 3, the control held
        by_hand = np.concatenate([by_hand[:2] + 0.01 / 3 * by_hand[2:],
                                  by_hand[2:] + 0.01 / 3 * _acrobot_step_by_hand(by_hand, _U, *_ACRO)])
    np.testing.assert_allclose(np.asarray(TextbookAcrobot(*_ACRO, substeps=3)(x, u, 0)), by_hand, rtol=0, atol=1e-12)
    undamped = TextbookAcrobot(*_ACRO[:5])  # no damping term: the textbook's, and the task's five leaves
    np.testing.assert_allclose(np.asarray(undamped(x, u, 0))[2:], _X[2:] + 0.01 * _acrobot_step_by_hand(
        _X, _U, *_ACRO[:5], 0.0), rtol=0, atol=1e-12)
    learnable = SWINGUPS["acrobot"].learnable
    assert [float(v) for v in learnable(undamped)] == [1.25, 0.75, 1.2, 0.8, 2.0]
    assert [float(v) for v in learnable(TextbookAcrobot(*_ACRO[:5], 0.0))] == [1.25, 0.75, 1.2, 0.8, 2.0, 0.0]
    for bad in (0, 2.0, True):
        with pytest.raises(ValueError, match="substeps"):
            TextbookAcrobot(*_ACRO, substeps=bad)


@pytest.mark.parametrize("semi_implicit", [False, True])
def test_the_sub_stepped_acrobot_converges_to_rk4_of_the_same_equations_at_first_order(semi_implicit):
    from jaxrl_approx.envs import TextbookAcrobot

    def f(x):
        return np.concatenate([x[2:], _acrobot_step_by_hand(x, _U, *_ACRO)])

    k1 = f(_X)
    k2 = f(_X + 0.005 * k1)
    k3 = f(_X + 0.005 * k2)
    rk4 = _X + 0.01 / 6 * (k1 + 2 * k2 + 2 * k3 + f(_X + 0.01 * k3))
    errors = {n: np.max(np.abs(np.asarray(TextbookAcrobot(*_ACRO, semi_implicit=semi_implicit, substeps=n)(
        jnp.asarray(_X), jnp.array([_U]), 0)) - rk4)) for n in (1, 2, 4, 8, 16, 32)}
    assert 1e-3 < errors[1] < 5e-3  # one Euler step of 0.01 s is off by a few milliradians here
    for n, e in errors.items():  # first order: the error falls as 1 / n, to 2 %
        np.testing.assert_allclose(e * n, errors[1], rtol=0.02)
    assert errors[32] < 1e-4


def test_the_sub_stepped_crude_acrobot_is_the_textbook_off_model_20_to_30_percent_off_with_a_damping_leaf():
    task = SWINGUPS["acrobot"]
    old, new = task.models["textbook_off"], task.models["textbook_off_substeps"]
    truth = {"m1": 1.0, "m2": 1.0, "l1": 1.0, "l2": 1.0}  # two 1 kg capsules 1 m long
    for name, value in truth.items():
        off = abs(float(getattr(new, name)) / value - 1.0)
        assert 0.2 - 1e-12 <= off <= 0.3 + 1e-12, (name, off)
        assert float(getattr(new, name)) == float(getattr(old, name))
    assert float(new.gain) == 2.0 and float(new.damping) == 0.0 and old.damping is None  # the XML's gear; no damping
    assert (new.substeps, new.semi_implicit, new.dt, old.substeps) == (5, False, 0.01, 1)
    assert len(task.learnable(new)) == 6 and len(task.learnable(old)) == 5
    p = task.problem(0, "textbook_off_substeps")
    assert p.dynamics is new and p.horizon == 500


@pytest.mark.parametrize("name", ["cartpole", "pendulum", "acrobot"])
def test_the_second_order_crude_model_is_textbook_off_as_written_until_a_fit_moves_its_weights(name):
    from jaxrl_approx.learning import SecondOrderCorrection

    task = SWINGUPS[name]
    p, old = task.problem(0, "textbook_off_2nd"), task.problem(0, "textbook_off")
    corrected = p.dynamics
    assert isinstance(corrected, SecondOrderCorrection) and corrected.c.dtype == jnp.float64
    np.testing.assert_array_equal(corrected.c, np.zeros(p.state_size))
    x, u = p.x0 + 0.3, jnp.array([0.7])
    np.testing.assert_array_equal(corrected(x, u, 0), old.dynamics(x, u, 0))  # c = 0: the crude model itself
    leaves = p.learnable(corrected)
    assert leaves[-1] is corrected.c
    extra = 1 if name == "acrobot" else 0  # the acrobot's damping leaf from zero (the pendulum has one already)
    assert len(leaves) == len(old.learnable(old.dynamics)) + 1 + extra
    for a, b in zip(leaves[:-1], old.learnable(old.dynamics)):
        assert float(a) == float(b)
