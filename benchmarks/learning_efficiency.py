"""Learning efficiency: real cost against real trials, and where the method breaks.

Run from the repository root::

    python benchmarks/learning_efficiency.py            # full run (~15-20 min on 2 CPU cores)
    python benchmarks/learning_efficiency.py --quick    # smoke run, tiny budgets (~2-3 min)

Writes ``learning_efficiency.json``, ``learning_efficiency.md`` and
``learning_efficiency.png`` to ``--out`` (default ``benchmarks/results``).

Part 1, the default scenario. Every method is charged one real trial per
rollout on the real system (the true craft with deck contact and crash test);
each is one of the library's pilot objects, flown by its ``fly_pilots`` (a pilot
reads the results it builds on by name) through its ``TrialRecorder``:

- ``approx_model``: ``pi_0``, DDP in the crude model, flown once.
- ``learned``: bias-corrected DDP (``learn`` with its defaults), budget 30, line search
  ``"sequential"`` (largest step first, stop at the first that improves) and
  ``"parallel"`` (every step size of an iteration flown; the default ``"auto"``
  on a JAX system).
- ``oracle``: full DDP on the true simulator, warm-started from the learned
  policy (and, as a check, from the hand-tuned autopilot flown on the true
  craft); the better of the two is the lower bound used for every ratio.
- ``model_free``: SPSA (``model_free``) from ``pi_0`` with budget 3000, after
  a small tuning sweep of knots, perturbation and learning rate (the tuning
  trials are not charged to it: generous to model-free).

Part 2, a one-factor-at-a-time sweep of the model mismatch around the default
scenario (every other true-craft parameter at its default):

- gravity: the model keeps its 9.0 m/s^2; the true gravity is set so that the
  model underestimates it by ``e`` = 0..40 % (``g_true = 9.0 / (1 - e)``).
  Varying the true gravity rather than the model's keeps the model, the cost
  (its effort term is centred on the model's hover thrust) and so ``pi_0``
  identical along the axis: the same plan meets a progressively different
  craft.
- true mass 1.0..1.6 kg (model 1.0), true inertia 0.10..0.50 kg m^2 (model
  0.10), true drag 0..0.3 N s/m (model none).

Each point: ``pi_0``, ``learn`` with both line searches (budget 30), and the
oracle (the better of the warm starts from the better learned policy and from
the autopilot on the true craft), with ``metrics.evaluate`` of each flight.

Costs are in float64 (``jax_enable_x64``), as in the tests.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from _common import dirty_library, git_commit, md_table, write_json  # noqa: E402
from _common import fmt as _n  # noqa: E402
from _common import json_float as _f  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from jaxrl_approx import PilotResult, Scenario, evaluate  # noqa: E402
from jaxrl_approx import sweep as batch_sweep  # noqa: E402
from jaxrl_approx.learning import BiasCorrectedDDP, LineSearch, Model, SequentialSearch  # noqa: E402
from jaxrl_approx.pilots import (  # noqa: E402
    ApproxModelPilot,
    AutopilotPilot,
    LearnedPilot,
    ModelFreePilot,
    OraclePilot,
    fly_pilots,
)
from jaxrl_approx.report.plotting import pilot_colors, save_figure  # noqa: E402

ORACLE_FACTORS = (2.0, 1.1, 1.02, 1.005)
G_MODEL = 9.0

FULL = dict(
    budget=30,
    mf_budget=3000,
    mf_seeds=(0, 1, 2),
    tune_budget=600,
    tune_grid=[dict(n_knots=k, perturbation=(0.3 * s, 0.03 * s), learning_rate=lr)
               for k in (5, 10, 20) for s in (1.0, 2.0, 4.0, 8.0) for lr in (0.05, 0.1, 0.2)],
    oracle_iter=300,
    sweep_mf_budget=300,
    grid={"gravity": [0.0, 0.1, 0.2, 0.3], "mass": [1.0, 1.1, 1.2, 1.4]},
    sweep={
        "gravity": [0.0, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4],
        "mass": [1.0, 1.1, 1.2, 1.3, 1.4, 1.6],
        "inertia": [0.10, 0.15, 0.20, 0.30, 0.50],
        "drag": [0.0, 0.1, 0.2, 0.3],
    },
)
QUICK = dict(
    budget=5,
    mf_budget=41,
    mf_seeds=(0,),
    tune_budget=21,
    tune_grid=[dict(n_knots=10, perturbation=(0.6, 0.06), learning_rate=0.1),
               dict(n_knots=20, perturbation=(0.3, 0.03), learning_rate=0.05)],
    oracle_iter=20,
    sweep_mf_budget=10,
    grid={"gravity": [0.1], "mass": [1.2]},
    sweep={"gravity": [0.0, 0.2], "mass": [1.2]},
)

AXES = {
    # axis: (true_craft key, model value, label of the swept value, how the value maps to the true craft)
    "gravity": ("gravity_m_s2", G_MODEL, "model g error"),
    "mass": ("mass_kg", 1.0, "true mass kg"),
    "inertia": ("inertia_kg_m2", 0.1, "true inertia kg m2"),
    "drag": ("drag_N_s_m", 0.0, "true drag N s/m"),
}


# --------------------------------------------------------------------------- helpers
def best_so_far(costs) -> np.ndarray:
    return np.minimum.accumulate(np.asarray(costs, dtype=float))


def trials_to_reach(costs, target: float) -> int | None:
    """Real trials (1-based count) until the best cost so far is <= target; None if never."""
    hit = np.nonzero(best_so_far(costs) <= target)[0]
    return int(hit[0]) + 1 if hit.size else None


def step_points(costs) -> dict:
    """A best-so-far curve as its change points (exact for a step curve) plus its last trial."""
    b = best_so_far(costs)
    idx = [0] + [i for i in range(1, len(b)) if b[i] < b[i - 1]]
    if idx[-1] != len(b) - 1:
        idx.append(len(b) - 1)
    return {"trials": [i + 1 for i in idx], "cost": [_f(b[i]) for i in idx]}


def near_duplicates(trials) -> int:
    """Trials whose policy (almost) repeats an earlier trial of the same run: real trials spent twice."""
    n = 0
    for i, t in enumerate(trials):
        ui = np.asarray(t.policy.us)
        for s in trials[:i]:
            if np.max(np.abs(ui - np.asarray(s.policy.us))) < 1e-3 and abs(t.cost - s.cost) <= 1e-6 * abs(s.cost):
                n += 1
                break
    return n


def flight(trajectory, scenario) -> dict:
    m = evaluate(trajectory, scenario)
    return {"collision": bool(m["collision"]), "landing_error_m": _f(m["landing_error_m"]),
            "deviation_max_m": _f(m["deviation_max_m"]), "stop_error": bool(m["stop_error"]),
            "ok": bool(not m["collision"] and m["landing_error_m"] <= 5.0)}


def fly(sc, pilots, context=None) -> tuple[dict, dict]:
    """Fly pilot objects with the library's ``fly_pilots``, one at a time in list order (each may use
    the results before it, by name) to time each: ``({name: PilotResult}, {name: seconds})``."""
    results, seconds = dict(context or {}), {}
    for pilot in pilots:
        t = time.perf_counter()
        results.update(fly_pilots(sc, [pilot], context=results, progress=False))
        seconds[pilot.name] = time.perf_counter() - t
    return results, seconds


def learned_pilots(budget) -> list:
    """The learned pilot with each line search: ``learned_sequential`` and ``learned_parallel``."""
    return [LearnedPilot(budget, {"line_search": ls}, name=f"learned_{ls}") for ls in ("sequential", "parallel")]


def run_oracle(sc, context: dict, warm_from: dict, max_iter):
    """One oracle pilot per warm start ``{label: pilot name in context}``; returns (best label, {label: result},
    seconds)."""
    pilots = [OraclePilot(warm_from=(src,), options={"max_iter": max_iter}, name=f"oracle_{label}")
              for label, src in warm_from.items()]
    t = time.perf_counter()
    results, _ = fly(sc, pilots, context)
    out = {label: results[f"oracle_{label}"] for label in warm_from}
    best = min(out, key=lambda k: out[k].cost)
    return best, out, time.perf_counter() - t


def oracle_record(best, results, sc) -> dict:
    o = results[best]
    return {"cost": _f(o.cost), "warm_start": best, "trials_used": 1,
            "status": str(o.solution.result).split("<")[-1].rstrip(">") or "ok",
            "iterations": int(o.solution.iterations),
            "by_warm_start": {k: _f(v.cost) for k, v in results.items()},
            "flight": flight(o.trajectory, sc)}


def learned_record(r, oracle_cost, seconds, sc) -> dict:
    costs = [t.cost for t in r.trials]
    return {
        "cost": _f(r.cost), "trials_used": r.trials_used, "stop_reason": r.stop_reason, "pi0_cost": _f(r.pi0_cost),
        "ratio_to_oracle": _f(r.cost / oracle_cost),
        "trials_to_oracle_factor": {str(f): trials_to_reach(costs, f * oracle_cost) for f in ORACLE_FACTORS},
        "near_duplicate_trials": near_duplicates(r.trials),
        "crashed_trials": sum(t.done_at is not None for t in r.trials),
        "curve": {"trials": list(range(1, len(costs) + 1)), "cost": [_f(c) for c in best_so_far(costs)]},
        "trials": [{"cost": _f(t.cost), "alpha": _f(t.alpha), "accepted": t.accepted, "done_at": t.done_at,
                    "label": t.label, "iteration": t.iteration} for t in r.trials],
        "flight": flight(r.trajectory, sc), "seconds": round(seconds, 2),
    }


# --------------------------------------------------------------------------- part 1
def default_comparison(cfg, log) -> dict:
    sc = Scenario.default()
    out: dict = {"scenario": sc.summary()}

    # pi0 flown on its own (learned=None), both learned pilots, and the autopilot (a robust oracle warm start)
    flown, secs = fly(sc, [ApproxModelPilot(learned=None), *learned_pilots(cfg["budget"]), AutopilotPilot()])
    pi0, pi0_s = flown["approx_model"], secs["approx_model"]
    log(f"approx_model: J = {pi0.cost:.6g} ({pi0_s:.1f} s)")
    learned = {}
    for ls in ("sequential", "parallel"):
        r, s = flown[f"learned_{ls}"].learning, secs[f"learned_{ls}"]
        learned[ls] = (r, s)
        log(f"learned ({ls}): J = {r.cost:.6g} in {r.trials_used} trials, {r.stop_reason} ({s:.1f} s)")

    best, results, o_s = run_oracle(sc, flown, {"learned": "learned_sequential", "autopilot": "autopilot"},
                                    cfg["oracle_iter"])
    J_or = results[best].cost
    log(f"oracle: J = {J_or:.6g} (warm start {best}; "
        + ", ".join(f"{k} {v.cost:.6g}" for k, v in results.items()) + f") ({o_s:.1f} s)")
    out["oracle"] = {**oracle_record(best, results, sc), "seconds": round(o_s, 2)}
    out["approx_model"] = {"cost": _f(pi0.cost), "trials_used": pi0.trials_used,
                           "done_at": pi0.trials[0].done_at, "ratio_to_oracle": _f(pi0.cost / J_or),
                           "flight": flight(pi0.trajectory, sc), "seconds": round(pi0_s, 2)}
    for ls, (r, s) in learned.items():
        out[f"learned_{ls}"] = learned_record(r, J_or, s, sc)
    J_learned = learned["sequential"][0].cost

    # Model-free: tune on short runs (seed 0), then the budget with the pick, over several seeds.
    tuning = []
    t = time.perf_counter()
    for kw in cfg["tune_grid"]:
        res = fly(sc, [ModelFreePilot(cfg["tune_budget"], seed=0, options=kw)], flown)[0]["model_free"]
        tuning.append({**{k: (list(v) if isinstance(v, tuple) else v) for k, v in kw.items()},
                       "best_cost": _f(res.cost)})
        log(f"  SPSA tuning {kw}: best J after {cfg['tune_budget']} trials = {res.cost:.6g}")
    tune_s = time.perf_counter() - t
    pick = min(range(len(tuning)), key=lambda i: tuning[i]["best_cost"])
    chosen = cfg["tune_grid"][pick]
    log(f"  SPSA pick: {chosen} ({tune_s:.1f} s of tuning)")
    runs = []
    t = time.perf_counter()
    for seed in cfg["mf_seeds"]:
        res = fly(sc, [ModelFreePilot(cfg["mf_budget"], seed=seed, options=chosen)], flown)[0]["model_free"]
        costs = [tr.cost for tr in res.trials]
        targets = {"learned_sequential": J_learned, **{f"{f}x_oracle": f * J_or for f in ORACLE_FACTORS}}
        runs.append({"seed": seed, "cost": _f(res.cost), "trials_used": res.trials_used,
                     "ratio_to_oracle": _f(res.cost / J_or),
                     "trials_to": {k: trials_to_reach(costs, v) for k, v in targets.items()},
                     "cost_at": {str(n): _f(best_so_far(costs)[min(n, len(costs)) - 1])
                                 for n in (17, 30, 100, 300, 1000, 3000)},
                     "curve_steps": step_points(costs), "flight": flight(res.trajectory, sc)})
        log(f"model_free (seed {seed}): J = {res.cost:.6g} after {res.trials_used} trials; "
            f"reaches the learned cost: {runs[-1]['trials_to']['learned_sequential']}")
    mf_s = time.perf_counter() - t
    out["model_free"] = {"method": "SPSA + optax.adam from pi_0 (feed-forward offsets on knots)",
                         "budget": cfg["mf_budget"], "chosen": {k: (list(v) if isinstance(v, tuple) else v)
                                                               for k, v in chosen.items()},
                         "tuning": {"budget": cfg["tune_budget"], "seed": 0, "grid": tuning,
                                    "seconds": round(tune_s, 2)},
                         "runs": runs, "seconds": round(mf_s, 2)}
    return out


# --------------------------------------------------------------------------- part 2
def thesis_pilot(budget) -> LearnedPilot:
    """The method as the thesis states it (zero-order bias, no identification, no first-order correction),
    sequential line search: what today's defaults are measured against."""
    solver = BiasCorrectedDDP(search=LineSearch(flying=SequentialSearch()), model=Model(fit=None, first_order=None))
    return LearnedPilot(budget, {"solver": solver}, name="thesis")


def method_record(x, J_or, sc) -> dict:
    """One method's record at one point: its cost, trials, ratio to the oracle ``J_or`` and flight."""
    return {"cost": _f(x.cost), "trials_used": x.trials_used, "stop_reason": getattr(x, "stop_reason", None),
            "ratio_to_oracle": _f(x.cost / J_or),
            "trials_to_1.02x_oracle": trials_to_reach([t.cost for t in x.trials], 1.02 * J_or),
            "trials_to_1.1x_oracle": trials_to_reach([t.cost for t in x.trials], 1.1 * J_or),
            "near_duplicate_trials": near_duplicates(x.trials), **flight(x.trajectory, sc)}


def sweep_point(sc, cfg, mf_options, learned: dict) -> tuple[dict, dict, str]:
    """Every method at one true craft: ``(records, oracle record, oracle's warm start)``; ``learned`` holds
    the learning runs of this point (``{pilot name: LearningResult}``, from :func:`learn_all`).

    The oracle is DDP on the true simulator from four warm starts (both learned policies, the thesis's
    and the autopilot's); the lowest cost is the reference, so no learned policy can sit below it
    unnoticed (a learned policy is itself one of its starts)."""
    context = {name: PilotResult(name, r.policy, r.cost, r.trajectory, list(r.trials), learning=r, searches=True)
               for name, r in learned.items()}
    pilots = [ApproxModelPilot(learned=None), AutopilotPilot(),
              ModelFreePilot(cfg["sweep_mf_budget"], seed=0, options=mf_options)]
    flown, _ = fly(sc, pilots, context)
    warm = {"learned": "learned_sequential", "learned_parallel": "learned_parallel", "thesis": "thesis",
            "autopilot": "autopilot"}
    best, results, _ = run_oracle(sc, flown, warm, cfg["oracle_iter"])
    J_or = results[best].cost
    pi0 = flown["approx_model"]
    records = {"pi0": {"cost": _f(pi0.cost), "done_at": pi0.trials[0].done_at, "ratio_to_oracle": _f(pi0.cost / J_or),
                       **flight(pi0.trajectory, sc)},
               "learned": method_record(flown["learned_sequential"].learning, J_or, sc),
               "learned_parallel": method_record(flown["learned_parallel"].learning, J_or, sc),
               "thesis": method_record(flown["thesis"].learning, J_or, sc),
               "model_free": {**method_record(flown["model_free"], J_or, sc), "budget": cfg["sweep_mf_budget"]}}
    return records, oracle_record(best, results, sc), best


def sweep_points(cfg, grid: bool = True) -> list[tuple]:
    """``(axis, value, true_craft overrides)`` of the one-factor sweep (and, with ``grid``, the two-factor
    grid); ``benchmarks/ddp_throughput.py`` times batched learning on the same points."""
    points = [(axis, v, {AXES[axis][0]: G_MODEL / (1.0 - v) if axis == "gravity" else v})
              for axis, values in cfg["sweep"].items() for v in values]
    if grid:
        points += [("gravity x mass", (e, m), {"gravity_m_s2": G_MODEL / (1.0 - e), "mass_kg": m})
                   for e in cfg["grid"]["gravity"] for m in cfg["grid"]["mass"]]
    return points


def learn_all(scenarios, budget, log) -> tuple[list[dict], float]:
    """The three learning methods on every scenario with the library's sweep (``jaxrl_approx.sweep``, serial:
    each run exactly a single ``learn``); ``([{pilot name: LearningResult} per scenario], seconds)``."""
    methods = {"learned_sequential": BiasCorrectedDDP.from_options(line_search="sequential"),
               "learned_parallel": BiasCorrectedDDP.from_options(line_search="parallel"),
               "thesis": thesis_pilot(budget).options["solver"]}
    out = [{} for _ in scenarios]
    t = time.perf_counter()
    for name, solver in methods.items():
        table = batch_sweep(scenarios, budget=budget, mode="serial", solver=solver)
        for i, (r, err) in enumerate(zip(table["result"], table["error"])):
            if r is None:
                raise RuntimeError(f"{name} could not learn {scenarios[i].name}: {err}")
            out[i][name] = r
        log(f"  {name}: {len(scenarios)} points learned ({time.perf_counter() - t:.0f} s so far)")
    return out, time.perf_counter() - t


def sweep(cfg, log, mf_options) -> tuple[list[dict], float]:
    """The one-factor sweep and the two-factor grid (gravity error x true mass); ``(rows, seconds of the
    batched learning runs)``."""
    base = Scenario.default()
    points = sweep_points(cfg)
    scenarios = [base.variant(true_craft=tc, name=f"{axis} {v}") for axis, v, tc in points]
    learned, learn_s = learn_all(scenarios, cfg["budget"], log)
    rows = []
    for (axis, v, true_craft), sc, runs in zip(points, scenarios, learned):
        t = time.perf_counter()
        records, oracle, best = sweep_point(sc, cfg, mf_options, runs)
        err = None
        if axis in AXES:
            key, model_value, _ = AXES[axis]
            tv = true_craft[key]
            err = v if axis == "gravity" else (tv - model_value) / tv if model_value else None
        row = {"axis": axis, "value": list(v) if isinstance(v, tuple) else v, "true_craft": true_craft,
               "model_error_pct": None if err is None else round(100 * err, 1), **records, "oracle": oracle,
               "seconds": round(time.perf_counter() - t, 2)}  # the other pilots and the oracle
        rows.append(row)
        log(f"{axis:14s} {str(v):<12s}: pi0 {records['pi0']['ratio_to_oracle']:.4g} | learned "
            + ", ".join(f"{k} {records[k]['ratio_to_oracle']:.4g} ({records[k]['trials_used']})"
                        for k in ("learned", "learned_parallel", "thesis", "model_free"))
            + f" | oracle {oracle['cost']:.5g} [{best}] ({row['seconds']:.1f} s)")
    return rows, learn_s


def sweep_summary(rows) -> dict:
    """Per method and part: points within 1.02x / 1.1x of the oracle, worse than pi0, colliding where the
    oracle does not, median trials to 1.02x."""
    out = {}
    for part, keep in (("one-factor sweep", lambda r: r["axis"] in AXES), ("gravity x mass grid",
                                                                            lambda r: r["axis"] not in AXES)):
        sel = [r for r in rows if keep(r)]
        if not sel:
            continue
        out[part] = {}
        for m in ("learned", "learned_parallel", "thesis", "model_free"):
            ratios = [r[m]["ratio_to_oracle"] for r in sel]
            hits = [r[m]["trials_to_1.02x_oracle"] for r in sel if r[m]["trials_to_1.02x_oracle"] is not None]
            out[part][m] = {"points": len(sel), "within_1.02x": sum(x is not None and x <= 1.02 for x in ratios),
                            "within_1.1x": sum(x is not None and x <= 1.1 for x in ratios),
                            "worse_than_pi0": sum(r[m]["cost"] > r["pi0"]["cost"] for r in sel),
                            "colliding_where_oracle_does_not": sum(r[m]["collision"] and not
                                                                   r["oracle"]["flight"]["collision"] for r in sel),
                            "median_trials_to_1.02x": None if not hits else float(np.median(hits))}
    return out


# --------------------------------------------------------------------------- reporting
def _yn(b):
    return "yes" if b else "no"


def text_table(header, rows) -> str:
    cols = [header] + [[str(c) for c in r] for r in rows]
    w = [max(len(r[i]) for r in cols) for i in range(len(header))]
    fmt = lambda r: "  ".join(c.rjust(w[i]) if i else c.ljust(w[i]) for i, c in enumerate(r))  # noqa: E731
    return "\n".join([fmt(header), "  ".join("-" * x for x in w)] + [fmt(r) for r in cols[1:]])


def default_rows(d) -> tuple[list, list]:
    J_or = d["oracle"]["cost"]
    header = ["method", "real trials", "real cost J", "J / J_oracle", "trials to 2x", "to 1.1x", "to 1.02x",
              "to 1.005x", "collision", "landing err m"]
    rows = [["approx_model (pi0)", 1, _n(d["approx_model"]["cost"]), _n(d["approx_model"]["ratio_to_oracle"]),
             *(("1" if d["approx_model"]["cost"] <= f * J_or else "—") for f in ORACLE_FACTORS),
             _yn(d["approx_model"]["flight"]["collision"]),
             _n(d["approx_model"]["flight"]["landing_error_m"], "{:.2f}")]]
    for ls in ("sequential", "parallel"):
        r = d[f"learned_{ls}"]
        rows.append([f"learned ({ls})", r["trials_used"], _n(r["cost"], "{:.5g}"), _n(r["ratio_to_oracle"], "{:.4f}"),
                     *(_n(r["trials_to_oracle_factor"][str(f)], "{}") for f in ORACLE_FACTORS),
                     _yn(r["flight"]["collision"]), _n(r["flight"]["landing_error_m"], "{:.2f}")])
    for run in d["model_free"]["runs"]:
        rows.append([f"model_free SPSA (seed {run['seed']})", run["trials_used"], _n(run["cost"], "{:.5g}"),
                     _n(run["ratio_to_oracle"], "{:.3f}"),
                     *(_n(run["trials_to"][f"{f}x_oracle"], "{}") for f in ORACLE_FACTORS),
                     _yn(run["flight"]["collision"]), _n(run["flight"]["landing_error_m"], "{:.2f}")])
    rows.append([f"oracle (DDP on true sim, warm start: {d['oracle']['warm_start']})", 1,
                 _n(d["oracle"]["cost"], "{:.5g}"), "1", "—", "—", "—", "—",
                 _yn(d["oracle"]["flight"]["collision"]), _n(d["oracle"]["flight"]["landing_error_m"], "{:.2f}")])
    return header, rows


def sweep_rows(rows) -> tuple[list, list]:
    header = ["axis", "value", "pi0 / oracle", "learned (seq) J/oracle, trials (stop)", "1.02x at",
              "learned (par)", "thesis (seq)", "model-free", "oracle J [warm start]", "collisions"]
    out = []
    for r in rows:
        o = r["oracle"]
        if r["axis"] in AXES:
            tc = r["true_craft"][AXES[r["axis"]][0]]
            value = f"g_true {tc:.3g}" if r["axis"] == "gravity" else f"{tc:g}"
        else:
            value = f"g err {r['value'][0]:g}, mass {r['value'][1]:g}"
        L = r["learned"]
        cell = lambda x: f"{_n(x['ratio_to_oracle'], '{:.4f}')} ({x['trials_used']})"  # noqa: E731
        flag = "" if o["status"] == "ok" and not o["flight"]["collision"] else " †"
        crashes = [k for k in ("pi0", "learned", "learned_parallel", "thesis", "model_free") if r[k]["collision"]]
        out.append([r["axis"], value, _n(r["pi0"]["ratio_to_oracle"], "{:.3g}"),
                    f"{_n(L['ratio_to_oracle'], '{:.4f}')} ({L['trials_used']}, {L['stop_reason']})",
                    _n(L["trials_to_1.02x_oracle"], "{}"), cell(r["learned_parallel"]), cell(r["thesis"]),
                    cell(r["model_free"]), f"{_n(o['cost'], '{:.5g}')}{flag} [{o['warm_start']}]",
                    ", ".join(crashes) or "none"])
    return header, out


def summary_rows(summary) -> tuple[list, list]:
    header = ["part", "method", "within 1.02x", "within 1.1x", "worse than pi0", "collides (oracle does not)",
              "median trials to 1.02x"]
    rows = [[part, m, f"{v['within_1.02x']} / {v['points']}", v["within_1.1x"], v["worse_than_pi0"],
             v["colliding_where_oracle_does_not"], _n(v["median_trials_to_1.02x"], "{:g}")]
            for part, methods in summary.items() for m, v in methods.items()]
    return header, rows


def tuning_rows(mf) -> tuple[list, list]:
    header = ["n_knots", "perturbation (thrust N, torque N m)", "learning rate",
              f"best J after {mf['tuning']['budget']}"]
    rows = [[g["n_knots"], tuple(g["perturbation"]), g["learning_rate"], _n(g["best_cost"], "{:.5g}")]
            for g in mf["tuning"]["grid"]]
    return header, rows


def figure(d, path: Path) -> None:
    J_or = d["oracle"]["cost"]
    names = ["approx_model", "learned", "learned (parallel)", "oracle", "model_free"]
    colors = pilot_colors(names)
    fig = Figure(figsize=(11.0, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(1, 2)

    curves = [("learned", "learned (sequential)", d["learned_sequential"]["curve"], dict(marker="o", ms=3.5, lw=1.8)),
              ("learned (parallel)", "learned (parallel)", d["learned_parallel"]["curve"],
               dict(marker="s", ms=3, lw=1.2))]
    for i, run in enumerate(d["model_free"]["runs"]):
        c = run["curve_steps"]
        curves.append(("model_free", f"model-free SPSA (seed {run['seed']}; thin: other seeds)" if i == 0 else None,
                       {"trials": c["trials"], "cost": c["cost"]}, dict(lw=1.6 if i == 0 else 0.8,
                                                                         alpha=1.0 if i == 0 else 0.5)))
    for key, label, c, style in curves:
        tr, co = np.asarray(c["trials"], float), np.asarray(c["cost"], float)
        ax1.plot(tr, co, drawstyle="steps-post", color=colors[key], label=label, **style)
        ax2.plot(tr, np.maximum(co / J_or - 1.0, 1e-5), drawstyle="steps-post", color=colors[key], **style)
    pi0 = d["approx_model"]["cost"]
    ax1.plot([1], [pi0], "D", color=colors["approx_model"], ms=7, label="approx-model policy π0", zorder=5)
    ax2.plot([1], [pi0 / J_or - 1], "D", color=colors["approx_model"], ms=7, zorder=5)
    ax1.axhline(J_or, ls="--", color=colors["oracle"], lw=1.2, label=f"oracle (DDP on true sim) {J_or:.1f}")
    ax1.set_yscale("log")
    ax1.set_ylabel("best real cost so far J")
    ax1.set_title("Default scenario: real cost vs real trials")
    for f, ls in zip((0.1, 0.02, 0.005), (":", "-.", "--")):
        ax2.axhline(f, color="gray", ls=ls, lw=0.9)
        ax2.text(2.2e3, f * 1.12, f"{1 + f:g}× oracle", color="gray", fontsize=8, ha="right")
    ax2.set_yscale("log")
    ax2.set_ylabel("J / J_oracle − 1")
    ax2.set_title("Distance to the oracle")
    for ax in (ax1, ax2):
        ax.set_xscale("log")
        ax.set_xlabel("real trials (log)")
        ax.set_xlim(0.8, max(3.5e3, d["model_free"]["budget"] * 1.15))
        ax.grid(alpha=0.3, which="both")
    ax1.legend(fontsize=8, loc="upper right")
    save_figure(fig, path, dpi=100)


def markdown(result: dict) -> str:
    """``learning_efficiency.md`` of a result (the JSON the benchmark writes)."""
    cfg = QUICK if result["quick"] else FULL
    d = result["default"]
    h1, r1 = default_rows(d)
    h2, r2 = sweep_rows(result["sweep"])
    h3, r3 = tuning_rows(d["model_free"])
    mf = d["model_free"]
    md = [
        "# Learning efficiency" + (" (quick smoke run)" if result["quick"] else ""),
        "",
        f"Generated by `benchmarks/learning_efficiency.py` on {result['date']} "
        f"(commit `{(result['commit'] or '?')[:10]}`, jax {result['jax']}, {result['device']}, "
        f"{result['cpu_count']} cores, float64); runtime {result['runtime_s']['total']:.0f} s. Every number is a "
        "real cost on the true craft (deck contact, crash test); trials are counted by the library's "
        "`TrialRecorder`.",
        "",
        f"## Default scenario (learning budget {cfg['budget']}, model-free budget {cfg['mf_budget']})",
        "",
        "\"to 1.1x\" etc.: real trials until the best cost so far is within that factor of the oracle "
        "(— : never within the budget).",
        "",
        md_table(h1, r1),
        "",
        f"Model-free reaches the learned (sequential) cost {d['learned_sequential']['cost']:.5g} after: "
        + ", ".join(f"seed {r['seed']}: {r['trials_to']['learned_sequential'] or 'not within %d' % mf['budget']}"
                    for r in mf["runs"]) + " trials.",
        "",
        "Oracle by warm start: " + ", ".join(f"{k} {v:.6g}" for k, v in d["oracle"]["by_warm_start"].items()) + ".",
        "",
        f"### Model-free tuning (SPSA, seed 0, {mf['tuning']['budget']} trials each; picked {mf['chosen']})",
        "",
        md_table(h3, r3),
        "",
        f"## Mismatch sweep and gravity x mass grid (budget {cfg['budget']}; model-free budget "
        f"{cfg['sweep_mf_budget']})",
        "",
        "One factor at a time, then a two-factor grid. Gravity: the model keeps 9.0 m/s²; the true gravity is "
        "9.0 / (1 − error). Mass, inertia, drag: the true craft's value (model 1.0 kg, 0.1 kg m², no drag); every "
        "other true-craft parameter at its default. Methods: `learned` = `learn` with the library's defaults "
        "(parameter identification of the problem's learnable leaves, re-plan, first-order correction; "
        "sequential line search), `learned (par)` the same with the parallel line search, `thesis` = the "
        "zero-order bias alone (no identification, no first-order correction; sequential), `model-free` = SPSA "
        "with the default scenario's tuned settings. Cells: J / oracle (trials used). \"1.02x at\": trials until "
        "the learned (sequential) cost was within 1.02x. Oracle: DDP on the true simulator from four warm starts "
        "(both learned policies, the thesis's and the autopilot's), the lowest; † = that solve did not end with "
        "success or its flight collides. Collisions: which flights touch the deck anywhere but the pads.",
        "",
        md_table(*summary_rows(result["sweep_summary"])),
        "",
        md_table(h2, r2),
        "",
    ]
    return "\n".join(md)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="smoke run with tiny budgets")
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"), help="output folder")
    args = parser.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    dirty = dirty_library()  # at start-up, just after the library was imported: what this run used
    commit = git_commit()  # likewise (the checkout may move on while the benchmark runs)

    def log(msg):
        print(f"[{time.perf_counter() - t0:7.1f} s] {msg}", flush=True)

    d = default_comparison(cfg, log)
    t1 = time.perf_counter()
    rows, learn_s = sweep(cfg, log, d["model_free"]["chosen"])
    summary = sweep_summary(rows)
    t2 = time.perf_counter()
    result = {
        "benchmark": "learning_efficiency",
        "quick": args.quick,
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "commit": commit,
        "uncommitted_library_changes": dirty,
        "jax": jax.__version__, "python": platform.python_version(), "platform": platform.platform(),
        "device": str(jax.devices()[0]), "cpu_count": os.cpu_count(), "float64": True,
        "settings": {"budget": cfg["budget"], "alphas": [1.0, 0.5, 0.25], "method": "ddp",
                     "sweep_line_search": ["sequential", "parallel"], "oracle": "ddp, max_iter %d" % cfg["oracle_iter"],
                     "oracle_factors": list(ORACLE_FACTORS),
                     "sweep": "one factor at a time around the default; gravity: g_true = 9.0 / (1 - error), "
                              "model g = 9.0; mass, inertia, drag: the true craft's value",
                     "ok": "no collision and landing error <= 5 m"},
        "runtime_s": {"default": round(t1 - t0, 1), "sweep": round(t2 - t1, 1),
                      "sweep_learning_batched": round(learn_s, 1), "total": round(t2 - t0, 1)},
        "default": d,
        "sweep_summary": summary,
        "sweep": rows,
    }
    write_json(out / "learning_efficiency.json", result)
    figure(d, out / "learning_efficiency.png")

    h1, r1 = default_rows(d)
    h2, r2 = sweep_rows(rows)
    h3, r3 = tuning_rows(d["model_free"])
    print("\nDefault scenario (budget %d for learning, %d for model-free)" % (cfg["budget"], cfg["mf_budget"]))
    print(text_table(h1, r1))
    print("\nModel-free tuning (seed 0)")
    print(text_table(h3, r3))
    print("\nMismatch sweep (learned: DDP, budget %d; seq / par = sequential / parallel line search)" % cfg["budget"])
    print(text_table(h2, r2))
    print(f"\nruntime {t2 - t0:.0f} s (default {t1 - t0:.0f} s, sweep {t2 - t1:.0f} s)")

    (out / "learning_efficiency.md").write_text(markdown(result))
    print(f"wrote {out / 'learning_efficiency.json'}, .md, .png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
