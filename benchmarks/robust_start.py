"""Robust start: does ``ddp.solve`` converge from a warm start with per-step noise added?

Run from the repository root::

    python benchmarks/robust_start.py            # 3 noise levels x 20 seeds (~2 min on 2 CPU cores)
    python benchmarks/robust_start.py --seeds 3  # a smoke run

The start is the default scenario's warm start (``Scenario.default().initial_controls()``,
the autopilot flown in the approximate model) plus per-step Gaussian noise:
thrust sigma = s x hover thrust, torque sigma = s x hover thrust / 25, for
s = 0.5, 1, 2 and seeds 0.. (``jax.random.PRNGKey(seed)``). Each start is solved by
``ddp.solve(scenario.approx, ..., lower, upper)`` with its defaults, once with
the feasibility phase (the default) and once without it; a start counts as
converged when the status is ``successful`` and the cost is within 1e-6
(relative) of the solve from the clean warm start.

Writes ``robust_start.json`` (every start: status, cost, relative difference,
iterations, wall time) and ``robust_start.md`` (the table) to ``--out``
(default ``benchmarks/results``). Costs are in float64.
"""

from __future__ import annotations

import argparse
import datetime
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
from _common import Stopwatch, git_commit, write_json  # noqa: E402

import jaxrl_approx as ja  # noqa: E402
from jaxrl_approx import ddp  # noqa: E402

LEVELS = (0.5, 1.0, 2.0)
RTOL = 1e-6


def noisy_start(scenario, s: float, seed: int):
    """The warm start plus per-step noise (thrust sigma s x hover, torque sigma s x hover / 25)."""
    us0 = scenario.initial_controls()
    hover = float(scenario.approx.params.hover_thrust_N)
    sigma = jnp.array([s * hover, s * hover / 25])
    return us0 + jax.random.normal(jax.random.PRNGKey(seed), us0.shape, us0.dtype) * sigma


def solve(scenario, us0, feasibility_phase: bool = True):
    return ddp.solve(scenario.approx, scenario.running_cost, scenario.terminal_cost, scenario.x0, us0,
                     lower=scenario.lower, upper=scenario.upper, throw=False, feasibility_phase=feasibility_phase)


def run_one(scenario, reference: float, s: float, seed: int, feasibility_phase: bool) -> dict:
    us0 = noisy_start(scenario, s, seed)
    t = time.perf_counter()
    sol = solve(scenario, us0, feasibility_phase)
    cost = float(sol.cost)
    wall = time.perf_counter() - t
    rel = abs(cost - reference) / abs(reference)
    ok = bool(sol.result == ddp.RESULTS.successful) and rel <= RTOL
    status = "successful" if bool(sol.result == ddp.RESULTS.successful) else _status_name(sol)
    return dict(s=s, seed=seed, feasibility_phase=feasibility_phase, converged=ok, status=status, cost=cost,
                relative_difference=rel, iterations=int(sol.iterations), wall_s=wall)


def _status_name(sol) -> str:
    for name in ("max_iterations", "line_search_failed", "nonfinite", "regularisation_exhausted"):
        if bool(sol.result == getattr(ddp.RESULTS, name)):
            return name
    return "unknown"


def table(rows: list[dict], seeds: int) -> str:
    lines = ["| noise s | feasibility phase | converged | worst relative cost difference (converged) | statuses |",
             "|---:|---|---:|---:|---|"]
    for phase in (True, False):
        for s in LEVELS:
            sel = [r for r in rows if r["s"] == s and r["feasibility_phase"] == phase]
            good = [r["relative_difference"] for r in sel if r["converged"]]
            statuses = sorted({r["status"] for r in sel})
            worst = f"{max(good):.2e}" if good else "—"
            lines.append(f"| {s:g} | {'on' if phase else 'off'} | {len(good)} of {len(sel)} | {worst} | "
                         f"{', '.join(statuses)} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args(argv)
    scenario = ja.Scenario.default()
    clock = Stopwatch()
    clean = solve(scenario, scenario.initial_controls())
    reference = float(clean.cost)
    rows = [run_one(scenario, reference, s, seed, phase) for phase in (True, False) for s in LEVELS
            for seed in range(args.seeds)]
    summary = {f"s={s:g}": sum(r["converged"] for r in rows if r["s"] == s and r["feasibility_phase"])
               for s in LEVELS}
    worst = max((r["relative_difference"] for r in rows if r["converged"] and r["feasibility_phase"]), default=None)
    out = dict(clean_cost=reference, clean_iterations=int(clean.iterations), rtol=RTOL, seeds=args.seeds,
               converged_with_phase=summary, worst_relative_difference=worst, rows=rows,
               wall_s=clock(), commit=git_commit(short=True) or "unknown", machine=platform.platform(),
               date=datetime.date.today().isoformat())
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "robust_start.json", out, indent=2)
    md = (f"# Robust start\n\n`python benchmarks/robust_start.py --seeds {args.seeds}` (commit {out['commit']}, "
          f"{out['date']}, {out['wall_s']:.0f} s). Clean warm start: cost {reference:.12g} in "
          f"{out['clean_iterations']} iterations. Converged = status successful and cost within {RTOL:g} "
          f"(relative) of it.\n\n" + table(rows, args.seeds))
    (args.out / "robust_start.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
