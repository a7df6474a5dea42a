"""Model corrections measured against each other on the mismatch sweep (issue: learning that holds up).

Run from the repository root (after ``learning_efficiency.py``, whose oracle it uses)::

    python benchmarks/learning_variants.py            # the 22-point sweep, ~5 min on 2 CPU cores (266 s measured)
    python benchmarks/learning_variants.py --quick    # three points

For each point of the one-factor sweep of ``learning_efficiency.py`` (same true crafts), the learning solver
``BiasCorrectedDDP`` with the sequential line search and budget 30 runs in these variants:

- ``bias``: the thesis's method (zero-order time-varying bias only; no identification of the problem's
  learnable leaves, which today's default adds: ``parameter_fit=None`` in every variant but ``default*``);
- ``first_order``: plus the Jacobian correction from the trials around the incumbent (``FirstOrderCorrection``);
- ``first_order_ridge0.001``: the same with a hundredth of the default ridge (``ridge=1e-3``, the default
  before: corrections shrunk less toward the crude model's Jacobians);
- ``continuation``: the bias, but a crashed incumbent's model continuation is not linearised around when it
  costs more than twice the real flight (``continuation_limit=2``);
- ``first_order+continuation``: both;
- ``bias+crash``: the bias, with a crash penalty on the real cost (``event_costs={"crash": 1e4}``) that the
  model does not see;
- ``bias+events``: the bias, with the model's crash test (``Scenario.problem(events=True)``: the screen's model
  rollouts stop where they enter the deck, as the real craft does) and no penalty;
- ``bias+events+crash``: both the model's crash test and the penalty;
- ``default`` and ``default+events``: today's default solver (identification, re-plan, first order) without
  and with the model's crash test, no penalty.

The crash penalty is about 40x a typical oracle cost (100-3500 here); a crashed flight's own cost, the
frozen wreck's tracking error, is already 1e5-1e7. Ratios are of the cost without the penalty.

Ratios are to the oracle of ``benchmarks/results/learning_efficiency.json`` (DDP on the true simulator, the
lowest of four warm starts). Writes ``learning_variants.json`` and ``learning_variants.md`` to ``--out``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

from _common import Stopwatch, write_json  # noqa: E402

import jaxrl_approx as ja  # noqa: E402
from jaxrl_approx.learning import (  # noqa: E402
    BiasCorrectedDDP,
    FirstOrderCorrection,
    LineSearch,
    Model,
    SequentialSearch,
    real_cost_function,
)

RESULTS = Path(__file__).resolve().parent / "results"
AXES = ("gravity", "mass", "inertia", "drag")  # the one-factor sweep's axes in learning_efficiency.json
# Every variant without identification (Model(fit=None)): the crude model's Jacobians corrected or not; each
# entry is the keywords of the solver's Model part.
# Today's defaults (identification, re-plan, first order) are measured in learning_efficiency.py.
_CRUDE = dict(fit=None, first_order=None)
VARIANTS = {
    "bias": dict(_CRUDE),
    "first_order": dict(_CRUDE, first_order=FirstOrderCorrection(always=True)),
    "first_order_ridge0.001": dict(_CRUDE, first_order=FirstOrderCorrection(ridge=1e-3, always=True)),
    "continuation": dict(_CRUDE, continuation_limit=2.0),
    "first_order+continuation": dict(_CRUDE, first_order=FirstOrderCorrection(always=True), continuation_limit=2.0),
    "bias+crash": dict(_CRUDE),
    "bias+events": dict(_CRUDE),
    "bias+events+crash": dict(_CRUDE),
    "default": {},
    "default+events": {},
}
CRASH_PENALTY = 1e4
#: Per variant: whether the model carries the deck's crash test (``Scenario.problem(events=...)``) and the event
#: costs ``learn`` adds to the real cost (default: neither).
SETUPS = {"bias+crash": (False, {"crash": CRASH_PENALTY}), "bias+events": (True, None),
          "bias+events+crash": (True, {"crash": CRASH_PENALTY}), "default+events": (True, None)}


def run_point(point: dict, budget: int) -> dict:
    sc = ja.Scenario.default().variant(true_craft=point["true_craft"])
    oracle = point["oracle"]["cost"]
    out = {"axis": point["axis"], "value": point["value"], "oracle": oracle, "pi0_ratio": point["pi0"]["cost"] / oracle}
    smooth = real_cost_function(sc.running_cost, sc.terminal_cost)  # the real cost without event terms
    for name, fields in VARIANTS.items():
        t = time.perf_counter()
        events, event_costs = SETUPS.get(name, (False, None))
        solver = BiasCorrectedDDP(search=LineSearch(flying=SequentialSearch()), model=Model(**fields))
        r = ja.learn(sc.problem(events=events), sc.real_system(), budget=budget, progress=False, solver=solver,
                     event_costs=event_costs)
        m = ja.evaluate(r.trajectory, sc)
        crashed = sum(trial.event == "crash" for trial in r.trials)
        out[name] = {"ratio": smooth(r.trajectory.xs, r.trajectory.us) / oracle, "trials": r.trials_used,
                     "stop": r.stop_reason, "collision": bool(m["collision"]), "crashed_trials": crashed,
                     "seconds": round(time.perf_counter() - t, 1)}
    return out


def markdown(rows, meta) -> str:
    head = "| axis | value | pi0 / oracle | " + " | ".join(VARIANTS) + " |"
    lines = ["# Model corrections on the mismatch sweep", "",
             f"Generated by `benchmarks/learning_variants.py` on {meta['date']} (jax {meta['jax']}, float64); runtime "
             f"{meta['runtime_s']:.0f} s. Learned cost / oracle after at most {meta['budget']} real trials "
             "(sequential line search); `*`: the learned flight collides; (n) trials used.", "",
             head, "|" + "---|" * (3 + len(VARIANTS))]
    for r in rows:
        cells = [f"{r[v]['ratio']:.4g}{'*' if r[v]['collision'] else ''} ({r[v]['trials']})" for v in VARIANTS]
        lines.append(f"| {r['axis']} | {r['value']:g} | {r['pi0_ratio']:.3g} | " + " | ".join(cells) + " |")
    lines += ["", "| variant | points within 1.02x | within 1.1x | worse than pi0 | colliding | crashed trials "
              "| trials | seconds |", "|---|---|---|---|---|---|---|---|"]
    for v in VARIANTS:
        ratios = [r[v]["ratio"] for r in rows]
        crashed = sum(r[v].get("crashed_trials", 0) for r in rows)
        lines.append(f"| {v} | {sum(x <= 1.02 for x in ratios)} / {len(rows)} | {sum(x <= 1.1 for x in ratios)} | "
                     f"{sum(r[v]['ratio'] > r['pi0_ratio'] for r in rows)} | {sum(r[v]['collision'] for r in rows)} "
                     f"| {crashed} | {sum(r[v]['trials'] for r in rows)} | {sum(r[v]['seconds'] for r in rows):.0f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="three sweep points only")
    p.add_argument("--budget", type=int, default=30)
    p.add_argument("--out", default=str(RESULTS))
    args = p.parse_args(argv)
    sweep = json.loads((RESULTS / "learning_efficiency.json").read_text())["sweep"]
    sweep = [point for point in sweep if point["axis"] in AXES]  # the one-factor sweep, not the two-factor grid
    if args.quick:
        sweep = sweep[:1] + sweep[8:10]
    clock = Stopwatch()
    rows = []
    for point in sweep:
        rows.append(run_point(point, args.budget))
        r = rows[-1]
        print(f"{r['axis']:8s} {r['value']:<5g} " + "  ".join(f"{v} {r[v]['ratio']:.4g}" for v in VARIANTS), flush=True)
    meta = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), "jax": jax.__version__,
            "budget": args.budget, "runtime_s": clock(), "quick": args.quick}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "learning_variants.json", {**meta, "rows": rows})
    (out / "learning_variants.md").write_text(markdown(rows, meta))
    print(markdown(rows, meta))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
