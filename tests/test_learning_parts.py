"""The learning solver built from parts: the old keywords map onto the parts (with a warning naming the
replacement), a part is switched off with None, noise-aware learning is a choice of evaluation and acceptance
in the one loop (so the crash retry and the first-order correction work under it), typed history rows, and the
loop state saved by flattening its pytree (an earlier version's state is refused, naming the fix)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _problems import DI_A as A
from _problems import DI_B as B
from _problems import di_model as model
from _problems import di_running as running
from _problems import di_terminal as terminal

import jaxrl_approx as ja
from jaxrl_approx import ddp
from jaxrl_approx.learning import (
    BiasCorrectedDDP,
    Descent,
    EventProbe,
    FirstOrderCorrection,
    HistoryRow,
    Hooks,
    Improvement,
    LineSearch,
    Model,
    NoiseAware,
    NoiseCheck,
    PairedComparison,
    Plan,
    RepeatedTrials,
    Replan,
    Safeguard,
    SequentialSearch,
)
from jaxrl_approx.systems import JaxSystem, RunDirectory, RunDirectoryError, TrialRecorder

# These tests call the older forms on purpose and check their warnings with pytest.warns; a call that gives
# several old keywords warns once for each, and the ones a test does not match must not become the suite's
# errors (pyproject.toml) here.
pytestmark = pytest.mark.filterwarnings(r"ignore:.* is deprecated; use .*:DeprecationWarning")

H = 20


def real(x, u, t):
    return A @ x + 1.3 * (B @ u) + jnp.array([0.01, -0.05])


PROBLEM = ja.ControlProblem(model, running, terminal, jnp.zeros(2), jnp.zeros((H, 1)))


def _same(a, b) -> bool:
    return repr(a) == repr(b) and bool(eqx.tree_equal(a, b))


@pytest.mark.parametrize("old, new, replacement", [
    (dict(alphas=(1.0, 0.5)), dict(search=LineSearch(alphas=(1.0, 0.5))), r"search=LineSearch\(alphas=...\)"),
    (dict(search=SequentialSearch()), dict(search=LineSearch(flying=SequentialSearch())), r"LineSearch\(flying="),
    (dict(parameter_fit=None), dict(model=Model(fit=None)), r"model=Model\(fit=...\)"),
    (dict(first_order=None, continuation_limit=2.0), dict(model=Model(first_order=None, continuation_limit=2.0)),
     r"model=Model\(first_order=...\)"),
    (dict(replan=Replan(restart=False)), dict(hooks=Hooks(replan=Replan(restart=False))), r"hooks=Hooks\(replan="),
    (dict(probe=None), dict(hooks=Hooks(probe=None)), r"hooks=Hooks\(probe=...\)"),
    (dict(crash_feedback=None, allow_unconverged_plan=True), dict(plan=Plan(crash_feedback=None,
                                                                            allow_unconverged=True)),
     r"plan=Plan\(crash_feedback=...\)"),
    (dict(plan=ddp.ILQR()), dict(plan=Plan(solver=ddp.ILQR()), descent=Descent(method=ddp.ILQR())),
     r"plan=Plan\(solver=...\) and descent=Descent\(method=...\)"),
    (dict(safeguard=Safeguard(max_failures=1)), dict(search=LineSearch(safeguard=Safeguard(max_failures=1))),
     r"search=LineSearch\(safeguard=...\)"),
    (dict(noise=NoiseAware(repeats=3, seed=2)), dict(evaluation=RepeatedTrials(repeats=3, seed=2),
                                                     acceptance=PairedComparison()), r"NoiseAware\(...\).apply"),
])
def test_an_old_keyword_warns_with_its_replacement_and_builds_the_same_solver(old, new, replacement):
    with pytest.warns(DeprecationWarning, match=replacement):
        solver = BiasCorrectedDDP(**old)
    assert _same(solver, BiasCorrectedDDP(**new))


def test_a_part_is_switched_off_with_none_only():
    with pytest.warns(DeprecationWarning, match=r"Hooks\(replan=None\)"):
        off = Replan(enabled=False)
    with pytest.raises(ValueError, match="hooks.replan is switched off with None, not enabled=False"):
        BiasCorrectedDDP(hooks=Hooks(replan=off))
    with pytest.warns(DeprecationWarning):  # the old keyword: mapped to None
        assert BiasCorrectedDDP(replan=off).hooks.replan is None
    with pytest.warns(DeprecationWarning, match=r"Descent\(screen=None\)"), pytest.raises(ValueError, match="screen"):
        BiasCorrectedDDP(descent=Descent(screen=ja.learning.ModelScreen(enabled=False)))
    with pytest.warns(DeprecationWarning, match=r"Hooks\(probe=None\)"), pytest.raises(ValueError, match="probe"):
        BiasCorrectedDDP(hooks=Hooks(probe=EventProbe(enabled=False)))
    with pytest.warns(DeprecationWarning, match=r"acceptance=Improvement\(only_improvements=False\)"):
        keep_best = Safeguard(accept_only_improvements=False)
    with pytest.raises(ValueError, match="acceptance part"):
        LineSearch(safeguard=keep_best)
    with pytest.warns(DeprecationWarning):
        assert BiasCorrectedDDP(safeguard=keep_best).acceptance == Improvement(only_improvements=False)
    with pytest.raises(TypeError, match="unknown keyword.*alpha.*its parts are plan, model"):
        BiasCorrectedDDP(alpha=(1.0,))
    with pytest.raises(TypeError, match="search must be a LineSearch"):
        BiasCorrectedDDP(search=(1.0, 0.5))


def test_the_defaults_are_the_parts_defaults_and_the_flat_options_map_onto_them():
    solver = BiasCorrectedDDP()
    assert solver.evaluation == NoiseCheck() and solver.acceptance == Improvement()
    assert solver.evaluation.noisy == RepeatedTrials(common_keys=False)
    assert solver.evaluation.acceptance == PairedComparison()
    assert solver.descent.method == solver.plan.solver == ddp.DDP(max_iter=200)
    flat = BiasCorrectedDDP.from_options(method="ilqr", alphas=(1.0, 0.25), screen_in_model=False, patience=5)
    assert flat.plan.solver == flat.descent.method and not flat.plan.solver.second_order
    assert flat.search.alphas == (1.0, 0.25) and flat.descent.screen is None and flat.stop.patience == 5
    assert solver.replace(stop=flat.stop).stop.patience == 5


def test_the_flat_keywords_of_learn_warn_and_fly_what_from_options_flies():
    with pytest.warns(DeprecationWarning, match=r"solver=BiasCorrectedDDP.from_options\(alphas=..., patience=...\)"):
        flat = ja.learn(PROBLEM, JaxSystem(real, jnp.zeros(2), H), budget=5, progress=False, alphas=(1.0, 0.3),
                        patience=1000)
    parts = ja.learn(PROBLEM, JaxSystem(real, jnp.zeros(2), H), budget=5, progress=False,
                     solver=BiasCorrectedDDP(search=LineSearch(alphas=(1.0, 0.3)),
                                             stop=ja.learning.RelativeImprovement(patience=1000)))
    assert [t.cost for t in flat.trials] == [t.cost for t in parts.trials] and flat.history == parts.history


def test_history_rows_are_typed_and_answer_by_name():
    res = ja.learn(PROBLEM, JaxSystem(real, jnp.zeros(2), H), budget=5, progress=False)
    row = res.history[1]
    assert type(row) is HistoryRow and row._fields == ja.learning._results.HISTORY_KEYS  # noqa: SLF001
    assert row["alpha"] == row.alpha and row[1] == row.real_cost and isinstance(row.improved, bool)
    with pytest.raises(KeyError):
        row["alphas"]
    arrays = res.history_arrays()
    assert list(arrays) == list(HistoryRow._fields)
    np.testing.assert_array_equal(arrays["trials"], [h.trials for h in res.history])
    assert res.history[0].bias_norm == 0.0 and res.history[0].iteration == 0


def _crashing_pend():
    dyn = lambda x, u, t: jnp.stack([x[0] + 0.1 * x[1], x[1] + 0.1 * (-9.81 * jnp.sin(x[0]) + u[0])])  # noqa: E731
    problem = ja.ControlProblem(
        lambda x, u, t: jnp.stack([x[0] + 0.1 * x[1], x[1] + 0.1 * (-9.0 * jnp.sin(x[0]) + u[0])]),
        lambda x, u, t: 0.1 * (x[0] - 2.5) ** 2 + 0.01 * u @ u, lambda x: 20.0 * (x[0] - 2.5) ** 2 + x[1] ** 2,
        jnp.zeros(2), jnp.zeros((40, 1)), lower=-jnp.full(1, 6.0), upper=jnp.full(1, 6.0))
    return problem, JaxSystem(dyn, jnp.zeros(2), 40, lower=[-6.0], upper=[6.0], crashed=lambda x: x[0] > 1.5)


def test_under_repeated_trials_a_crashed_pi0_is_flown_again_with_other_gains():
    # the crash retry is the plan part's: under repeated trials it flies one evaluation (as many trials as pi0)
    problem, system = _crashing_pend()
    solver = BiasCorrectedDDP(evaluation=RepeatedTrials(repeats=2, start=None), acceptance=PairedComparison())
    res = ja.learn(problem, system, budget=4, progress=False, solver=solver)
    assert [t.label for t in res.trials] == ["pi0", "pi0", "pi0_gains", "pi0_gains"]
    gains = ja.learning.plan_policy(problem, res.model_solution, ddp.ILQR()).K
    np.testing.assert_allclose(res.trials[2].policy.K, gains, rtol=1e-12, atol=1e-12)
    first, again = np.mean([t.cost for t in res.trials[:2]]), np.mean([t.cost for t in res.trials[2:]])
    kept = res.trials[2:] if again < first else res.trials[:2]
    assert all(t.accepted for t in kept) and res.history[0].real_cost == pytest.approx(min(first, again), rel=1e-12)


def test_under_repeated_trials_the_first_order_correction_is_applied(monkeypatch):
    calls = []
    correct = FirstOrderCorrection.correct

    def counting(self, *a, **k):
        calls.append(1)
        return correct(self, *a, **k)

    monkeypatch.setattr(FirstOrderCorrection, "correct", counting)
    solver = NoiseAware(repeats=2, start=None).apply(
        BiasCorrectedDDP(model=Model(first_order=FirstOrderCorrection(always=True))))
    res = ja.learn(PROBLEM, JaxSystem(real, jnp.zeros(2), H), budget=8, progress=False, solver=solver)
    assert calls and res.cost < res.pi0_cost and res.trials_used <= 8


def test_the_state_round_trips_through_its_flattened_pytree(tmp_path):
    problem = ja.ControlProblem(model, running, terminal, jnp.zeros(2), jnp.zeros((H, 1)))
    solver = BiasCorrectedDDP()
    recorder = TrialRecorder(JaxSystem(real, jnp.zeros(2), H), ja.learning.real_cost_function(running, terminal), 6,
                             run_dir=tmp_path, name="learn", progress=False)
    state = solver.step(problem, recorder, solver.init(problem, recorder))
    ja.learning.save_state(recorder, state, "setup")
    recorder.close()
    again = TrialRecorder(JaxSystem(real, jnp.zeros(2), H), ja.learning.real_cost_function(running, terminal), 6,
                          run_dir=tmp_path, name="learn", progress=False, resume=True)
    restored = ja.learning.restore_state(again, "setup", solver=solver, problem=problem)
    again.close()
    leaves, treedef = jax.tree_util.tree_flatten(state, is_leaf=lambda x: x is None)
    back, treedef_back = jax.tree_util.tree_flatten(restored, is_leaf=lambda x: x is None)
    assert treedef == treedef_back and type(restored.history[0]) is HistoryRow
    for a, b in zip(leaves, back):
        assert type(a) is type(b) or isinstance(a, (jax.Array, np.ndarray)), (a, b)  # arrays come back as jax's
        np.testing.assert_array_equal(np.asarray(a, dtype=object if a is None else None), np.asarray(b, dtype=object
                                      if b is None else None))
    assert isinstance(restored.mu, float) and restored.steps == state.steps
    assert restored.fitted_at == state.fitted_at and restored.replans_failed == state.replans_failed
    assert restored.hooks.probe == state.hooks.probe


def test_a_state_of_an_earlier_version_is_refused_naming_the_fix(tmp_path):
    ja.learn(PROBLEM, JaxSystem(real, jnp.zeros(2), H), budget=3, progress=False, run_dir=tmp_path)
    d = RunDirectory(tmp_path, "learn", H, 3, resume=True)
    saved = d.load_state()
    d.save_arrays("plan", d.load_arrays("plan"))
    old = {"iteration": 1, "incumbent": 0, "mu": 0.0, "steps": [1.0, 0.5, 0.25], "failures": 0, "stalled": 0,
           "result": "budget", "history": [], "trials": 3, "fitted_at": [], "replans_failed": 0, "probed": False}
    d.save_state({"learn_state": old, "setup": saved["setup"]})  # the layout before the state was a pytree
    d.close()
    with pytest.raises(RunDirectoryError, match="earlier version.*format 1.*finish that run with the version that "
                                                "started it, or start a new run in another folder"):
        ja.learn(PROBLEM, JaxSystem(real, jnp.zeros(2), H), budget=3, progress=False, run_dir=tmp_path, resume=True)


def test_a_candidate_flown_before_the_evaluation_grew_is_flown_again_on_more_trials():
    """On a system that cannot be seeded one trial per candidate decides nothing (the Welch test needs two of
    each): the first search fails, the incumbent's evaluation grows to two trials, and the next search must fly
    its candidates again on two trials each rather than skip them as already flown (which left the run at
    pi_0's cost until the budget ran out)."""
    H = 20
    state = {}

    def reset():
        state["x"] = np.zeros(1)
        return state["x"]

    def step(u):
        state["x"] = state["x"] + 0.1 * np.asarray(u) + 0.05
        return state["x"]

    problem = ja.ControlProblem(lambda x, u, t: x + 0.1 * u, lambda x, u, t: (x[0] - 1) ** 2 + 0.1 * u @ u,
                                lambda x: 10 * (x[0] - 1) ** 2, jnp.zeros(1), jnp.zeros((H, 1)))
    # without the replay's pairing (which would decide on one trial each here: the push is the same every step)
    solver = BiasCorrectedDDP(evaluation=RepeatedTrials(repeats=4, start=1, replay=False),
                              acceptance=PairedComparison())
    res = ja.learn(problem, ja.BlackBoxSystem(reset, step, H), solver=solver, budget=16, progress=False)
    searched = [t for t in res.trials if t.label == "line_search"]
    first = {t.alpha for t in searched if t.iteration == 1}
    again = [t for t in searched if t.iteration == 2]
    assert first and {t.alpha for t in again} & first, "the candidates of the failed search were not flown again"
    assert res.cost < 0.9 * res.pi0_cost  # measured: 0.84 of pi_0's cost
