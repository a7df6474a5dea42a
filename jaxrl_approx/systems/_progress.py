"""Progress meters over real trials (after diffrax's progress meters).

A meter is a small object with ``start(total, desc) -> handle``,
``update(handle, best, last)`` once per recorded trial and ``close(handle)``;
the [`TrialRecorder`][jaxrl_approx.systems.TrialRecorder] drives it, so every pilot shows the
same progress. [`sweep`][jaxrl_approx.pilots.sweep] drives one over scenarios (the
built-in meters take ``unit="scenario"``; ``best`` and ``last`` are learned costs).
[`progress_meter`][jaxrl_approx.systems.progress_meter] turns the convenience values
``True`` / ``False`` / ``None`` (default: a bar when interactive, else one
plain line per trial, so that a log or a pipe is not silent for minutes) into a
meter.
"""

from __future__ import annotations

import abc
import sys
from typing import Any


class AbstractProgressMeter(abc.ABC):
    """What the trial recorder calls; subclass it to log trials anywhere."""

    @abc.abstractmethod
    def start(self, total: int, desc: str) -> Any:
        """Begin a run of at most ``total`` trials; return a handle for the other calls."""

    @abc.abstractmethod
    def update(self, handle: Any, best: float, last: float) -> None:
        """One more trial was recorded: the best real cost so far and the last one."""

    @abc.abstractmethod
    def close(self, handle: Any) -> None:
        """The run is over."""


class NoProgressMeter(AbstractProgressMeter):
    """Shows nothing."""

    def start(self, total, desc):
        return None

    def update(self, handle, best, last):
        pass

    def close(self, handle):
        pass


class TqdmProgressMeter(AbstractProgressMeter):
    """A tqdm bar over trials, with the best and the last real cost."""

    def __init__(self, leave: bool = True):
        self.leave = leave

    def start(self, total, desc, unit: str = "trial"):
        from tqdm.auto import tqdm

        what = "real trials" if unit == "trial" else f"{unit}s"
        return tqdm(total=total, desc=f"{desc}: {what}", unit=unit, leave=self.leave)

    def update(self, handle, best, last):
        handle.update(1)
        handle.set_postfix(best=f"{best:.4g}", last=f"{last:.4g}")

    def close(self, handle):
        handle.close()


class TextProgressMeter(AbstractProgressMeter):
    """One plain line per trial (no carriage returns): for logs and CI.

    Args:
        file: where to write (default ``sys.stderr``).
    """

    def __init__(self, file=None):
        self.file = file

    def start(self, total, desc, unit: str = "trial"):
        return {"desc": desc, "total": total, "n": 0, "unit": unit}

    def update(self, handle, best, last):
        handle["n"] += 1
        print(f"{handle['desc']}: {handle.get('unit', 'trial')} {handle['n']}/{handle['total']}  last {last:.6g}  "
              f"best {best:.6g}",
              file=self.file or sys.stderr, flush=True)

    def close(self, handle):
        pass


def _interactive() -> bool:
    return bool(getattr(sys.stderr, "isatty", lambda: False)()) or "ipykernel" in sys.modules


def progress_meter(progress) -> AbstractProgressMeter:
    """A meter from ``progress``: a meter itself, ``True`` (tqdm), ``False`` (none) or ``None`` (tqdm when
    interactive: a terminal or Jupyter; else [`TextProgressMeter`][jaxrl_approx.systems.TextProgressMeter], one line per
        trial on stderr)."""
    if isinstance(progress, AbstractProgressMeter):
        return progress
    if progress is None:
        return TqdmProgressMeter() if _interactive() else TextProgressMeter()
    if isinstance(progress, bool):
        return TqdmProgressMeter() if progress else NoProgressMeter()
    raise TypeError(f"progress must be True, False, None or an AbstractProgressMeter, got {progress!r}.")
