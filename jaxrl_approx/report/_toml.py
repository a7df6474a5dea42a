r"""A scenario configuration as an editable TOML file ([`scenario_toml`][jaxrl_approx.report.scenario_toml]).

Python reads TOML (``tomllib``) but does not write it; the configuration is a
small, fixed shape (tables of numbers, lists of numbers, lists of points, one
level of inline tables), so it is written here, with a comment for each
section, rather than with a further dependency (``tomli-w`` writes no
comments). Floats are written with ``repr``, which reads back to the same
float, so ``Scenario.from_file`` of the dump is the scenario dumped.
"""

from __future__ import annotations

import json
import math
import textwrap
from typing import Any

#: A comment written above each section of the file.
SECTION_NOTES = {
    "craft": "The approximate model the planner believes (CraftParams): the crude model.",
    "true_craft": "The real craft (TrueCraftParams): what the flights are flown on. mismatch scales every "
                  "named difference from the model (0: the model is right).",
    "deck": "The terrain: vertices [x_m, y_m] from left to right; the pads as {x_m, half_width_m}; the hull's "
            "corner points [x_m, y_m] in the craft's frame.",
    "waypoints": "The reference: hand-placed waypoints at times t_s, resampled on the control grid.",
    "costs.tracking": "Following the reference: position, velocity and attitude weights.",
    "costs.effort": "Control effort around hover: weights of (thrust, torque).",
    "costs.smoothness": "Jerk and angular rate.",
    "costs.clearance": "Keeping the hull clear of the deck (a soft barrier, faded out over the pads).",
    "costs.landing": "The terminal cost: landing on the pad, level and at rest.",
    "wind": "Wind and actuator noise on the real craft (WindParams): level none, light, moderate or strong; "
            "the values below override the level's. Any wind makes every trial a draw of a jax.random key.",
}

_TOP_NOTES = {
    "name": "the report's heading; default: the file's name without its extension",
    "horizon": "control steps; default: the waypoints' duration / craft.dt_s",
    "start": "[x, y, theta, vx, vy, omega]; default: at rest on the start pad",
}


def _scalar(value: Any, where: str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # a JSON string is a TOML basic string
    if hasattr(value, "item") and getattr(value, "ndim", None) == 0:  # a NumPy scalar
        return _scalar(value.item(), where)
    raise TypeError(f"scenario key '{where}' holds a {type(value).__name__}, which a scenario file cannot hold.")


def _value(value: Any, where: str) -> str:
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_value(v, f'{where}.{k}')}" for k, v in value.items()) + " }"
    if isinstance(value, (list, tuple)) or hasattr(value, "tolist") and getattr(value, "ndim", 0) > 0:
        items = list(value.tolist() if hasattr(value, "tolist") else value)
        inner = [_value(v, f"{where}[{i}]") for i, v in enumerate(items)]
        if items and isinstance(items[0], (list, tuple)) and len(items) > 3:
            return "[\n" + "".join(f"    {v},\n" for v in inner) + "]"  # one point a line
        return "[" + ", ".join(inner) + "]"
    return _scalar(value, where)


def _tables(config: dict, prefix: str = "") -> list[tuple[str, dict]]:
    """``(dotted name, its scalar keys)`` for every table, parents before children."""
    out = []
    for key, value in config.items():
        if not isinstance(value, dict):
            continue
        name = f"{prefix}{key}"
        leaves = {k: v for k, v in value.items() if not _is_table(v, f"{name}.{k}")}
        if leaves:
            out.append((name, leaves))
        out += _tables({k: v for k, v in value.items() if k not in leaves}, f"{name}.")
    return out


def _is_table(value: Any, name: str) -> bool:
    """A nested dict is a section of its own when its name has a note (``costs.tracking``); else inline."""
    return isinstance(value, dict) and (name in SECTION_NOTES or any(n.startswith(name + ".") for n in SECTION_NOTES))


def _comment(text: str) -> list[str]:
    return [f"# {line}" for line in textwrap.wrap(text, 98)]


def scenario_toml(config: dict, header: str = "", defaults: dict | None = None) -> str:
    """The TOML text of a scenario configuration (``to_config``).

    ``None`` values (``horizon``, ``start``: "take the default") are written as
    comments, with the value they take from ``defaults`` when given there.
    ``header`` lines come first, as comments.

    Examples:
        >>> print(scenario_toml({"name": "x", "horizon": None, "craft": {"mass_kg": 1.0}}, defaults={"horizon": 40}))
        name = "x"
        # horizon = 40  # control steps; default: the waypoints' duration / craft.dt_s
        <BLANKLINE>
        # The approximate model the planner believes (CraftParams): the crude model.
        [craft]
        mass_kg = 1.0
        <BLANKLINE>
    """
    lines = [f"# {h}" if h else "#" for h in header.splitlines()]
    lines += [""] if lines else []
    for key, value in config.items():
        if isinstance(value, dict):
            continue
        if value is None:
            shown = _value((defaults or {})[key], key) if key in (defaults or {}) else "..."
            lines.append(f"# {key} = {shown}  # {_TOP_NOTES.get(key, 'default')}")
        else:
            lines.append(f"{key} = {_value(value, key)}")
    for name, leaves in _tables(config):
        lines.append("")
        if name in SECTION_NOTES:
            lines += _comment(SECTION_NOTES[name])
        lines.append(f"[{name}]")
        lines += [f"{k} = {_value(v, f'{name}.{k}')}" for k, v in leaves.items()]
    return "\n".join(lines) + "\n"
