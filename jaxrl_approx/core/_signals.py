r"""Interrupts that always stop a run: SIGINT and SIGTERM raise [`Interrupted`][jaxrl_approx.core.Interrupted], and are
remembered.

Python turns SIGINT into a ``KeyboardInterrupt`` wherever the main thread is; raised inside a callback
the interpreter calls on its own (a garbage-collection callback of XLA's), it is printed as "Exception
ignored in ..." and lost, and the run goes on. ``stop_on_signals`` installs handlers that raise
[`Interrupted`][jaxrl_approx.core.Interrupted] at once (the usual case) and also record the signal, so that
``check_interrupt``, called at safe points (every recorded real trial, before a report is written), raises it again
until the run has stopped. SIGTERM is handled the same way (by default it would end the process without a word).
"""

from __future__ import annotations

import contextlib
import signal
import threading

#: The signals ``stop_on_signals`` handles.
SIGNALS = (signal.SIGINT, signal.SIGTERM)

_pending: list[int] = []


class Interrupted(KeyboardInterrupt):
    """A run stopped by a signal; ``exit_status`` is the shell's ``128 + signal number`` (130, 143)."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(signal.Signals(self.signum).name)

    @property
    def signal_name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_status(self) -> int:
        return 128 + self.signum


def _handler(signum, frame) -> None:
    _pending.append(int(signum))
    raise Interrupted(signum)


def _record_only(signum, frame) -> None:
    _pending.append(int(signum))


def hold_signals() -> None:
    """While a stopped run says so and closes its files: a further SIGINT or SIGTERM is recorded, not raised
    (under ``stop_on_signals``, which restores the previous handlers at its end)."""
    if threading.current_thread() is threading.main_thread() and _pending:
        for s in SIGNALS:
            signal.signal(s, _record_only)


def pending_interrupt() -> Interrupted | None:
    """The first signal received under ``stop_on_signals``, as an [`Interrupted`][jaxrl_approx.core.Interrupted]
    (``None`` if none)."""
    return Interrupted(_pending[0]) if _pending else None


def check_interrupt() -> None:
    """A safe point: raise [`Interrupted`][jaxrl_approx.core.Interrupted] when a handled signal has come (even if its
    first raise was swallowed); nothing otherwise, and nothing outside ``stop_on_signals``."""
    if _pending:
        raise Interrupted(_pending[0])


@contextlib.contextmanager
def stop_on_signals():
    """Within the block, SIGINT and SIGTERM raise [`Interrupted`][jaxrl_approx.core.Interrupted] and every later
    ``check_interrupt`` raises it again; the previous handlers come back after it. Off the main thread (where Python
    cannot set handlers) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in SIGNALS}
    _pending.clear()
    try:
        for s in SIGNALS:
            signal.signal(s, _handler)
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        _pending.clear()
