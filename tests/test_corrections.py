"""Model corrections beyond the zero-order bias: the first-order (Jacobian) correction and parameter fits."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrl_approx as ja
from jaxrl_approx import ddp
from jaxrl_approx.learning import (
    BiasCorrectedDDP,
    CorrectedDynamics,
    FirstOrderCorrection,
    NoiseAware,
    ParameterFit,
    RelativeImprovement,
    Replan,
    TimeVaryingBias,
    plan_in_model,
)
from jaxrl_approx.systems import JaxSystem, TrialRecorder

H = 30
A = jnp.array([[1.0, 0.1], [0.0, 1.0]])
B_MODEL = jnp.array([[0.005], [0.1]])
B_TRUE = jnp.array([[0.008], [0.16]])  # the model's input gain is 40 % too small
GOAL = jnp.array([1.0, 0.0])


def model(x, u, t):
    return A @ x + B_MODEL @ u


def real(x, u, t):
    return A @ x + B_TRUE @ u


def running(x, u, t):
    return (x - GOAL) @ (x - GOAL) + 0.1 * u @ u


def terminal(x):
    return 10.0 * (x - GOAL) @ (x - GOAL)


LQ = ja.ControlProblem(model, running, terminal, jnp.zeros(2), jnp.zeros((H, 1)))
NEVER_STALL = RelativeImprovement(min_improvement=0.0, patience=1000)


def test_first_order_correction_reaches_the_true_optimum_where_the_bias_alone_does_not():
    optimum = float(ddp.solve(real, running, terminal, jnp.zeros(2), jnp.zeros((H, 1))).cost)
    zero = ja.learn(LQ, JaxSystem(real, jnp.zeros(2), H), budget=40, progress=False,
                    solver=BiasCorrectedDDP(stop=NEVER_STALL, model=ja.learning.Model(first_order=None)))
    first = ja.learn(LQ, JaxSystem(real, jnp.zeros(2), H), budget=40, progress=False,
                     solver=BiasCorrectedDDP(stop=NEVER_STALL,
                                             model=ja.learning.Model(first_order=FirstOrderCorrection(always=True))))
    light = ja.learn(LQ, JaxSystem(real, jnp.zeros(2), H), budget=40, progress=False,
                     solver=BiasCorrectedDDP(stop=NEVER_STALL, model=ja.learning.Model(
                         first_order=FirstOrderCorrection(always=True, ridge=1e-3))))
    assert (zero.cost - optimum) / optimum > 1e-4  # a point of small model gradient, not the optimum
    # the default ridge (0.1) shrinks the corrections toward the model's Jacobians, which leaves the fixed
    # point a little off the optimum (measured 2.8e-6); a light ridge reaches it (measured 3.6e-10)
    assert (first.cost - optimum) / optimum < 1e-5
    assert (light.cost - optimum) / optimum < 1e-8
    assert first.trials_used <= 40 and light.trials_used <= 40


def test_the_first_order_model_reproduces_the_nominal_and_has_the_trials_jacobians():
    system = JaxSystem(real, jnp.zeros(2), H)
    rec = TrialRecorder(system, lambda xs, us: 0.0, 4, progress=False)
    base = ja.Policy.open_loop(jnp.full((H, 1), 0.5), jnp.zeros((H + 1, 2)))
    rng = np.random.default_rng(0)
    trials = rec.run([base] + [ja.Policy.open_loop(base.us + 0.1 * rng.standard_normal((H, 1)), base.xs)
                               for _ in range(3)])
    nominal = trials[0].trajectory
    corrected = CorrectedDynamics(model, TimeVaryingBias.from_trajectory(model, nominal))
    fo = FirstOrderCorrection(window=3, ridge=1e-3).correct(corrected, nominal, trials, trials[0])
    ts = jnp.arange(H)
    import jax

    np.testing.assert_allclose(jax.vmap(fo)(nominal.xs[:-1], nominal.us, ts), nominal.xs[1:], atol=1e-12)
    # the input Jacobian is the real one (to the light ridge's shrinkage), the state Jacobian stays A
    np.testing.assert_allclose(B_MODEL[None] + fo.dB, np.broadcast_to(B_TRUE, (H, 2, 1)), rtol=2e-3, atol=1e-5)
    np.testing.assert_allclose(fo.dA, 0.0, atol=5e-4)  # A (entries 0.1-1) was right: dA stays ~0
    # the default ridge is a prior toward the model's Jacobians: the estimate lies between the model's gain and
    # the real one, and closer to the real one
    shrunk = FirstOrderCorrection(window=3).correct(corrected, nominal, trials, trials[0])
    gain = np.asarray(B_MODEL[None] + shrunk.dB)[:, 1, 0]
    assert np.all((gain > float(B_MODEL[1, 0])) & (gain < float(B_TRUE[1, 0])))
    assert np.all(gain - float(B_MODEL[1, 0]) > 0.5 * float(B_TRUE[1, 0] - B_MODEL[1, 0]))


def test_parameter_fit_recovers_gravity_mass_and_inertia_from_three_trials():
    # the real craft is the model's physics (RK4, no drag, no misalignment, full actuators) with the true
    # gravity, mass and inertia: what a parameter fit can identify exactly
    sc = ja.Scenario.default().variant(true_craft={"drag_N_s_m": 0.0, "rot_drag_N_m_s": 0.0,
                                                   "misalignment_m": 0.0, "saturation": 1.0})
    problem = sc.problem()
    plan = plan_in_model(problem)
    rec = TrialRecorder(sc.real_system(), lambda xs, us: 0.0, 3, progress=False)
    p = plan.policy
    rec.run([p, ja.Policy(p.us * 1.03, p.xs, p.K), ja.Policy(p.us + jnp.array([[0.3, 0.02]]), p.xs, p.K)])
    fit = ParameterFit(where=lambda m: (m.params.gravity_m_s2, m.params.mass_kg, m.params.inertia_kg_m2))
    values = [float(v) for v in fit.values(fit.fit(problem.dynamics, rec.trials))]
    e = sc.true.effective()
    truth = [float(e["gravity_m_s2"]), float(e["mass_kg"]), float(e["inertia_kg_m2"])]
    np.testing.assert_allclose(values, truth, rtol=0.01)
    assert [float(v) for v in fit.values(problem.dynamics)] == [9.0, 1.0, 0.1]  # the model itself is untouched


def test_parameter_fit_recovers_the_drag_and_misalignment_the_crude_model_leaves_out_from_zero():
    # the craft's default learnable leaves: gravity, mass, inertia, the translational drag and the thrust
    # misalignment, which the model has at zero (fitted as absolute values); the real craft drags with
    # 0.15 N s/m and its thrust line is 8 mm off the centre of mass
    sc = ja.Scenario.default().variant(true_craft={"drag_N_s_m": 0.15, "rot_drag_N_m_s": 0.0,
                                                   "misalignment_m": 0.008, "saturation": 1.0})
    problem = sc.problem()
    assert float(problem.dynamics.params.drag_N_s_m) == 0.0 == float(problem.dynamics.params.misalignment_m)
    plan = plan_in_model(problem)
    rec = TrialRecorder(sc.real_system(), lambda xs, us: 0.0, 3, progress=False)
    p = plan.policy
    rec.run([p, ja.Policy(p.us * 1.03, p.xs, p.K), ja.Policy(p.us + jnp.array([[0.3, 0.02]]), p.xs, p.K)])
    fit = ParameterFit()
    values = [float(v) for v in fit.values(fit.fit(problem.dynamics, rec.trials, learnable=problem.learnable),
                                           learnable=problem.learnable)]
    e = sc.true.effective()
    truth = [float(e[k]) for k in ("gravity_m_s2", "mass_kg", "inertia_kg_m2", "drag_N_s_m", "misalignment_m")]
    np.testing.assert_allclose(values, truth, rtol=0.01)


def test_a_step_a_contact_ends_is_left_out_of_the_fit():
    # x' = x + 2 u flying; a contact holds the state at exactly zero on the other half of the steps, where the
    # model (gain 1) moves it. Those steps say nothing about the gain: the fit recovers 2 from the rest.
    u = jnp.linspace(0.1, 1.0, 40)[:, None]
    x, x_next = jnp.zeros((40, 1)), 2.0 * u
    held = jnp.arange(40) % 2 == 0
    x_next = jnp.where(held[:, None], 0.0, x_next)
    fit = ParameterFit(where=lambda m: m.gain)
    fitted = fit.fit_transitions(Gain(jnp.asarray(1.0)), x, u, jnp.zeros(40, int), x_next, jnp.ones(40, bool))
    np.testing.assert_allclose(fitted.gain, 2.0, rtol=1e-4)  # the prior pulls it by 3e-5
    # a component the model itself keeps at zero (an unactuated, resting one) is no contact: every step counts
    u2 = jnp.concatenate([u, jnp.zeros_like(u)], axis=1)
    kept = fit.fit_transitions(Gain(jnp.asarray(1.0)), jnp.zeros((40, 2)), u2, jnp.zeros(40, int), 2.0 * u2,
                               jnp.ones(40, bool))
    np.testing.assert_allclose(kept.gain, 2.0, rtol=1e-4)


class Gain(eqx.Module):
    gain: object
    steps: int = eqx.field(static=True, default=1)

    def __call__(self, x, u, t):
        return x + self.gain * u


def test_the_fit_is_compiled_for_the_model_not_for_the_function_that_picks_its_leaves(caplog):
    # a problem built anew (a new learnable= lambda, a new model of the same class) reuses the compiled fit:
    # it used to compile again for every new lambda (1.8 s of a 2-episode learn on the pendulum benchmark)
    import logging

    import jax

    x, u = jnp.zeros((8, 1)), jnp.linspace(0.1, 1.0, 8)[:, None]
    args = (x, u, jnp.zeros(8, int), 2.0 * u, jnp.ones(8, bool))
    first = ParameterFit().fit_transitions(Gain(jnp.asarray(1.0)), *args, learnable=lambda m: m.gain)
    with jax.log_compiles(True), caplog.at_level(logging.DEBUG):
        again = ParameterFit().fit_transitions(Gain(jnp.asarray(1.0)), *args, learnable=lambda m: m.gain)
    assert not [r for r in caplog.records if "_fit" in r.getMessage()]
    assert float(again.gain) == float(first.gain) and float(first.gain) == pytest.approx(2.0, rel=1e-3)

    class Shared(eqx.Module):  # one array as two fields: the picked one is found by its path, not its identity
        gain: object
        other: object

        def __call__(self, x, u, t):
            return x + self.gain * u + 0.0 * self.other

    g = jnp.asarray(1.0)
    shared = ParameterFit(where=lambda m: m.gain).fit_transitions(Shared(g, g), *args)
    assert float(shared.gain) == pytest.approx(2.0, rel=1e-3) and float(shared.other) == 1.0


def test_learnable_leaves_must_be_finite_float_arrays():
    x, u = jnp.zeros((5, 1)), jnp.ones((5, 1))
    args = (x, u, jnp.zeros(5, int), 2 * u, jnp.ones(5, bool))
    with pytest.raises(TypeError, match="floating-point JAX array"):
        ParameterFit(where=lambda m: m.gain).fit_transitions(Gain(2), *args)
    with pytest.raises(TypeError, match="floating-point JAX array"):
        ParameterFit(where=lambda m: m.steps).fit_transitions(Gain(jnp.asarray(1.0)), *args)
    with pytest.raises(ValueError, match="learnable leaf 0 must be finite"):
        ParameterFit(where=lambda m: m.gain).fit_transitions(Gain(jnp.asarray(float("nan"))), *args)
    with pytest.raises(TypeError, match="where must be a function"):
        ParameterFit(where=3)
    with pytest.raises(ValueError, match="ridge"):
        FirstOrderCorrection(ridge=0.0)
    fitted = ParameterFit(where=lambda m: m.gain).fit_transitions(Gain(jnp.asarray(1.0)), *args)
    np.testing.assert_allclose(fitted.gain, 2.0, rtol=1e-3)  # to the pull of the prior toward 1


def test_a_zero_leaf_is_fitted_as_a_value_and_a_negative_one_keeps_its_sign():
    x, u = jnp.zeros((5, 1)), jnp.ones((5, 1))
    t, mask = jnp.zeros(5, int), jnp.ones(5, bool)
    fit = ParameterFit(where=lambda m: m.gain)
    zero = fit.fit_transitions(Gain(jnp.asarray(0.0)), x, u, t, 2 * u, mask)  # a term the model leaves out
    np.testing.assert_allclose(zero.gain, 2.0, rtol=5e-3)  # to the pull of the prior toward 0
    down = fit.fit_transitions(Gain(jnp.asarray(0.0)), x, u, t, -0.5 * u, mask)  # a zero leaf may go either way
    np.testing.assert_allclose(down.gain, -0.5, rtol=5e-3)
    negative = fit.fit_transitions(Gain(jnp.asarray(-1.0)), x, u, t, -3 * u, mask)
    np.testing.assert_allclose(negative.gain, -3.0, rtol=1e-3)
    mixed = fit.fit_transitions(Gain(jnp.array([0.0, 1.0])), jnp.zeros((5, 2)), jnp.ones((5, 2)), t,
                                jnp.tile(jnp.array([0.3, 1.5]), (5, 1)), mask)
    np.testing.assert_allclose(mixed.gain, [0.3, 1.5], rtol=5e-3)  # per entry: a value and a relative change


def test_a_parameter_fit_inside_the_loop_learns_a_wrong_gain():
    fit = ParameterFit(where=lambda m: m.gain)

    class Model(eqx.Module):
        gain: object

        def __call__(self, x, u, t):
            return A @ x + self.gain * B_MODEL @ u

    problem = LQ.with_dynamics(Model(jnp.asarray(1.0)))
    res = ja.learn(problem, JaxSystem(real, jnp.zeros(2), H), budget=12, progress=False,
                   solver=BiasCorrectedDDP(stop=NEVER_STALL, model=ja.learning.Model(fit=fit)))
    optimum = float(ddp.solve(real, running, terminal, jnp.zeros(2), jnp.zeros((H, 1))).cost)
    assert (res.cost - optimum) / optimum < 1e-6  # the fitted gain 1.6 makes the model exact


def test_non_finite_states_of_a_trial_are_masked_not_summed():
    from jaxrl_approx.learning import stacked_trials
    from jaxrl_approx.systems import Trial

    u = jnp.linspace(-1.0, 1.0, 20)[:, None]
    xs = np.concatenate([np.zeros((1, 1)), np.cumsum(2.0 * np.asarray(u), axis=0)])  # x' = x + 2 u
    bad = xs.copy()
    bad[7] = np.nan
    trials = [Trial(i, 0, float("nan"), 0.0, x, np.asarray(u), None, None) for i, x in enumerate((xs, bad))]
    stx, _, mask = stacked_trials(trials)
    assert np.all(np.isfinite(stx)) and mask[0].all() and not mask[1, 6] and not mask[1, 7] and mask[1, 8]
    fitted = ParameterFit(where=lambda m: m.gain).fit(Gain(jnp.asarray(1.0)), trials)
    np.testing.assert_allclose(fitted.gain, 2.0, rtol=1e-3)  # the NaN trial's other steps still count


class GainModel(eqx.Module):
    """The LQ model with its input gain as a learnable leaf (1.0: the crude model)."""

    gain: object

    def __call__(self, x, u, t):
        return A @ x + self.gain * B_MODEL @ u


LEARNABLE_LQ = LQ.with_dynamics(GainModel(jnp.asarray(1.0)), learnable=lambda m: m.gain)
OPTIMUM = float(ddp.solve(real, running, terminal, jnp.zeros(2), jnp.zeros((H, 1))).cost)


def test_a_problem_with_learnable_leaves_is_identified_and_replanned_by_default():
    res = ja.learn(LEARNABLE_LQ, JaxSystem(real, jnp.zeros(2), H), budget=10, progress=False)
    # pi0, then the re-plan in the model whose gain was fitted (1.6) to pi0's flight: the true optimum at once
    assert res.trials[1].label == "replan" and res.trials[1].accepted
    assert res.history[1]["replanned"] is True and res.history[1]["trials"] == 2
    assert (res.trials[1].cost - OPTIMUM) / OPTIMUM < 1e-6
    assert (res.pi0_cost - OPTIMUM) / OPTIMUM > 4e-3  # the crude plan was not
    # the fitted gain does not move again, so no second re-plan is flown
    assert [t.label for t in res.trials].count("replan") == 1


class _NonFiniteFit(ParameterFit):
    """A fit that leaves no usable model (a gain of 1e300: its Jacobians overflow, every backward pass fails)."""

    def fit(self, model, trials, learnable=None):
        return eqx.tree_at(lambda m: m.gain, model, jnp.asarray(1e300))


def test_when_the_identified_model_gives_no_direction_the_problem_model_does():
    solver = BiasCorrectedDDP(model=ja.learning.Model(fit=_NonFiniteFit()), hooks=ja.learning.Hooks(replan=None),
                              stop=NEVER_STALL)
    res = ja.learn(LEARNABLE_LQ, JaxSystem(real, jnp.zeros(2), H), budget=6, progress=False, solver=solver)
    assert res.stop_reason == "budget" and res.cost < res.pi0_cost
    crude = ja.learn(LQ, JaxSystem(real, jnp.zeros(2), H), budget=6, progress=False,
                     solver=BiasCorrectedDDP(stop=NEVER_STALL))
    # the same steps as the crude model without learnable leaves, trial for trial
    np.testing.assert_allclose([t.cost for t in res.trials], [t.cost for t in crude.trials], rtol=1e-9)


def test_noise_aware_learning_falls_back_to_the_problem_model_too():
    # Under noise the direction comes from the same descent part: a fit that names its leaves (where=)
    # and leaves no usable model gives the steps of the crude model, repeat for repeat.
    noise = NoiseAware(repeats=2, start=None)
    fit = _NonFiniteFit(where=lambda m: m.gain)
    solver = noise.apply(BiasCorrectedDDP(model=ja.learning.Model(fit=fit), hooks=ja.learning.Hooks(replan=None),
                                          stop=NEVER_STALL))
    res = ja.learn(LEARNABLE_LQ, JaxSystem(real, jnp.zeros(2), H), budget=10, progress=False, solver=solver)
    assert res.stop_reason == "budget" and res.cost < res.pi0_cost
    crude = ja.learn(LQ, JaxSystem(real, jnp.zeros(2), H), budget=10, progress=False,
                     solver=noise.apply(BiasCorrectedDDP(stop=NEVER_STALL)))
    np.testing.assert_allclose([t.cost for t in res.trials], [t.cost for t in crude.trials], rtol=1e-9)
    assert [t.label for t in res.trials] == [t.label for t in crude.trials]


def test_without_learnable_leaves_nothing_is_fitted_or_replanned():
    res = ja.learn(LQ, JaxSystem(real, jnp.zeros(2), H), budget=8, progress=False)
    assert "replan" not in [t.label for t in res.trials]
    assert not any(row["replanned"] for row in res.history)


def test_replanning_can_be_switched_off_and_backs_off_after_failures():
    off = BiasCorrectedDDP(hooks=ja.learning.Hooks(replan=None), model=ja.learning.Model(first_order=None))
    res = ja.learn(LEARNABLE_LQ, JaxSystem(real, jnp.zeros(2), H), budget=6, progress=False, solver=off)
    assert "replan" not in [t.label for t in res.trials]
    rule = Replan(min_change=0.01, backoff=4.0)
    assert rule.due((1.02,), (1.0,)) and not rule.due((1.005,), (1.0,))
    assert not rule.due((1.02,), (1.0,), failed=1) and rule.due((1.05,), (1.0,), failed=1)
    assert not rule.due((), ())  # nothing learnable
    assert rule.due((1.0, 0.03), (1.0, 0.0)) and not rule.due((1.0, 0.0), (1.0, 0.0))  # a leaf that left zero
    with pytest.raises(ValueError, match="backoff"):
        Replan(backoff=0.5)
    with pytest.raises(TypeError, match="Replan.solver"):
        Replan(solver="ddp")


def test_learnable_must_pick_finite_float_leaves_of_the_dynamics():
    with pytest.raises(TypeError, match="learnable could not pick"):
        LQ.with_dynamics(GainModel(jnp.asarray(1.0)), learnable=lambda m: m.mass)
    with pytest.raises(TypeError, match="floating-point JAX array"):
        LQ.with_dynamics(GainModel(2), learnable=lambda m: m.gain)
    with pytest.raises(ValueError, match="must be finite"):
        LQ.with_dynamics(GainModel(jnp.asarray(float("inf"))), learnable=lambda m: m.gain)
    with pytest.raises(TypeError, match="learnable must be a function"):
        LQ.with_dynamics(GainModel(jnp.asarray(1.0)), learnable="gain")
    assert LEARNABLE_LQ.with_initial_guess(jnp.ones((H, 1))).learnable is LEARNABLE_LQ.learnable
    assert LEARNABLE_LQ.with_dynamics(real).learnable is None  # other dynamics: their own leaves, none given


def _disturbed(x, u, t):
    return real(x, u, t) + jnp.array([0.0, 0.05]) * jnp.sin(0.3 * t)  # a push the learnable gain cannot explain


def test_a_replan_the_corrected_model_predicts_worse_is_not_flown():
    # The gain fitted to pi0's flight on a disturbed system moves, and the fitted model's own plan (no bias)
    # ignores the push: flown, it costs more than pi0. The fitted model with pi0's bias predicts that for
    # free, so with the screen on no trial is spent on it; the re-plan still counts as a failed one.
    system = JaxSystem(_disturbed, jnp.zeros(2), H)
    blind = ja.learn(LEARNABLE_LQ, system, budget=6, progress=False)  # the default: unscreened
    assert blind.trials[1].label == "replan" and not blind.trials[1].accepted
    assert blind.trials[1].cost > blind.pi0_cost
    screened = ja.learn(LEARNABLE_LQ, system, budget=6, progress=False,
                        solver=BiasCorrectedDDP(hooks=ja.learning.Hooks(replan=Replan(screen=True))))
    assert "replan" not in [t.label for t in screened.trials[:3]]
    assert screened.trials[1].label == "line_search" and screened.trials[1].cost < screened.pi0_cost
    assert screened.cost <= blind.cost * (1 + 1e-3)


class SwingUp(eqx.Module):
    """Gymnasium's Pendulum-v1 (upright at ``theta = 0``) in its observation ``(cos, sin, omega)``, with its
    gravity and mass as learnable leaves; the real one clips the speed at 8 rad/s as the environment does."""

    g: jnp.ndarray = eqx.field(converter=jnp.asarray, default=10.0)
    m: jnp.ndarray = eqx.field(converter=jnp.asarray, default=1.0)
    max_speed: float = eqx.field(static=True, default=float("inf"))

    def __call__(self, x, u, t):
        theta = jnp.arctan2(x[1], x[0])
        w = jnp.clip(x[2] + (1.5 * self.g * jnp.sin(theta) + 3.0 / self.m * u[0]) * 0.05, -self.max_speed,
                     self.max_speed)
        return jnp.stack([jnp.cos(theta + 0.05 * w), jnp.sin(theta + 0.05 * w), w])


def _upright(x, u, t):
    return (1 - x[0]) ** 2 + x[1] ** 2 + 0.1 * x[2] ** 2 + 1e-3 * u[0] ** 2


def _upright_at_end(x):
    return 10.0 * ((1 - x[0]) ** 2 + x[1] ** 2 + 0.1 * x[2] ** 2)


@pytest.mark.slow  # heavy (30-150 s on 2 shared cores): run with -m slow
def test_the_replan_is_solved_from_us0_too_and_the_cheaper_in_the_model_is_flown():
    # The swing-up from Pendulum-v1's reset(seed=3), planned in a model 30 % too heavy with 2 % low gravity.
    # After pi_0 the fit is close (g 9.78, m 1.05), but the fitted model solved from pi_0's flown controls
    # ends in another basin, at a model cost of 566 against pi_0's real 322: flown, it costs 561. Solved from
    # us0 (as pi_0 was) it predicts 242, flies 241, and learning ends on the true model's own plan.
    H = 100
    theta0, omega0 = -2.603443065020804, -0.5263789868078006
    x0 = jnp.array([np.cos(theta0), np.sin(theta0), omega0])
    lower, upper = jnp.array([-2.0]), jnp.array([2.0])
    problem = ja.ControlProblem(SwingUp(g=9.81, m=1.3), _upright, _upright_at_end, x0, jnp.zeros((H, 1)), lower,
                                upper, learnable=lambda m: (m.g, m.m))
    real = SwingUp(max_speed=8.0)
    system = JaxSystem(real, x0, H, lower=lower, upper=upper)
    oracle = float(plan_in_model(problem.with_dynamics(real)).cost)
    res = ja.learn(problem, system, budget=12, progress=False)
    assert res.trials[1].label == "replan" and res.trials[1].accepted
    assert res.trials[1].cost < 0.8 * res.pi0_cost
    assert abs(res.cost - oracle) / oracle < 1e-3 and res.trials_used <= 12
    warm_only = ja.learn(problem, system, budget=12, progress=False,
                         solver=BiasCorrectedDDP(hooks=ja.learning.Hooks(replan=Replan(restart=False))))
    assert warm_only.trials[1].label == "replan" and warm_only.trials[1].cost > warm_only.pi0_cost
    assert warm_only.cost > 2.0 * oracle
