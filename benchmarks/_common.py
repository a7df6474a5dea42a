"""What every benchmark script shares: markdown tables, the git commit and the library's uncommitted files,
a stopwatch, JSON-safe numbers and the JSON files.

The scripts run as ``python benchmarks/<name>.py``, so this folder is on ``sys.path`` and they import it as
``from _common import ...``.
"""

from __future__ import annotations

import json
import math
import subprocess
import time
from pathlib import Path

from tabulate import tabulate

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


def md_table(header, rows) -> str:
    """A GitHub-flavoured markdown table of ``rows`` under ``header``; every cell is written as ``str(cell)``
    (no number parsing or reformatting: format the numbers before)."""
    return tabulate([[str(c) for c in row] for row in rows], headers=[str(h) for h in header], tablefmt="github",
                    disable_numparse=True)


def git_commit(short: bool = False) -> str | None:
    """The checkout's ``HEAD`` commit (abbreviated with ``short``), or ``None`` outside a git checkout."""
    try:
        out = subprocess.run(["git", "rev-parse", *(["--short"] if short else []), "HEAD"], capture_output=True,
                             text=True, check=True, cwd=ROOT).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return out or None


def dirty_library() -> list[str]:
    """The library's files with uncommitted changes (``git status --porcelain`` lines; the checkout may be
    shared). Read it at start-up, just after the library was imported: what the run used."""
    try:
        return subprocess.run(["git", "status", "--porcelain", "--", "jaxrl_approx"], capture_output=True,
                              text=True, check=True, cwd=ROOT).stdout.split("\n")[:-1]
    except (OSError, subprocess.CalledProcessError):
        return []


class Stopwatch:
    """Wall-clock seconds since it was made (``time.perf_counter``): ``clock = Stopwatch(); ...; clock()``."""

    def __init__(self):
        self.start = time.perf_counter()

    def __call__(self) -> float:
        return time.perf_counter() - self.start


def json_float(v) -> float | None:
    """A JSON-safe float: ``None`` for ``None``, ``inf`` and ``NaN``."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def fmt(v, spec: str = "{:.4g}") -> str:
    """``spec.format(v)``, or ``—`` for a missing value."""
    return "—" if v is None else spec.format(v)


def write_json(path: Path, data, *, indent: int | None = 1, compact: bool = False, default=None) -> None:
    """Write ``data`` as JSON with a final newline: indented by ``indent``, or on one line without spaces
    (``compact``, for a file of thousands of episodes); ``default`` as in ``json.dumps``."""
    text = json.dumps(data, separators=(",", ":")) if compact else json.dumps(data, indent=indent, default=default)
    Path(path).write_text(text + "\n")
