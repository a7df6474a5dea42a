r"""Learning with an inaccurate model as an iterative solver (Abbeel, Quigley & Ng 2006; thesis §4.2).

1. ``f_hat^(0) = f_hat``.
2. Solve DDP in ``f_hat^(0)``: the policy ``pi_0`` (:func:`jaxrl_approx.ddp.solve`).
3. Run ``pi_i`` on the real system; record ``(s[t], a[t])`` (one real trial).
4. Bias ``b[t] = s[t+1] - f_hat(s[t], a[t], t)``; corrected model
   ``f_hat^(i+1) = f_hat + b`` (:class:`~jaxrl_approx.TimeVaryingBias`). A
   trial that ended early is continued in the model from its last state
   (:func:`~jaxrl_approx.learning.nominal_trajectory`): the bias is zero where
   nothing was observed.
5. One DDP backward pass in ``f_hat^(i+1)`` around the real trajectory: the
   improvement direction ``(k, K)`` (:func:`jaxrl_approx.ddp.improvement`),
   screened in the corrected model for free (:class:`ModelScreen`); ``mu``
   rises (in the model) until the pass succeeds and some step passes. With the
   problem's event tests (``ControlProblem(events=...)``, :class:`ModelEvents`)
   a screened rollout stops where a test holds and is charged that event's
   ``event_costs`` term, as the real trial and its real cost are.
6. Line search over ``alpha`` on the real system (:class:`AbstractRealSearch`):
   the policy ``u = a[t] + alpha k[t] + K[t] (x - s[t])``, one real trial per
   ``alpha``.
7. Stop (:class:`RelativeImprovement`), or after a failed search move the steps
   below every step already flown and raise ``mu`` (:class:`Safeguard`). Before a
   run whose cost rewards an event that no trial has reached ends, one trial holds
   the incumbent at the cost's cheapest controls from halfway between its arrival
   and the horizon (:class:`EventProbe`).

:class:`BiasCorrectedDDP` holds the options as objects and runs the loop as
``init`` (steps 1-3), ``step`` (one iteration of 4-7), ``terminate`` and
``postprocess``, over a small :class:`LearnState`; :func:`~jaxrl_approx.learn`
is the driver, and a notebook can call ``init`` and ``step`` by hand. Every
real trial goes through the :class:`~jaxrl_approx.TrialRecorder`.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import ddp
from ..core import ControlProblem, Policy, Trajectory, check_real, rollout_policy, trajectory_cost
from ..core._lockstep import batchable
from ..systems import Trial, TrialRecorder
from ._bias import CorrectedDynamics, TimeVaryingBias
from ._corrections import FirstOrderCorrection, ParameterFit
from ._events import ModelEvents, check_model_events
from ._nominal import nominal_trajectory
from ._parts import (
    AbstractRealSearch,
    AutoSearch,
    EventProbe,
    ModelScreen,
    RelativeImprovement,
    Replan,
    Safeguard,
    check_alphas,
    search_from_name,
)
from ._results import RESULTS, LearningError, LearningResult, status


class LearnState(NamedTuple):
    """The learning loop's state between iterations (a pytree; saved to the run directory).

    Attributes:
        iteration: iterations finished (0 after ``init``).
        incumbent: index of the incumbent trial (the best accepted policy).
        mu: regularisation of the corrected-model backward pass.
        steps: step sizes for the next line search, largest first.
        failures: failed line searches in a row.
        stalled: accepted steps in a row that gained less than the stop rule's threshold.
        result: the status name once the run has stopped, else ``None``.
        history: one row (a dict) per iteration, as in :class:`LearningResult`.
        trials: trials recorded when this state was made.
        plan: the DDP solution in the approximate model behind ``pi_0``.
        fitted_at: the learnable leaves (flattened floats) the last re-plan was solved with, the model's
            own values before any; ``()`` when nothing is learnable.
        replans_failed: re-plans in a row that did not improve the real cost.
        probed: whether the :class:`EventProbe` has flown its trial (once per run).
    """

    iteration: int
    incumbent: int
    mu: float
    steps: tuple
    failures: int
    stalled: int
    result: str | None
    history: tuple
    trials: int
    plan: ddp.Solution
    fitted_at: tuple = ()
    replans_failed: int = 0
    probed: bool = False


#: The stops with trials left at which the :class:`EventProbe` flies its trial first.
PROBED_STOPS = ("converged", "line_search_failed", "regularisation_exhausted")


class _Found(NamedTuple):
    direction: ddp.Direction
    mu: float
    model_now: float
    predicted_of: dict
    candidates: list


@batchable
@eqx.filter_jit
def _objective(running_cost, terminal_cost, xs, us):
    return trajectory_cost(running_cost, terminal_cost, xs, us)


def _rolled_cost(dynamics, running_cost, terminal_cost, x0, policy, lower, upper, events=None):
    """``(smooth, charged)``: the cost of a policy's closed-loop rollout in ``dynamics`` (no real trial; traced
    code), and that of the rollout that stops where one of ``events``' tests holds (:class:`ModelEvents`),
    charged its penalty, as the real trial and its cost would be (the same as ``smooth`` without events)."""
    rolled = rollout_policy(dynamics, x0, policy, lower, upper)
    smooth = trajectory_cost(running_cost, terminal_cost, rolled.xs, rolled.us)
    if events is None:
        return smooth, smooth
    stopped = rollout_policy(events.dynamics(dynamics), x0, policy, lower, upper)
    return smooth, events.cost(stopped, trajectory_cost(running_cost, terminal_cost, stopped.xs, stopped.us))


@batchable
@eqx.filter_jit
def _policy_cost(dynamics, running_cost, terminal_cost, x0, policy, lower, upper, events=None):
    """The charged cost of :func:`_rolled_cost` (what the real cost of the policy is predicted to be)."""
    return _rolled_cost(dynamics, running_cost, terminal_cost, x0, policy, lower, upper, events)[1]


@batchable
@eqx.filter_jit
def _predict(corrected, running_cost, terminal_cost, x0, direction, traj, alphas, lower, upper, events=None):
    """Corrected-model costs of each step size's policy, ``(smooth (k,), charged (k,))`` (no real trials)."""

    def one(alpha):
        return _rolled_cost(corrected, running_cost, terminal_cost, x0, direction.policy(traj, alpha), lower, upper,
                            events)

    return jax.vmap(one)(alphas)


class Restart(eqx.Module):
    """A plan fallback that solves again from the problem's initial controls ``us0`` with ``solver``, not
    from where the last solve stopped.

    A solve that wandered into a poor basin crawls there whatever continues it: on the lunar lander of
    ``benchmarks/third_party.py`` (settle cost, reset seed 18) full DDP from the hover guess (initial cost
    1.3e5) raised ``mu`` to 1.8e7 at once, flipped the lander over (|theta| 5.7 rad) and was still descending
    at cost 328 after DDP 200, iLQR 500 and DDP 500; iLQR from the hover guess converges in 70 iterations at
    cost 26.2 (Gauss–Newton's ``Q_uu`` is positive definite from any start, so it descends straight from far
    away)."""

    solver: ddp.AbstractDDPSolver


#: When the model solve behind ``pi_0`` stops short of convergence, it is continued from where it stopped
#: with these in turn (Gauss–Newton first, which descends from farther away, then full DDP); when neither
#: converges, it is solved again from the initial controls with Gauss–Newton, then continued with DDP
#: (:class:`Restart`). A fallback runs only when everything before it did not converge, so a plan that
#: converged with a shorter chain is the same with this one.
PLAN_FALLBACKS = (ddp.ILQR(max_iter=500), ddp.DDP(max_iter=500), Restart(ddp.ILQR(max_iter=500)),
                  ddp.DDP(max_iter=500))


def plan_in_model(problem: ControlProblem, *args, solver: ddp.AbstractDDPSolver | None = None, lower=None,
                  upper=None, fallbacks=PLAN_FALLBACKS, **solve_options) -> ddp.Solution:
    """Steps 1-2: DDP in the problem's model, the plan behind ``pi_0``.

    ``plan_in_model(problem, solver=ddp.DDP(max_iter=200))``, or with flat
    options (``method=``, ``max_iter=``..., ``max_iter`` 200 by default), or with
    the problem spelled out: ``plan_in_model(dynamics, running_cost,
    terminal_cost, x0, us0, lower=..., upper=...)``. A solve that does not end
    with ``RESULTS.successful`` is continued with each of ``fallbacks`` in
    turn until one converges (a solver continues from where the last one
    stopped, a :class:`Restart` starts again from ``problem.us0``); the
    returned solution's ``result`` says how the last one ended.

    Raises:
        LearningError: if the solve produced non-finite controls (no trial is spent on them).
    """
    if not isinstance(problem, ControlProblem):
        problem = ControlProblem(problem, *args, lower=lower, upper=upper)
    if solver is None:
        solver = ddp.options(**{"max_iter": 200, **solve_options})
    elif solve_options:
        raise TypeError(f"give either solver= or the flat options ({', '.join(sorted(solve_options))}), not both.")
    f, l, lf = problem.dynamics, problem.running_cost, problem.terminal_cost
    sol = ddp.solve(f, l, lf, problem.x0, problem.us0, solver, lower=problem.lower, upper=problem.upper, throw=False)
    for fallback in fallbacks:
        if bool(sol.success):
            break
        restart = isinstance(fallback, Restart)
        start = sol if bool(jnp.all(jnp.isfinite(sol.us))) and not restart else problem.us0
        fallback = fallback.solver if restart else fallback
        sol = ddp.solve(f, l, lf, problem.x0, start, fallback, lower=problem.lower, upper=problem.upper, throw=False)
    if not all(bool(jnp.all(jnp.isfinite(a))) for a in (sol.us, sol.xs, sol.cost)):
        raise LearningError(f"{RESULTS[RESULTS.plan_failed]} (the DDP status: {sol.result}).")
    return sol


def plan_policy(problem: ControlProblem, plan: ddp.Solution, feedback: ddp.AbstractDDPSolver | None = None):
    """The policy that flies a converged model plan: its controls and states, with the feedback gains of one
    backward pass of ``feedback`` around it (``ddp.ILQR()``: Gauss–Newton's); ``None`` (the learning loop's
    default for ``pi_0``), or a pass that fails, keeps the plan's own gains (``plan.policy``).

    The feed-forward is the plan's either way (a pass at a converged plan steps by ``k ~ 0``, and none is
    taken). Only the gains differ: full DDP's include the model's second derivatives weighted by the
    value gradient, Gauss–Newton's are the time-varying LQR of the model linearised along the plan.

    Examples:
        >>> # pi0 = plan_policy(problem, plan_in_model(problem), ddp.ILQR())
    """
    if feedback is None:
        return plan.policy
    if not isinstance(feedback, ddp.AbstractDDPSolver):
        raise TypeError(f"feedback must be ddp.ILQR(), ddp.DDP() or None, got {feedback!r}.")
    d = ddp.improvement(problem.dynamics, problem.running_cost, problem.terminal_cost, (plan.xs, plan.us),
                        solver=feedback, lower=problem.lower, upper=problem.upper, mu=0.0)
    if not (bool(d.success) and bool(jnp.all(jnp.isfinite(d.K)))):
        return plan.policy
    return eqx.tree_at(lambda pol: pol.K, plan.policy, d.K)


def _finite(trial: Trial) -> bool:
    """A trial the loop can fit a bias to: finite cost and states."""
    return bool(np.isfinite(trial.cost) and np.all(np.isfinite(trial.xs)))


#: The most backward passes one iteration tries while raising mu (whatever the factor).
MAX_PASSES = 1024


def _regularisation():
    return ddp.Regularisation(mu0=0.0, mu_min=1e-6, mu_max=1e8, factor=4.0, accelerate=False)


class BiasCorrectedDDP(eqx.Module):
    """The learning solver: bias-corrected DDP with a line search on the real system.

    Attributes:
        plan: the DDP solver of the model plan (:class:`~jaxrl_approx.ddp.DDP`,
            full second order, the default, with ``max_iter`` 200; or
            :class:`~jaxrl_approx.ddp.ILQR`); the backward passes of the learning
            iterations use the same method. Both converge to the same plan; its
            feedback gains, ``pi_0``'s, differ. With iLQR instead (everything else
            the default) the 22-point sweep and 16-point grid still reach 1.02x the
            oracle everywhere and the unseen crafts gain one (24/24 on the default
            draw); the thesis's bias-only method falls from 10 to 5 of 22; on the
            lunar lander of ``benchmarks/third_party.py`` (reset seeds 0-59 in wind
            with the landing reward, 0-39 calm) the learned policy landed on 58 of
            60 seeds in wind against 55 with DDP, but on 36 of 40 calm ``settle``
            seeds against 39 and 28 of 40 ``pad_reward`` seeds against 32.
        alphas: the step sizes of a line search, largest first (each flown is one real trial).
        search: how they are flown (:class:`AutoSearch`, :class:`ParallelSearch`, :class:`SequentialSearch`).
        screen: the free screen in the corrected model (:class:`ModelScreen`); its rollouts stop and are
            charged at the problem's event tests (``ControlProblem(events=...)``, :class:`ModelEvents`).
        safeguard: acceptance and what follows a failed search (:class:`Safeguard`).
        stop: the stop rule (:class:`RelativeImprovement`).
        parameter_fit: refit the model's learnable leaves to every trial before each
            iteration (:class:`ParameterFit`; by default the problem's ``learnable`` leaves, nothing
            when it has none); ``None``: the crude model as given. When the fitted model gives no
            usable direction at any ``mu``, the iteration takes it in the problem's own model (on a wide
            draw of crafts a fit from one crashed flight put the inertia at 1.0, true 0.19, and the run
            stopped at pi0 with ``regularisation_exhausted``; from the crude model it ended at 0.993x the
            three-start oracle).
        replan: after a refit that moved the leaves, fly the plan of the identified model
            once (:class:`Replan`).
        first_order: correct the model's Jacobians from the trials around the incumbent
            (:class:`FirstOrderCorrection`, the default: applied to an identified model only);
            ``None``: the zero-order bias alone.
        continuation_limit: after a trial that ended early, the loop linearises
            around its flight continued in the model, unless that continuation
            costs more than this multiple of the real cost; then around the
            recorded flight itself. Default ``inf`` (always the continuation):
            over eight sweep points with a crashed incumbent, a limit of 2 helped
            at one (gravity error 5 %: 35x to 21x the oracle) and hurt at one
            (true inertia 0.5: 3.6x to 17x), so it is not on by default.
        plan_fallbacks: solvers that continue a model plan that did not converge,
            in turn, or a :class:`Restart` that solves again from the initial controls (default
            :data:`PLAN_FALLBACKS`: iLQR, then DDP, then iLQR from the initial controls, then DDP;
            500 iterations each).
        allow_unconverged_plan: fly ``pi_0`` even when the model solve did not
            converge (after the fallbacks); by
            default that is a :class:`LearningError` before any trial.
        pi0_feedback: whose feedback gains fly the converged plan as ``pi_0``
            (:func:`plan_policy`): ``None`` (default), the plan's own full second-order
            gains; ``ddp.ILQR()``, the Gauss–Newton gains of one backward pass around
            the plan (the time-varying LQR of the model linearised along it). The plan
            is the same either way; the gains decide how ``pi_0`` reacts when the real
            flight leaves it. Gauss–Newton's landed the lunar lander in wind where the
            plan's own saturated the side engine and tipped it over (learned landings,
            reset seeds 0-59 with the landing reward: 58 against 55), but the default
            scenario without learnable leaves ended at 1.0217x the oracle in 30 trials
            (plan's gains: 1.0013x), calm landings without a reward fell (60 seeds: 55
            against 58) and noise-aware learning in still air ended at 1.024x (1.001x);
            ``benchmarks/README.md`` has the whole measurement.
        crash_feedback: when ``pi_0``'s trial ends with the event ``"crash"``, fly the
            same plan once more with the gains of this backward pass around it
            (:func:`plan_policy`; default ``ddp.ILQR()``, Gauss–Newton's; a ``"pi0_gains"``
            trial of iteration 0) and keep the cheaper flight as the incumbent (both are
            fitted); ``None``: never. On the lunar lander in wind, where full DDP's gains
            saturate the side engine and tip the lander over, the second flight landed
            seeds 6, 27 and 44 (learned landings in wind with the landing reward, reset
            seeds 0-59: 58 against 55 without it). On the craft, whose crashes come from
            the model's error, it crashed too and was not kept; the sweep's learned costs
            moved in the sixth digit (the second crash is fitted too) at one trial more
            (median trials to 1.02x the oracle: 3 against 2). Not in :class:`NoiseAware`.
        probe: before a run with a rewarded event (``event_costs`` with a negative entry) ends without
            any trial reaching it, fly the incumbent once more with its controls held at the running cost's
            cheapest after it had arrived (:meth:`EventProbe.held_from`); ``None``: never. Never due on the
            craft (no rewarded event). Not in :class:`NoiseAware`.
        regularisation: the ``mu`` schedule of the corrected-model backward pass
            (a :class:`~jaxrl_approx.ddp.Regularisation`; default start 0, floor 1e-6,
            cap 1e8, factor 4, not accelerated).
        noise: on a noisy real system, :class:`~jaxrl_approx.learning.NoiseAware` (several trials per
            policy, the bias from their average, paired or statistical acceptance) runs ``init`` and
            ``step`` instead; ``None`` (default): one trial per policy, as above.

    Examples:
        >>> from jaxrl_approx.learning import BiasCorrectedDDP, SequentialSearch
        >>> solver = BiasCorrectedDDP(search=SequentialSearch(), alphas=(1.0, 0.5))
        >>> solver.alphas, type(solver.search).__name__
        ((1.0, 0.5), 'SequentialSearch')
    """

    plan: ddp.AbstractDDPSolver = eqx.field(default_factory=lambda: ddp.DDP(max_iter=200))
    alphas: tuple = eqx.field(default=(1.0, 0.5, 0.25), static=True, converter=check_alphas)
    search: AbstractRealSearch = eqx.field(default_factory=AutoSearch)
    screen: ModelScreen = eqx.field(default_factory=ModelScreen)
    safeguard: Safeguard = eqx.field(default_factory=Safeguard)
    stop: RelativeImprovement = eqx.field(default_factory=RelativeImprovement)
    regularisation: ddp.Regularisation = eqx.field(default_factory=_regularisation)
    parameter_fit: ParameterFit | None = eqx.field(default_factory=ParameterFit)
    replan: Replan = eqx.field(default_factory=Replan)
    first_order: FirstOrderCorrection | None = eqx.field(default_factory=FirstOrderCorrection)
    continuation_limit: float = float("inf")
    plan_fallbacks: tuple = eqx.field(default=PLAN_FALLBACKS, static=True)
    allow_unconverged_plan: bool = eqx.field(default=False, static=True)
    pi0_feedback: ddp.AbstractDDPSolver | None = None
    crash_feedback: ddp.AbstractDDPSolver | None = eqx.field(default_factory=ddp.ILQR)
    probe: EventProbe | None = EventProbe()
    noise: object = None  # a NoiseAware (learning/_noise.py), or None

    def __check_init__(self):
        check_real(self.continuation_limit, "continuation_limit", low=0.0, allow_inf=True)
        if not isinstance(self.plan, ddp.AbstractDDPSolver):
            raise TypeError(f"plan must be a ddp.DDP or ddp.ILQR solver, got {self.plan!r}.")
        for name in ("pi0_feedback", "crash_feedback"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, ddp.AbstractDDPSolver):
                raise TypeError(f"{name} must be ddp.ILQR(), ddp.DDP() or None, got {value!r}.")

    # -- the solver interface ------------------------------------------------
    def init(self, problem: ControlProblem, recorder: TrialRecorder) -> LearnState:
        """Steps 1-3: plan in the model and fly ``pi_0`` (one real trial; a second after a crash,
        :attr:`crash_feedback`)."""
        check_model_events(problem, recorder.system)
        if self.noise is not None:  # noise-aware learning (learning/_noise.py)
            return self.noise.init(self, problem, recorder)
        plan = plan_in_model(problem, solver=self.plan, fallbacks=self.plan_fallbacks)
        if not bool(plan.success) and not self.allow_unconverged_plan:
            raise LearningError(
                f"the model plan behind pi_0 did not converge ({ddp.RESULTS[plan.result]}), even after the "
                f"{len(self.plan_fallbacks)} plan fallbacks; no real trial was spent. Check the model, the costs and "
                f"the initial controls, or pass allow_unconverged_plan=True to fly it anyway (its status is kept "
                f"in model_solution.result).")
        (pi0,) = recorder.run([plan_policy(problem, plan, self.pi0_feedback)], iteration=0, label="pi0")
        recorder.mark_accepted(pi0)
        if pi0.event == "crash" and self.crash_feedback is not None and recorder.remaining > 0:
            # not when it would fly pi_0 again (the same gains, or a pass that fell back to the plan's own)
            _, again = self.safeguard.unflown([1.0], [plan_policy(problem, plan, self.crash_feedback)], [pi0.policy])
            if again:
                (other,) = recorder.run(again, iteration=0, label="pi0_gains")
                if other.cost < pi0.cost:
                    recorder.mark_accepted(other)
                    pi0 = other
        row = dict(iteration=0, real_cost=pi0.cost, predicted_cost=float(plan.cost), expected_reduction=float("nan"),
                   alpha=float("nan"), trials=recorder.used, bias_norm=0.0,
                   mu=float(self.regularisation.mu0), improved=True, replanned=False)
        return LearnState(iteration=0, incumbent=pi0.index, mu=float(self.regularisation.mu0), steps=self.alphas,
                          failures=0, stalled=0, result=None if _finite(pi0) else "nonfinite_trial", history=(row,),
                          trials=recorder.used, plan=plan,
                          fitted_at=self._identified(problem, None, problem.learnable)[1])

    def step(self, problem: ControlProblem, recorder: TrialRecorder, state: LearnState) -> LearnState:
        """One iteration: bias, direction (screened in the model), real line search, safeguards.

        The returned state counts every trial recorded so far (:attr:`LearnState.trials`), whichever way the
        iteration ended: a resume restores exactly that many (a re-plan flown and rejected with no budget left
        for the line search is one of them)."""
        if self.noise is not None:  # noise-aware learning (learning/_noise.py)
            new = self.noise.step(self, problem, recorder, state)
        else:
            new = self._step(problem, recorder, state)
        return new._replace(trials=recorder.used)

    def _step(self, problem: ControlProblem, recorder: TrialRecorder, state: LearnState) -> LearnState:
        if recorder.remaining <= 0:
            return state._replace(result="budget")
        incumbent = recorder.trials[state.incumbent]
        if not _finite(incumbent):
            return state._replace(result="nonfinite_trial")
        reserve = int(self._probe_due(recorder, state))  # the event probe keeps the last trial
        if reserve and recorder.remaining == 1:
            return self._probe(problem, recorder, state, result=None)
        new = self._iterate(problem, recorder, state, incumbent, reserve)
        if self._probe_due(recorder, new) and (new.result in PROBED_STOPS or recorder.remaining == 1):
            return self._probe(problem, recorder, new, result=new.result)  # about to stop without the event
        return new

    def _iterate(self, problem: ControlProblem, recorder: TrialRecorder, state: LearnState, incumbent: Trial,
                 reserve: int = 0) -> LearnState:
        """Steps 4-7 once: re-plan or bias-corrected direction, line search, safeguards, stop rule; the line
        search leaves ``reserve`` trials of the budget unflown."""
        model, values = self._identified(problem, recorder.trials, problem.learnable)
        traj = self.nominal(problem, model, incumbent)
        bias = TimeVaryingBias.from_trajectory(model, traj)
        zero_order = CorrectedDynamics(model, bias)
        events = ModelEvents.of(problem, recorder.event_costs)
        if self.replan.due(values, state.fitted_at, state.replans_failed):
            state, accepted = self._replan(problem, recorder, state, incumbent, model, values, zero_order, traj,
                                           events)
            if accepted:
                return state
            if recorder.remaining <= reserve:  # none left for the line search (the probe's, when reserved)
                return state if recorder.remaining > 0 else state._replace(result="budget")
        threshold = self.stop.threshold(incumbent.cost)
        found, traj, bias = self.find(problem, recorder.trials, incumbent,
                                      lambda m: self.nominal(problem, m, incumbent), values, traj, zero_order,
                                      state.mu, state.steps, threshold, events=events)
        if found is None:
            return state._replace(result="regularisation_exhausted")
        if float(found.direction.expected_reduction(1.0)) <= threshold:
            return state._replace(result="converged")  # the corrected model predicts less than epsilon to gain
        iteration = state.iteration + 1
        flown = [t.policy for t in recorder.trials[incumbent.index + 1:]]
        candidates, policies = self.safeguard.unflown(
            found.candidates, [found.direction.policy(traj, a) for a in found.candidates], flown)
        candidates, policies = candidates[: recorder.remaining - reserve], policies[: recorder.remaining - reserve]
        trials: list[Trial] = []
        if candidates:
            trials = self.search.fly(recorder, policies, candidates, incumbent.cost, iteration)
        new = self._update(recorder, state._replace(mu=found.mu), incumbent, trials)
        taken = recorder.trials[new.incumbent].alpha if new.failures == 0 else float("nan")
        pred = found.predicted_of
        row = dict(iteration=iteration, real_cost=recorder.trials[new.incumbent].cost,
                   predicted_cost=pred.get(taken, pred[max(pred)]),
                   expected_reduction=float(found.direction.expected_reduction(1.0)), alpha=taken,
                   trials=recorder.used, bias_norm=float(bias.norm()), mu=new.mu,
                   improved=bool(trials and min(t.cost for t in trials) < incumbent.cost), replanned=False)
        result = "converged" if self.stop.stalled(new.stalled) else None
        result = "line_search_failed" if result is None and self.safeguard.gave_up(new.failures) else result
        return new._replace(iteration=iteration, history=state.history + (row,), trials=recorder.used, result=result)

    def terminate(self, state: LearnState) -> bool:
        """Whether the run has stopped (:attr:`LearnState.result` is set)."""
        return state.result is not None

    def postprocess(self, problem: ControlProblem, recorder: TrialRecorder, state: LearnState) -> LearningResult:
        """The :class:`LearningResult` of a stopped (or interrupted) run."""
        best = recorder.trials[state.incumbent]
        # under noise only the ParameterFit's own leaves are identified (NoiseAware), else the problem's
        learnable = None if self.noise is not None else problem.learnable
        model, _ = self._identified(problem, recorder.trials, learnable)
        learned = {} if self.parameter_fit is None else self.parameter_fit.learned(problem.dynamics, model, learnable)
        return LearningResult(policy=best.policy, cost=best.cost, trajectory=best.trajectory, trials=recorder.trials,
                              history=list(state.history), result=status(state.result or "budget"),
                              model_solution=state.plan, budget=recorder.budget, model=model, learned=learned)

    # -- the parts -----------------------------------------------------------
    def _identified(self, problem: ControlProblem, trials, learnable) -> tuple:
        """``(model, values)``: the problem's model with the leaves ``learnable`` picks (the fit's own ``where``
        first) fitted to ``trials`` (not fitted when ``trials`` is ``None``), and those leaves as a tuple of
        floats; ``(problem.dynamics, ())`` when nothing is to be fitted."""
        fit = self.parameter_fit
        if fit is None or fit.picker(learnable) is None:
            return problem.dynamics, ()
        model = problem.dynamics if trials is None else fit.fit(problem.dynamics, trials, learnable=learnable)
        leaves = fit.values(model, learnable=learnable)
        return model, tuple(float(v) for leaf in leaves for v in np.ravel(np.asarray(leaf)))

    def _replan(self, problem, recorder, state: LearnState, incumbent: Trial, model, values, corrected,
                traj, events=None) -> tuple:
        """The re-plan in the identified model, flown once (:class:`Replan`); ``(state, accepted)``.
        ``corrected`` is ``model`` with the bias of the incumbent's flight ``traj`` (its screen); with the
        model's ``events`` (:class:`ModelEvents`) both costs of the screen stop and are charged where a test
        holds, and an incumbent that ended with a tested event is screened too (its replay in ``corrected``
        ends where the real trial did)."""
        state = state._replace(fitted_at=values, replans_failed=state.replans_failed + 1)
        def solve(us0):
            sol = ddp.solve(model, problem.running_cost, problem.terminal_cost, problem.x0, us0, self.replan.solver,
                            lower=problem.lower, upper=problem.upper, throw=False)
            return sol if all(bool(jnp.all(jnp.isfinite(a))) for a in (sol.us, sol.xs, sol.K, sol.cost)) else None

        sol = solve(jnp.asarray(incumbent.us))
        if self.replan.restart:
            # the optimum near the incumbent may be a poor one of the fitted model's: solve it from us0,
            # where pi_0's plan started (with the re-plan's solver), and keep that plan if the fitted model
            # rates it cheaper by more than the stop rule's threshold (model-side work; one plan is flown)
            other = solve(problem.us0)
            if other is not None and (sol is None or float(other.cost) < float(sol.cost)
                                      - self.stop.threshold(float(sol.cost))):
                sol = other
        if sol is None:
            return state, False
        flown = [t.policy for t in recorder.trials[incumbent.index + 1:]]
        _, policies = self.safeguard.unflown([1.0], [sol.policy], flown)
        if not policies:
            return state, False
        tested = events is not None and incumbent.event in {e for e, _ in events.tests}
        if self.replan.screen and (incumbent.done_at is None or tested):  # free: the incumbent's bias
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
        (trial,) = recorder.run(policies, iteration=iteration, label="replan")
        if not trial.cost < incumbent.cost:  # a re-plan replaces the incumbent only if it is better
            return state, False
        recorder.mark_accepted(trial)
        # a re-plan that gains less than the stop rule's threshold was not worth its trial: the next one backs
        # off as after a failure (the stop rule itself counts the bias-corrected steps only)
        small = incumbent.cost - trial.cost < self.stop.threshold(trial.cost)
        row = dict(iteration=iteration, real_cost=trial.cost, predicted_cost=float(sol.cost),
                   expected_reduction=float("nan"), alpha=float("nan"), trials=recorder.used,
                   bias_norm=float(corrected.bias.norm()), mu=state.mu, improved=True, replanned=True)
        return state._replace(iteration=iteration, incumbent=trial.index, steps=self.alphas, failures=0,
                              replans_failed=state.replans_failed if small else 0,
                              history=state.history + (row,), trials=recorder.used), True

    def _probe_due(self, recorder: TrialRecorder, state: LearnState) -> bool:
        return self.probe is not None and not state.probed and self.probe.due(recorder,
                                                                              recorder.trials[state.incumbent])

    def _probe(self, problem, recorder: TrialRecorder, state: LearnState, result: str | None) -> LearnState:
        """The :class:`EventProbe`'s trial; it becomes the incumbent if cheaper, and the run goes on (else it ends
        with ``result``, the status it was stopping with, or ``None`` to go on to the budget)."""
        state = state._replace(probed=True, result=result)
        incumbent = recorder.trials[state.incumbent]
        policy = self.probe.policy(problem, incumbent)
        flown = [t.policy for t in recorder.trials[incumbent.index + 1:]] + [incumbent.policy]
        _, policies = self.safeguard.unflown([1.0], [] if policy is None else [policy], flown)
        if not policies:
            return state
        iteration = state.iteration + 1
        (trial,) = recorder.run(policies, iteration=iteration, label="probe")
        better = trial.cost < incumbent.cost
        row = dict(iteration=iteration, real_cost=min(trial.cost, incumbent.cost), predicted_cost=float("nan"),
                   expected_reduction=float("nan"), alpha=float("nan"), trials=recorder.used,
                   bias_norm=state.history[-1]["bias_norm"] if state.history else 0.0,  # no new correction
                   mu=state.mu, improved=bool(better), replanned=False)
        state = state._replace(iteration=iteration, history=state.history + (row,), trials=recorder.used)
        if not better:
            return state
        recorder.mark_accepted(trial)
        return state._replace(incumbent=trial.index, steps=self.alphas, failures=0, stalled=0, result=None)

    def _update(self, recorder: TrialRecorder, state: LearnState, incumbent: Trial, trials: list) -> LearnState:
        """Acceptance and the safeguards after a line search."""
        best = min(trials, key=lambda tr: tr.cost) if trials else None
        reg = self.regularisation
        if self.safeguard.accepts(best, incumbent):
            recorder.mark_accepted(best)
            gain = incumbent.cost - best.cost
            stalled = state.stalled + 1 if gain < self.stop.threshold(best.cost) else 0
            steps = self.safeguard.resumed(self.alphas, best.alpha, [t.alpha for t in trials],
                                           self.search.sequential(recorder.system))
            return state._replace(incumbent=best.index, mu=reg.decrease(state.mu, 1.0)[0], steps=steps,
                                  failures=0, stalled=stalled)
        return state._replace(steps=self.safeguard.shrunk(state.steps), mu=reg.increase(state.mu, 1.0)[0],
                              failures=state.failures + 1)

    def nominal(self, problem: ControlProblem, model, incumbent: Trial):
        """What the iteration linearises around: the incumbent's flight, continued in the model after it
        ended early, unless that continuation costs (in the model) more than ``continuation_limit`` times
        the real flight: a continuation through the deck would then dominate the objective and the step
        would optimise a flight that never happened, so the recorded (frozen) flight is used instead."""
        traj = nominal_trajectory(model, incumbent, problem.x0, problem.lower, problem.upper)
        if incumbent.done_at is None or not np.isfinite(incumbent.cost):
            return traj
        model_cost = float(_objective(problem.running_cost, problem.terminal_cost, traj.xs, traj.us))
        if model_cost <= self.continuation_limit * abs(incumbent.cost):
            return traj
        return Trajectory(xs=jnp.asarray(incumbent.xs), us=jnp.asarray(incumbent.us))

    def find(self, problem: ControlProblem, trials, incumbent: Trial, linearise, values: tuple, traj,
             zero_order: CorrectedDynamics, mu, steps, converged_below, first_order: bool = True,
             events: ModelEvents | None = None) -> tuple:
        """Step 5 with its fallbacks: ``(found, traj, bias)``; ``found`` is ``None`` when no model gives a direction.

        ``zero_order`` is the (identified) model with the zero-order bias of ``traj``, the trajectory the
        iteration linearises around; ``linearise(model)`` makes that trajectory for another model. Tried
        in turn: the first-order correction of ``zero_order`` (when ``first_order`` and the model was
        identified, ``values`` not empty, or with ``self.first_order.always``); ``zero_order`` itself;
        and, when the identified model gives no usable direction at any ``mu``, the problem's own model
        with its own bias (the returned ``traj`` and ``bias`` are then those). The main loop and
        :class:`~jaxrl_approx.learning.NoiseAware` both search here. ``events`` (:class:`ModelEvents`, the
        problem's event tests priced by the event costs) stop and charge the screen's rollouts."""
        found = None
        if first_order and self.first_order is not None and (self.first_order.always or values):
            first = self.first_order.correct(zero_order, traj, trials, incumbent)
            found = self._direction(problem, first, traj, mu, steps, converged_below, events)
        if found is None:  # no first-order correction, or none that gives a usable direction: the bias alone
            found = self._direction(problem, zero_order, traj, mu, steps, converged_below, events)
        if found is not None or not values:
            return found, traj, zero_order.bias
        traj = linearise(problem.dynamics)  # the identified model gives none either: the problem's own model
        bias = TimeVaryingBias.from_trajectory(problem.dynamics, traj)
        found = self._direction(problem, CorrectedDynamics(problem.dynamics, bias), traj, mu, steps, converged_below,
                                events)
        return found, traj, bias

    def _direction(self, problem, corrected, traj, mu, steps, converged_below, events=None) -> _Found | None:
        """Step 5: the backward pass in the corrected model, screened there (no real trials).

        ``mu`` rises until the backward pass succeeds and some step passes the
        screen, unless the expected reduction of a full step is already below
        ``converged_below`` (a stationary point). ``None`` when ``mu`` passes
        ``mu_max`` first.
        """
        grid = self.screen.grid(steps)
        alphas = jnp.asarray((0.0,) + grid, traj.us.dtype)
        reg = self.regularisation
        for _ in range(MAX_PASSES):
            if mu > reg.mu_max:
                break
            direction = ddp.improvement(corrected, problem.running_cost, problem.terminal_cost, traj,
                                        solver=self.plan, lower=problem.lower, upper=problem.upper, mu=mu)
            if bool(direction.success):
                smooth, charged = (np.asarray(a) for a in _predict(
                    corrected, problem.running_cost, problem.terminal_cost, problem.x0, direction, traj, alphas,
                    problem.lower, problem.upper, events))
                model_now, predicted = float(charged[0]), charged[1:]
                predicted_of = dict(zip(grid, predicted.tolist()))
                if not self.screen.enabled:
                    return _Found(direction, mu, model_now, predicted_of, list(steps))
                expected = np.asarray(direction.expected_reduction(alphas[1:]))
                passing = self.screen.passing(grid, float(smooth[0]), smooth[1:], expected, len(steps),
                                              charged=(model_now, predicted))
                if passing or not float(direction.expected_reduction(1.0)) > converged_below:
                    return _Found(direction, mu, model_now, predicted_of, passing)
            mu = reg.increase(mu, 1.0)[0]
        return None

    # -- convenience -------------------------------------------------------
    @classmethod
    def from_options(cls, **options) -> "BiasCorrectedDDP":
        """The solver for the flat keyword options of :func:`~jaxrl_approx.learn` (one place maps them)."""
        unknown = sorted(set(options) - set(FLAT_OPTIONS))
        if unknown:
            raise TypeError(f"unknown learning option(s) {', '.join(unknown)}; known: {', '.join(FLAT_OPTIONS)}.")
        o = {**FLAT_OPTIONS, **options}
        return cls(
            plan=ddp.options(**{"method": o["method"], "max_iter": 200, **(o["solve_options"] or {})}),
            alphas=o["alphas"], search=search_from_name(o["line_search"]),
            screen=ModelScreen(min_ratio=o["min_ratio"], enabled=bool(o["screen_in_model"])),
            safeguard=Safeguard(accept_only_improvements=bool(o["accept_only_improvements"]), shrink=o["shrink"],
                                max_failures=o["max_failures"]),
            stop=RelativeImprovement(min_improvement=o["min_improvement"], patience=o["patience"]),
            regularisation=dataclasses.replace(_regularisation(), mu0=o["mu0"], factor=o["mu_factor"],
                                               mu_max=o["mu_max"]),
            allow_unconverged_plan=bool(o["allow_unconverged_plan"]),
        )


#: The flat keyword options of :func:`~jaxrl_approx.learn` and their defaults.
FLAT_OPTIONS = dict(method="ddp", alphas=(1.0, 0.5, 0.25), line_search="auto", min_improvement=1e-4, patience=2,
                    accept_only_improvements=True, screen_in_model=True, shrink=0.5, max_failures=3, mu0=0.0,
                    mu_factor=4.0, mu_max=1e8, min_ratio=0.1, solve_options=None,
                    allow_unconverged_plan=False)


