r"""Learning on a noisy real system: the objective is the expected real cost ``E J(pi)``.

A noisy trial's cost is one sample, a bias fitted to one trial fits its noise too, and a line
search that compares single trials compares noise. :class:`NoiseAware`, plugged into the
learning solver (``BiasCorrectedDDP(noise=NoiseAware())``), changes three things:

1. **Several trials per policy.** Every policy the loop evaluates (``pi_0`` and each line-search
   candidate) is flown several times, all real trials: one at first (far from the optimum a step gains
   much more than the noise), doubling up to ``repeats`` once a step gains less than ``grow_below`` or
   a line search fails (on the default moderate wind, 60 trials: 1.02x the sample-average oracle's
   expected cost starting from one, 1.04x with ``repeats`` = 8 from the start;
   ``benchmarks/results/noisy_learning.md``). On a system that can be seeded
   (``system.seedable``) they fly on the same ``repeats`` common keys every time (drawn once
   from ``seed``), so the loop minimises the sample average over those keys and every comparison
   is paired (common random numbers). The candidates of a line search are flown largest first
   (sequentially, unless the solver's search is :class:`~jaxrl_approx.learning.ParallelSearch`),
   stopping at the first that is accepted.
2. **The bias from several trials** (:class:`TrialAverage`). The trajectory the iteration
   linearises around is the mean (or the component-wise median, robust to a stray flight) of
   the incumbent's flights ``(s_i, a_i)``, each continued in the model after a crash; the bias
   ``b[t] = s_bar[t+1] - f_hat(s_bar[t], a_bar[t], t)`` makes the model reproduce that average
   flight, and the DDP direction ``(k, K)`` comes from it as before. The gains ``K`` are flown as
   feedback, ``u = a_bar[t] + alpha k[t] + K[t] (x - s_bar[t])``, which is what keeps a gusty
   flight near its plan.
3. **Acceptance by a rule about the mean** (:class:`PairedComparison`, :class:`WelchTest`). With
   common keys a candidate replaces the incumbent when its mean paired difference
   ``d_i = J(cand, key_i) - J(inc, key_i)`` is below zero (optionally: significantly, a one-sided
   paired t-test at level ``error_rate``). Without keys (a black box) the two sets of costs are
   independent samples, and a candidate is accepted only when a one-sided Welch t-test rejects
   "the candidate is no better" at level ``error_rate``: for normal costs of equal mean the test
   accepts with probability at most ``error_rate`` (the stated false-accept rate; tests check it on
   a noisy toy problem).
"""

from __future__ import annotations

import abc
from collections.abc import Sequence

import equinox as eqx
import jax
import numpy as np
from scipy.special import stdtrit

from .. import ddp
from ..core import Trajectory, check_int, check_real
from ..systems import Trial, TrialRecorder
from ._bias import CorrectedDynamics, TimeVaryingBias
from ._events import ModelEvents
from ._parts import AutoSearch
from ._results import LearningError
from ._solver import LearnState, plan_in_model, plan_policy

ESTIMATES = ("mean", "median")


class AbstractAcceptance(eqx.Module):
    """Whether a candidate's costs beat the incumbent's (both ``(R,)``; paired: flown on the same keys)."""

    @abc.abstractmethod
    def accepts(self, candidate: np.ndarray, incumbent: np.ndarray, paired: bool) -> bool:
        """True when the candidate is to replace the incumbent."""


class PairedComparison(AbstractAcceptance):
    """Common random numbers: the mean paired difference below zero; with ``error_rate``, a one-sided
    paired t-test at that level as well. On unpaired costs it falls back to :class:`WelchTest`."""

    error_rate: float | None = None

    def __check_init__(self):
        if self.error_rate is not None:
            check_real(self.error_rate, "error_rate", low=0.0, high=0.5, low_open=True)

    def accepts(self, candidate, incumbent, paired: bool) -> bool:
        candidate, incumbent = np.asarray(candidate, float), np.asarray(incumbent, float)
        if not paired:
            return WelchTest(0.05 if self.error_rate is None else self.error_rate).accepts(candidate, incumbent, False)
        d = candidate - incumbent
        if not np.all(np.isfinite(d)) or not np.mean(d) < 0:
            return False
        if self.error_rate is None or d.size < 2:
            return True
        spread = np.std(d, ddof=1)
        if spread == 0:
            return True
        t = np.mean(d) / (spread / np.sqrt(d.size))
        return bool(t < stdtrit(d.size - 1, self.error_rate))


class WelchTest(AbstractAcceptance):
    """A one-sided Welch t-test on independent samples: accept when "the candidate's mean is not
    lower" is rejected at level ``error_rate`` (the false-accept rate for normal costs of equal mean)."""

    error_rate: float = 0.05

    def __check_init__(self):
        check_real(self.error_rate, "error_rate", low=0.0, high=0.5, low_open=True)

    def accepts(self, candidate, incumbent, paired: bool = False) -> bool:
        a, b = np.asarray(candidate, float), np.asarray(incumbent, float)
        if a.size < 2 or b.size < 2 or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            return False
        va, vb = np.var(a, ddof=1) / a.size, np.var(b, ddof=1) / b.size
        if va + vb == 0:
            return bool(np.mean(a) < np.mean(b))
        t = (np.mean(a) - np.mean(b)) / np.sqrt(va + vb)
        dof = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))
        return bool(t < stdtrit(dof, self.error_rate))


class TrialAverage(eqx.Module):
    """The flight the bias is fitted to: the mean or component-wise median of several flights."""

    estimate: str = eqx.field(default="mean", static=True)

    def __check_init__(self):
        if self.estimate not in ESTIMATES:
            raise ValueError(f"estimate must be one of {', '.join(ESTIMATES)}, got {self.estimate!r}.")

    def trajectory(self, flights: Sequence[Trajectory]) -> Trajectory:
        xs = np.stack([np.asarray(f.xs) for f in flights])
        us = np.stack([np.asarray(f.us) for f in flights])
        pick = np.mean if self.estimate == "mean" else np.median
        return Trajectory(xs=jax.numpy.asarray(pick(xs, axis=0)), us=jax.numpy.asarray(pick(us, axis=0)))


def group(trials: Sequence[Trial], index: int) -> list[Trial]:
    """The trials that evaluated the same policy as trial ``index``: its iteration, step and label."""
    ref = trials[index]

    def same(t: Trial) -> bool:
        alpha = (np.isnan(t.alpha) and np.isnan(ref.alpha)) or t.alpha == ref.alpha
        return t.iteration == ref.iteration and t.label == ref.label and alpha

    return [t for t in trials if same(t)]


def group_cost(trials: Sequence[Trial]) -> float:
    return float(np.mean([t.cost for t in trials]))


class NoiseAware(eqx.Module):
    """Noise-aware learning (module docstring); ``BiasCorrectedDDP(noise=NoiseAware())``.

    Attributes:
        repeats: real trials per evaluated policy (>= 1).
        average: how the incumbent's flights are combined for the bias (:class:`TrialAverage`).
        acceptance: the rule that decides whether a candidate replaces the incumbent; ``None``:
            :class:`PairedComparison` where the system can be seeded, else :class:`WelchTest`.
        seed: seed of the common keys (seedable systems).
        start: trials per policy at the start (default 1; ``None``: always ``repeats``). Far from the
            optimum a step gains much more than the noise, so a few trials suffice; the count doubles
            (up to ``repeats``) after an accepted step that gains less than ``grow_below`` (relative)
            and after a failed line search, the incumbent then flown on the further common keys
            (those trials keep its iteration, step and label, so they join its group).
        grow_below: the relative gain below which the count doubles.
    """

    repeats: int = eqx.field(default=8, static=True)
    average: TrialAverage = eqx.field(default_factory=TrialAverage)
    acceptance: AbstractAcceptance | None = None
    seed: int = eqx.field(default=0, static=True)
    start: int | None = eqx.field(default=1, static=True)
    grow_below: float = 0.05

    def __check_init__(self):
        check_int(self.repeats, "repeats")
        if self.start is not None:
            check_int(self.start, "start", maximum=self.repeats)
        check_real(self.grow_below, "grow_below", low=0.0)

    @property
    def first(self) -> int:
        return self.repeats if self.start is None else self.start

    # -- the pieces ------------------------------------------------------------------------------
    def keys(self, recorder: TrialRecorder):
        """The common keys ``(repeats, 2)`` where the system can be seeded, else ``None``."""
        if not getattr(recorder.system, "seedable", False):
            return None
        return jax.random.split(jax.random.PRNGKey(self.seed), self.repeats)

    def rule(self, recorder: TrialRecorder) -> AbstractAcceptance:
        if self.acceptance is not None:
            return self.acceptance
        return PairedComparison() if getattr(recorder.system, "seedable", False) else WelchTest()

    def evaluate(self, recorder: TrialRecorder, policies: Sequence, alphas: Sequence[float], iteration: int,
                 label: str, count: int | None = None, offset: int = 0) -> list[list[Trial]]:
        """Fly each policy ``count`` times (default ``repeats``), on common keys ``offset..offset+count-1``
        where the system can be seeded; one group of trials each."""
        count = self.repeats if count is None else count
        keys = self.keys(recorder)
        flat = [p for p in policies for _ in range(count)]
        steps = [a for a in alphas for _ in range(count)]
        all_keys = None if keys is None else [k for _ in policies for k in keys[offset:offset + count]]
        trials = recorder.run(flat, iteration=iteration, alphas=steps, label=label, keys=all_keys)
        return [trials[i * count:(i + 1) * count] for i in range(len(policies))]

    def grow(self, recorder: TrialRecorder, incumbent: list[Trial]) -> list[Trial]:
        """The incumbent flown on the next common keys, doubling its trials (up to ``repeats``, within budget)."""
        have = len(incumbent)
        more = min(have, self.repeats - have, recorder.remaining)
        if more <= 0:
            return incumbent
        ref = incumbent[0]
        (extra,) = self.evaluate(recorder, [ref.policy], [ref.alpha], ref.iteration, ref.label, more, have)
        for t in extra:
            recorder.mark_accepted(t)
        return incumbent + extra

    def corrected(self, solver, problem, recorder: TrialRecorder, incumbent: list[Trial]):
        """``(traj, corrected, linearise, values)``: the average flight in the model (refitted if the
        solver's fit names its leaves), that model with the flight's bias, how to make the average flight
        for another model, and the fitted leaves (``()`` when nothing was fitted)."""
        # Under noise only leaves named on the ParameterFit itself are identified: the problem's learnable
        # leaves (identified by default on a deterministic system) were not measured under noise yet.
        model, values = solver._identified(problem, recorder.trials, learnable=None)

        def linearise(m):
            return self.average.trajectory([solver.nominal(problem, m, t) for t in incumbent])

        traj = linearise(model)
        return traj, CorrectedDynamics(model, TimeVaryingBias.from_trajectory(model, traj)), linearise, values

    # -- the solver's init and step under noise -----------------------------------------------------
    def init(self, solver, problem, recorder: TrialRecorder):
        """Plan in the model and fly ``pi_0`` ``repeats`` times."""
        plan = plan_in_model(problem, solver=solver.plan, fallbacks=solver.plan_fallbacks)
        if not bool(plan.success) and not solver.allow_unconverged_plan:
            raise LearningError(f"the model plan behind pi_0 did not converge ({ddp.RESULTS[plan.result]}); no real "
                                "trial was spent. Pass allow_unconverged_plan=True to fly it anyway.")
        (trials,) = self.evaluate(recorder, [plan_policy(problem, plan, solver.pi0_feedback)], [float("nan")], 0, "pi0",
                                    self.first)
        for t in trials:
            recorder.mark_accepted(t)
        finite = all(np.isfinite(t.cost) and np.all(np.isfinite(t.xs)) for t in trials)
        mu = float(solver.regularisation.mu0)
        row = dict(iteration=0, real_cost=group_cost(trials), predicted_cost=float(plan.cost),
                   expected_reduction=float("nan"), alpha=float("nan"), trials=recorder.used, bias_norm=0.0,
                   mu=mu, improved=True, replanned=False)
        return LearnState(iteration=0, incumbent=trials[0].index, mu=mu, steps=solver.alphas, failures=0, stalled=0,
                          result=None if finite else "nonfinite_trial", history=(row,), trials=recorder.used,
                          plan=plan)

    def step(self, solver, problem, recorder: TrialRecorder, state):
        """One iteration: bias from the incumbent's flights, direction, candidates flown ``repeats`` times."""
        incumbent = group(recorder.trials, state.incumbent)
        if recorder.remaining < len(incumbent):
            return state._replace(result="budget")
        cost = group_cost(incumbent)
        if not np.isfinite(cost):
            return state._replace(result="nonfinite_trial")
        traj, corrected, linearise, values = self.corrected(solver, problem, recorder, incumbent)
        threshold = solver.stop.threshold(cost)
        # No first-order correction under noise: it regresses single flights' residuals on their deviations
        # from the nominal, which are here the noise's (the repeats of one policy); it was not measured there.
        found, traj, bias = solver.find(problem, recorder.trials, incumbent[0], linearise, values, traj, corrected,
                                        state.mu, state.steps, threshold, first_order=False,
                                        events=ModelEvents.of(problem, recorder.event_costs))
        if found is None:
            return state._replace(result="regularisation_exhausted")
        if float(found.direction.expected_reduction(1.0)) <= threshold:
            return state._replace(result="converged")
        iteration = state.iteration + 1
        candidates = list(found.candidates)[: recorder.remaining // len(incumbent)]
        accepted, flown = self._search(solver, recorder, found, traj, candidates, incumbent, iteration)
        new = self._grown(solver, recorder, state._replace(mu=found.mu), cost, incumbent, accepted)
        pred = found.predicted_of
        taken = accepted[0].alpha if accepted else float("nan")
        row = dict(iteration=iteration, real_cost=group_cost(group(recorder.trials, new.incumbent)),
                   predicted_cost=pred.get(taken, pred[max(pred)]),
                   expected_reduction=float(found.direction.expected_reduction(1.0)), alpha=taken,
                   trials=recorder.used, bias_norm=float(bias.norm()), mu=new.mu, improved=bool(accepted),
                   replanned=False)
        result = "converged" if solver.stop.stalled(new.stalled) else None
        result = "line_search_failed" if result is None and solver.safeguard.gave_up(new.failures) else result
        return new._replace(iteration=iteration, history=state.history + (row,), trials=recorder.used, result=result)

    def _search(self, solver, recorder, found, traj, candidates, incumbent, iteration):
        """Fly the candidates (all at once, or largest first until one is accepted); the accepted group
        with the lowest mean, or ``[]``."""
        rule, paired = self.rule(recorder), self.keys(recorder) is not None
        inc_costs = np.array([t.cost for t in incumbent])
        count = len(incumbent)
        policies = [found.direction.policy(traj, a) for a in candidates]
        # Each candidate costs `repeats` trials: under noise `auto` flies largest first, stopping at an acceptance.
        sequential = isinstance(solver.search, AutoSearch) or solver.search.sequential(recorder.system)
        chunks = [[i] for i in range(len(candidates))] if sequential else [list(range(len(candidates)))]
        best, flown = [], []
        for chunk in chunks if candidates else []:
            groups = self.evaluate(recorder, [policies[i] for i in chunk], [candidates[i] for i in chunk], iteration,
                                   "line_search", count)
            flown += groups
            ok = [g for g in groups if rule.accepts(np.array([t.cost for t in g]), inc_costs, paired)]
            if ok:
                best = min(ok, key=group_cost)
                break
        return best, flown

    def _grown(self, solver, recorder, state, cost: float, incumbent: list[Trial], accepted: list[Trial]):
        """Acceptance and safeguards, after doubling the trials per policy where a step gained little or
        none was accepted (a failure on few trials may be the noise's: then no shrink, no failure)."""
        small = bool(accepted) and cost - group_cost(accepted) < self.grow_below * abs(cost)
        if (small or not accepted) and len(incumbent) < self.repeats:
            if not accepted:
                grown = self.grow(recorder, incumbent)
                if len(grown) > len(incumbent):
                    return state
            else:
                accepted = self.grow(recorder, accepted)
        return self._update(solver, recorder, state, cost, accepted)

    def _update(self, solver, recorder, state, incumbent_cost: float, accepted: list[Trial]):
        reg = solver.regularisation
        if accepted:
            for t in accepted:
                recorder.mark_accepted(t)
            gain = incumbent_cost - group_cost(accepted)
            # A small gain on fewer than `repeats` trials says little yet: only full evaluations count to the stop.
            full = len(accepted) >= self.repeats
            stalled = state.stalled + 1 if gain < solver.stop.threshold(group_cost(accepted)) and full else 0
            return state._replace(incumbent=accepted[0].index, mu=reg.decrease(state.mu, 1.0)[0], steps=solver.alphas,
                                  failures=0, stalled=stalled)
        return state._replace(steps=solver.safeguard.shrunk(state.steps), mu=reg.increase(state.mu, 1.0)[0],
                              failures=state.failures + 1)
