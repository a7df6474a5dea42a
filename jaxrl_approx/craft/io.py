r"""Control files and state logs: plain-text "DAT" tables, and replaying them.

The thesis fed its controls to the game as a DAT file read in place of the
joystick. Here that file is a whitespace-separated table, one line per control
step::

    # jaxrl_approx controls: time_s thrust_N torque_N_m (dt_s = 0.1)
    0 9 0
    0.10000000000000001 9.5 -0.01
    ...

- Control files (``write_controls`` / ``read_controls``): columns
  ``time_s thrust_N torque_N_m``; row ``k`` is the control held over
  ``[k dt, (k+1) dt)``.
- State logs (``write_states`` / ``read_states``): columns
  ``time_s x_m y_m theta_rad vx_m_s vy_m_s omega_rad_s``; row ``k`` is the
  state at ``k dt``.

Rules for both: ``#`` starts a comment (to the end of the line), blank lines
are ignored, every other line has exactly the table's columns, all finite
plain decimal numbers (``9``, ``-0.5``, ``1e-3``; not ``9_0``, which Python's
``float`` would read as 90, nor ``inf`` or ``nan``). Times start at 0 and advance by one uniform step ``dt`` (relative
tolerance 1e-9); ``dt`` is the writer's header value (``dt_s = ...``) when
present, otherwise ``t_1 - t_0``. A line that breaks a rule raises
``DataFileError`` naming the file, the line number and the fault.
Writers use Python's ``repr`` of each float, the shortest text that reads back to the
same float64 (``59.7``, not ``59.700000000000003``), and replace the file
atomically (a temporary file in the same directory, then ``os.replace``).

``replay_controls`` flies a control file (or array) open loop on the true
simulator from the scenario's start state through [`rollout`][jaxrl_approx.core.rollout];
the trajectory is exactly as long as the file (no padding, no truncation).
A state log has no controls: evaluate it as ``Trajectory(xs=xs, us=None)``
(``state_trajectory``), for which the work criteria are ``nan``.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ..core._files import atomic_write_text
from ..core._rollout import Trajectory, rollout
from ._craft import CONTROL_NAMES, STATE_NAMES

CONTROL_COLUMNS = ("time_s",) + CONTROL_NAMES
STATE_COLUMNS = ("time_s",) + STATE_NAMES
_DT_HEADER = re.compile(r"dt_s\s*=\s*([^\s)]+)")
_TIME_RTOL = 1e-9
_NUMBER = re.compile(r"^[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?$")  # ASCII digits only
_NONFINITE = re.compile(r"^[+-]?(?:inf|infinity|nan)$", re.IGNORECASE)


class DataFileError(ValueError):
    """A control file or state log that cannot be read (the message says where and why)."""


def _parse_number(field: str, where: str) -> float:
    """A plain decimal number (``9``, ``-0.5``, ``1e-3``), finite; not what else Python's ``float`` reads
    (``9_0`` is 90 to it, so are non-ASCII digits; ``infinity``, ``nan``)."""
    if _NUMBER.match(field):
        v = float(field)
        if math.isfinite(v):
            return v
    if _NONFINITE.match(field) or _NUMBER.match(field):
        raise DataFileError(f"{where} = {field!r} is not finite.")
    hint = " (digit separators such as '_' are not allowed)" if "_" in field else ""
    raise DataFileError(f"{where} = {field!r} is not a number{hint}.")


def _check_dt(dt_s, name: str = "dt_s") -> float:
    try:
        dt = float(dt_s)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number of seconds, got {dt_s!r}.") from None
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"{name} must be a finite positive number of seconds, got {dt!r}.")
    return dt


def _write_table(path, columns: tuple[str, ...], kind: str, data, dt_s, data_name: str) -> Path:
    dt = _check_dt(dt_s)
    arr = np.asarray(data, dtype=np.float64)
    n_cols = len(columns) - 1
    if arr.ndim != 2 or arr.shape[1] != n_cols or arr.shape[0] < 1:
        raise ValueError(
            f"{data_name} must have shape (rows >= 1, {n_cols}) for columns {' '.join(columns[1:])}, "
            f"got {arr.shape}."
        )
    if not np.all(np.isfinite(arr)):
        row = int(np.argmin(np.all(np.isfinite(arr), axis=1)))
        raise ValueError(f"{data_name} is not finite at row {row}; a {kind} file holds finite numbers only.")
    path = Path(path)
    t = [float("%.12g" % (k * dt)) for k in range(arr.shape[0])]  # 59.9, not 599 * 0.1 = 59.900000000000006
    lines = [f"# jaxrl_approx {kind}: {' '.join(columns)} (dt_s = {dt!r})\n"]
    lines += [" ".join(repr(float(v)) for v in (tk, *row)) + "\n" for tk, row in zip(t, arr)]
    atomic_write_text(path, "".join(lines), make_parents=False)
    return path


def _read_text(path: Path, where: str) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DataFileError(f"{where} does not exist.") from None
    except IsADirectoryError:
        raise DataFileError(f"{where} is a directory, not a file.") from None
    except UnicodeDecodeError as e:
        raise DataFileError(f"{where} is not a UTF-8 text file ({e.reason} at byte {e.start}).") from None
    except OSError as e:
        raise DataFileError(f"{where} cannot be read: {e.strerror or e}.") from None


def _read_table(path, columns: tuple[str, ...], kind: str) -> tuple[np.ndarray, float]:
    path = Path(path)
    where = f"{kind} file '{path}'"
    text = _read_text(path, where)

    header_dt = None
    rows, line_nos = [], []
    for no, raw in enumerate(text.splitlines(), start=1):
        body, _, comment = raw.partition("#")
        if header_dt is None and not rows and comment:
            m = _DT_HEADER.search(comment)
            if m:
                try:
                    if not _NUMBER.match(m.group(1)):
                        raise ValueError(m.group(1))
                    header_dt = _check_dt(m.group(1))
                except ValueError:
                    raise DataFileError(f"{where}, line {no}: header dt_s = {m.group(1)!r} is not a positive "
                                        "number.") from None
        fields = body.split()
        if not fields:
            continue
        if len(fields) != len(columns):
            raise DataFileError(
                f"{where}, line {no}: expected {len(columns)} columns ({' '.join(columns)}), got {len(fields)}."
            )
        values = [_parse_number(field, f"{where}, line {no}: {name}") for name, field in zip(columns, fields)]
        rows.append(values)
        line_nos.append(no)
    if not rows:
        raise DataFileError(f"{where} holds no data lines (only comments or blank lines).")

    table = np.asarray(rows, dtype=np.float64)
    t = table[:, 0].tolist()  # Python floats: messages print 0.25, not np.float64(0.25)
    if t[0] != 0.0:
        raise DataFileError(f"{where}, line {line_nos[0]}: the first time must be 0 s, got {t[0]!r}.")
    if header_dt is not None:
        dt = header_dt
    elif len(t) >= 2:
        dt = t[1] - t[0]
    else:
        raise DataFileError(f"{where} has one line and no 'dt_s = ...' header: the time step is unknown.")
    for k in range(1, len(t)):
        if t[k] <= t[k - 1]:
            raise DataFileError(
                f"{where}, line {line_nos[k]}: time {t[k]!r} s does not come after {t[k - 1]!r} s "
                f"(line {line_nos[k - 1]}); rows must be in time order."
            )
        expected = k * dt
        if abs(t[k] - expected) > _TIME_RTOL * max(1.0, expected):
            raise DataFileError(
                f"{where}, line {line_nos[k]}: time {t[k]!r} s breaks the uniform step dt = {dt!r} s "
                f"(expected {expected!r} s)."
            )
    return table[:, 1:], dt


def sniff(path) -> str:
    """``"controls"`` or ``"states"``: the kind of a data file, from its first data line's column count.

    Raises:
        DataFileError: unreadable file, no data line, or a column count that is neither kind's.
    """
    path = Path(path)
    where = f"data file '{path}'"
    text = _read_text(path, where)
    for no, raw in enumerate(text.splitlines(), start=1):
        fields = raw.partition("#")[0].split()
        if not fields:
            continue
        if len(fields) == len(CONTROL_COLUMNS):
            return "controls"
        if len(fields) == len(STATE_COLUMNS):
            return "states"
        raise DataFileError(
            f"{where}, line {no}: expected {len(CONTROL_COLUMNS)} columns ({' '.join(CONTROL_COLUMNS)}) for a "
            f"control file or {len(STATE_COLUMNS)} ({' '.join(STATE_COLUMNS)}) for a state log, got {len(fields)}."
        )
    raise DataFileError(f"{where} holds no data lines (only comments or blank lines).")


def write_controls(path, us, dt_s) -> Path:
    """Write controls ``us (H, 2)`` as a control file (``time_s thrust_N torque_N_m``).

    Args:
        path: destination; replaced atomically.
        us: controls, one row per step.
        dt_s: control step (s).

    Returns:
        The path written.
    """
    return _write_table(path, CONTROL_COLUMNS, "controls", us, dt_s, "us")


def read_controls(path) -> tuple[np.ndarray, float]:
    """Read a control file.

    Args:
        path: the file.

    Returns:
        ``(us, dt_s)``: controls ``(H, 2)`` (float64) and the control step.

    Raises:
        DataFileError: the file is missing or unreadable, or a line breaks the
            format (the message gives the line number).
    """
    return _read_table(path, CONTROL_COLUMNS, "controls")


def write_states(path, xs, dt_s) -> Path:
    """Write states ``xs (K+1, 6)`` as a state log (``time_s x_m y_m theta_rad vx_m_s vy_m_s omega_rad_s``).

    Args:
        path: destination; replaced atomically.
        xs: states, one row per sample.
        dt_s: sample step (s).

    Returns:
        The path written.
    """
    return _write_table(path, STATE_COLUMNS, "states", xs, dt_s, "xs")


def read_states(path) -> tuple[np.ndarray, float]:
    """Read a state log.

    Returns:
        ``(xs, dt_s)``: states ``(K+1, 6)`` (float64) and the sample step.

    Raises:
        DataFileError: as ``read_controls``.
    """
    return _read_table(path, STATE_COLUMNS, "states")


def state_trajectory(xs) -> Trajectory:
    """A state-only [`Trajectory`][jaxrl_approx.core.Trajectory] (``us = None``) for evaluation and plots."""
    xs = np.asarray(xs, dtype=np.float64)
    if xs.ndim != 2 or xs.shape[1] != len(STATE_NAMES):
        raise ValueError(f"xs must have shape (K+1, {len(STATE_NAMES)}), got {xs.shape}.")
    return Trajectory(xs=jnp.asarray(xs), us=None)


def replay_controls(controls, scenario, dynamics=None) -> Trajectory:
    """Replay a control file or array open loop from ``scenario.x0``.

    Args:
        controls: a control file path, or controls ``(H, 2)``. The flight has
            exactly the file's ``H`` steps, whatever ``scenario.horizon`` is.
        scenario: the start state, the control step and the true simulator.
        dynamics: the system to fly; default ``scenario.true``.

    Returns:
        The [`Trajectory`][jaxrl_approx.core.Trajectory] (one real trial on the true craft).

    Raises:
        DataFileError: the file cannot be read.
        ValueError: the file's ``dt_s`` differs from ``scenario.dt_s``, or the
            array has the wrong shape.
    """
    if isinstance(controls, (str, os.PathLike)):
        us, dt = read_controls(controls)
        if abs(dt - scenario.dt_s) > _TIME_RTOL * scenario.dt_s:
            raise ValueError(
                f"control file '{controls}' has dt_s = {dt!r} s but the scenario steps at {scenario.dt_s!r} s; "
                "resample the controls or use a scenario with that step."
            )
    else:
        us = np.asarray(controls, dtype=np.float64)
        if us.ndim != 2 or us.shape[1] != len(CONTROL_NAMES):
            raise ValueError(f"controls must have shape (H, {len(CONTROL_NAMES)}), got {us.shape}.")
    dynamics = scenario.true if dynamics is None else dynamics
    return rollout(dynamics, jnp.asarray(scenario.x0), jnp.asarray(us))
