"""The learning loop as a solver: init/step/terminate/postprocess, saved state, statuses, options."""

import equinox as eqx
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
    RESULTS,
    BiasCorrectedDDP,
    Descent,
    HistoryRow,
    LearningError,
    LineSearch,
    Model,
    ParallelSearch,
    Plan,
    RelativeImprovement,
    Safeguard,
    SequentialSearch,
)
from jaxrl_approx.systems import JaxSystem, RunDirectoryError, TextProgressMeter, TrialRecorder

H = 30


def real(x, u, t):
    return A @ x + B @ u + jnp.array([0.05, -0.3])


PROBLEM = ja.ControlProblem(model, running, terminal, jnp.zeros(2), jnp.zeros((H, 1)))
OPTS = dict(min_improvement=0.0, patience=1000, alphas=(1.0, 0.3), screen_in_model=False)
SOLVER = BiasCorrectedDDP.from_options(**OPTS)


def test_stepping_by_hand_equals_learn():
    solver = SOLVER
    system = JaxSystem(real, jnp.zeros(2), H)
    recorder = TrialRecorder(system, ja.learning.real_cost_function(running, terminal), 7, progress=False)
    state = solver.init(PROBLEM, recorder)
    assert state.iteration == 0 and recorder.used == 1 and state.result is None
    costs = [recorder.trials[state.incumbent].cost]
    while not solver.terminate(state):
        state = solver.step(PROBLEM, recorder, state)
        costs.append(recorder.trials[state.incumbent].cost)
    by_hand = solver.postprocess(PROBLEM, recorder, state)
    auto = ja.learn(PROBLEM, JaxSystem(real, jnp.zeros(2), H), budget=7, progress=False, solver=SOLVER)
    assert by_hand.stop_reason == auto.stop_reason == "budget"
    assert bool(by_hand.result == RESULTS.budget)
    np.testing.assert_allclose([t.cost for t in by_hand.trials], [t.cost for t in auto.trials], rtol=1e-12)
    assert costs == sorted(costs, reverse=True)  # the incumbent never rises between steps
    assert [h["iteration"] for h in by_hand.history] == list(range(len(by_hand.history)))


def test_the_two_call_forms_and_solver_objects_agree():
    with pytest.warns(DeprecationWarning, match=r"learn\(approx_dynamics, .* use learn\(ControlProblem\("):
        old = ja.learn(model, JaxSystem(real, jnp.zeros(2), H), running, terminal, jnp.zeros(2), jnp.zeros((H, 1)),
                       budget=5, progress=False, solver=BiasCorrectedDDP.from_options(line_search="sequential"))
    solver = BiasCorrectedDDP(search=LineSearch(flying=SequentialSearch()))
    new = ja.learn(PROBLEM, JaxSystem(real, jnp.zeros(2), H), budget=5, progress=False, solver=solver)
    assert old.stop_reason == new.stop_reason
    np.testing.assert_allclose(old.cost, new.cost, rtol=1e-12)
    assert [t.alpha for t in old.trials[1:]] == [t.alpha for t in new.trials[1:]]


class _Interrupt(Exception):
    pass


def test_a_resumed_run_makes_no_solve_of_a_finished_iteration(tmp_path, monkeypatch):
    calls = {"solve": 0, "improvement": 0}
    solve, improvement = ddp.solve, ddp.improvement

    def counting_solve(*a, **k):
        calls["solve"] += 1
        return solve(*a, **k)

    def counting_improvement(*a, **k):
        calls["improvement"] += 1
        return improvement(*a, **k)

    monkeypatch.setattr(ddp, "solve", counting_solve)
    monkeypatch.setattr(ddp, "improvement", counting_improvement)
    full = ja.learn(PROBLEM, JaxSystem(real, jnp.zeros(2), H), budget=6, progress=False, solver=SOLVER)
    # pi0 (1 trial), then iterations of 2, 2 and 1 trials: one backward pass each (mu stays 0 on LQ)
    assert calls == {"solve": 1, "improvement": 3} and full.iterations == 3

    flown = {"n": 0}

    class Flaky(JaxSystem):
        def run(self, policies):
            flown["n"] += len(policies)
            if flown["n"] > 3:  # interrupted inside iteration 2
                raise _Interrupt
            return super().run(policies)

    with pytest.raises(_Interrupt):
        ja.learn(PROBLEM, Flaky(real, jnp.zeros(2), H), budget=6, progress=False, run_dir=tmp_path, solver=SOLVER)
    calls.update(solve=0, improvement=0)
    resumed = ja.learn(PROBLEM, JaxSystem(real, jnp.zeros(2), H), budget=6, progress=False, run_dir=tmp_path,
                       resume=True, solver=SOLVER)
    assert calls == {"solve": 0, "improvement": 2}  # iterations 2 and 3 only; the plan is not solved again
    np.testing.assert_allclose([t.cost for t in resumed.trials], [t.cost for t in full.trials], rtol=1e-12)
    assert [t.accepted for t in resumed.trials] == [t.accepted for t in full.trials]
    np.testing.assert_equal(resumed.history, full.history)  # NaN where there is no step
    assert type(resumed.history[1]) is type(full.history[1]) is HistoryRow  # typed rows, restored as such
    np.testing.assert_allclose(resumed.model_solution.us, full.model_solution.us, rtol=0, atol=0)
    assert bool(resumed.model_solution.result == full.model_solution.result)


def test_resume_of_a_finished_run_flies_nothing_and_solves_nothing(tmp_path, monkeypatch):
    first = ja.learn(PROBLEM, JaxSystem(real, jnp.zeros(2), H), budget=4, progress=False, run_dir=tmp_path,
                     solver=SOLVER)
    monkeypatch.setattr(ddp, "solve", lambda *a, **k: pytest.fail("solved again"))
    monkeypatch.setattr(ddp, "improvement", lambda *a, **k: pytest.fail("backward pass again"))

    class NoFlights(JaxSystem):
        def run(self, policies):
            raise AssertionError("flew again")

    again = ja.learn(PROBLEM, NoFlights(real, jnp.zeros(2), H), budget=4, progress=False, run_dir=tmp_path,
                     resume=True, solver=SOLVER)
    assert again.cost == first.cost and again.stop_reason == first.stop_reason
    assert again.trials_used == first.trials_used


def test_a_saved_state_of_other_settings_is_refused(tmp_path):
    ja.learn(PROBLEM, JaxSystem(real, jnp.zeros(2), H), budget=3, progress=False, run_dir=tmp_path, solver=SOLVER)
    with pytest.raises(RunDirectoryError, match="other solver settings"):
        ja.learn(PROBLEM, JaxSystem(real, jnp.zeros(2), H), budget=3, progress=False, run_dir=tmp_path,
                 resume=True, solver=BiasCorrectedDDP.from_options(**{**OPTS, "alphas": (1.0, 0.5)}))


def _reversed(x, u, t):  # the real actuator pushes the other way: no model step ever helps
    return A @ x - B @ u


def test_a_failed_line_search_is_a_status_and_throw_raises():
    kw = dict(budget=20, progress=False, solver=BiasCorrectedDDP(
        search=LineSearch(safeguard=Safeguard(max_failures=1)), model=Model(first_order=None)))
    # the zero-order bias alone: the crude model's input gain has the wrong sign, so no step improves
    res = ja.learn(PROBLEM.with_initial_guess(jnp.full((H, 1), 0.5)), JaxSystem(_reversed, jnp.zeros(2), H), **kw)
    assert res.stop_reason == "line_search_failed" and bool(res.result == RESULTS.line_search_failed)
    assert res.cost == res.pi0_cost  # nothing accepted
    with pytest.raises(LearningError, match="line_search_failed"):
        ja.learn(PROBLEM.with_initial_guess(jnp.full((H, 1), 0.5)), JaxSystem(_reversed, jnp.zeros(2), H),
                 throw=True, **kw)


def test_a_non_finite_plan_spends_no_trial():
    bad = ja.ControlProblem(lambda x, u, t: x * jnp.inf, running, terminal, jnp.zeros(2), jnp.zeros((H, 1)))

    class NoFlights(JaxSystem):
        def run(self, policies):
            raise AssertionError("flew a non-finite plan")

    with pytest.raises(LearningError, match="no real trial was spent"):
        ja.learn(bad, NoFlights(real, jnp.zeros(2), H), budget=3, progress=False)


def test_options_are_checked_and_named():
    with pytest.raises(TypeError, match="unknown learning option.*line_serch"), pytest.warns(DeprecationWarning):
        ja.learn(PROBLEM, JaxSystem(real, jnp.zeros(2), H), budget=3, line_serch="parallel")
    with pytest.raises(TypeError, match="not both"):
        ja.learn(PROBLEM, JaxSystem(real, jnp.zeros(2), H), budget=3, solver=BiasCorrectedDDP(), patience=3)
    with pytest.raises(TypeError, match="do not pass running_cost"):
        ja.learn(PROBLEM, JaxSystem(real, jnp.zeros(2), H), running, budget=3)
    with pytest.raises(ValueError, match="patience"):
        RelativeImprovement(patience=0)
    with pytest.raises(ValueError, match="shrink"):
        Safeguard(shrink=1.0)
    with pytest.raises(ValueError, match="mu_factor"):
        BiasCorrectedDDP.from_options(mu_factor=1.0)
    with pytest.raises(ValueError, match="line_search"):
        BiasCorrectedDDP.from_options(line_search="both")
    with pytest.raises(ValueError, match="alphas"):
        LineSearch(alphas=(1.0, -0.5))
    assert LineSearch(alphas=(0.25, 1.0, 0.5, 1.0)).alphas == (1.0, 0.5, 0.25)
    assert isinstance(BiasCorrectedDDP.from_options(line_search="parallel").search.flying, ParallelSearch)


def test_progress_is_an_object(capsys):
    ja.learn(PROBLEM, JaxSystem(real, jnp.zeros(2), H), budget=3, progress=TextProgressMeter(), solver=SOLVER)
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("learn: trial")]
    assert [ln.split()[2] for ln in lines] == ["1/3", "2/3", "3/3"]
    with pytest.raises(TypeError, match="progress"):
        ja.learn(PROBLEM, JaxSystem(real, jnp.zeros(2), H), budget=3, progress="yes")


PEND = ja.ControlProblem(
    lambda x, u, t: jnp.stack([x[0] + 0.1 * x[1], x[1] + 0.1 * (-9.0 * jnp.sin(x[0]) + u[0])]),
    lambda x, u, t: 0.1 * (x[0] - 2.5) ** 2 + 0.01 * u @ u, lambda x: 20.0 * (x[0] - 2.5) ** 2 + x[1] ** 2,
    jnp.zeros(2), jnp.zeros((40, 1)), lower=-jnp.full(1, 6.0), upper=jnp.full(1, 6.0))
PEND_REAL = JaxSystem(lambda x, u, t: jnp.stack([x[0] + 0.1 * x[1], x[1] + 0.1 * (-9.81 * jnp.sin(x[0]) + u[0])]),
                      jnp.zeros(2), 40, lower=[-6.0], upper=[6.0])


@pytest.mark.slow  # heavy (30-150 s on 2 shared cores): run with -m slow
def test_an_unconverged_plan_is_continued_until_it_converges():
    short = ddp.DDP(max_iter=2)
    alone = ja.learning.plan_in_model(PEND, solver=short, fallbacks=())
    assert not bool(alone.success)  # two iterations are not enough here
    plan = ja.learning.plan_in_model(PEND, solver=short)  # iLQR, then DDP, from where it stopped
    by_hand = ddp.solve(PEND.dynamics, PEND.running_cost, PEND.terminal_cost, PEND.x0, alone, ddp.ILQR(max_iter=500),
                        lower=PEND.lower, upper=PEND.upper, throw=False)
    assert bool(plan.success) and float(plan.cost) < float(alone.cost)
    np.testing.assert_allclose(plan.cost, by_hand.cost, rtol=1e-9)  # the iLQR continuation converged
    res = ja.learn(PEND, PEND_REAL, budget=3, progress=False, solver=BiasCorrectedDDP(plan=Plan(solver=short)))
    assert bool(res.model_solution.success)


def test_the_older_forms_of_plan_in_model_warn_and_plan_what_the_problem_form_plans():
    plan = ja.learning.plan_in_model(PEND, solver=ddp.ILQR(max_iter=100))
    spelled = (PEND.dynamics, PEND.running_cost, PEND.terminal_cost, PEND.x0, PEND.us0)
    with pytest.warns(DeprecationWarning, match=r"^plan_in_model\(dynamics, running_cost, terminal_cost, x0, us0, "
                                                r"lower=, upper=\) is deprecated; use plan_in_model\(ControlProblem\("
                                                r".*\), solver=\.\.\.\) \(see docs/jobs\.md\)\.$"):
        old = ja.learning.plan_in_model(*spelled, lower=PEND.lower, upper=PEND.upper, solver=ddp.ILQR(max_iter=100))
    with pytest.warns(DeprecationWarning, match=r"^plan_in_model\(problem, max_iter=, method=\.\.\.\) is deprecated; "
                                                r"use plan_in_model\(problem, solver=ddp\.options\(max_iter=\.\.\., "
                                                r"method=\.\.\.\)\)"):
        flat = ja.learning.plan_in_model(PEND, method="ilqr", max_iter=100)
    for other in (old, flat):
        assert bool(other.success) and bool(plan.success) and int(other.iterations) == int(plan.iterations)
        np.testing.assert_allclose(other.cost, plan.cost, rtol=1e-12)
        np.testing.assert_allclose(other.us, plan.us, rtol=0, atol=1e-12)
    with pytest.raises(TypeError, match="takes a ControlProblem.*got 3 positional"):
        ja.learning.plan_in_model(*spelled[:3])
    with pytest.raises(TypeError, match="do not pass 1 more positional argument"):
        ja.learning.plan_in_model(PEND, PEND.running_cost)
    with pytest.raises(TypeError, match="do not pass lower, upper as well"):
        ja.learning.plan_in_model(PEND, lower=PEND.lower, upper=PEND.upper)
    with pytest.raises(TypeError, match="either solver= or the flat options"):
        ja.learning.plan_in_model(PEND, solver=ddp.DDP(), max_iter=5)


def test_a_restart_fallback_solves_again_from_the_initial_controls():
    short = ddp.DDP(max_iter=2)
    ilqr = ddp.ILQR(max_iter=500)
    restarted = ja.learning.plan_in_model(PEND, solver=short, fallbacks=(ja.learning.Restart(ilqr),))
    fresh = ddp.solve(PEND.dynamics, PEND.running_cost, PEND.terminal_cost, PEND.x0, PEND.us0, ilqr,
                      lower=PEND.lower, upper=PEND.upper, throw=False)
    continued = ja.learning.plan_in_model(PEND, solver=short, fallbacks=(ilqr,))
    assert bool(restarted.success) and bool(fresh.success)
    assert int(restarted.iterations) == int(fresh.iterations) != int(continued.iterations)
    np.testing.assert_allclose(restarted.us, fresh.us, rtol=0, atol=1e-12)  # the same solve, from us0


def test_the_default_plan_fallbacks_continue_first_and_restart_last():
    # A fallback runs only when all before it failed: keeping the two continuations first keeps every plan
    # that converged with them; the restart from the initial controls only adds a chance for the rest.
    chain = ja.learning.PLAN_FALLBACKS
    assert chain[:2] == (ddp.ILQR(max_iter=500), ddp.DDP(max_iter=500))
    assert chain[2] == ja.learning.Restart(ddp.ILQR(max_iter=500)) and chain[3] == ddp.DDP(max_iter=500)
    assert BiasCorrectedDDP().plan.fallbacks is chain


def test_an_unconverged_plan_is_flown_with_a_warning_unless_refused():
    class NoFlights(JaxSystem):
        def run(self, policies):
            raise AssertionError("flew an unconverged plan")

    refused = BiasCorrectedDDP(plan=Plan(solver=ddp.DDP(max_iter=2), fallbacks=(), allow_unconverged=False))
    with pytest.raises(LearningError, match=r"did not converge.*Plan\(allow_unconverged=True\), the default"):
        ja.learn(PEND, NoFlights(PEND_REAL.dynamics, jnp.zeros(2), 40), budget=3, progress=False, solver=refused)
    stuck = BiasCorrectedDDP(plan=Plan(solver=ddp.DDP(max_iter=2), fallbacks=()))  # the default: flown
    with pytest.warns(UserWarning, match=r"did not converge.*pi_0 flies it as it is") as caught:
        res = ja.learn(PEND, PEND_REAL, budget=3, progress=False, solver=stuck)
    assert [w.filename for w in caught if "did not converge" in str(w.message)] == [__file__]  # the user's line
    assert bool(res.model_solution.result == ddp.RESULTS.max_iterations)  # recorded in the result
    assert res.trials_used >= 1 and np.isfinite(res.pi0_cost)
    plan = ddp.solve(PEND.dynamics, PEND.running_cost, PEND.terminal_cost, PEND.x0, PEND.us0, ddp.DDP(max_iter=2),
                     lower=PEND.lower, upper=PEND.upper, throw=False)
    np.testing.assert_allclose(np.asarray(res.model_solution.us), np.asarray(plan.us), rtol=0, atol=1e-12)


def test_no_policy_is_flown_twice_around_one_incumbent():
    # No step helps on this real system, and the shrink after a failed search brings step sizes back that
    # were flown before; with a direction that did not change, that would fly the same policy again for a
    # cost already known. A policy already flown around the incumbent is never flown again.
    solver = BiasCorrectedDDP(search=LineSearch(alphas=(1.0, 0.5, 0.25, 0.125), flying=ParallelSearch(),
                                                safeguard=Safeguard(max_failures=6, shrink=0.5)),
                              descent=Descent(screen=None))
    res = ja.learn(PROBLEM.with_initial_guess(jnp.full((H, 1), 0.5)), JaxSystem(_reversed, jnp.zeros(2), H),
                   budget=30, progress=False, solver=solver)
    from jaxrl_approx.core._files import fingerprint

    seen = {}
    for t in res.trials[1:]:
        key = fingerprint(t.policy)
        assert key not in seen, f"trial {t.index} flies the policy of trial {seen[key]} again"
        seen[key] = t.index
    assert len(res.trials) > 5
    assert Safeguard(shrink=0.5).shrunk((1.0, 0.5, 0.25)) == (0.125, 0.0625, 0.03125)


def test_the_safeguard_drops_candidates_already_flown():
    base = ja.Policy(us=jnp.ones((H, 1)), xs=jnp.zeros((H + 1, 2)), K=jnp.zeros((H, 1, 2)))
    same = ja.Policy(us=base.us + 1e-12, xs=base.xs, K=base.K)  # the same policy to rounding
    other = ja.Policy(us=base.us + 1e-3, xs=base.xs, K=base.K)
    alphas, kept = Safeguard().unflown([0.5, 0.25], [same, other], flown=[base])
    assert alphas == [0.25] and kept[0] is other
    assert Safeguard(repeat_tol=1e-2).unflown([0.5, 0.25], [same, other], flown=[base])[0] == []
    assert Safeguard().unflown([1.0], [base], flown=[])[0] == [1.0]


def test_a_continuation_that_dominates_the_real_cost_is_not_linearised_around():
    # A falling body that crashes at the ground; the model knows no ground, so its continuation falls on
    # through it, and the running cost makes that fictional flight far dearer than the frozen real one.
    fall = lambda x, u, t: jnp.stack([x[0] + 0.1 * x[1], x[1] + 0.1 * (u[0] - 9.81)])  # noqa: E731
    cost = lambda x, u, t: 100.0 * jnp.minimum(x[0], 0.0) ** 2 + 0.01 * u @ u  # noqa: E731
    problem = ja.ControlProblem(fall, cost, lambda x: 0.0 * x[0], jnp.array([1.0, 0.0]), jnp.zeros((20, 1)))
    system = JaxSystem(fall, jnp.array([1.0, 0.0]), 20, crashed=lambda x: x[0] < 0.0)
    rec = TrialRecorder(system, ja.learning.real_cost_function(cost, problem.terminal_cost), 1, progress=False)
    (crashed,) = rec.run([ja.Policy.open_loop(jnp.zeros((20, 1)), jnp.zeros((21, 2)))])
    assert crashed.event == "crash"
    continued = Model().nominal(problem, fall, crashed)
    assert float(continued.xs[-1, 0]) < float(crashed.xs[-1, 0]) - 1.0  # fell on through the ground
    recorded = Model(continuation_limit=2.0).nominal(problem, fall, crashed)
    np.testing.assert_array_equal(np.asarray(recorded.xs), crashed.xs)
    with pytest.raises(ValueError, match="continuation_limit"):
        Model(continuation_limit=-1.0)


def test_float32_gets_a_clear_warning_from_learn():
    import subprocess
    import sys

    code = """
import warnings
import equinox as eqx
import jax.numpy as jnp
import jaxrl_approx as ja
f = lambda x, u, t: x + 0.1 * u
p = ja.ControlProblem(f, lambda x, u, t: (x[0] - 1) ** 2 + u @ u, lambda x: x @ x, jnp.zeros(1), jnp.zeros((5, 1)))
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    ja.learn(p, ja.JaxSystem(f, jnp.zeros(1), 5), budget=2, progress=False)
mine = [str(w.message) for w in caught if "float32" in str(w.message)]
assert len(mine) == 1 and mine[0].startswith("learn: JAX is running in float32"), mine
assert 'jax.config.update("jax_enable_x64", True)' in mine[0]
"""
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)



def test_a_non_finite_real_trial_stops_the_run_with_its_status():
    class Broken(JaxSystem):
        def run(self, policies):
            out = super().run(policies)
            return [type(o)(xs=np.full_like(o.xs, np.nan), us=o.us, done_at=o.done_at) for o in out]

    # its NaN start is flagged as drift, and the warning says what it is (not advice to re-seed)
    with pytest.warns(UserWarning, match=r"started at a non-finite state \[nan, nan\] .* reset or its state reading"):
        res = ja.learn(PROBLEM, Broken(real, jnp.zeros(2), H), budget=10, progress=False)
    assert res.stop_reason == "nonfinite_trial" and res.trials_used == 1  # no bias fitted to NaN, no more trials
    with pytest.raises(LearningError, match="non-finite states or cost"), pytest.warns(UserWarning, match="non-finite"):
        ja.learn(PROBLEM, Broken(real, jnp.zeros(2), H), budget=10, progress=False, throw=True)


def test_an_accepted_step_sets_where_the_next_search_starts():
    # A larger step of the same search failed: start at the accepted one. The accepted step was the largest
    # flown: start at twice it, never above the largest of alphas. Off: start at alphas again.
    alphas, on = (1.0, 0.5, 0.25), Safeguard(resume=True)
    assert on.resumed(alphas, 0.5, [1.0, 0.5]) == (0.5, 0.25, 0.125)
    assert on.resumed(alphas, 0.25, [1.0, 0.5, 0.25]) == (0.25, 0.125, 0.0625)
    assert on.resumed(alphas, 0.25, [0.25]) == (0.5, 0.25, 0.125)
    assert on.resumed(alphas, 0.5, [0.5, 0.25]) == alphas
    assert on.resumed(alphas, 1.0, [1.0]) == alphas
    # a parallel search flies every step anyway: the next set brackets the accepted step from above
    assert on.resumed(alphas, 0.25, [1.0, 0.5, 0.25], sequential=False) == (0.5, 0.25, 0.125)
    assert on.resumed(alphas, 0.5, [1.0, 0.5, 0.25], sequential=False) == alphas
    assert Safeguard().resumed(alphas, 0.25, [1.0, 0.5, 0.25]) == alphas  # off by default


def _overshooting(x, u, t):
    return A @ x + 4.0 * (B @ u) + jnp.array([0.02, -0.1])  # the real input gain is 4x the model's


def test_with_resume_every_search_after_an_accepted_step_starts_where_the_last_one_said():
    # On a real system whose input gain is 4x the model's, full steps overshoot and smaller ones are
    # accepted; each search after an accepted line-search step flies its first step at the resumed size.
    # (the model screen is off, so every search flies its steps from the first)
    rule = Safeguard(resume=True)
    solver = BiasCorrectedDDP(search=LineSearch(flying=SequentialSearch(), safeguard=rule),
                              model=Model(fit=None, first_order=None), descent=Descent(screen=None))
    res = ja.learn(PROBLEM, JaxSystem(_overshooting, jnp.zeros(2), H), budget=25, progress=False, solver=solver)
    searches = {}
    for t in res.trials:
        if t.label == "line_search":
            searches.setdefault(t.iteration, []).append(t)
    resumed = 0
    for it in sorted(searches)[:-1]:
        flown = searches[it]
        accepted = [t for t in flown if t.accepted]
        following = searches.get(it + 1)
        if not accepted or following is None:
            continue
        expected = rule.resumed(solver.search.alphas, accepted[0].alpha, [t.alpha for t in flown])
        assert following[0].alpha == pytest.approx(expected[0], rel=1e-12), (it, following[0].alpha, expected)
        resumed += expected[0] < solver.search.alphas[0]
    assert resumed >= 1, "no search accepted a step below a failed larger one: the case tests nothing"


def test_pi0_flies_the_plan_with_gauss_newton_gains_when_asked():
    plan = ja.learning.plan_in_model(PEND)
    gn = ddp.improvement(PEND.dynamics, PEND.running_cost, PEND.terminal_cost, (plan.xs, plan.us),
                         solver=ddp.ILQR(), lower=PEND.lower, upper=PEND.upper, mu=0.0)
    policy = ja.learning.plan_policy(PEND, plan, ddp.ILQR())
    np.testing.assert_array_equal(policy.us, plan.us)  # the plan's controls and states, no step taken
    np.testing.assert_array_equal(policy.xs, plan.xs)
    np.testing.assert_allclose(policy.K, gn.K, rtol=1e-12, atol=1e-12)
    # the pendulum's sin makes full DDP's gains (the plan's own) differ from Gauss-Newton's
    assert float(jnp.max(jnp.abs(plan.K - gn.K))) > 1e-3
    np.testing.assert_array_equal(ja.learning.plan_policy(PEND, plan, None).K, plan.K)
    own = ja.learn(PEND, PEND_REAL, budget=1, progress=False)  # the default: the plan's own gains
    np.testing.assert_allclose(own.trials[0].policy.K, plan.K, rtol=1e-12, atol=1e-12)
    res = ja.learn(PEND, PEND_REAL, budget=1, progress=False,
                   solver=BiasCorrectedDDP(plan=Plan(pi0_feedback=ddp.ILQR())))
    np.testing.assert_allclose(res.trials[0].policy.K, gn.K, rtol=1e-12, atol=1e-12)
    assert res.trials[0].cost != own.trials[0].cost  # the gains are what was flown
    pilot = ja.pilots.approximate_model(PEND, PEND_REAL, feedback=ddp.ILQR())  # the pi0 pilot flies the same
    np.testing.assert_allclose(pilot.cost, res.trials[0].cost, rtol=1e-12)


def test_pi0_feedback_is_checked():
    with pytest.raises(TypeError, match="pi0_feedback must be ddp.ILQR"):
        Plan(pi0_feedback="gauss-newton")
    plan = ja.learning.plan_in_model(PEND)
    with pytest.raises(TypeError, match="feedback must be ddp.ILQR"):
        ja.learning.plan_policy(PEND, plan, "ilqr")


def test_noise_aware_pi0_flies_the_same_gains():
    from jaxrl_approx.learning import NoiseAware

    plan = ja.learning.plan_in_model(PEND)
    expected = ja.learning.plan_policy(PEND, plan, ddp.ILQR())
    solver = NoiseAware(repeats=2, seed=0, start=None).apply(
        BiasCorrectedDDP(search=LineSearch(flying=SequentialSearch()), plan=Plan(pi0_feedback=ddp.ILQR())))
    res = ja.learn(PEND, PEND_REAL, budget=2, progress=False, solver=solver)
    assert [t.label for t in res.trials] == ["pi0", "pi0"]
    for t in res.trials:
        np.testing.assert_allclose(t.policy.K, expected.K, rtol=1e-12, atol=1e-12)


def _crashing_pend(limit):
    return JaxSystem(PEND_REAL.dynamics, jnp.zeros(2), 40, lower=[-6.0], upper=[6.0],
                     crashed=lambda x: x[0] > limit)


def test_a_crashed_pi0_is_flown_again_with_gauss_newton_gains_and_the_cheaper_kept():
    plan = ja.learning.plan_in_model(PEND)
    gains = ja.learning.plan_policy(PEND, plan, ddp.ILQR()).K
    res = ja.learn(PEND, _crashing_pend(1.5), budget=2, progress=False)  # every swing-up passes 1.5 rad
    first, again = res.trials
    assert (first.label, again.label) == ("pi0", "pi0_gains") and first.event == again.event == "crash"
    assert first.iteration == again.iteration == 0 and res.trials_used == 2
    np.testing.assert_allclose(first.policy.K, plan.K, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(again.policy.K, gains, rtol=1e-12, atol=1e-12)
    assert first.cost != again.cost
    kept = again if again.cost < first.cost else first
    assert kept.accepted and res.history[0]["real_cost"] == kept.cost and res.cost == kept.cost
    # a pi0 that does not crash, no crash_feedback, or no budget left: no second flight of the plan
    assert [t.label for t in ja.learn(PEND, _crashing_pend(10.0), budget=2, progress=False).trials] == [
        "pi0", "line_search"]
    off = BiasCorrectedDDP(plan=Plan(crash_feedback=None))
    assert [t.label for t in ja.learn(PEND, _crashing_pend(1.5), budget=2, progress=False, solver=off).trials][
        :2] == ["pi0", "line_search"]
    assert len(ja.learn(PEND, _crashing_pend(1.5), budget=1, progress=False).trials) == 1
    same = BiasCorrectedDDP(plan=Plan(pi0_feedback=ddp.ILQR()))  # the second flight would repeat pi0: not flown
    assert [t.label for t in ja.learn(PEND, _crashing_pend(1.5), budget=2, progress=False, solver=same).trials][
        :2] == ["pi0", "line_search"]


def test_a_crash_retry_resumes_without_flying_again(tmp_path):
    system = _crashing_pend(1.5)
    full = ja.learn(PEND, system, budget=4, progress=False, run_dir=tmp_path / "run")
    again = ja.learn(PEND, system, budget=4, progress=False, run_dir=tmp_path / "run", resume=True)
    assert [t.label for t in again.trials] == [t.label for t in full.trials]
    np.testing.assert_allclose([t.cost for t in again.trials], [t.cost for t in full.trials], rtol=0)
    assert again.cost == full.cost


def test_crash_feedback_is_checked():
    with pytest.raises(TypeError, match="crash_feedback must be ddp.ILQR"):
        Plan(crash_feedback="ilqr")


class _GainModel(eqx.Module):
    gain: jnp.ndarray

    def __call__(self, x, u, t):
        return A @ x + self.gain * (B @ u)


def test_the_result_says_what_was_learned_and_a_replan_row_has_its_bias():
    # the real actuator is 1.3 times stronger than the model's: the fit finds the gain from pi_0's flight, the
    # loop re-plans in the identified model, and the result names the leaf with its nominal and fitted values
    problem = ja.ControlProblem(_GainModel(jnp.asarray(1.0)), running, terminal, jnp.zeros(2), jnp.zeros((H, 1)),
                                learnable=lambda m: m.gain)
    real_gain = lambda x, u, t: A @ x + 1.3 * (B @ u)  # noqa: E731
    result = ja.learn(problem, JaxSystem(real_gain, jnp.zeros(2), H), budget=4, progress=False, solver=SOLVER)
    assert list(result.learned) == ["gain"]
    assert float(result.learned["gain"]["nominal"]) == 1.0
    np.testing.assert_allclose(result.learned["gain"]["fitted"], 1.3, rtol=1e-3)
    assert isinstance(result.model, _GainModel) and float(result.model.gain) == float(result.learned["gain"]["fitted"])
    replans = [h for h in result.history if h["replanned"]]
    assert replans, result.history
    # the re-plan row's bias is that of the incumbent's flight in the identified model: finite, and near zero
    # here (the identified model explains the linear system exactly)
    assert all(np.isfinite(h["bias_norm"]) and h["bias_norm"] < 1e-6 for h in replans)
    assert result.history[0]["bias_norm"] == 0.0  # pi_0 was planned in the model uncorrected
    assert all(np.isfinite(h["bias_norm"]) for h in result.history)


def test_nothing_learnable_is_an_empty_learned_and_the_problems_model():
    result = ja.learn(PROBLEM, JaxSystem(real, jnp.zeros(2), H), budget=3, progress=False, solver=SOLVER)
    assert result.learned == {} and result.model is model
