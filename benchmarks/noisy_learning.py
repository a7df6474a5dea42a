"""Learning on a noisy real craft: expected real cost on held-out wind keys against real trials (issue 10).

Run from the repository root::

    python benchmarks/noisy_learning.py            # the four wind levels, ~25 min on 2 shared CPU cores
    python benchmarks/noisy_learning.py --quick    # moderate wind only, 50 held-out keys

For each wind level (``none``, ``light``, ``moderate``, ``strong``; :data:`jaxrl_approx.craft.WIND_LEVELS`) on the
default scenario, with the same ``--budget`` (60) real trials:

- ``pi0``: DDP in the crude model, flown as it is;
- ``noise_unaware``: learning as on a deterministic system (``BiasCorrectedDDP(evaluation=SingleTrial())``: one
  trial per policy, the bias from the last trial, single trials compared), every trial on a fresh wind draw;
- ``noise_aware``: ``NoiseAware(repeats=R, start=1).apply(BiasCorrectedDDP())``: each policy flown on common wind
  keys, one at first and doubling up to ``R`` (8) once steps gain less than 5 % or a search fails; the bias from
  the mean of the incumbent's flights, paired acceptance;
- ``noise_aware_fixed``: the same with ``R`` trials per policy from the start;
- ``oracle``: the sample-average oracle on the true simulator (``sample_average_oracle``: gains from DDP in the
  mean wind, controls by iLQR over ``--oracle-keys`` training draws) -- not a learner, a bound;
- ``model_free``: SPSA from ``pi0`` on the real system (fresh draws), the best trial so far.

Every policy is measured on the same ``--held-out`` (200) held-out keys (never used to learn or plan): expected
cost, a 95 % interval, crash rate. The learners' incumbents are measured after 10, 20, ..., 60 trials.
Writes ``noisy_learning.json`` and ``noisy_learning.md`` to ``--out``.
"""

from __future__ import annotations

import argparse
import datetime
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from _common import Stopwatch, git_commit, write_json  # noqa: E402

import jaxrl_approx as ja  # noqa: E402
from jaxrl_approx.learning import BiasCorrectedDDP, NoiseAware, NoiseCheck, SingleTrial  # noqa: E402
from jaxrl_approx.pilots import approximate_model, held_out, model_free, sample_average_oracle  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
LEVELS = ("none", "light", "moderate", "strong")
HELD_OUT_SEED = 777_000




class UnseedableCraft(ja.systems.AbstractRealSystem):
    """The scenario's windy craft with its own NumPy generator: every trial flies in a fresh draw of the same wind
    as ``sc.real_system`` (the same flight for the same draw, crash test included), and no key can fix it (the
    learner sees a system that cannot be seeded). The trials fly batched, as the seeded system's do."""

    seedable = False
    deterministic = False

    def __init__(self, sc, seed: int = 0):
        self._inner = sc.real_system()
        self._rng = np.random.default_rng(seed)
        self.horizon, self.lower, self.upper = self._inner.horizon, self._inner.lower, self._inner.upper
        self.parallel, self.events = self._inner.parallel, self._inner.events

    def run(self, policies, keys=None):
        if keys is not None:
            raise ValueError("UnseedableCraft cannot be seeded: pass keys=None.")
        if not self._inner.seedable:  # no wind: the deterministic craft (the learner is not told)
            return self._inner.run(policies)
        fresh = [jax.random.PRNGKey(int(k)) for k in self._rng.integers(2**31, size=len(policies))]
        return self._inner.run(policies, keys=fresh)


def _measure(policy, sc, system, keys) -> dict:
    return held_out(policy, sc.problem(), system, keys).summary()


def _incumbent_at(trials, count: int):
    """The policy a learner would hand over after ``count`` trials: its last accepted trial whose whole
    evaluation (every trial of the same iteration, step and label) was flown by then."""
    done = trials[:count]
    for t in reversed(done):
        if not t.accepted:
            continue
        same = [u for u in trials if u.iteration == t.iteration and u.label == t.label
                and (u.alpha == t.alpha or (np.isnan(u.alpha) and np.isnan(t.alpha)))]
        if max(u.index for u in same) < count:
            return t
    return done[0]


def _curve(trials, checkpoints, sc, system, keys, pick) -> list:
    """The handed-over policy measured at each checkpoint (after a run that stopped early: its last)."""
    cache, out = {}, []
    for c in checkpoints:
        t = pick(trials, min(c, len(trials)))
        if t.index not in cache:
            cache[t.index] = _measure(t.policy, sc, system, keys)
        out.append({"trials": c, "trial": t.index, "stopped": c > len(trials), **cache[t.index]})
    return out


def _best_so_far(trials, count: int):
    return min(trials[:count], key=lambda t: t.cost)


def run_level(level: str, args, keys, log) -> dict:
    sc = ja.Scenario.default().variant(wind={"level": level})
    system = sc.real_system(seed=3)
    checkpoints = tuple(range(10, args.budget + 1, 10))
    out = {"level": level, "wind": {k: v for k, v in sc.config["wind"].items()}}
    t0 = time.perf_counter()
    pi0 = approximate_model(sc.problem(), system)
    out["pi0"] = {"trials": 1, **_measure(pi0.policy, sc, system, keys)}
    log(f"[{level}] pi0 {out['pi0']['expected_cost']:.5g} ({time.perf_counter() - t0:.0f} s)")

    t = time.perf_counter()
    mean = sc.problem(sc.mean_wind_dynamics())
    train = jax.random.split(jax.random.PRNGKey(1), 3 * args.oracle_keys)
    policy, info = (sample_average_oracle(mean, sc.random_dynamics(), train[: args.oracle_keys],
                                          validation_keys=train[args.oracle_keys:]) if sc.windy else
                    (None, {"mean_solution": ja.pilots.oracle(sc.problem(sc.true), system).solution}))
    policy = info["mean_solution"].policy if policy is None else policy
    out["oracle"] = {"trials": 1, "train_keys": args.oracle_keys if sc.windy else 0,
                     "sample_average_kept": bool(info.get("sample_average_kept", False)),
                     **_measure(policy, sc, system, keys), "seconds": round(time.perf_counter() - t, 1)}
    out["mean_wind_ddp"] = _measure(info["mean_solution"].policy, sc, system, keys)
    log(f"[{level}] oracle {out['oracle']['expected_cost']:.5g} (mean-wind DDP "
        f"{out['mean_wind_ddp']['expected_cost']:.5g}; {out['oracle']['seconds']:.0f} s)")

    for name, solver in LEARNERS(args).items():
        t = time.perf_counter()
        res = ja.learn(sc.problem(), system, budget=args.budget, progress=False, solver=solver)
        curve = _curve(res.trials, checkpoints, sc, system, keys, _incumbent_at)
        final = _measure(res.policy, sc, system, keys)
        out[name] = {"trials": res.trials_used, "stop": res.stop_reason, "last_real_cost": res.cost,
                     "curve": curve, **final, "seconds": round(time.perf_counter() - t, 1)}
        log(f"[{level}] {name} {final['expected_cost']:.5g} in {res.trials_used} ({res.stop_reason}; "
            f"{out[name]['seconds']:.0f} s)")

    t = time.perf_counter()
    mf = model_free(sc.problem(), system, pi0.policy, budget=args.budget, seed=0)
    curve = _curve(mf.trials, checkpoints, sc, system, keys, _best_so_far)
    best = _best_so_far(mf.trials, len(mf.trials))
    out["model_free"] = {"trials": mf.trials_used, "curve": curve, **_measure(best.policy, sc, system, keys),
                         "seconds": round(time.perf_counter() - t, 1)}
    log(f"[{level}] model_free {out['model_free']['expected_cost']:.5g}")
    out["seconds"] = round(time.perf_counter() - t0, 1)
    return out


METHODS = ("pi0", "noise_unaware", "noise_aware", "noise_aware_fixed", "oracle", "model_free")
CURVES = ("noise_unaware", "noise_aware", "noise_aware_fixed", "model_free")


def LEARNERS(args) -> dict:  # noqa: N802 - a table, spelled like one
    return {"noise_unaware": BiasCorrectedDDP(evaluation=SingleTrial()),
            "noise_aware": NoiseAware(repeats=args.repeats, start=1).apply(BiasCorrectedDDP()),
            "noise_aware_fixed": NoiseAware(repeats=args.repeats, start=None).apply(BiasCorrectedDDP())}


def _fmt(v, spec="{:.4g}") -> str:
    return "—" if v is None or not np.isfinite(v) else spec.format(v)


def markdown(result: dict) -> str:
    lines = ["# Learning on a noisy real craft", "",
             f"Generated by `benchmarks/noisy_learning.py` on {result['date']} (commit `{result['commit'][:10]}`, jax "
             f"{result['jax']}, {result['cpu_count']} shared CPU cores, float64); runtime {result['seconds']:.0f} s. "
             f"Budget {result['budget']} real trials; noise-aware learning flies each policy on up to "
             f"{result['repeats']} common keys; the sample-average oracle plans on {result['oracle_keys']} training "
             f"keys (validated on twice as many). Every number is measured on the same {result['held_out']} held-out "
             "wind keys (default scenario, true craft with deck contact and crash test).", ""]
    for lv in result["levels"]:
        oracle = lv["oracle"]["expected_cost"]
        lines += [f"## Wind `{lv['level']}`", "", "| method | real trials | expected cost | 95 % interval | / oracle "
                  "| crash rate |", "|---|---:|---:|---|---:|---:|"]
        for m in METHODS:
            r = lv[m]
            lo, hi = r["expected_cost_ci95"]
            lines.append(f"| {m} | {r['trials']} | {_fmt(r['expected_cost'])} | [{_fmt(lo)}, {_fmt(hi)}] | "
                         f"{_fmt(r['expected_cost'] / oracle, '{:.3f}')} | {100 * r['crash_rate']:.1f} % |")
        kept = ("kept" if lv["oracle"].get("sample_average_kept")
                else "not kept (validation preferred the mean-wind plan)")
        lines += ["", f"Mean-wind DDP (the oracle's first stage): {_fmt(lv['mean_wind_ddp']['expected_cost'])}; the "
                  f"sample-average controls were {kept}.",
                  "", "Expected cost / oracle (crash rate) against real trials, of the policy handed over after that "
                  "many († the learner had stopped earlier):", "",
                  "| trials | " + " | ".join(CURVES) + " |", "|---:|" + "---:|" * len(CURVES)]
        counts = sorted({c["trials"] for m in CURVES for c in lv[m]["curve"]})
        for c in counts:
            cells = []
            for m in CURVES:
                hit = [p for p in lv[m]["curve"] if p["trials"] == c]
                stop = "†" if hit and hit[0]["stopped"] else ""
                cells.append(f"{hit[0]['expected_cost'] / oracle:.3f}{stop} ({100 * hit[0]['crash_rate']:.0f} %)"
                             if hit else "—")
            lines.append(f"| {c} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines) + "\n"


def _oracle(sc, system, keys, oracle_keys: int) -> dict:
    mean = sc.problem(sc.mean_wind_dynamics())
    train = jax.random.split(jax.random.PRNGKey(1), 3 * oracle_keys)
    if not sc.windy:
        return _measure(ja.pilots.oracle(sc.problem(sc.true), system).solution.policy, sc, system, keys)
    policy, _ = sample_average_oracle(mean, sc.random_dynamics(), train[:oracle_keys],
                                      validation_keys=train[oracle_keys:])
    return _measure(policy, sc, system, keys)


def spread_level(level: str, args, keys, log) -> dict:
    """``--runs`` independent learning runs of ``learn``'s defaults on the seedable and the unseedable craft."""
    sc = ja.Scenario.default().variant(wind={"level": level})
    seeded = sc.real_system(seed=3)
    out = {"level": level, "oracle": _oracle(sc, seeded, keys, args.oracle_keys), "kinds": {}}
    oracle = out["oracle"]["expected_cost"]
    log(f"[{level}] oracle {oracle:.5g} (crash {out['oracle']['crash_rate']:.3f})")
    for kind in args.kinds:
        runs = []
        for r in range(args.runs):
            t = time.perf_counter()
            system = sc.real_system(seed=1000 + r) if kind == "seedable" else UnseedableCraft(sc, seed=1000 + r)
            res = ja.learn(sc.problem(), system, budget=args.budget, progress=False)  # learn's defaults
            m = _measure(res.policy, sc, seeded, keys)
            noisy = NoiseCheck().noisy_in(res.trials)
            runs.append({"run": r, "trials": res.trials_used, "stop": res.stop_reason, "noisy": noisy,
                         "ratio": m["expected_cost"] / oracle, **m, "seconds": round(time.perf_counter() - t, 1)})
            log(f"[{level}/{kind}] run {r}: {runs[-1]['ratio']:.3f}x, crash {m['crash_rate']:.3f}, "
                f"{res.trials_used} trials ({res.stop_reason}; {runs[-1]['seconds']:.0f} s)")
        ratios = np.array([x["ratio"] for x in runs])
        out["kinds"][kind] = {"runs": runs, "median": float(np.median(ratios)), "worst": float(np.max(ratios)),
                              "best": float(np.min(ratios)),
                              "median_crash_rate": float(np.median([x["crash_rate"] for x in runs])),
                              "worst_crash_rate": float(np.max([x["crash_rate"] for x in runs])),
                              "median_trials": float(np.median([x["trials"] for x in runs])),
                              "noisy_detected": int(sum(x["noisy"] for x in runs))}
    return out


def spread_markdown(result: dict) -> str:
    lines = ["# Learning on a noisy real craft: the spread over independent runs of `learn`'s defaults", "",
             f"Generated by `benchmarks/noisy_learning.py --runs {result['runs']}` on {result['date']} (commit "
             f"`{result['commit'][:10]}`, jax {result['jax']}, {result['cpu_count']} shared CPU cores, float64); "
             f"runtime {result['seconds']:.0f} s. Budget {result['budget']} real trials. Each run is "
             "`ja.learn(problem, system)` with nothing declared (the default `NoiseCheck` finds out that the "
             "system is noisy, and then flies fresh draws paired by replay); `seedable`: the craft's `JaxSystem` "
             "(keys could be given; run r's stream is seeded 1000 + r), `unseedable`: the same wind drawn from the "
             "system's own generator, no key accepted (`UnseedableCraft`, seeded 1000 + r). Every run's policy is "
             f"measured on the same {result['held_out']} held-out wind keys, against the sample-average oracle.", "",
             "| wind | system | runs | median / oracle | worst / oracle | best | median crash | worst crash | "
             "oracle crash | median trials | noise detected |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for lv in result["levels"]:
        for kind, k in lv["kinds"].items():
            lines.append(f"| {lv['level']} | {kind} | {len(k['runs'])} | {k['median']:.3f} | {k['worst']:.3f} | "
                         f"{k['best']:.3f} | {100 * k['median_crash_rate']:.1f} % | "
                         f"{100 * k['worst_crash_rate']:.1f} % | {100 * lv['oracle']['crash_rate']:.1f} % | "
                         f"{k['median_trials']:.0f} | {k['noisy_detected']}/{len(k['runs'])} |")
    lines += ["", "Per run (expected cost / oracle, crash rate, trials, stop):", ""]
    for lv in result["levels"]:
        for kind, k in lv["kinds"].items():
            cells = ", ".join(f"{x['ratio']:.3f} ({100 * x['crash_rate']:.0f} %, {x['trials']}, {x['stop']})"
                              for x in k["runs"])
            lines.append(f"- {lv['level']} / {kind}: {cells}")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="moderate wind only, 50 held-out keys")
    p.add_argument("--levels", nargs="*", default=None, choices=LEVELS)
    p.add_argument("--budget", type=int, default=60)
    p.add_argument("--repeats", type=int, default=8)
    p.add_argument("--held-out", type=int, default=200)
    p.add_argument("--oracle-keys", type=int, default=8)
    p.add_argument("--out", type=Path, default=RESULTS)
    p.add_argument("--runs", type=int, default=0,
                   help="instead of the method table: this many independent runs of learn's defaults per level and "
                        "system kind (writes --name's files)")
    p.add_argument("--kinds", nargs="*", default=["seedable", "unseedable"], choices=["seedable", "unseedable"])
    p.add_argument("--name", default="noisy_learning_spread", help="file stem of the --runs results")
    p.add_argument("--lander-runs", type=int, default=0,
                   help="instead: this many runs of learn's defaults on Gymnasium's lunar lander in wind with fresh "
                        "randomness every episode (writes noisy_lander.json and .md; needs the [box2d] extra)")
    args = p.parse_args(argv)
    if args.lander_runs:
        return _lander(args)
    if args.runs:
        return _spread(args)
    levels = args.levels or (("moderate",) if args.quick else LEVELS)
    held = 50 if args.quick else args.held_out
    stem = "noisy_learning_quick" if args.quick else "noisy_learning"
    return _write_levels(args, levels, held, stem, run_level, markdown, repeats=args.repeats)


def _fresh_lander(seed: int):
    """Gymnasium's lunar lander in its own wind and turbulence (``third_party.WIND``), every episode a fresh draw
    (terrain, initial push, wind) of the environment's generator, seeded once with ``seed``: the learner cannot
    seed it (its ``reset(seed=None)`` goes on with the stream); the held-out measure resets each episode from its
    key."""
    import third_party as tp

    from jaxrl_approx import envs
    from jaxrl_approx.envs import Lander
    from jaxrl_approx.systems import GymnasiumSystem

    env = envs.make_lander_env(**tp.WIND)
    env.reset(seed=seed)
    return GymnasiumSystem(env, Lander.to_state, Lander.to_action, tp.HORIZON, seed=None, lower=Lander.LOWER,
                           upper=Lander.UPPER)


def lander_spread(args, log) -> dict:
    """``--lander-runs`` independent runs of ``learn``'s defaults on the lander with fresh randomness in every
    episode, each policy measured on the same ``--held-out`` episodes (reset seeds from held-out keys)."""
    import warnings

    import third_party as tp

    problem = tp.problem_for(0, tp.AIMS["settle"], tp.WIND, None)  # planned from seed 0's start, as a user would
    keys = jax.random.split(jax.random.PRNGKey(HELD_OUT_SEED + 1), args.held_out)
    judge = _fresh_lander(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # every fresh episode starts elsewhere than x0 (flagged)
        pi0 = approximate_model(problem, judge)
        out = {"pi0": held_out(pi0.policy, problem, judge, keys).summary(), "runs": []}
        log(f"[lander] pi0 {out['pi0']['expected_cost']:.5g} (crash {out['pi0']['crash_rate']:.3f})")
        for r in range(args.lander_runs):
            t = time.perf_counter()
            res = ja.learn(problem, _fresh_lander(5000 + r), budget=args.budget, progress=False)
            m = held_out(res.policy, problem, judge, keys).summary()
            out["runs"].append({"run": r, "trials": res.trials_used, "stop": res.stop_reason,
                                "noisy": NoiseCheck().noisy_in(res.trials),
                                "kept": next(t.label for t in res.trials if t.policy is res.policy),
                                "ratio": m["expected_cost"] / out["pi0"]["expected_cost"], **m,
                                "seconds": round(time.perf_counter() - t, 1)})
            log(f"[lander] run {r}: {out['runs'][-1]['ratio']:.3f}x pi0, crash {m['crash_rate']:.3f}, "
                f"{res.trials_used} trials ({res.stop_reason}; {out['runs'][-1]['seconds']:.0f} s)")
    ratios = np.array([x["ratio"] for x in out["runs"]])
    out.update(median=float(np.median(ratios)), worst=float(np.max(ratios)), best=float(np.min(ratios)))
    return out


def lander_markdown(result: dict) -> str:
    lv = result["lander"]
    lines = ["# Learning on a noisy third-party system: Gymnasium's lunar lander with fresh randomness every episode",
             "", f"Generated by `benchmarks/noisy_learning.py --lander-runs {len(lv['runs'])}` on {result['date']} "
             f"(commit `{result['commit'][:10]}`, jax {result['jax']}, {result['cpu_count']} shared CPU cores, "
             f"float64); runtime {result['seconds']:.0f} s. `LunarLanderContinuous-v3` in its own wind and turbulence "
             "(`enable_wind=True`, `wind_power` 15, `turbulence_power` 1.5; the crude model has no wind), aim "
             "`settle`, horizon 400 steps. Each run's environment is seeded once (5000 + r) and every episode after "
             "is a fresh draw of terrain, initial push and wind (`reset(seed=None)`): the learner cannot seed it, "
             "and every episode starts elsewhere than the plan's `x0` (flagged in the trials). Each run is "
             f"`ja.learn(problem, system, budget={result['budget']})` with nothing declared. Every policy is "
             f"measured on the same {result['held_out']} held-out episodes (reset seeds from held-out keys). No "
             "oracle exists for Box2D here: the ratio is to pi_0's expected cost.", "",
             f"pi_0: expected cost {lv['pi0']['expected_cost']:.4g} (95 % interval "
             f"[{lv['pi0']['expected_cost_ci95'][0]:.4g}, {lv['pi0']['expected_cost_ci95'][1]:.4g}]), crash rate "
             f"{100 * lv['pi0']['crash_rate']:.1f} %.", "",
             f"Over {len(lv['runs'])} runs, learned / pi_0: median {lv['median']:.3f}, worst {lv['worst']:.3f}, best "
             f"{lv['best']:.3f}.", "",
             "| run | trials | stop | noise detected | kept policy | expected cost | 95 % interval | / pi_0 | crash |",
             "|---:|---:|---|---|---|---:|---|---:|---:|"]
    for x in lv["runs"]:
        lo, hi = x["expected_cost_ci95"]
        lines.append(f"| {x['run']} | {x['trials']} | {x['stop']} | {'yes' if x['noisy'] else 'no'} | {x['kept']} | "
                     f"{x['expected_cost']:.4g} | [{lo:.4g}, {hi:.4g}] | {x['ratio']:.3f} | "
                     f"{100 * x['crash_rate']:.1f} % |")
    return "\n".join(lines) + "\n"


def _lander(args) -> int:
    clock = Stopwatch()
    result = {"date": datetime.date.today().isoformat(), "jax": jax.__version__, "python": platform.python_version(),
              "cpu_count": __import__("os").cpu_count(), "budget": args.budget, "held_out": args.held_out,
              "commit": git_commit() or "?"}
    result["lander"] = lander_spread(args, lambda m: print(m, flush=True))
    result["seconds"] = clock()
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "noisy_lander.json", result, default=float)
    (args.out / "noisy_lander.md").write_text(lander_markdown(result))
    return 0


def _spread(args) -> int:
    return _write_levels(args, args.levels or ("moderate", "strong"), args.held_out, args.name, spread_level,
                         spread_markdown, runs=args.runs)


def _write_levels(args, levels, held: int, stem: str, one_level, table, **settings) -> int:
    """Each level measured by ``one_level``; the JSON and the table rewritten after each."""
    keys = jax.random.split(jax.random.PRNGKey(HELD_OUT_SEED), held)
    clock = Stopwatch()
    result = {"date": datetime.date.today().isoformat(), "jax": jax.__version__, "python": platform.python_version(),
              "cpu_count": __import__("os").cpu_count(), "budget": args.budget, **settings, "held_out": held,
              "oracle_keys": args.oracle_keys, "levels": [], "commit": git_commit() or "?"}
    args.out.mkdir(parents=True, exist_ok=True)
    for level in levels:
        result["levels"].append(one_level(level, args, keys, lambda m: print(m, flush=True)))
        result["seconds"] = clock()
        write_json(args.out / f"{stem}.json", result, default=float)
        (args.out / f"{stem}.md").write_text(table(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
