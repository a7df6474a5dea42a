"""What a learning run ends with: one status enumeration and one result type."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import equinox as eqx
import numpy as np

from .. import ddp
from ..core import Policy, Trajectory
from ..systems import AbstractEpisodeController, Trial, trial_curve


class RESULTS(eqx.Enumeration):
    """Why a learning run stopped (``LearningResult.result``); the message says what to do next."""

    converged = ("the real cost improved by less than min_improvement for `patience` accepted steps, or the "
                 "corrected model predicts less than that to gain")
    budget = "the trial budget is spent; raise budget to keep improving"
    line_search_failed = ("no step size improved the real cost after max_failures shrinking line searches; the "
                          "model's derivatives may be too wrong here (raise max_failures or check the model)")
    regularisation_exhausted = ("up to mu_max, the corrected model found no step that passes its test (the backward "
                                "pass failed, or no step size improved in the model); check the model and costs")
    nonfinite_trial = ("a real trial returned non-finite states or cost; the loop stopped rather than fit a bias "
                       "to it. Check the real system (its reset and step) and the costs")
    plan_failed = ("the model solve behind pi_0 returned non-finite controls, states or cost; no real trial was "
                   "spent. Check the approximate model, the costs and the initial controls")


#: The statuses that end a run normally; the others are failures (``throw=True`` raises on them).
NORMAL = ("converged", "budget")


def status_name(result) -> str:
    """The name of a [`RESULTS`][jaxrl_approx.learning.RESULTS] item (``"budget"``, ``"converged"``...)."""
    for name in RESULTS._name_to_item:  # noqa: SLF001 - equinox keeps names in definition order
        if bool(result == getattr(RESULTS, name)):
            return name
    raise ValueError(f"not a learning status: {result!r}")


def status(name: str):
    """The [`RESULTS`][jaxrl_approx.learning.RESULTS] item called ``name``."""
    if name not in RESULTS._name_to_item:  # noqa: SLF001
        raise ValueError(f"unknown learning status {name!r}; one of {', '.join(RESULTS._name_to_item)}.")
    return getattr(RESULTS, name)


class LearningError(RuntimeError):
    """A learning run that failed (``throw=True``), or whose model plan failed before any trial."""


class HistoryRow(NamedTuple):
    """One iteration of a learning run (``LearningResult.history``).

    Attributes:
        iteration: 0 for ``pi_0``, then one per iteration.
        real_cost: the incumbent's real cost after the iteration (the mean of its trials under repeated trials).
        predicted_cost: corrected-model cost of the accepted step, or of the largest step when none.
        expected_reduction: DDP's ``Delta J(1)`` (NaN for ``pi_0``, a re-plan or a probe).
        alpha: the accepted step size (NaN if none).
        trials: real trials used so far.
        bias_norm: RMS bias of the corrected model (for a re-plan, the bias of the incumbent's flight in the
            identified model it was screened in; 0 at ``pi_0``, planned in the model uncorrected).
        mu: the regularisation after the iteration.
        improved: whether the iteration found a better policy.
        replanned: whether the iteration flew a re-plan.

    A row also answers ``row["alpha"]`` (the field by name).
    """

    iteration: int
    real_cost: float
    predicted_cost: float
    expected_reduction: float
    alpha: float
    trials: int
    bias_norm: float
    mu: float
    improved: bool
    replanned: bool

    def __getitem__(self, key):
        if isinstance(key, str):
            try:
                return getattr(self, key)
            except AttributeError:
                raise KeyError(key) from None
        return tuple.__getitem__(self, key)


def history_row(iteration, real_cost, predicted_cost=float("nan"), expected_reduction=float("nan"), alpha=float("nan"),
                trials=0, bias_norm=0.0, mu=0.0, improved=True, replanned=False) -> HistoryRow:
    """The one place a history row is made (types fixed: ints, floats, bools)."""
    return HistoryRow(int(iteration), float(real_cost), float(predicted_cost), float(expected_reduction), float(alpha),
                      int(trials), float(bias_norm), float(mu), bool(improved), bool(replanned))


#: The keys of a history row, in order.
HISTORY_KEYS = HistoryRow._fields

STOP_REASONS = {name: RESULTS[getattr(RESULTS, name)] for name in RESULTS._name_to_item}  # noqa: SLF001


@dataclasses.dataclass
class LearningResult:
    """What a learning run produced.

    Attributes:
        policy: the best policy found (real cost ``cost``): a [`Policy`][jaxrl_approx.core.Policy] with fields
            ``us``, ``xs``, ``K``, or, where that flight was a re-plan flown closed loop on a system that flies
            controllers ([`ClosedLoop`][jaxrl_approx.learning.ClosedLoop]), the
            [`RecedingHorizon`][jaxrl_approx.learning.RecedingHorizon] controller that flew it (fly it again with
            ``system.run([result.policy])``).
        cost: its real cost.
        trajectory: its recorded real trajectory.
        trials: every real trial, in order (``pi_0`` is trial 0).
        history: one [`HistoryRow`][jaxrl_approx.learning.HistoryRow] per iteration.
        result: a [`RESULTS`][jaxrl_approx.learning.RESULTS] item, why the run stopped.
        model_solution: the DDP solution in the approximate model (``pi_0``).
        budget: the trial budget.
        model: the identified model: the problem's model with its learnable leaves fitted to every
            trial ([`ParameterFit`][jaxrl_approx.learning.ParameterFit]); the problem's model itself when
            nothing is learnable.
        learned: what the fit learned, ``{leaf name: {"nominal": value, "fitted": value}}`` (NumPy
            arrays; names are the leaves' paths in the model, e.g. ``params.mass_kg``); ``{}`` when
            nothing is learnable.
    """

    policy: Policy | AbstractEpisodeController
    cost: float
    trajectory: Trajectory
    trials: list[Trial]
    history: list[HistoryRow]
    result: RESULTS
    model_solution: ddp.Solution
    budget: int
    model: object = None
    learned: dict = dataclasses.field(default_factory=dict)

    @property
    def stop_reason(self) -> str:
        """The name of ``result`` (a key of ``STOP_REASONS``)."""
        return status_name(self.result)

    @property
    def best_trial(self) -> Trial:
        """The recorded trial of ``policy`` (its first flight): what a success test of the kept flight reads."""
        return next(t for t in self.trials if t.policy is self.policy and t.cost == self.cost)

    @property
    def trials_used(self) -> int:
        return len(self.trials)

    @property
    def iterations(self) -> int:
        return len(self.history) - 1

    @property
    def pi0_cost(self) -> float:
        return self.trials[0].cost

    @property
    def drifted_trials(self) -> list[int]:
        """The indices of the trials that started away from the problem's ``x0``
        ([`Trial.drifted`][jaxrl_approx.systems.Trial], beyond the real system's ``start_tolerance``); empty when all
        started there."""
        return [t.index for t in self.trials if t.drifted]

    def curve(self) -> tuple[np.ndarray, np.ndarray]:
        """Best real cost so far against real trials used: ``(trials (T,), cost (T,))``."""
        return trial_curve(self.trials)

    def history_arrays(self) -> dict[str, np.ndarray]:
        """Each [`HistoryRow`][jaxrl_approx.learning.HistoryRow] field as a float array over the iterations."""
        return {k: np.array([getattr(h, k) for h in self.history], dtype=float) for k in HISTORY_KEYS}
