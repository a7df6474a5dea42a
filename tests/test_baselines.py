import jax.numpy as jnp
import numpy as np
import pytest
from test_learn import PEND_MODEL, PEND_REAL, X0, pend_running, pend_terminal

from jaxrl_approx import ControlProblem, PilotResult, ddp, learn
from jaxrl_approx.pilots import approximate_model, knot_basis, model_free, oracle
from jaxrl_approx.systems import JaxSystem, RunDirectoryError, TrialRecorder

H = 30
LO, HI = jnp.array([-4.0]), jnp.array([4.0])
MODEL = ControlProblem(PEND_MODEL, pend_running, pend_terminal, X0, jnp.zeros((H, 1)), LO, HI)
TRUE = MODEL.with_dynamics(PEND_REAL)


@pytest.fixture(scope="module")
def system():
    return JaxSystem(PEND_REAL, X0, H, lower=LO, upper=HI)


def test_approximate_model_is_pi0_of_the_learning_loop(system):
    base = approximate_model(MODEL, system)
    res = learn(MODEL, system, budget=3, progress=False)
    assert base.trials_used == 1
    np.testing.assert_allclose(base.cost, res.pi0_cost, rtol=1e-12)


def test_oracle_is_a_lower_bound_for_learning(system):
    res = learn(MODEL, system, budget=15, progress=False)
    orc = oracle(TRUE, system, warm_starts=[res.policy])
    assert orc.trials_used == 1
    assert orc.cost <= res.cost * (1 + 1e-9)
    # learning gets close to it (measured: 1.038x after 15 trials with a 29% gravity error)
    assert res.cost <= 1.05 * orc.cost
    assert res.pi0_cost > 1.2 * orc.cost
    # its recorded real cost is the true-simulator cost of its solution
    np.testing.assert_allclose(orc.cost, float(orc.solution.cost), rtol=1e-9)


def test_oracle_is_ilqr_by_default_and_reaches_full_ddps_optimum(system):
    """A default oracle whose iLQR solve converges is that solve (bit for bit); full DDP (``method="ddp"``) finds
    the same optimum."""
    start = jnp.zeros((H, 1))
    default = oracle(TRUE, system, warm_starts=[start])
    ilqr = ddp.solve(PEND_REAL, pend_running, pend_terminal, X0, start, method="ilqr", lower=LO, upper=HI,
                     max_iter=300, throw=False)
    assert bool(ilqr.success) and float(default.solution.cost) == float(ilqr.cost)
    np.testing.assert_array_equal(np.asarray(default.solution.us), np.asarray(ilqr.us))
    full = oracle(TRUE, system, warm_starts=[start], method="ddp")
    assert bool(default.solution.success) and bool(full.solution.success)
    np.testing.assert_allclose(default.cost, full.cost, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(default.solution.us), np.asarray(full.solution.us), atol=1e-3)


def test_oracle_falls_back_to_full_ddp_where_ilqr_did_not_converge(system):
    """Two iterations do not converge: the default flies the cheaper of iLQR's and full DDP's solves, each as
    ``method=`` gives it alone; a method it does not know is refused, naming the argument."""
    start, kw = jnp.zeros((H, 1)), dict(max_iter=2)
    ilqr = oracle(TRUE, system, warm_starts=[start], method="ilqr", **kw)
    full = oracle(TRUE, system, warm_starts=[start], method="ddp", **kw)
    # measured: iLQR 4.3002, full DDP 4.2920 after two iterations
    assert not bool(ilqr.solution.success) and float(full.solution.cost) < float(ilqr.solution.cost)
    auto = oracle(TRUE, system, warm_starts=[start], **kw)
    assert float(auto.solution.cost) == float(full.solution.cost)
    np.testing.assert_array_equal(np.asarray(auto.solution.us), np.asarray(full.solution.us))
    with pytest.raises(ValueError, match="method must be one of .*'auto', 'ilqr', 'ddp'.*got 'gn'"):
        oracle(TRUE, system, method="gn")


def test_model_free_with_the_same_budget_ends_worse(system):
    res = learn(MODEL, system, budget=15, progress=False)
    mf = model_free(MODEL, system, res.trials[0].policy, budget=15, n_knots=6, perturbation=0.3, learning_rate=0.1)
    assert mf.trials_used == 15
    curve_t, curve_c = mf.curve()
    assert np.all(np.diff(curve_c) <= 0) and curve_t[-1] == 15
    assert mf.cost <= mf.trials[0].cost  # never worse than where it started
    assert mf.cost > res.cost * 1.1


def test_model_free_improves_given_many_trials(system):
    sol = ddp.solve(PEND_MODEL, pend_running, pend_terminal, X0, jnp.zeros((H, 1)), lower=LO, upper=HI)
    mf = model_free(MODEL, system, sol.policy, budget=201, n_knots=6, perturbation=0.3, learning_rate=0.1, seed=1)
    assert mf.cost < 0.9 * mf.trials[0].cost


def test_knot_basis_interpolates():
    W = knot_basis(11, 3)
    np.testing.assert_allclose(W.sum(axis=1), 1.0)
    np.testing.assert_allclose(W[0], [1, 0, 0])
    np.testing.assert_allclose(W[5], [0, 1, 0])
    np.testing.assert_allclose(W[-1], [0, 0, 1])
    with pytest.raises(ValueError, match="n_knots"):
        knot_basis(10, 1)


def test_oracle_keeps_the_best_of_several_warm_starts(system):
    sol = ddp.solve(PEND_MODEL, pend_running, pend_terminal, X0, jnp.zeros((H, 1)), lower=LO, upper=HI)
    one = oracle(TRUE, system, warm_starts=[jnp.full((H, 1), 4.0)], max_iter=3)
    two = oracle(TRUE, system, warm_starts=[jnp.full((H, 1), 4.0), sol.policy], max_iter=3)
    assert two.trials_used == 1
    assert two.cost <= one.cost
    np.testing.assert_allclose(two.cost, float(two.solution.cost), rtol=1e-9)


def test_every_baseline_returns_a_pilot_result_and_the_deprecated_forms_agree(system):
    """The problem form and the deprecated positional form give the same result type and numbers; the
    deprecated form warns, naming the problem form."""
    pi0 = approximate_model(MODEL, system)
    with pytest.warns(DeprecationWarning, match=r"approximate_model\(dynamics, .* use approximate_model\(Control"):
        old_pi0 = approximate_model(PEND_MODEL, system, pend_running, pend_terminal, X0, jnp.zeros((H, 1)), lower=LO,
                                    upper=HI)
    orc = oracle(TRUE, system, warm_starts=[pi0.policy], max_iter=5)
    with pytest.warns(DeprecationWarning, match=r"oracle\(dynamics, .* use oracle\(ControlProblem.*warm_starts="):
        old_orc = oracle(PEND_REAL, system, pend_running, pend_terminal, X0, pi0.policy, lower=LO, upper=HI,
                         max_iter=5)
    mf = model_free(MODEL, system, budget=5, n_knots=6, perturbation=0.3)  # starts from pi0 by default
    with pytest.warns(DeprecationWarning, match=r"model_free\(real_system, .* use model_free\(ControlProblem"):
        old_mf = model_free(system, pend_running, pend_terminal, pi0.policy, budget=5, n_knots=6, perturbation=0.3)
    for new, old, name in ((pi0, old_pi0, "approx_model"), (orc, old_orc, "oracle"), (mf, old_mf, "model_free")):
        assert type(new) is type(old) is PilotResult and new.name == old.name == name
        assert new.trials_used == old.trials_used and new.learning is None
        np.testing.assert_allclose(new.cost, old.cost, rtol=1e-12)
        np.testing.assert_allclose(new.trajectory.xs, new.trials[np.argmin([t.cost for t in new.trials])].xs)
    assert pi0.solution is not None and orc.solution is not None and mf.solution is None
    assert mf.searches and not pi0.searches and not orc.searches
    np.testing.assert_allclose(mf.trials[0].cost, pi0.cost, rtol=1e-12)


def test_the_problem_forms_refuse_what_belongs_to_the_deprecated_forms(system):
    with pytest.raises(TypeError, match="control box from the problem"):
        approximate_model(MODEL, system, lower=LO)
    with pytest.raises(TypeError, match="control box from the problem"):
        oracle(TRUE, system, upper=HI)
    with pytest.raises(TypeError, match="warm_starts="):
        oracle(TRUE, system, extra_inits=(MODEL.us0,))
    with pytest.raises(TypeError, match="give the others by name"):
        model_free(MODEL, system, None, 5)
    with pytest.raises(TypeError, match="takes a ControlProblem and a real system"):
        approximate_model(PEND_MODEL, system, pend_running)


def test_an_oracle_warm_start_may_be_a_feedback_controller(system):
    """A controller u = c(x, t) is flown in the problem's dynamics; its controls are the warm start."""
    import equinox as eqx

    class Push(eqx.Module):
        def __call__(self, x, t):
            return jnp.array([2.0]) - 3.0 * x[1:]

    from jaxrl_approx import simulate

    us = simulate(PEND_REAL, X0, Push(), H, LO, HI).us
    a = oracle(TRUE, system, warm_starts=[Push()], max_iter=4)
    b = oracle(TRUE, system, warm_starts=[us], max_iter=4)
    np.testing.assert_allclose(a.cost, b.cost, rtol=1e-12)


def _trial_files(run_dir):
    trials = run_dir / "trials"
    return sorted(p.stem for p in trials.glob("*.json")), sorted(p.stem for p in trials.glob("*.npz"))


def test_model_free_keeps_the_arrays_of_improving_trials_only_and_resumes_from_records(system, tmp_path,
                                                                                     monkeypatch):
    """keep="accepted" (the default): every trial has its record, only accepted ones their arrays; a resume of
    the finished run and of a run cut short flies nothing again and gives the same pilot, to the bit."""
    pi0 = approximate_model(MODEL, system).policy
    args = dict(budget=11, n_knots=6, perturbation=0.3, learning_rate=0.1, progress=False)
    full = model_free(MODEL, system, pi0, run_dir=tmp_path / "all", keep="all", **args)
    kept = model_free(MODEL, system, pi0, run_dir=tmp_path / "kept", **args)
    assert [t.cost for t in kept.trials] == [t.cost for t in full.trials]
    records, arrays = _trial_files(tmp_path / "kept")
    accepted = [f"{t.index:06d}" for t in kept.trials if t.accepted]
    assert len(records) == 11 and arrays == accepted and 1 <= len(accepted) < 11
    assert _trial_files(tmp_path / "all")[1] == records
    def size(d):
        return sum(p.stat().st_size for p in (tmp_path / d).rglob("*") if p.is_file())

    assert size("kept") < 0.6 * size("all")

    def no_flying(*a, **k):
        raise AssertionError("a recorded trial was flown again")

    with monkeypatch.context() as m:
        m.setattr(type(system), "run", no_flying)
        again = model_free(MODEL, system, pi0, run_dir=tmp_path / "kept", resume=True, **args)
    assert again.cost == kept.cost and [t.cost for t in again.trials] == [t.cost for t in kept.trials]
    np.testing.assert_array_equal(again.trajectory.xs, kept.trajectory.xs)
    assert all(t.xs is None for t in again.trials if not t.accepted)  # summarised: no trajectory on disk

    short = model_free(MODEL, system, pi0, run_dir=tmp_path / "short", **{**args, "budget": 7})
    longer = model_free(MODEL, system, pi0, run_dir=tmp_path / "short", resume=True, **args)
    assert short.trials_used == 7 and [t.cost for t in longer.trials] == [t.cost for t in kept.trials]
    assert _trial_files(tmp_path / "short") == (records, arrays)


def test_a_summarised_trial_replays_only_for_the_same_policy(system, tmp_path):
    pi0 = approximate_model(MODEL, system).policy
    args = dict(budget=5, n_knots=6, perturbation=0.3, learning_rate=0.1, progress=False)
    model_free(MODEL, system, pi0, run_dir=tmp_path / "r", **args)
    with pytest.raises(RunDirectoryError, match="another policy"):
        model_free(MODEL, system, pi0, run_dir=tmp_path / "r", resume=True, **{**args, "seed": 3})


def test_recorder_keep_is_checked(system):
    with pytest.raises(ValueError, match="keep must be one of 'all', 'accepted'"):
        TrialRecorder(system, lambda xs, us: 0.0, 3, keep="best")
