r"""Up-front resource checks: refuse a problem whose arrays cannot fit in memory, before allocating them.

A DDP solve of horizon ``H`` with ``n`` states and ``m`` controls (``p = n + m``)
keeps, per step, the derivatives ``f_z (n, p)``, ``l_z (p)``, ``l_zz (p, p)``,
the homogeneous quadratics of the backward pass ``(1+n, 1+p)`` and
``(1+p, 1+p)``, the gains ``(m, 1+n)``, and the trajectories of a line-search
round (``batch`` rollouts of ``n + m`` numbers). :func:`ddp_bytes` counts them
in float64 and doubles the total for XLA's temporaries. :func:`check_memory`
compares an estimate with the memory available to the process (``MemAvailable``
of ``/proc/meminfo`` or ``os.sysconf``, and a cgroup limit where there is one).
"""

from __future__ import annotations

import os
from pathlib import Path

_SAFETY = 2


class ResourceError(ValueError):
    """A problem too large for this machine (the message gives the estimate and the limit)."""


def ddp_bytes(horizon: int, n: int, m: int, batch: int = 3) -> int:
    """Estimated bytes of a DDP solve's arrays: ``8 · 2 · H · (per-step numbers)`` (module docstring)."""
    p = n + m
    per_step = (3 * (1 + n) * (1 + p) + (1 + p) ** 2 + 2 * n * p + 3 * p * p + 3 * p + 2 * m * (1 + n)
                + 2 * batch * (n + m) + 16)
    return int(8 * _SAFETY * int(horizon) * per_step)


def _cgroup_room() -> int | None:
    base = Path("/sys/fs/cgroup")
    try:
        limit = (base / "memory.max").read_text().strip()
        if limit == "max":
            return None
        return int(limit) - int((base / "memory.current").read_text().strip())
    except (OSError, ValueError):
        return None


def available_bytes() -> int | None:
    """Memory this process can still use (bytes), or ``None`` when the system does not say."""
    room = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                room = int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        room = None
    if room is None:
        try:
            room = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            room = None
    cgroup = _cgroup_room()
    if cgroup is not None:
        room = cgroup if room is None else min(room, cgroup)
    return room


def _gib(b: float) -> str:
    return f"{b / 2**30:.3g} GiB"


def check_memory(need: int, what: str, hint: str = "") -> None:
    """Raise :class:`ResourceError` when ``need`` bytes exceed the memory available (``what`` names the use)."""
    room = available_bytes()
    if room is not None and need > room:
        raise ResourceError(f"{what} needs about {_gib(need)} of memory but only {_gib(room)} is available"
                            f"{'; ' + hint if hint else '.'}")


def check_ddp_memory(horizon: int, n: int, m: int, batch: int = 3, name: str = "horizon") -> None:
    """:func:`check_memory` of :func:`ddp_bytes` for a problem of ``horizon`` steps."""
    need = ddp_bytes(horizon, n, m, batch)
    check_memory(need, f"a DDP solve with {name} {horizon:,} (n = {n} states, m = {m} controls; estimate "
                       f"8 B x 2 x H x {need // (16 * max(int(horizon), 1)):,} numbers per step)",
                 f"shorten the {name} or use a machine with more memory.")


def trial_bytes(horizon: int, n: int = 1, m: int = 1) -> int:
    """Estimated bytes one recorded real trial keeps in memory: its states ``(H+1, n)``, controls and rewards,
    and the policy's arrays (controls, states, gains ``(H, m, n)``), in float64, doubled for copies."""
    h = int(horizon)
    return int(8 * _SAFETY * ((h + 1) * n * 2 + h * m * 2 + h * m * n + h + 64))


def check_trials_memory(count: int, horizon: int, n: int = 1, m: int = 1, name: str = "budget") -> None:
    """:func:`check_memory` of ``count`` recorded trials of :func:`trial_bytes` (``name`` is the argument)."""
    each = trial_bytes(horizon, n, m)
    check_memory(int(count) * each, f"{name} = {int(count):,} real trials (each kept in memory: about "
                 f"{each / 1024:.3g} kB for horizon {int(horizon):,}, n = {n}, m = {m})",
                 f"lower {name}.")
