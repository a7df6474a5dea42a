"""The one result type every pilot returns."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from .. import ddp
from ..core import Trajectory
from ..learning import LearningResult
from ..systems import Trial, trial_curve


@dataclasses.dataclass
class PilotResult:
    """What one pilot did on the real system: its best flight and every real trial it used.

    Attributes:
        name: the pilot's name (``"approx_model"``, ``"learned"``, ``"oracle"``...).
        policy: what it flew for its best flight: a :class:`~jaxrl_approx.Policy`,
            or a feedback controller ``u = c(x, t)`` (the autopilot).
        cost: the real cost of that flight (``inf`` for a non-finite cost).
        trajectory: that flight as recorded on the real system.
        trials: every real trial it used, in order.
        solution: the DDP solution behind the policy, where there is one.
        learning: the learning solver's own result (the learned pilot only).
        searches: whether the pilot improves from trial to trial (its
            :meth:`curve` is a learning curve; the report plots it).

    Examples:
        >>> import numpy as np
        >>> from jaxrl_approx import PilotResult, Trajectory
        >>> r = PilotResult("hover", None, 2.0, Trajectory(xs=np.zeros((3, 1)), us=np.zeros((2, 1))), [])
        >>> r.trials_used
        0
    """

    name: str
    policy: Any
    cost: float
    trajectory: Trajectory
    trials: list[Trial]
    solution: ddp.Solution | None = None
    learning: LearningResult | None = None
    searches: bool = False

    @property
    def trials_used(self) -> int:
        """Real trials the pilot used."""
        return len(self.trials)

    def curve(self) -> tuple[np.ndarray, np.ndarray]:
        """Best real cost so far against real trials used: ``(trials (T,), cost (T,))``."""
        return trial_curve(self.trials)

    @property
    def best_trial(self) -> Trial | None:
        """The trial behind :attr:`trajectory` (``None`` when no recorded trial holds it)."""
        same = [t for t in self.trials if t.xs is self.trajectory.xs]
        if not same:
            same = [t for t in self.trials if t.cost == self.cost and np.shape(t.xs) == np.shape(self.trajectory.xs)]
        return same[-1] if same else None

    @property
    def done_at(self) -> int | None:
        """The step at which the best flight ended early (a crash), or ``None`` if it flew the whole horizon."""
        best = self.best_trial
        return None if best is None else best.done_at

    def flight(self) -> Trajectory:
        """The best flight as flown: :attr:`trajectory` cut at :attr:`done_at` (after a crash the real
        system holds the state, so nothing after it is flight).

        Examples:
            >>> import numpy as np
            >>> from jaxrl_approx import PilotResult, Trajectory
            >>> from jaxrl_approx.systems import Trial
            >>> xs, us = np.zeros((5, 1)), np.zeros((4, 1))
            >>> crash = Trial(index=0, iteration=0, alpha=np.nan, cost=3.0, xs=xs, us=us, done_at=2, policy=None)
            >>> r = PilotResult("p", None, 3.0, crash.trajectory, [crash])
            >>> r.flight().xs.shape, r.flight().us.shape
            ((3, 1), (2, 1))
        """
        traj, k = self.trajectory, self.done_at
        if k is None or k >= np.shape(traj.xs)[0] - 1:
            return traj
        k = max(int(k), 1)
        return Trajectory(xs=traj.xs[: k + 1], us=None if traj.us is None else traj.us[:k])


def from_trial(name: str, trial: Trial, trials: list[Trial], **fields) -> PilotResult:
    """The :class:`PilotResult` whose best flight is ``trial``."""
    return PilotResult(name, trial.policy, trial.cost, trial.trajectory, list(trials), **fields)
