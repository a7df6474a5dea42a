"""Unseen true crafts: every real-craft parameter drawn at once, nobody tuned on them.

Run from the repository root::

    python benchmarks/unseen_crafts.py               # 24 crafts (~3 min on 2 cores)
    python benchmarks/unseen_crafts.py --draw wide   # 24 crafts from the wider intervals (~4 min)
    python benchmarks/unseen_crafts.py --quick       # 3 crafts, budget 5 (~1 min)
    python benchmarks/unseen_crafts.py --draw wide --seed 2028   # 24 more from the wide intervals

Writes ``unseen_crafts.json`` and ``unseen_crafts.md`` (``unseen_crafts_wide.*`` for ``--draw wide``) to
``--out`` (default ``benchmarks/results``).

The mismatch sweep and grid of ``learning_efficiency.py`` move one or two parameters of the true craft
at a time, on the points the defaults were chosen on. Here each of ``N`` true crafts draws all seven of
its parameters together, uniformly over :data:`RANGES` (from a fixed seed, so the set is reproducible
but was not looked at before the defaults were fixed): gravity (the model keeps 9.0 m/s², so errors of
0-22 %), mass, inertia, linear and rotational drag (the model has none), a thrust-line misalignment and
actuator saturation. A draw the scenario refuses (a craft that cannot hover) is drawn again and counted.
Every craft is learned with ``learn``'s defaults (budget 30), with the sequential and the parallel
line search; the oracle is iLQR on the true simulator from three warm starts (both learned policies and
the autopilot), the lowest.

``--draw wide`` draws 24 other crafts (seed 2027) from :data:`WIDE`: each interval about twice as wide,
gravity errors of -11 % to +33 %, up to 1.5 times the mass, 3.5 times the inertia, twice the misalignment
and saturation down to 70 %, drawn after the defaults were fixed, to see where they stop holding.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import learning_efficiency as le  # noqa: E402  (benchmarks/ is the script's folder)
import numpy as np  # noqa: E402
from _common import Stopwatch, dirty_library, fmt, git_commit, json_float, write_json  # noqa: E402

from jaxrl_approx import PilotResult, Scenario, ScenarioError  # noqa: E402
from jaxrl_approx import sweep as batch_sweep  # noqa: E402
from jaxrl_approx.learning import BiasCorrectedDDP  # noqa: E402
from jaxrl_approx.pilots import ApproxModelPilot, AutopilotPilot  # noqa: E402

#: The interval each true-craft parameter is drawn from (the model: 9.0 m/s², 1.0 kg, 0.1 kg m², no drag,
#: no misalignment, full actuator limits).
RANGES = {"gravity_m_s2": (9.0, 11.5), "mass_kg": (0.9, 1.35), "inertia_kg_m2": (0.07, 0.25),
          "drag_N_s_m": (0.0, 0.2), "rot_drag_N_m_s": (0.0, 0.06), "misalignment_m": (-0.01, 0.01),
          "saturation": (0.8, 1.0)}
SEED = 2026
#: Wider intervals (``--draw wide``, seed :data:`WIDE_SEED`).
WIDE = {"gravity_m_s2": (8.0, 12.0), "mass_kg": (0.8, 1.5), "inertia_kg_m2": (0.05, 0.35),
        "drag_N_s_m": (0.0, 0.35), "rot_drag_N_m_s": (0.0, 0.12), "misalignment_m": (-0.02, 0.02),
        "saturation": (0.7, 1.0)}
WIDE_SEED = 2027
DRAWS = {"default": (RANGES, SEED, "unseen_crafts"), "wide": (WIDE, WIDE_SEED, "unseen_crafts_wide")}
FULL = dict(n=24, budget=30, oracle_iter=300)
QUICK = dict(n=3, budget=5, oracle_iter=20)
METHODS = {"learned": "sequential", "learned_parallel": "parallel"}


def draw(n: int, seed: int = SEED, ranges: dict = RANGES) -> tuple[list[dict], int]:
    """``n`` true crafts the scenario accepts, and how many draws it refused."""
    rng = np.random.default_rng(seed)
    base, crafts, refused = Scenario.default(), [], 0
    while len(crafts) < n:
        tc = {k: round(float(rng.uniform(lo, hi)), 4) for k, (lo, hi) in ranges.items()}
        try:
            base.variant(true_craft=tc)
        except ScenarioError:
            refused += 1
            continue
        crafts.append(tc)
    return crafts, refused


def run(cfg, log) -> dict:
    base = Scenario.default()
    crafts, refused = draw(cfg["n"], cfg["seed"], cfg["ranges"])
    scenarios = [base.variant(true_craft=tc, name=f"unseen {i}") for i, tc in enumerate(crafts)]
    learned = [{} for _ in scenarios]
    t0 = time.perf_counter()
    for name, search in METHODS.items():
        table = batch_sweep(scenarios, budget=cfg["budget"], mode="serial",
                            solver=BiasCorrectedDDP.from_options(line_search=search))
        for i, (r, err) in enumerate(zip(table["result"], table["error"])):
            if r is None:
                raise RuntimeError(f"{name} could not learn unseen craft {i}: {err}")
            learned[i][name] = r
        log(f"{name}: {len(scenarios)} crafts learned ({time.perf_counter() - t0:.0f} s so far)")
    learn_s = time.perf_counter() - t0
    rows = []
    for i, (tc, sc, runs) in enumerate(zip(crafts, scenarios, learned)):
        context = {name: PilotResult(name, r.policy, r.cost, r.trajectory, list(r.trials), learning=r, searches=True)
                   for name, r in runs.items()}
        flown, _ = le.fly(sc, [ApproxModelPilot(learned=None), AutopilotPilot()], context)
        warm = {"learned": "learned", "learned_parallel": "learned_parallel", "autopilot": "autopilot"}
        best, results, _ = le.run_oracle(sc, flown, warm, cfg["oracle_iter"])
        oracle = le.oracle_record(best, results, sc)
        J = results[best].cost
        pi0 = flown["approx_model"]
        row = {"index": i, "true_craft": tc, "oracle": oracle,
               "pi0": {"cost": json_float(pi0.cost), "ratio_to_oracle": json_float(pi0.cost / J),
                       **le.flight(pi0.trajectory, sc)},
               **{name: le.method_record(runs[name], J, sc) for name in METHODS}}
        rows.append(row)
        log(f"craft {i:2d}: pi0 {row['pi0']['ratio_to_oracle']:.4g} | "
            + ", ".join(f"{k} {row[k]['ratio_to_oracle']:.4f} ({row[k]['trials_used']}, {row[k]['stop_reason']})"
                        for k in METHODS) + f" | oracle {J:.5g} [{best}]")
    return {"crafts": rows, "refused_draws": refused, "learn_seconds": round(learn_s, 1)}


def summary(rows) -> dict:
    out = {}
    for name in METHODS:
        r = [row[name] for row in rows]
        to = [x["trials_to_1.02x_oracle"] for x in r if x["trials_to_1.02x_oracle"] is not None]
        out[name] = {
            "within_1.02x": sum(x["ratio_to_oracle"] <= 1.02 for x in r),
            "within_1.1x": sum(x["ratio_to_oracle"] <= 1.1 for x in r),
            "worse_than_pi0": sum(x["cost"] > row["pi0"]["cost"] for x, row in zip(r, rows)),
            "collides_where_oracle_does_not": sum(x["collision"] and not row["oracle"]["flight"]["collision"]
                                                  for x, row in zip(r, rows)),
            "median_trials_to_1.02x": float(np.median(to)) if to else None,
            "worst_ratio": max(x["ratio_to_oracle"] for x in r), "n": len(r)}
    return out


def report(d) -> str:
    s = d["summary"]
    lines = [
        "# Unseen true crafts" + (" (wide draw)" if d["settings"]["draw"] == "wide" else ""), "",
        f"Generated by `benchmarks/unseen_crafts.py` on {d['date']} (commit `{(d['commit'] or '?')[:10]}`, jax "
        f"{d['jax']}, {d['cpu_count']} cores, float64, load {d['load_average'][0]:.1f}); "
        f"runtime {d['runtime_s']:.0f} s. "
        f"{len(d['crafts'])} true crafts, every parameter drawn at once from the intervals below (seed "
        f"{d['settings']['seed']}; "
        f"{d['refused_draws']} draws the scenario refused were drawn again); `learn` with the library's defaults, "
        f"budget {d['settings']['budget']}. Oracle: DDP on the true simulator from three warm starts (both learned "
        "policies and the autopilot), the lowest; † = that solve did not end with success.", "",
        "| parameter | model | drawn from |", "|---|---|---|",
        *[f"| {k} | {m} | [{lo:g}, {hi:g}] |" for (k, (lo, hi)), m in
          zip(d["settings"]["ranges"].items(), ("9.0", "1.0", "0.1", "0", "0", "0", "1"))], "",
        "| method | within 1.02x | within 1.1x | worse than pi0 | collides (oracle does not) | median trials to 1.02x "
        "| worst J / oracle |", "|---|---|---|---|---|---|---|",
        *[f"| {name} ({METHODS[name]}) | {v['within_1.02x']} / {v['n']} | {v['within_1.1x']} | {v['worse_than_pi0']} | "
          f"{v['collides_where_oracle_does_not']} | {fmt(v['median_trials_to_1.02x'], '{:g}')} | "
          f"{v['worst_ratio']:.4f} |" for name, v in s.items()], "",
        "| craft | g | mass | inertia | drag | rot drag | misalign | saturation | pi0 / oracle "
        "| learned (seq) J/oracle (trials, stop) | 1.02x at | learned (par) | oracle J [warm start] | collisions |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in d["crafts"]:
        tc, o = row["true_craft"], row["oracle"]
        coll = [k for k in ("pi0", *METHODS) if row[k]["collision"]] + (["oracle"] if o["flight"]["collision"] else [])
        dagger = "" if o["status"] in ("ok", "") else " †"
        lines.append(
            f"| {row['index']} | " + " | ".join(f"{tc[k]:g}" for k in d["settings"]["ranges"])
            + f" | {row['pi0']['ratio_to_oracle']:.4g} | {row['learned']['ratio_to_oracle']:.4f} "
            f"({row['learned']['trials_used']}, {row['learned']['stop_reason']}) | "
            f"{fmt(row['learned']['trials_to_1.02x_oracle'], '{:g}')} | "
            f"{row['learned_parallel']['ratio_to_oracle']:.4f} ({row['learned_parallel']['trials_used']}) | "
            f"{o['cost']:.5g}{dagger} [{o['warm_start']}] | {', '.join(coll) or 'none'} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 crafts, budget 5")
    parser.add_argument("--draw", choices=sorted(DRAWS), default="default", help="which intervals to draw from")
    parser.add_argument("--seed", type=int, default=None,
                        help="draw other crafts from the same intervals (written as <name>_seed<N>.*)")
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"), help="output folder")
    args = parser.parse_args(argv)
    ranges, seed, stem = DRAWS[args.draw]
    if args.seed is not None and args.seed != seed:
        seed, stem = args.seed, f"{stem}_seed{args.seed}"
    cfg = {**(QUICK if args.quick else FULL), "seed": seed, "ranges": ranges}
    clock = Stopwatch()

    def log(msg):
        print(f"[{clock():7.1f} s] {msg}", flush=True)

    d = {"benchmark": "unseen_crafts", "quick": args.quick,
         "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
         "commit": git_commit(), "uncommitted_library_changes": dirty_library(), "jax": jax.__version__,
         "python": platform.python_version(), "cpu_count": os.cpu_count(), "settings": {**cfg, "draw": args.draw}}
    d.update(run(cfg, log))
    d["summary"] = summary(d["crafts"])
    d["runtime_s"] = round(clock(), 1)
    d["load_average"] = list(os.getloadavg())
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / f"{stem}.json", d)
    (out / f"{stem}.md").write_text(report(d))
    print(report(d))
    print(f"wrote {out / stem}.json, .md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
