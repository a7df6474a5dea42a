"""The learning loop: bias-corrected DDP with a line search on the real system."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrl_approx import ControlProblem, ddp, learn
from jaxrl_approx.learning import BiasCorrectedDDP
from jaxrl_approx.systems import BlackBoxSystem, BudgetExhausted, JaxSystem, RunDirectoryError

H = 30
A = jnp.array([[1.0, 0.1], [0.0, 1.0]])
B = jnp.array([[0.005], [0.1]])
LQ_SOLVER = BiasCorrectedDDP.from_options(min_improvement=0.0, patience=1000, alphas=(1.0, 0.3), screen_in_model=False)
OFFSET = jnp.array([0.05, -0.3])  # what the model does not know: a constant push


def model(x, u, t):
    return A @ x + B @ u


def real(x, u, t):
    return A @ x + B @ u + OFFSET


def running(x, u, t):
    return (x - jnp.array([1.0, 0.0])) @ (x - jnp.array([1.0, 0.0])) + 0.1 * u @ u


def terminal(x):
    return 10.0 * (x - jnp.array([1.0, 0.0])) @ (x - jnp.array([1.0, 0.0]))


X0 = jnp.zeros(2)
US0 = jnp.zeros((H, 1))
LQ = ControlProblem(model, running, terminal, X0, US0)


def pendulum(gravity, damping):
    def f(x, u, t):
        theta, omega = x[0], x[1]
        omega_next = omega + 0.1 * (-gravity * jnp.sin(theta) - damping * omega + u[0])
        return jnp.stack([theta + 0.1 * omega_next, omega_next])

    return f


PEND_MODEL, PEND_REAL = pendulum(7.0, 0.0), pendulum(9.81, 0.5)


def pend_running(x, u, t):
    return 0.1 * (x[0] - 1.0) ** 2 + 0.01 * x[1] ** 2 + 0.01 * u @ u


def pend_terminal(x):
    return 50.0 * ((x[0] - 1.0) ** 2 + 0.1 * x[1] ** 2)


def true_optimum():
    return ddp.solve(real, running, terminal, X0, US0, method="ddp", max_iter=20)


def test_linear_quadratic_with_constant_mismatch_reaches_the_true_optimum():
    system = JaxSystem(real, X0, H)
    res = learn(LQ, system, budget=10, progress=False)
    opt = true_optimum()
    # pi0 (planned without the push) is clearly worse ...
    assert res.trials[0].cost > 1.05 * float(opt.cost)
    # ... and the corrected model is exact for a linear system: one step reaches the optimum.
    np.testing.assert_allclose(res.cost, float(opt.cost), rtol=1e-9)
    np.testing.assert_allclose(res.trajectory.us, opt.us, atol=1e-7)
    assert res.history[1]["alpha"] == 1.0 and res.history[1]["improved"]
    assert res.stop_reason == "converged"


def test_incumbent_never_rises_and_the_budget_is_exact():
    system = JaxSystem(PEND_REAL, X0, H, lower=jnp.array([-4.0]), upper=jnp.array([4.0]))
    for budget in (1, 2, 5, 8):
        problem = ControlProblem(PEND_MODEL, pend_running, pend_terminal, X0, US0, lower=jnp.array([-4.0]),
                                 upper=jnp.array([4.0]))
        res = learn(problem, system, budget=budget, progress=False,
                    solver=BiasCorrectedDDP.from_options(min_improvement=0.0, patience=1000, max_failures=1000))
        assert res.trials_used == budget
        assert res.stop_reason == "budget"
        costs = [h["real_cost"] for h in res.history]
        assert all(b <= a for a, b in zip(costs, costs[1:]))
        assert [h["trials"] for h in res.history] == sorted(h["trials"] for h in res.history)
        assert res.history[-1]["trials"] <= budget
        # the reported best is the cheapest trial
        assert res.cost == min(t.cost for t in res.trials)


def test_every_trial_is_recorded_with_its_step_and_acceptance():
    system = JaxSystem(real, X0, H)
    res = learn(LQ, system, budget=10, progress=False)
    assert res.trials[0].label == "pi0" and np.isnan(res.trials[0].alpha) and res.trials[0].accepted
    for t in res.trials[1:]:
        assert t.alpha in (1.0, 0.5, 0.25)
        assert t.xs.shape == (H + 1, 2) and t.us.shape == (H, 1)
    accepted = [t for t in res.trials if t.accepted]
    assert accepted[-1].cost == res.cost
    costs = [t.cost for t in accepted]
    assert costs == sorted(costs, reverse=True)


def test_interrupted_and_resumed_run_equals_uninterrupted(tmp_path):
    full = learn(LQ, JaxSystem(real, X0, H), budget=6, progress=False,
                 solver=LQ_SOLVER)

    class Interrupt(Exception):
        pass

    calls = {"n": 0}

    class Flaky(JaxSystem):
        def run(self, policies):
            calls["n"] += len(policies)
            if calls["n"] > 3:
                raise Interrupt
            return super().run(policies)

    run_dir = tmp_path / "run"
    with pytest.raises(Interrupt):
        learn(LQ, Flaky(real, X0, H), budget=6, progress=False,
              solver=LQ_SOLVER, run_dir=run_dir)
    recorded = sorted((run_dir / "trials").glob("*.json"))
    assert len(recorded) == 3  # pi0 and one line search of two steps

    ran = {"n": 0}

    class Counting(JaxSystem):
        def run(self, policies):
            ran["n"] += len(policies)
            return super().run(policies)

    resumed = learn(LQ, Counting(real, X0, H), budget=6, progress=False,
                    solver=LQ_SOLVER, run_dir=run_dir, resume=True)
    assert ran["n"] == 3  # only the trials that were missing
    assert resumed.trials_used == full.trials_used == 6
    np.testing.assert_allclose([t.cost for t in resumed.trials], [t.cost for t in full.trials], rtol=1e-12)
    np.testing.assert_allclose(resumed.policy.us, full.policy.us, atol=1e-12)
    assert [t.accepted for t in resumed.trials] == [t.accepted for t in full.trials]
    assert len(sorted((run_dir / "trials").glob("*.npz"))) == 6


def test_run_directory_misuse_is_a_clear_error(tmp_path):
    run_dir = tmp_path / "r"
    learn(LQ, JaxSystem(real, X0, H), budget=2, progress=False, run_dir=run_dir)
    with pytest.raises(RunDirectoryError, match="resume=True"):
        learn(LQ, JaxSystem(real, X0, H), budget=2, progress=False, run_dir=run_dir)
    # a different problem in the same folder
    with pytest.raises(RunDirectoryError, match="another policy"):
        learn(ControlProblem(model, running, lambda x: 2 * terminal(x), X0, US0 + 0.5), JaxSystem(real, X0, H),
              budget=3, progress=False, run_dir=run_dir, resume=True)


def test_black_box_and_jax_system_reach_the_same_policy():
    jitted = jax.jit(real)
    state = {}

    def reset():
        state["x"] = np.zeros(2)
        return state["x"]

    def step(u):
        state["x"] = np.asarray(jitted(jnp.asarray(state["x"]), jnp.asarray(u), 0))
        return state["x"]

    box = BlackBoxSystem(reset, step, H)
    assert not box.parallel
    # the black box flies pi_0 twice (NoiseCheck: it finds the box deterministic), then as the JaxSystem does
    res_box = learn(LQ, box, budget=7, progress=False)
    res_jax = learn(LQ, JaxSystem(real, X0, H), budget=6, progress=False,
                    solver=BiasCorrectedDDP.from_options(line_search="sequential"))
    np.testing.assert_allclose(res_box.cost, res_jax.cost, rtol=1e-9)
    assert [t.label for t in res_box.trials[:2]] == ["pi0", "pi0"] and res_box.trials[1].cost == res_box.trials[0].cost
    np.testing.assert_array_equal([t.alpha for t in res_box.trials[1:]], [t.alpha for t in res_jax.trials])
    # sequential search spends one trial per accepted step here
    assert res_box.trials_used < 7


def test_bad_arguments_are_named():
    system = JaxSystem(real, X0, H)
    with pytest.raises(ValueError, match="budget"):
        learn(LQ, system, budget=0)
    with pytest.raises(ValueError, match="line_search"):
        BiasCorrectedDDP.from_options(line_search="fast")
    with pytest.raises(ValueError, match="alphas"):
        BiasCorrectedDDP.from_options(alphas=(1.0, -0.5))
    with pytest.raises(ValueError, match="horizon"):
        learn(ControlProblem(model, running, terminal, X0, jnp.zeros((H + 1, 1))), system, budget=2, progress=False)


def test_recorder_refuses_to_exceed_the_budget():
    from jaxrl_approx import Policy
    from jaxrl_approx.systems import TrialRecorder

    system = JaxSystem(real, X0, H)
    rec = TrialRecorder(system, lambda xs, us: 0.0, budget=2)
    pol = Policy.open_loop(US0, jnp.zeros((H + 1, 2)))
    rec.run([pol])
    with pytest.raises(BudgetExhausted, match="only 1 of the budget of 2"):
        rec.run([pol, pol])
    assert rec.used == 1


def test_a_crashed_trial_is_continued_in_the_model():
    from jaxrl_approx import Policy, rollout_policy
    from jaxrl_approx.learning import nominal_trajectory

    def real_with_wall(x, u, t):
        return jnp.where(x[0] > 0.5, x, real(x, u, t))  # stuck once past the wall

    system = JaxSystem(real_with_wall, X0, H, crashed=lambda x: x[0] > 0.5)
    pol = Policy.open_loop(jnp.full((H, 1), 6.0), jnp.zeros((H + 1, 2)))
    (out,) = system.run([pol])
    assert out.done_at is not None and out.done_at < H
    from jaxrl_approx.systems import Trial

    trial = Trial(0, 0, float("nan"), 0.0, out.xs, out.us, out.done_at, pol)
    nominal = nominal_trajectory(model, trial, X0)
    d = out.done_at
    np.testing.assert_allclose(nominal.xs[: d + 1], out.xs[: d + 1], atol=1e-12)
    # after the crash: the model's own continuation from the crash state
    cont = rollout_policy(model, jnp.asarray(out.xs[d]), Policy.open_loop(pol.us[d:], pol.xs[d:]))
    np.testing.assert_allclose(nominal.xs[d:], cont.xs, atol=1e-12)


def test_a_resumed_non_finite_trial_keeps_its_infinite_cost(tmp_path):
    from jaxrl_approx import Policy
    from jaxrl_approx.systems import TrialRecorder

    system = JaxSystem(real, X0, H)
    pol = Policy.open_loop(US0, jnp.zeros((H + 1, 2)))
    first = TrialRecorder(system, lambda xs, us: float("nan"), budget=2, run_dir=tmp_path)
    (t0,) = first.run([pol])
    assert t0.cost == float("inf")
    first.close()  # one writer at a time: the run directory is locked until the recorder closes
    # Resume recomputes each stored cost with the current objective (it must match: inf only matches inf).
    again = TrialRecorder(system, lambda xs, us: float("nan"), budget=2, run_dir=tmp_path, resume=True)
    (r0,) = again.run([pol])
    assert again.resumed == 1 and r0.cost == float("inf")  # JSON stores it as null; not read back as NaN


def test_a_second_learning_run_compiles_nothing(caplog):
    import logging

    lo, hi = jnp.array([-4.0]), jnp.array([4.0])
    system = JaxSystem(PEND_REAL, X0, H, lower=lo, upper=hi)
    us_a, us_b = US0, US0 + 0.01  # different values, same shapes
    learn(ControlProblem(PEND_MODEL, pend_running, pend_terminal, X0, us_a, lower=lo, upper=hi), system, budget=8,
          progress=False)
    with caplog.at_level(logging.WARNING, logger="jax"), jax.log_compiles():
        res = learn(ControlProblem(PEND_MODEL, pend_running, pend_terminal, X0, us_b, lower=lo, upper=hi), system,
                    budget=8, progress=False)
    compiled = [r.getMessage() for r in caplog.records if r.getMessage().startswith("Compiling")]
    assert res.trials_used >= 2
    assert compiled == [], compiled
