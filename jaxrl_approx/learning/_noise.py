r"""Learning on a noisy real system: the objective is the expected real cost ``E J(pi)``.

A noisy trial's cost is one sample, a bias fitted to one trial fits its noise too, and a line
search that compares single trials compares noise. Noise-aware learning is two parts of the one
learning solver, ``BiasCorrectedDDP(evaluation=RepeatedTrials(), acceptance=PairedComparison())``
(or ``NoiseAware().apply(solver)``); every other part (the plan and its crash retry, the fit and
the first-order correction, the screen, the re-plan, the event probe) works as without noise:

1. **Several trials per policy** ([`RepeatedTrials`][jaxrl_approx.learning.RepeatedTrials]). Every policy the loop
   evaluates (``pi_0``, each line-search candidate, a re-plan, a probe) is flown several times, all real
   trials: ``start`` at first, doubling up to ``repeats`` once a step gains less than
   ``grow_below`` or a line search fails. On a system that can be seeded (``system.seedable``)
   they fly on the same ``repeats`` common keys every time (drawn once from ``seed``), so the loop
   minimises the sample average over those keys and every comparison is paired (common random
   numbers). The candidates of a line search are flown largest first (sequentially, unless the
   search is [`ParallelSearch`][jaxrl_approx.learning.ParallelSearch]), stopping at the first that is accepted.
2. **The bias from several trials** ([`TrialAverage`][jaxrl_approx.learning.TrialAverage]). The trajectory the iteration
   linearises around is the mean (or the component-wise median, robust to a stray flight) of
   the incumbent's flights ``(s_i, a_i)``, each continued in the model after a crash; the bias
   ``b[t] = s_bar[t+1] - f_hat(s_bar[t], a_bar[t], t)`` makes the model reproduce that average
   flight, and the DDP direction ``(k, K)`` comes from it as before. The gains ``K`` are flown as
   feedback, ``u = a_bar[t] + alpha k[t] + K[t] (x - s_bar[t])``.
3. **Acceptance by a rule about the mean** ([`PairedComparison`][jaxrl_approx.learning.PairedComparison],
   [`WelchTest`][jaxrl_approx.learning.WelchTest]). With common keys a candidate replaces the incumbent when its mean
   paired difference ``d_i = J(cand, key_i) - J(inc, key_i)`` is below zero (optionally: significantly, a one-sided
   paired t-test at level ``error_rate``). Without keys (a black box) the two sets of costs are
   independent samples, and a candidate is accepted only when a one-sided Welch t-test rejects
   "the candidate is no better" at level ``error_rate``: for normal costs of equal mean the test
   accepts with probability at most ``error_rate``.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import numpy as np
from scipy.special import stdtrit

from ..core import ControlProblem, Trajectory, check_int, check_real
from ..systems import AbstractEpisodeController, Trial, TrialRecorder
from ._parts import (
    AbstractAcceptance,
    AbstractEvaluation,
    AbstractRealSearch,
    AutoSearch,
    Model,
    Replay,
    SingleTrial,
    _pi0_flown_twice,
    group_cost,
    trial_costs,
)
from ._sample_average import SampleAverage

ESTIMATES = ("mean", "median")


class PairedComparison(AbstractAcceptance):
    """Common random numbers: the mean paired difference below zero; with ``error_rate``, a one-sided
    paired t-test at that level as well. On unpaired costs it falls back to
    [`WelchTest`][jaxrl_approx.learning.WelchTest]."""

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


class RepeatedTrials(AbstractEvaluation):
    """Several real trials per policy, on common keys where the system can be seeded; the bias from their
    average flight (the evaluation of noise-aware learning, module docstring).

    Attributes:
        repeats: the most real trials per evaluated policy (>= 1).
        average: how the incumbent's flights are combined for the bias
            ([`TrialAverage`][jaxrl_approx.learning.TrialAverage]).
        seed: seed of the common keys (seedable systems).
        start: trials per policy at the start (default 1; ``None``: always ``repeats``). The count doubles (up to
            ``repeats``) after an accepted step that gains less than ``grow_below`` (relative) and after a failed
            line search, the incumbent then flown on the further common keys (those trials join its group).
        grow_below: the relative gain below which the count doubles.
        replay: on a system that cannot be seeded, pair each of the candidate's flights with the incumbent replayed
            in that flight's disturbance ([`Replay`][jaxrl_approx.learning.Replay]; module docstring); ``False``:
            the two sets of costs are compared as independent samples.
        replay_tolerance: the pairing is used only where the incumbent's replayed costs agree with its real costs:
            in mean within this fraction and three standard errors, in spread within ``SPREAD_RATIO`` times theirs
            plus this fraction of their mean (else the policies are too far apart for the model to carry one's
            noise to the other, and the costs are compared as independent samples). A step kept after further
            flights (``grow_below``) is checked again on all of them.
        common_keys: on a seedable system, fly every policy on the same ``repeats`` keys (paired exactly);
            ``False``: fresh draws, paired by the replay as on a system that cannot be seeded.
        sample_average: the candidate each step flies first once the incumbent has at least two flights: planned for
            the noise of those flights rather than for their mean
            ([`SampleAverage`][jaxrl_approx.learning.SampleAverage]); ``None``: the bias-corrected line search
            alone. On the craft in strong wind the mean-flight step descends toward certainty equivalence, which
            costs there 2.9 times the sample-average oracle (``benchmarks/README.md``, "sample average").
        identify: fit the problem's ``learnable`` leaves to every flight (least squares over all their transitions
            averages the noise), which also starts the re-plans of the fitted model. Off by default: on the craft in
            moderate wind the certainty-equivalent re-plans took most of the budget and ended further from the
            oracle (``benchmarks/README.md``); a [`ParameterFit`][jaxrl_approx.learning.ParameterFit] that names its
            own ``where`` is fitted either way.
    """

    repeats: int = eqx.field(default=8, static=True)
    average: TrialAverage = eqx.field(default_factory=TrialAverage)
    seed: int = eqx.field(default=0, static=True)
    start: int | None = eqx.field(default=1, static=True)
    grow_below: float = 0.05
    replay: bool = eqx.field(default=True, static=True)
    replay_tolerance: float = 0.25
    identify: bool = eqx.field(default=False, static=True)
    common_keys: bool = eqx.field(default=True, static=True)
    sample_average: SampleAverage | None = eqx.field(default_factory=SampleAverage)

    def __check_init__(self):
        if self.sample_average is not None and not isinstance(self.sample_average, SampleAverage):
            raise TypeError(f"sample_average must be a SampleAverage(...) or None (off), got "
                            f"{self.sample_average!r}.")
        if not isinstance(self.identify, bool):
            raise TypeError(f"identify must be True or False, got {self.identify!r}.")
        check_real(self.replay_tolerance, "replay_tolerance", low=0.0)
        if not isinstance(self.replay, bool):
            raise TypeError(f"replay must be True or False, got {self.replay!r}.")
        check_int(self.repeats, "repeats")
        if self.start is not None:
            check_int(self.start, "start", maximum=self.repeats)
        check_real(self.grow_below, "grow_below", low=0.0)

    def first(self, system=None) -> int:
        return self.repeats if self.start is None else self.start

    def repeated(self) -> bool:
        return True

    def keys(self, recorder: TrialRecorder):
        if not (self.common_keys and getattr(recorder.system, "seedable", False)):
            return None
        return jax.random.split(jax.random.PRNGKey(self.seed), self.repeats)

    def group(self, trials: Sequence[Trial], index: int) -> list[Trial]:
        return group(trials, index)

    def compared(self, candidate: Sequence[Trial], incumbent: Sequence[Trial], recorder: TrialRecorder,
                 replay: Replay | None = None) -> tuple:
        """Paired costs: on common keys where the system is seeded; else, with ``replay``, each of the candidate's
        flights paired with the incumbent replayed in that flight's disturbance (module docstring).

        Only the candidate's flights are paired. They are fresh draws, so the incumbent replayed there is an
        out-of-sample estimate. The incumbent's own flights are the data the candidate was optimised on (its
        direction comes from their average bias): the candidate replayed in them is an in-sample estimate, biased
        low the way a training error is, and pairing those flights too accepted worse candidates once the true
        gains were small (``benchmarks/README.md``, "replayed pairs")."""
        a, b = trial_costs(candidate), trial_costs(incumbent)
        if self.keys(recorder) is not None:
            return a, b, True
        if not self.replay or replay is None or not (a.size and b.size):
            return a, b, False
        theirs = incumbent[0].policy
        if isinstance(theirs, AbstractEpisodeController):
            return a, b, False  # a controller that re-plans in Python has no rollout in the model to replay

        def replayed(r: Replay) -> np.ndarray:  # the candidate's real cost (a crash it flew counts) against this
            return np.array([r.cost(theirs, bias, np.asarray(t.xs)[0])  # from where the flight started
                             for bias, t in zip(r.biases(candidate), candidate)])

        there = replayed(replay)
        if not np.all(np.isfinite(there)):
            # an identified model with no usable rollout: the problem's own, as the descent falls back to
            there = replayed(replay._replace(model=replay.problem.dynamics))
        if not _agrees(there, b, self.replay_tolerance):
            return a, b, False  # the replay does not reproduce what the incumbent costs: no pairing from it
        return a, there, True

    def learnable(self, problem: ControlProblem):
        return problem.learnable if self.identify else None

    def linearise(self, model_part: Model, problem: ControlProblem, model, group: Sequence[Trial]) -> Trajectory:
        return self.average.trajectory([model_part.nominal(problem, model, t) for t in group])

    def sequential(self, search: AbstractRealSearch, system) -> bool:
        # each candidate costs several trials: `auto` flies them largest first, stopping at an acceptance
        return isinstance(search, AutoSearch) or search.sequential(system)

    def grow(self, recorder: TrialRecorder, trials: list[Trial], mark: bool = True) -> list[Trial]:
        """``trials``' policy flown on the next common keys, doubling its trials (up to ``repeats``, within budget);
        the new trials marked accepted with ``mark`` (an incumbent's; a candidate's are marked if it is kept)."""
        have = len(trials)
        more = min(have, self.repeats - have, recorder.remaining)
        if more <= 0:
            return trials
        ref = trials[0]
        (extra,) = self.fly(recorder, [ref.policy], [ref.alpha], ref.iteration, ref.label, more, have)
        if mark:
            for t in extra:
                recorder.mark_accepted(t)
        return trials + extra

    def regroup(self, recorder: TrialRecorder, cost: float, incumbent: list, accepted: list) -> tuple[list, bool]:
        # a failure on few trials may be the noise's: the incumbent gets more trials, no shrink, no failure
        small = bool(accepted) and cost - group_cost(accepted) < self.grow_below * abs(cost)
        if (small or not accepted) and len(incumbent) < self.repeats:
            if not accepted:
                return accepted, len(self.grow(recorder, incumbent)) > len(incumbent)
            accepted = self.grow(recorder, accepted, mark=False)  # the caller checks it again on all its trials
        return accepted, False

    def full(self, group: Sequence[Trial]) -> bool:
        return len(group) >= self.repeats

    def averaged_candidate(self):
        return self.sample_average


#: How much wider than the real costs' (their spread plus the tolerance on their mean) replayed costs may spread
SPREAD_RATIO = 10.0


def _agrees(replayed: np.ndarray, real: np.ndarray, tolerance: float) -> bool:
    """Whether replayed costs of a policy (in other flights' noise) agree with its real costs: in mean, within
    ``tolerance`` of the real mean (relative) plus three standard errors of the difference of the two means; in
    spread, a standard deviation at most ``SPREAD_RATIO`` times the real costs' plus ``tolerance`` of their mean.

    A valid replay draws from the distribution of the real costs. The spread check catches a replay that is wild in
    every flight (a model that crashes where the real system flew home, measured on the lunar lander with fresh
    draws: replayed costs of 23 000 and 66 000 against real ones of 10 and 16), whose own spread would otherwise
    widen the band of the mean check until any mean agreed."""
    if not np.all(np.isfinite(replayed)):
        return False
    mean = float(np.mean(real))
    std = {k: float(np.std(v, ddof=1)) if v.size > 1 else 0.0 for k, v in (("replayed", replayed), ("real", real))}
    if std["replayed"] > SPREAD_RATIO * (std["real"] + tolerance * abs(mean)):
        return False
    spread = std["replayed"] ** 2 / replayed.size + std["real"] ** 2 / real.size
    return abs(float(np.mean(replayed)) - mean) <= tolerance * abs(mean) + 3.0 * np.sqrt(spread)


class NoiseCheck(AbstractEvaluation):
    """Find out from ``pi_0``'s flights whether the system is noisy, and learn as it is (the default evaluation).

    ``pi_0`` is flown twice (on the first two common keys of ``noisy`` when it flies on common keys; once on a
    system known to be deterministic, ``system.deterministic``, such as a
    [`JaxSystem`][jaxrl_approx.systems.JaxSystem] whose dynamics draw no noise). When the two flights differ (a state
    or the cost by more than ``tolerance``, relative, or a different length), the loop goes on with the noise-aware
    parts ``noisy`` and ``acceptance``, ``pi_0``'s two flights its first evaluation; else with one trial per policy
    and the solver's own acceptance rule. The decision is read from the recorded trials, so a resumed run makes the
    same one. With a budget of one trial ``pi_0`` is flown once, unchecked.

    Attributes:
        noisy: the evaluation on a noisy system ([`RepeatedTrials`][jaxrl_approx.learning.RepeatedTrials]; its
            ``start`` is the check's two flights). By default every flight is a fresh draw, also where the system
            can be seeded, and flights are paired by the replay: on the craft in wind this ended closer to the
            oracle, over independent runs, than a few common keys that the loop fits itself to
            (``benchmarks/README.md``).
        acceptance: the acceptance rule on a noisy system
            ([`PairedComparison`][jaxrl_approx.learning.PairedComparison]).
        tolerance: the relative difference of two flights of the same policy below which the system is taken as
            deterministic.
    """

    noisy: RepeatedTrials = eqx.field(default_factory=lambda: RepeatedTrials(common_keys=False))
    acceptance: AbstractAcceptance = eqx.field(default_factory=lambda: PairedComparison())
    tolerance: float = 1e-9

    def __check_init__(self):
        if not isinstance(self.noisy, RepeatedTrials):
            raise TypeError(f"NoiseCheck.noisy must be a RepeatedTrials, got {self.noisy!r}.")
        if not isinstance(self.acceptance, AbstractAcceptance):
            raise TypeError(f"NoiseCheck.acceptance must be an acceptance rule (PairedComparison(), WelchTest(), "
                            f"...), got {self.acceptance!r}.")
        check_real(self.tolerance, "tolerance", low=0.0)

    def first(self, system=None) -> int:
        return 1 if getattr(system, "deterministic", False) else 2

    def keys(self, recorder: TrialRecorder):
        return self.noisy.keys(recorder)

    def noisy_in(self, trials: Sequence[Trial]) -> bool:
        """Whether ``pi_0``'s two flights, the run's first two trials, differ (``False`` without two)."""
        if not _pi0_flown_twice(trials):
            return False
        a, b = trials[0], trials[1]
        if a.done_at != b.done_at or np.shape(a.xs) != np.shape(b.xs):
            return True
        xa, xb = np.asarray(a.xs, float), np.asarray(b.xs, float)
        scale = self.tolerance * (1.0 + np.max(np.abs(xa), axis=0))
        states = np.all(np.abs(xa - xb) <= scale)
        cost = abs(a.cost - b.cost) <= self.tolerance * (1.0 + abs(a.cost)) or a.cost == b.cost
        return not (bool(states) and bool(cost))

    def resolve(self, trials: Sequence[Trial], acceptance: AbstractAcceptance) -> tuple:
        if self.noisy_in(trials):
            return self.noisy, self.acceptance
        return SingleTrial(checked=_pi0_flown_twice(trials)), acceptance


class NoiseAware(eqx.Module):
    """Noise-aware learning as one object: the [`RepeatedTrials`][jaxrl_approx.learning.RepeatedTrials] evaluation and
    its acceptance rule.

    ``NoiseAware(...).apply(solver)`` (or the ``noise=`` of [`LearnedPilot`][jaxrl_approx.pilots.LearnedPilot] and
    [`compare_pilots`][jaxrl_approx.pilots.compare_pilots]) returns ``solver`` with ``evaluation=RepeatedTrials(...)``
    and ``acceptance=`` the rule; every other part of the solver works as without noise.

    Attributes:
        repeats, average, seed, start, grow_below, common_keys: those of
            [`RepeatedTrials`][jaxrl_approx.learning.RepeatedTrials] (``NoiseAware(start=2, common_keys=False)`` is
            what ``learn``'s default [`NoiseCheck`][jaxrl_approx.learning.NoiseCheck] goes on with once it finds the
            system noisy).
        acceptance: the rule that decides whether a candidate replaces the incumbent; ``None``:
            [`PairedComparison`][jaxrl_approx.learning.PairedComparison] (on a system that cannot be seeded it applies
            [`WelchTest`][jaxrl_approx.learning.WelchTest]).
    """

    repeats: int = eqx.field(default=8, static=True)
    average: TrialAverage = eqx.field(default_factory=TrialAverage)
    acceptance: AbstractAcceptance | None = None
    seed: int = eqx.field(default=0, static=True)
    start: int | None = eqx.field(default=1, static=True)
    grow_below: float = 0.05
    common_keys: bool = eqx.field(default=True, static=True)

    def __check_init__(self):
        self.evaluation()  # validates

    def evaluation(self) -> RepeatedTrials:
        return RepeatedTrials(repeats=self.repeats, average=self.average, seed=self.seed, start=self.start,
                              grow_below=self.grow_below, common_keys=self.common_keys)

    def rule(self) -> AbstractAcceptance:
        return PairedComparison() if self.acceptance is None else self.acceptance

    def apply(self, solver):
        """``solver`` (a [`BiasCorrectedDDP`][jaxrl_approx.learning.BiasCorrectedDDP]) with these noise-aware parts."""
        return solver.replace(evaluation=self.evaluation(), acceptance=self.rule())
