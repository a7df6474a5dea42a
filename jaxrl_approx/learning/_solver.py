r"""Learning with an inaccurate model as an iterative solver (Abbeel, Quigley & Ng 2006; thesis §4.2).

1. ``f_hat^(0) = f_hat``.
2. Solve DDP in ``f_hat^(0)``: the policy ``pi_0`` ([`jaxrl_approx.ddp.solve`][jaxrl_approx.ddp.solve]).
3. Run ``pi_i`` on the real system; record ``(s[t], a[t])`` (one real trial).
4. Bias ``b[t] = s[t+1] - f_hat(s[t], a[t], t)``; corrected model
   ``f_hat^(i+1) = f_hat + b`` ([`TimeVaryingBias`][jaxrl_approx.learning.TimeVaryingBias]). A
   trial that ended early is continued in the model from its last state
   ([`nominal_trajectory`][jaxrl_approx.learning.nominal_trajectory]): the bias is zero where
   nothing was observed.
5. One DDP backward pass in ``f_hat^(i+1)`` around the real trajectory: the
   improvement direction ``(k, K)`` ([`jaxrl_approx.ddp.improvement`][jaxrl_approx.ddp.improvement]),
   screened in the corrected model for free ([`ModelScreen`][jaxrl_approx.learning.ModelScreen]); ``mu``
   rises (in the model) until the pass succeeds and some step passes. With the
   problem's event tests (``ControlProblem(events=...)``, [`ModelEvents`][jaxrl_approx.learning.ModelEvents])
   a screened rollout stops where a test holds and is charged that event's
   ``event_costs`` term, as the real trial and its real cost are.
6. Line search over ``alpha`` on the real system ([`AbstractRealSearch`][jaxrl_approx.learning.AbstractRealSearch]):
   the policy ``u = a[t] + alpha k[t] + K[t] (x - s[t])``, one real trial per
   ``alpha``.
7. Stop ([`RelativeImprovement`][jaxrl_approx.learning.RelativeImprovement]), or after a failed search move the steps
   below every step already flown and raise ``mu`` ([`Safeguard`][jaxrl_approx.learning.Safeguard]). Before a
   run whose cost rewards an event that no trial has reached ends, one trial holds
   the incumbent at the cost's cheapest controls from halfway between its arrival
   and the horizon ([`EventProbe`][jaxrl_approx.learning.EventProbe]).

[`BiasCorrectedDDP`][jaxrl_approx.learning.BiasCorrectedDDP] is built from eight parts, each a small module with its
options (and, where it has any, its own state in [`LearnState`][jaxrl_approx.learning.LearnState]): ``plan``
(steps 1-3, [`Plan`][jaxrl_approx.learning.Plan]), ``model`` (identification, continuation, first-order
correction, [`Model`][jaxrl_approx.learning.Model]), ``descent`` (step 5, [`Descent`][jaxrl_approx.learning.Descent]),
``search`` (step 6, [`LineSearch`][jaxrl_approx.learning.LineSearch]), ``evaluation`` (one trial per policy,
[`SingleTrial`][jaxrl_approx.learning.SingleTrial], or several,
[`RepeatedTrials`][jaxrl_approx.learning.RepeatedTrials]), ``acceptance``
([`Improvement`][jaxrl_approx.learning.Improvement], or a rule about the mean under noise,
[`PairedComparison`][jaxrl_approx.learning.PairedComparison]), ``stop``
([`RelativeImprovement`][jaxrl_approx.learning.RelativeImprovement]) and ``hooks``
([`Replan`][jaxrl_approx.learning.Replan], [`EventProbe`][jaxrl_approx.learning.EventProbe]). It runs the one loop as
``init`` (steps 1-3), ``step`` (one iteration of 4-7), ``terminate`` and ``postprocess``;
[`learn`][jaxrl_approx.learning.learn] is the driver, and a notebook can call ``init`` and ``step`` by hand. Every real
trial goes through the [`TrialRecorder`][jaxrl_approx.systems.TrialRecorder].
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .. import ddp
from ..core import ControlProblem, Policy, check_real
from ..systems import Trial, TrialRecorder
from ._bias import CorrectedDynamics, TimeVaryingBias
from ._events import ModelEvents, check_model_events
from ._noise import NoiseCheck
from ._parts import (  # noqa: F401 - Restart, PLAN_FALLBACKS, plan_in_model, plan_policy and _objective live here too
    MAX_PASSES,
    PLAN_FALLBACKS,
    AbstractAcceptance,
    AbstractEvaluation,
    AbstractRealSearch,
    Descent,
    Hooks,
    HooksState,
    Improvement,
    LineSearch,
    Model,
    ModelScreen,
    Plan,
    ProbeState,
    RelativeImprovement,
    ReplanState,
    Replay,
    Restart,
    Safeguard,
    SearchState,
    SingleTrial,
    _objective,
    _policy_cost,
    caller_level,
    check_alphas,
    default_regularisation,
    finite,
    group_cost,
    plan_in_model,
    plan_policy,
    search_from_name,
)
from ._results import LearningResult, history_row, status


class LearnState(NamedTuple):
    """The learning loop's state between iterations (a pytree; saved to the run directory by flattening it).

    Attributes:
        iteration: iterations finished (0 after ``init``).
        incumbent: index of the incumbent trial (the best accepted policy; the first of its trials).
        result: the status name once the run has stopped, else ``None``.
        history: one [`HistoryRow`][jaxrl_approx.learning.HistoryRow] per iteration.
        trials: trials recorded when this state was made.
        plan: the DDP solution in the approximate model behind ``pi_0`` (the plan part's state).
        mu: the regularisation of the corrected-model backward pass (the descent's state).
        search: the line search's state (``SearchState``: the next steps, the failures in a row).
        stalled: accepted steps in a row that gained less than the stop rule's threshold (the stop rule's state).
        hooks: the hooks' states (``HooksState``; ``None`` for a hook that is off).
    """

    iteration: int
    incumbent: int
    result: str | None
    history: tuple
    trials: int
    plan: ddp.Solution
    mu: float
    search: SearchState
    stalled: int
    hooks: HooksState

    @property
    def steps(self) -> tuple:
        return self.search.steps

    @property
    def failures(self) -> int:
        return self.search.failures

    @property
    def fitted_at(self) -> tuple:
        return () if self.hooks.replan is None else tuple(float(v) for v in np.ravel(self.hooks.replan.fitted_at))

    @property
    def replans_failed(self) -> int:
        return 0 if self.hooks.replan is None else self.hooks.replan.failed

    @property
    def probed(self) -> bool:
        return self.hooks.probe is not None and self.hooks.probe.probed


#: The stops with trials left at which the [`EventProbe`][jaxrl_approx.learning.EventProbe] flies its trial first.
PROBED_STOPS = ("converged", "line_search_failed", "regularisation_exhausted")

#: The constructor keywords of the solver before it was built from parts, and where each went.
LEGACY_KEYWORDS = {
    "alphas": "search=LineSearch(alphas=...)",
    "search": "search=LineSearch(flying=...)",
    "screen": "descent=Descent(screen=...)",
    "safeguard": "search=LineSearch(safeguard=...) (accept_only_improvements: acceptance=Improvement(...))",
    "regularisation": "descent=Descent(regularisation=...)",
    "parameter_fit": "model=Model(fit=...)",
    "replan": "hooks=Hooks(replan=...)",
    "first_order": "model=Model(first_order=...)",
    "continuation_limit": "model=Model(continuation_limit=...)",
    "plan_fallbacks": "plan=Plan(fallbacks=...)",
    "allow_unconverged_plan": "plan=Plan(allow_unconverged=...)",
    "pi0_feedback": "plan=Plan(pi0_feedback=...)",
    "crash_feedback": "plan=Plan(crash_feedback=...)",
    "probe": "hooks=Hooks(probe=...)",
    "noise": "NoiseAware(...).apply(solver), or evaluation=RepeatedTrials(...) and acceptance=PairedComparison()",
}


def _replace(part, **changes):
    return dataclasses.replace(part, **changes)


class BiasCorrectedDDP(eqx.Module):
    """The learning solver: bias-corrected DDP with a line search on the real system, built from parts.

    Attributes:
        plan: the model plan behind ``pi_0`` and how it is flown ([`Plan`][jaxrl_approx.learning.Plan]).
        model: the model the iteration corrects ([`Model`][jaxrl_approx.learning.Model]: parameter fit, continuation
            after a crash, first-order correction).
        descent: the backward pass, its ``mu`` schedule and the free screen in the corrected model
            ([`Descent`][jaxrl_approx.learning.Descent]).
        search: the step sizes, how they are flown and what follows a search
            ([`LineSearch`][jaxrl_approx.learning.LineSearch]).
        evaluation: how often each policy is flown and what the bias is fitted to: by default
            [`NoiseCheck`][jaxrl_approx.learning.NoiseCheck], which flies ``pi_0`` twice (once on a system known to be
            deterministic) and goes on with one trial per policy
            ([`SingleTrial`][jaxrl_approx.learning.SingleTrial]) or, when the two flights differ, with the
            noise-aware [`RepeatedTrials`][jaxrl_approx.learning.RepeatedTrials] and
            [`PairedComparison`][jaxrl_approx.learning.PairedComparison].
        acceptance: whether a candidate replaces the incumbent ([`Improvement`][jaxrl_approx.learning.Improvement]; on a
            noisy system [`PairedComparison`][jaxrl_approx.learning.PairedComparison] or
            [`WelchTest`][jaxrl_approx.learning.WelchTest]).
        stop: the stop rule ([`RelativeImprovement`][jaxrl_approx.learning.RelativeImprovement]).
        hooks: the re-plan and the event probe ([`Hooks`][jaxrl_approx.learning.Hooks]; a hook set to ``None`` is off).

    A part that can be off is off when it is ``None`` (``Descent(screen=None)``, ``Model(fit=None)``,
    ``Hooks(replan=None)``...). The constructor keywords of the flat solver (``alphas=``, ``search=`` with a
    search object, ``safeguard=``, ``parameter_fit=``, ``replan=``, ``noise=``...) still work and warn with
    their replacement (``LEGACY_KEYWORDS``); ``plan=`` with a DDP solver sets the plan's and the
    descent's method.

    Examples:
        >>> from jaxrl_approx.learning import BiasCorrectedDDP, LineSearch, SequentialSearch
        >>> solver = BiasCorrectedDDP(search=LineSearch(alphas=(1.0, 0.5), flying=SequentialSearch()))
        >>> solver.search.alphas, type(solver.search.flying).__name__
        ((1.0, 0.5), 'SequentialSearch')
    """

    plan: Plan
    model: Model
    descent: Descent
    search: LineSearch
    evaluation: AbstractEvaluation
    acceptance: AbstractAcceptance
    stop: RelativeImprovement
    hooks: Hooks

    def __init__(self, plan: Plan | None = None, model: Model | None = None, descent: Descent | None = None,
                 search: LineSearch | None = None, evaluation: AbstractEvaluation | None = None,
                 acceptance: AbstractAcceptance | None = None, stop: RelativeImprovement | None = None,
                 hooks: Hooks | None = None, **legacy):
        """Each part defaults to its own default (``None`` here means the default part, not off)."""
        parts = _parts_of(dict(plan=plan, model=model, descent=descent, search=search, evaluation=evaluation,
                               acceptance=acceptance, stop=stop, hooks=hooks), legacy)
        self.plan, self.model, self.descent, self.search = (parts[k] for k in ("plan", "model", "descent", "search"))
        self.evaluation, self.acceptance, self.stop, self.hooks = (parts[k] for k in ("evaluation", "acceptance",
                                                                                       "stop", "hooks"))

    def __check_init__(self):
        for name, kind in (("plan", Plan), ("model", Model), ("descent", Descent), ("search", LineSearch),
                           ("evaluation", AbstractEvaluation), ("acceptance", AbstractAcceptance),
                           ("stop", RelativeImprovement), ("hooks", Hooks)):
            if not isinstance(getattr(self, name), kind):
                raise TypeError(f"{name} must be a {kind.__name__}, got {getattr(self, name)!r}.")
        for name, part in (("descent.screen", self.descent.screen), ("hooks.replan", self.hooks.replan),
                           ("hooks.probe", self.hooks.probe)):
            if part is not None and not part.enabled:
                raise ValueError(f"{name} is switched off with None, not enabled=False.")

    def replace(self, **parts) -> BiasCorrectedDDP:
        """The solver with some parts replaced (``solver.replace(search=LineSearch(alphas=(1.0,)))``)."""
        return dataclasses.replace(self, **parts)

    # -- the solver interface ------------------------------------------------
    def init(self, problem: ControlProblem, recorder: TrialRecorder) -> LearnState:
        """Steps 1-3: plan in the model and fly ``pi_0`` (its first evaluation; once more with other gains
        after a crash, ``Plan.crash_feedback``)."""
        check_model_events(problem, recorder.system)
        plan = self.plan.solve(problem)
        first = self.evaluation.first(recorder.system)
        if isinstance(self.evaluation, NoiseCheck):  # its second flight is a check: a budget of one flies pi_0 once
            first = min(first, recorder.remaining)
        (group,) = self.evaluation.fly(recorder, [plan_policy(problem, plan, self.plan.pi0_feedback)], [float("nan")],
                                       0, "pi0", first)
        ev, rule = self._parts(recorder)
        group = ev.group(recorder.trials, group[0].index)
        count = len(group)
        for t in group:
            recorder.mark_accepted(t)
        crash = self.plan.crash_feedback
        if any(t.event == "crash" for t in group) and crash is not None and recorder.remaining >= count:
            # not when it would fly pi_0 again (the same gains, or a pass that fell back to the plan's own)
            _, again = self.search.safeguard.unflown([1.0], [plan_policy(problem, plan, crash)], [group[0].policy])
            if again:
                (other,) = ev.fly(recorder, again, [float("nan")], 0, "pi0_gains", count)
                if rule.improves(*ev.compared(other, group, recorder, self._replay(problem, problem.dynamics,
                                                                                    recorder))):
                    for t in other:
                        recorder.mark_accepted(t)
                    group = other
        mu = self.descent.init_state()
        row = history_row(0, group_cost(group), predicted_cost=float(plan.cost), trials=recorder.used, bias_norm=0.0,
                          mu=mu, improved=True, replanned=False)
        return LearnState(iteration=0, incumbent=group[0].index,
                          result=None if all(finite(t) for t in group) else "nonfinite_trial", history=(row,),
                          trials=recorder.used, plan=plan, mu=mu, search=self.search.init_state(), stalled=0,
                          hooks=self.hooks.init_state(self.model, problem, ev))

    def _parts(self, recorder: TrialRecorder) -> tuple:
        """``(evaluation, acceptance)`` in use, as the recorded trials decide (``NoiseCheck``)."""
        return self.evaluation.resolve(recorder.trials, self.acceptance)

    def _replay(self, problem: ControlProblem, model, recorder: TrialRecorder) -> Replay:
        return Replay(self.model, problem, model, ModelEvents.of(problem, recorder.event_costs))

    def step(self, problem: ControlProblem, recorder: TrialRecorder, state: LearnState) -> LearnState:
        """One iteration: bias, direction (screened in the model), real line search, safeguards.

        The returned state counts every trial recorded so far (``LearnState.trials``), whichever way the
        iteration ended: a resume restores exactly that many."""
        return self._step(problem, recorder, state)._replace(trials=recorder.used)

    def _step(self, problem: ControlProblem, recorder: TrialRecorder, state: LearnState) -> LearnState:
        ev, _ = self._parts(recorder)
        group = ev.group(recorder.trials, state.incumbent)
        count = len(group)
        if recorder.remaining < count:
            return state._replace(result="budget")
        if not all(finite(t) for t in group):
            return state._replace(result="nonfinite_trial")
        reserve = count if self._probe_due(recorder, state) else 0  # the event probe keeps the last evaluation
        if reserve and recorder.remaining < count + reserve:
            return self._probe(problem, recorder, state, result=None)
        new = self._iterate(problem, recorder, state, group, reserve)
        if self._probe_due(recorder, new) and (
                new.result in PROBED_STOPS
                or recorder.remaining < 2 * len(ev.group(recorder.trials, new.incumbent))):
            return self._probe(problem, recorder, new, result=new.result)  # about to stop without the event
        return new

    def _iterate(self, problem: ControlProblem, recorder: TrialRecorder, state: LearnState, group: list,
                 reserve: int = 0) -> LearnState:
        """Steps 4-7 once: re-plan or bias-corrected direction, line search, safeguards, stop rule; the line
        search leaves ``reserve`` trials of the budget unflown."""
        (ev, rule), incumbent, count = self._parts(recorder), group[0], len(group)
        cost = group_cost(group)
        model, values = self.model.identified(problem, ev.data(recorder.trials), ev.learnable(problem))

        def linearise(m):
            return ev.linearise(self.model, problem, m, group)

        traj = linearise(model)
        zero_order = CorrectedDynamics(model, TimeVaryingBias.from_trajectory(model, traj))
        replay = self._replay(problem, model, recorder)
        events = replay.events
        state, done = self._before_step(problem, recorder, state, group, model, values, zero_order, traj, replay,
                                        reserve)
        if done:
            return state
        threshold = self.stop.threshold(cost)
        found, traj, bias = self.descent.find(self.model, problem, ev.data(recorder.trials), incumbent, linearise,
                                              values, traj, zero_order, state.mu, state.search.steps, threshold, events)
        if found is None:
            return state._replace(result="regularisation_exhausted")
        if float(found.direction.expected_reduction(1.0)) <= threshold:
            return state._replace(result="converged")  # the corrected model predicts less than epsilon to gain
        iteration = state.iteration + 1
        safeguard = self.search.safeguard
        flown = self._flown_around(recorder, incumbent, count)
        candidates, policies = safeguard.unflown(
            found.candidates, [found.direction.policy(traj, a) for a in found.candidates], flown)
        room = max(0, (recorder.remaining - reserve) // count)
        candidates, policies = candidates[:room], policies[:room]
        sequential = ev.sequential(self.search.flying, recorder.system)
        groups, compared = [], []  # each flown candidate's trials, and its costs against the incumbent's
        if candidates and sequential:
            for alpha, policy in zip(candidates, policies):
                groups += ev.fly(recorder, [policy], [alpha], iteration, "line_search", count)
                compared.append(ev.compared(groups[-1], group, recorder, replay))
                if rule.improves(*compared[-1]):
                    break
        elif candidates:
            groups = ev.fly(recorder, policies, candidates, iteration, "line_search", count)
            compared = [ev.compared(g, group, recorder, replay) for g in groups]
        accepted, retry, improved = self._accept(recorder, ev, rule, cost, group, groups, compared, replay)
        taken = accepted[0].alpha if accepted else float("nan")
        new = state._replace(mu=found.mu)
        if not retry:
            new = self._update(recorder, new, cost, accepted, [g[0].alpha for g in groups], sequential, ev)
        pred = found.predicted_of
        row = history_row(iteration, group_cost(ev.group(recorder.trials, new.incumbent)),
                          predicted_cost=pred.get(taken, pred[max(pred)]),
                          expected_reduction=float(found.direction.expected_reduction(1.0)), alpha=taken,
                          trials=recorder.used, bias_norm=float(bias.norm()), mu=new.mu, improved=improved,
                          replanned=False)
        result = "converged" if self.stop.stalled(new.stalled) else None
        result = "line_search_failed" if result is None and safeguard.gave_up(new.search.failures) else result
        return new._replace(iteration=iteration, history=state.history + (row,), trials=recorder.used, result=result)

    @staticmethod
    def _accept(recorder: TrialRecorder, ev: AbstractEvaluation, rule, cost: float, group: list, groups: list,
                compared: list, replay: Replay) -> tuple[list, bool, bool]:
        """``(accepted, retry, improved)`` after a line search flew ``groups`` (``compared``: each one's costs against
        the incumbent's, ``ev.compared``): the best candidate the rule accepts (``[]``: none), after the evaluation's
        regroup (``retry``: the incumbent gained trials instead)."""
        ok = [g for g, c in zip(groups, compared) if rule.accepts(*c)]
        accepted = min(ok, key=group_cost) if ok else []
        first = len(accepted)
        accepted, retry = ev.regroup(recorder, cost, group, accepted)
        again = ev.compared(accepted, group, recorder, replay) if len(accepted) > first else None
        if again is not None and ev.keys(recorder) is None and not again[2] and not rule.accepts(*again):
            # on all its flights the replay no longer reproduces the incumbent's costs: the pairs it was accepted on
            # are void, and as independent samples it is not better. Not kept: a failed search on few trials (the
            # incumbent grows). On common keys the further flights have no pairs yet.
            accepted, retry = ev.regroup(recorder, cost, group, [])
        return accepted, retry, any(rule.improves(*c) for c in compared)

    def _flown_around(self, recorder: TrialRecorder, incumbent: Trial, count: int) -> list:
        """The policies flown since ``incumbent``, each on at least ``count`` trials (as many as the incumbent's
        evaluation): they are not flown again. One flown on fewer trials (before the evaluation grew) is flown
        again, on more."""
        later = recorder.trials[incumbent.index + 1:]
        if count <= 1:
            return [t.policy for t in later]
        ev, _ = self._parts(recorder)
        return [t.policy for t in later if len(ev.group(recorder.trials, t.index)) >= count]

    def _update(self, recorder: TrialRecorder, state: LearnState, cost: float, accepted: list, flown: list,
                sequential: bool, ev: AbstractEvaluation) -> LearnState:
        """Acceptance and the safeguards after a line search (``accepted``: the trials of the accepted
        candidate, or ``[]``)."""
        if accepted:
            for t in accepted:
                recorder.mark_accepted(t)
            best = group_cost(accepted)
            full = ev.full(accepted)  # a small gain on fewer trials than the most says little yet
            stalled = state.stalled + 1 if cost - best < self.stop.threshold(best) and full else 0
            steps = self.search.safeguard.resumed(self.search.alphas, accepted[0].alpha, flown, sequential)
            return state._replace(incumbent=accepted[0].index, mu=self.descent.accepted(state.mu),
                                  search=SearchState(steps=steps, failures=0), stalled=stalled)
        search = SearchState(steps=self.search.safeguard.shrunk(state.search.steps),
                             failures=state.search.failures + 1)
        return state._replace(search=search, mu=self.descent.failed(state.mu))

    def terminate(self, state: LearnState) -> bool:
        """Whether the run has stopped (``LearnState.result`` is set)."""
        return state.result is not None

    def postprocess(self, problem: ControlProblem, recorder: TrialRecorder, state: LearnState) -> LearningResult:
        """The [`LearningResult`][jaxrl_approx.learning.LearningResult] of a stopped (or interrupted) run."""
        best = recorder.trials[state.incumbent]
        ev = self._parts(recorder)[0]
        learnable = ev.learnable(problem)
        model, _ = self.model.identified(problem, ev.data(recorder.trials), learnable)
        return LearningResult(policy=best.policy, cost=best.cost, trajectory=best.trajectory, trials=recorder.trials,
                              history=list(state.history), result=status(state.result or "budget"),
                              model_solution=state.plan, budget=recorder.budget, model=model,
                              learned=self.model.learned(problem, model, learnable))

    # -- the hooks -----------------------------------------------------------
    def _replan(self, problem, recorder, state: LearnState, group: list, model, values, corrected, traj,
                events=None) -> tuple:
        """The re-plan in the identified model, flown once (one evaluation; [`Replan`][jaxrl_approx.learning.Replan]);
        ``(state, accepted)``. ``corrected`` is ``model`` with the bias of the incumbent's flight ``traj`` (its
        screen)."""
        replan, incumbent, (ev, rule) = self.hooks.replan, group[0], self._parts(recorder)
        failed = state.hooks.replan.failed + 1
        state = state._replace(hooks=state.hooks._replace(replan=ReplanState.at(values, failed)))

        def solve(us0):
            sol = ddp.solve(model, problem.running_cost, problem.terminal_cost, problem.x0, us0, replan.solver,
                            lower=problem.lower, upper=problem.upper, throw=False)
            return sol if all(bool(np.all(np.isfinite(a))) for a in (sol.us, sol.xs, sol.K, sol.cost)) else None

        sol = solve(jnp.asarray(incumbent.us))
        if replan.restart:
            # the optimum near the incumbent may be a poor one of the fitted model's: solve it from us0 too and
            # keep that plan if the fitted model rates it cheaper by more than the stop rule's threshold
            other = solve(problem.us0)
            if other is not None and (sol is None or float(other.cost) < float(sol.cost)
                                      - self.stop.threshold(float(sol.cost))):
                sol = other
        if sol is None:
            return state, False
        flown = self._flown_around(recorder, incumbent, len(group))
        _, policies = self.search.safeguard.unflown([1.0], [sol.policy], flown)
        if not policies:
            return state, False
        if replan.closed_loop is not None and recorder.system.flies_controllers and replan.closed_loop.wanted(sol.K):
            policies = [replan.closed_loop.controller(problem, model, sol.us)]
        tested = events is not None and incumbent.event in {e for e, _ in events.tests}
        if replan.screen and (incumbent.done_at is None or tested):  # free: the incumbent's bias
            if events is None:
                now = float(_objective(problem.running_cost, problem.terminal_cost, traj.xs, traj.us))
            else:  # the incumbent's flight replayed in the corrected model: it stops where its test holds
                now = float(_policy_cost(corrected, problem.running_cost, problem.terminal_cost, problem.x0,
                                         Policy.open_loop(traj.us, traj.xs), problem.lower, problem.upper, events))
            predicted = float(_policy_cost(corrected, problem.running_cost, problem.terminal_cost, problem.x0,
                                           sol.policy, problem.lower, problem.upper, events))
            if not predicted < now:
                return state, False
        iteration = state.iteration + 1
        (flight,) = ev.fly(recorder, policies, [float("nan")], iteration, "replan", len(group))
        if not rule.improves(*ev.compared(flight, group, recorder, self._replay(problem, model, recorder))):
            return state, False  # a re-plan replaces the incumbent only if it is better
        for t in flight:
            recorder.mark_accepted(t)
        # a re-plan that gains less than the stop rule's threshold was not worth its trial: the next one backs
        # off as after a failure (the stop rule itself counts the bias-corrected steps only)
        now = group_cost(flight)
        small = group_cost(group) - now < self.stop.threshold(now)
        row = history_row(iteration, now, predicted_cost=float(sol.cost), trials=recorder.used,
                          bias_norm=float(corrected.bias.norm()), mu=state.mu, improved=True, replanned=True)
        hooks = state.hooks._replace(replan=ReplanState.at(values, failed if small else 0))
        return state._replace(iteration=iteration, incumbent=flight[0].index,
                              search=SearchState(steps=self.search.alphas, failures=0), hooks=hooks,
                              history=state.history + (row,), trials=recorder.used), True

    def _before_step(self, problem, recorder: TrialRecorder, state: LearnState, group: list, model, values,
                     zero_order, traj, replay: Replay, reserve: int) -> tuple:
        """The candidates flown before the bias-corrected step, each while due: the re-plan of the identified model,
        then the sample average of the incumbent's flights. ``(state, done)``: done when one was kept, or when no
        trials are left for the line search (the probe's kept back, ``reserve``)."""
        replan, count, ev = self.hooks.replan, len(group), self._parts(recorder)[0]
        tries = (lambda s: replan is not None and replan.due(values, s.hooks.replan.fitted_at, s.hooks.replan.failed),
                 lambda s: self._replan(problem, recorder, s, group, model, values, zero_order, traj, replay.events)), (
                lambda s: self._averaged_due(recorder, ev, group),
                lambda s: self._sample_average(problem, recorder, s, group, model, zero_order, traj, replay))
        for due, fly in tries:
            if not due(state):
                continue
            state, accepted = fly(state)
            if accepted:
                return state, True
            if recorder.remaining < count + reserve:
                return (state if recorder.remaining >= count else state._replace(result="budget")), True
        return state, False

    @staticmethod
    def _averaged_due(recorder: TrialRecorder, ev: AbstractEvaluation, group: list) -> bool:
        """Whether the evaluation has a sample-average candidate for the incumbent's ``group`` not flown yet: once
        per incumbent and size of its evaluation (read from the trials, so a resumed run decides the same)."""
        averaged, count = ev.averaged_candidate(), len(group)
        if averaged is None or count < averaged.min_flights:
            return False
        own = {t.index for t in group}  # an incumbent that was itself one, grown
        return not any(t.label == "sample_average" and t.index not in own
                       and len(ev.group(recorder.trials, t.index)) >= count
                       for t in recorder.trials[group[0].index + 1:])

    def _sample_average(self, problem, recorder, state: LearnState, group: list, model, corrected, traj,
                        replay: Replay) -> tuple:
        """The candidate planned for the incumbent's flights ([`SampleAverage`][jaxrl_approx.learning.SampleAverage]),
        flown as one evaluation; ``(state, accepted)``. ``corrected`` is ``model`` with the bias of their mean
        flight ``traj``."""
        (ev, rule), count = self._parts(recorder), len(group)
        averaged = ev.averaged_candidate()
        own = {t.index for t in group}
        others = [t for t in reversed(recorder.trials) if t.index not in own and finite(t)]
        flights = list(group) + others[:max(0, averaged.count(count + len(others)) - count)]
        starts = np.stack([np.asarray(t.xs)[0] for t in flights])
        policy, predicted = averaged.candidate(problem, model, corrected, traj, replay.biases(flights), starts)
        if policy is None:
            return state, False
        _, policies = self.search.safeguard.unflown([1.0], [policy], self._flown_around(recorder, group[0], count))
        if not policies:
            return state, False
        iteration = state.iteration + 1
        (flight,) = ev.fly(recorder, policies, [float("nan")], iteration, "sample_average", count)
        if not rule.improves(*ev.compared(flight, group, recorder, replay)):
            return state, False
        for t in flight:
            recorder.mark_accepted(t)
        row = history_row(iteration, group_cost(flight), predicted_cost=predicted, trials=recorder.used,
                          bias_norm=float(corrected.bias.norm()), mu=state.mu, improved=True, replanned=False)
        return state._replace(iteration=iteration, incumbent=flight[0].index,
                              search=SearchState(steps=self.search.alphas, failures=0),
                              history=state.history + (row,), trials=recorder.used), True

    def _probe_due(self, recorder: TrialRecorder, state: LearnState) -> bool:
        probe = self.hooks.probe
        if probe is None or state.hooks.probe.probed:
            return False
        group = self._parts(recorder)[0].group(recorder.trials, state.incumbent)
        return recorder.remaining >= len(group) and probe.due(recorder, group[0])

    def _probe(self, problem, recorder: TrialRecorder, state: LearnState, result: str | None) -> LearnState:
        """The [`EventProbe`][jaxrl_approx.learning.EventProbe]'s evaluation; it becomes the incumbent if better, and
        the run goes on (else it ends with ``result``, the status it was stopping with, or ``None`` to go on to the
        budget)."""
        ev, rule = self._parts(recorder)
        state = state._replace(hooks=state.hooks._replace(probe=ProbeState(probed=True)), result=result)
        group = ev.group(recorder.trials, state.incumbent)
        incumbent = group[0]
        policy = self.hooks.probe.policy(problem, incumbent)
        flown = self._flown_around(recorder, incumbent, len(group)) + [incumbent.policy]
        _, policies = self.search.safeguard.unflown([1.0], [] if policy is None else [policy], flown)
        if not policies:
            return state
        iteration = state.iteration + 1
        (flight,) = ev.fly(recorder, policies, [float("nan")], iteration, "probe", len(group))
        better = rule.improves(*ev.compared(flight, group, recorder, self._replay(problem, problem.dynamics,
                                                                                   recorder)))
        row = history_row(iteration, group_cost(flight if better else group), trials=recorder.used,
                          bias_norm=state.history[-1].bias_norm if state.history else 0.0,  # no new correction
                          mu=state.mu, improved=better, replanned=False)
        state = state._replace(iteration=iteration, history=state.history + (row,), trials=recorder.used)
        if not better:
            return state
        for t in flight:
            recorder.mark_accepted(t)
        return state._replace(incumbent=flight[0].index, search=SearchState(steps=self.search.alphas, failures=0),
                              stalled=0, result=None)

    # -- convenience -------------------------------------------------------
    @classmethod
    def from_options(cls, **options) -> BiasCorrectedDDP:
        """The solver for the flat option names (``FLAT_OPTIONS``; one place maps them onto the parts)."""
        unknown = sorted(set(options) - set(FLAT_OPTIONS))
        if unknown:
            raise TypeError(f"unknown learning option(s) {', '.join(unknown)}; known: {', '.join(FLAT_OPTIONS)}.")
        o = {**FLAT_OPTIONS, **options}
        method = ddp.options(**{"method": o["method"], "max_iter": 200, **(o["solve_options"] or {})})
        check_real(o["min_ratio"], "min_ratio")
        screen = ModelScreen(min_ratio=o["min_ratio"]) if o["screen_in_model"] else None
        regularisation = dataclasses.replace(default_regularisation(), mu0=o["mu0"], factor=o["mu_factor"],
                                             mu_max=o["mu_max"])
        return cls(
            plan=Plan(solver=method, allow_unconverged=bool(o["allow_unconverged_plan"])),
            descent=Descent(method=method, regularisation=regularisation, screen=screen),
            search=LineSearch(alphas=o["alphas"], flying=search_from_name(o["line_search"]),
                              safeguard=Safeguard(shrink=o["shrink"], max_failures=o["max_failures"])),
            acceptance=Improvement(only_improvements=bool(o["accept_only_improvements"])),
            stop=RelativeImprovement(min_improvement=o["min_improvement"], patience=o["patience"]),
        )


def _on(part):
    return None if part is None or not part.enabled else part


def _safeguard(p: dict, value: Safeguard) -> dict:
    if value.accept_only_improvements:
        return dict(search=_replace(p["search"], safeguard=value))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        value = _replace(value, accept_only_improvements=True)
    return dict(search=_replace(p["search"], safeguard=value), acceptance=Improvement(only_improvements=False))


#: How each of ``LEGACY_KEYWORDS`` changes the parts: ``(parts, value) -> {part: new part}``.
_LEGACY = {
    "alphas": lambda p, v: dict(search=_replace(p["search"], alphas=v)),
    "search": lambda p, v: dict(search=_replace(p["search"], flying=v)),
    "screen": lambda p, v: dict(descent=_replace(p["descent"], screen=_on(v))),
    "safeguard": _safeguard,
    "regularisation": lambda p, v: dict(descent=_replace(p["descent"], regularisation=v)),
    "parameter_fit": lambda p, v: dict(model=_replace(p["model"], fit=v)),
    "first_order": lambda p, v: dict(model=_replace(p["model"], first_order=v)),
    "continuation_limit": lambda p, v: dict(model=_replace(p["model"], continuation_limit=v)),
    "replan": lambda p, v: dict(hooks=_replace(p["hooks"], replan=_on(v))),
    "probe": lambda p, v: dict(hooks=_replace(p["hooks"], probe=_on(v))),
    "plan_fallbacks": lambda p, v: dict(plan=_replace(p["plan"], fallbacks=v)),
    "allow_unconverged_plan": lambda p, v: dict(plan=_replace(p["plan"], allow_unconverged=bool(v))),
    "pi0_feedback": lambda p, v: dict(plan=_replace(p["plan"], pi0_feedback=v)),
    "crash_feedback": lambda p, v: dict(plan=_replace(p["plan"], crash_feedback=v)),
    "noise": lambda p, v: {} if v is None else dict(evaluation=v.evaluation(), acceptance=v.rule()),
}


def _parts_of(parts: dict, legacy: dict) -> dict:
    """The eight parts: those given, the defaults for the rest, changed by the old keywords ``legacy`` (each with
    a DeprecationWarning naming its replacement)."""
    unknown = sorted(set(legacy) - set(LEGACY_KEYWORDS))
    if unknown:
        raise TypeError(f"BiasCorrectedDDP got unknown keyword(s) {', '.join(unknown)}; its parts are plan, "
                        "model, descent, search, evaluation, acceptance, stop and hooks.")
    method, plan, search = None, parts["plan"], parts["search"]
    if plan is not None and not isinstance(plan, Plan):
        if not isinstance(plan, ddp.AbstractDDPSolver):
            raise TypeError(f"plan must be a Plan(...) (or a ddp.DDP or ddp.ILQR solver), got {plan!r}.")
        _deprecated("plan", "plan=Plan(solver=...) and descent=Descent(method=...)")
        method, parts["plan"] = plan, Plan(solver=plan)
    if search is not None and not isinstance(search, LineSearch):
        if not isinstance(search, AbstractRealSearch):
            raise TypeError(f"search must be a LineSearch(...), got {search!r}.")
        legacy, parts["search"] = {"search": search, **legacy}, None
    plan = Plan() if parts["plan"] is None else parts["plan"]
    defaults = dict(plan=lambda: plan, model=Model, descent=lambda: Descent(method=plan.solver), search=LineSearch,
                    evaluation=NoiseCheck, acceptance=Improvement, stop=RelativeImprovement, hooks=Hooks)
    parts = {k: defaults[k]() if v is None else v for k, v in parts.items()}
    if method is not None:
        parts["descent"] = _replace(parts["descent"], method=method)
    for name, value in legacy.items():
        _deprecated(name, LEGACY_KEYWORDS[name])
        parts.update(_LEGACY[name](parts, value))
    return parts


def _deprecated(name: str, replacement: str) -> None:
    warnings.warn(f"BiasCorrectedDDP({name}=...) is deprecated; use {replacement} (see docs/jobs.md).",
                  DeprecationWarning,
                  stacklevel=caller_level())


#: The flat option names ([`BiasCorrectedDDP.from_options`][jaxrl_approx.learning.BiasCorrectedDDP.from_options]) and
#: their defaults.
FLAT_OPTIONS = dict(method="ddp", alphas=(1.0, 0.5, 0.25), line_search="auto", min_improvement=1e-4, patience=2,
                    accept_only_improvements=True, screen_in_model=True, shrink=0.5, max_failures=3, mu0=0.0,
                    mu_factor=4.0, mu_max=1e8, min_ratio=0.1, solve_options=None,
                    allow_unconverged_plan=True)
