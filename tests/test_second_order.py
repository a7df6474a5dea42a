"""The learnable second-order correction of a crude model's Euler step (``SecondOrderCorrection``)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _problems import killed_then_resumed

import jaxrl_approx as ja
from jaxrl_approx.learning import ParameterFit, SecondOrderCorrection
from jaxrl_approx.systems import JaxSystem

H_STEP = 0.05


class Pendulum(eqx.Module):
    """``theta'' = -(g / l) sin theta + u``, one step of ``dt``: explicit Euler, or semi-implicit (the angle
    steps with the new speed)."""

    g_over_l: jax.Array
    dt: float = eqx.field(static=True, default=H_STEP)
    semi_implicit: bool = eqx.field(static=True, default=False)

    def __call__(self, x, u, t):
        w = x[1] + self.dt * (-self.g_over_l * jnp.sin(x[0]) + u[0])
        return jnp.stack([x[0] + self.dt * (w if self.semi_implicit else x[1]), w])


def flow(x, u, dt, steps=200):
    """The pendulum's exact step, to 1e-13: RK4 on ``steps`` sub-steps (``g / l = 9``)."""
    def rhs(z):
        return jnp.stack([z[1], -9.0 * jnp.sin(z[0]) + u[0]])

    h = dt / steps
    for _ in range(steps):
        k1 = rhs(x)
        k2 = rhs(x + 0.5 * h * k1)
        k3 = rhs(x + 0.5 * h * k2)
        k4 = rhs(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def test_zero_weights_leave_the_model_unchanged():
    model = Pendulum(jnp.asarray(9.0))
    x, u = jnp.array([0.7, -1.3]), jnp.array([0.4])
    np.testing.assert_array_equal(SecondOrderCorrection(model, jnp.zeros(2))(x, u, 0), model(x, u, 0))


def test_unit_weights_give_the_second_order_taylor_step_of_a_linear_euler_model():
    a = jnp.array([[0.0, 1.0], [-4.0, -0.3]])
    b = jnp.array([0.0, 1.0])
    euler = lambda x, u, t: x + H_STEP * (a @ x + b * u[0])  # noqa: E731
    x, u = jnp.array([0.3, -0.8]), jnp.array([0.5])
    f = a @ x + b * u[0]
    taylor = x + H_STEP * f + H_STEP ** 2 / 2 * a @ f
    np.testing.assert_allclose(SecondOrderCorrection(euler, jnp.ones(2))(x, u, 0), taylor, rtol=0, atol=1e-14)


def test_unit_weights_raise_the_local_order_of_explicit_euler_from_two_to_three():
    """One-step error against the exact flow: halving the step divides Euler's by ~4 and the corrected one's by ~8."""
    x, u = jnp.array([1.1, 0.6]), jnp.array([0.3])

    def error(dt, c):
        model = SecondOrderCorrection(Pendulum(jnp.asarray(9.0), dt=dt), jnp.full(2, c))
        return float(jnp.linalg.norm(model(x, u, 0) - flow(x, u, dt)))

    euler = error(0.02, 0.0) / error(0.01, 0.0)
    second = error(0.02, 1.0) / error(0.01, 1.0)
    assert 3.5 < euler < 4.5
    assert 7.0 < second < 9.0
    assert error(0.02, 1.0) < 0.05 * error(0.02, 0.0)


def test_a_fit_finds_the_semi_implicit_step_from_an_explicit_model_with_the_gravity_off():
    """The real system steps by semi-implicit Euler (the angle by ``h w + h^2 theta''``): exactly the corrected
    explicit model with ``c = (2, 0)``; the fit recovers that and ``g / l`` from a model 30 % off."""
    truth = Pendulum(jnp.asarray(9.0), semi_implicit=True)
    key = jax.random.PRNGKey(0)
    x = jnp.stack([jax.random.uniform(key, (200,), minval=-3.0, maxval=3.0),
                   jax.random.normal(jax.random.fold_in(key, 1), (200,)) * 2.0], axis=1)
    u = jax.random.uniform(jax.random.fold_in(key, 2), (200, 1), minval=-1.0, maxval=1.0)
    x_next = jax.vmap(lambda a, b: truth(a, b, 0))(x, u)
    problem = ja.ControlProblem(Pendulum(jnp.asarray(9.0 * 1.3)), lambda x, u, t: x @ x, lambda x: x @ x,
                                jnp.zeros(2), jnp.zeros((10, 1)), learnable=lambda m: m.g_over_l)
    corrected = SecondOrderCorrection.of(problem)
    fitted = ParameterFit(iterations=50).fit_transitions(corrected.dynamics, x, u, jnp.zeros(200, int), x_next,
                                                         jnp.ones(200, bool), learnable=corrected.learnable)
    np.testing.assert_allclose(fitted.c, [2.0, 0.0], atol=5e-3)  # the prior pulls c towards 0 by ~1e-3
    np.testing.assert_allclose(fitted.model.g_over_l, 9.0, rtol=1e-3)
    learned = ParameterFit().learned(corrected.dynamics, fitted, corrected.learnable)
    assert list(learned) == ["model.g_over_l", "c"]
    np.testing.assert_allclose(learned["c"]["nominal"], [0.0, 0.0])


def test_of_keeps_the_problem_and_adds_the_weights_to_its_leaves():
    problem = ja.ControlProblem(Pendulum(jnp.asarray(9.0)), lambda x, u, t: x @ x, lambda x: x @ x,
                                jnp.array([3.0, 0.0]), jnp.zeros((10, 1)), -jnp.ones(1), jnp.ones(1),
                                learnable=lambda m: m.g_over_l)
    corrected = SecondOrderCorrection.of(problem)
    assert isinstance(corrected.dynamics, SecondOrderCorrection) and corrected.dynamics.model is problem.dynamics
    np.testing.assert_array_equal(corrected.x0, problem.x0)
    np.testing.assert_array_equal(corrected.upper, problem.upper)
    leaves = corrected.learnable(corrected.dynamics)
    assert len(leaves) == 2 and leaves[0] is problem.dynamics.g_over_l and leaves[1] is corrected.dynamics.c
    # the picker is static in the problem: equal pickers for the same inner one, so nothing recompiles
    assert SecondOrderCorrection.of(problem).learnable == corrected.learnable
    assert hash(SecondOrderCorrection.of(problem).learnable) == hash(corrected.learnable)
    bare = SecondOrderCorrection.of(problem.with_dynamics(problem.dynamics))  # nothing learnable: only c
    assert bare.learnable(bare.dynamics) == (bare.dynamics.c,)


def test_learn_identifies_the_weights_on_a_system_that_integrates_finely(monkeypatch, tmp_path):
    """``learn`` on a real system that is the exact flow (a swing from 2.5 rad, 4 s at 0.1 s per control), from
    the explicit model with ``g / l`` 20 % off, corrected from zero: the fitted weights come out at 1 (second order;
    measured 1.013, 1.001), ``g / l`` closer to the truth than the uncorrected fit's (8.77 and 8.53 against 9), and
    the learned real cost under half the uncorrected run's (measured 23.7 against 63.7)."""
    dt, horizon = 0.1, 40
    def system():
        return JaxSystem(lambda x, u, t: flow(x, u, dt, steps=8), jnp.array([2.5, 0.0]), horizon, jnp.array([-2.0]),
                         jnp.array([2.0]))

    real = system()
    problem = ja.ControlProblem(Pendulum(jnp.asarray(9.0 * 1.2), dt=dt),
                                lambda x, u, t: (1 - jnp.cos(x[0])) + 0.01 * x[1] ** 2 + 0.01 * u @ u,
                                lambda x: 10 * ((1 - jnp.cos(x[0])) + 0.01 * x[1] ** 2), jnp.array([2.5, 0.0]),
                                jnp.zeros((horizon, 1)), jnp.array([-2.0]), jnp.array([2.0]),
                                learnable=lambda m: m.g_over_l)
    crude = ja.learn(problem, real, budget=4, progress=False)
    corrected = ja.learn(SecondOrderCorrection.of(problem), real, budget=4, progress=False)
    np.testing.assert_allclose(corrected.learned["c"]["fitted"], [1.0, 1.0], atol=0.05)
    fitted, uncorrected = corrected.learned["model.g_over_l"]["fitted"], crude.learned["g_over_l"]["fitted"]
    assert abs(fitted - 9.0) < abs(uncorrected - 9.0) and abs(fitted / 9.0 - 1) < 0.04
    assert corrected.cost < 0.5 * crude.cost
    # a corrected run killed after its third trial and resumed is the run not killed (the correction's c included)
    resumed = killed_then_resumed(monkeypatch, system, tmp_path / "run", 2,
                                  problem=SecondOrderCorrection.of(problem), budget=4)
    assert [t.cost for t in resumed.trials] == [t.cost for t in corrected.trials]
    np.testing.assert_array_equal(resumed.learned["c"]["fitted"], corrected.learned["c"]["fitted"])


def test_bad_input_is_named():
    model = Pendulum(jnp.asarray(9.0))
    with pytest.raises(ValueError, match="c must be a float vector"):
        SecondOrderCorrection(model, jnp.zeros((2, 1)))
    with pytest.raises(ValueError, match="c must be a float vector"):
        SecondOrderCorrection(model, jnp.zeros(2, int))
    with pytest.raises(TypeError, match="model must be a one-step model"):
        SecondOrderCorrection(3.0, jnp.zeros(2))
    with pytest.raises(ValueError, match="one weight per state component"):
        SecondOrderCorrection(model, jnp.zeros(3))(jnp.zeros(2), jnp.zeros(1), 0)
    with pytest.raises(TypeError, match="takes a ControlProblem"):
        SecondOrderCorrection.of(model)
    problem = ja.ControlProblem(model, lambda x, u, t: x @ x, lambda x: x @ x, jnp.zeros(2), jnp.zeros((5, 1)))
    with pytest.raises(ValueError, match=r"pass c of shape \(2,\)"):
        SecondOrderCorrection.of(problem, c=jnp.ones(3))
    np.testing.assert_array_equal(SecondOrderCorrection.of(problem, c=jnp.ones(2)).dynamics.c, [1.0, 1.0])
    with pytest.raises(TypeError, match="learnable must be a function"):
        SecondOrderCorrection.leaves(3)
