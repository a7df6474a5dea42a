"""Many learning problems: the learning benchmark's one-factor sweep with ``jaxrl_approx.sweep`` each way.

Each way runs in a fresh Python process (imports and compiling included in its process time), first with an
empty persistent compilation cache of its own (cold), then again with the cache that run filled (warm):

- ``loop``: ``mode="serial"``, a loop of single runs (what ``mode="auto"``, the default, does on a CPU);
- ``pool2``: ``executor=ProcessPoolExecutor(2)`` with spawned workers (they share the cache);
- ``dask2``: ``executor=client.get_executor()`` of a ``dask.distributed.LocalCluster`` of 2 worker processes
  with 1 thread each (started inside the timed process; its start is in the time);
- ``ray2``: ``executor=jaxrl_approx.pilots.RayExecutor()`` on a local Ray instance of 2 CPUs (started inside the
  timed process, as Dask's cluster);
- ``lockstep``: ``mode="lockstep"``, one ``jax.vmap`` per rendezvous.

Every way is checked against the loop: learned costs (largest relative difference) and trial counts.
The full run is the 22-point sweep with budget 30 (the learned pilot's defaults, sequential line search,
as ``ddp_throughput.py``'s batched section); ``--quick`` is 3 points with budget 6.

    python benchmarks/many_problems.py [--quick] [--ways loop,pool2,dask2,ray2,lockstep] [--out benchmarks/results]

Writes ``many_problems[_quick].json`` and ``.md``; timings are wall seconds on this machine as it was loaded
(the load average before each run is recorded).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WAYS = ("loop", "pool2", "dask2", "ray2", "lockstep")
WORKER_TIMEOUT_S = 7200


def _scenarios(quick: bool):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import learning_efficiency as le

    from jaxrl_approx import Scenario

    base = Scenario.default()
    points = le.sweep_points(le.QUICK if quick else le.FULL, grid=False)
    return [base.variant(true_craft=tc, name=f"{axis} {v}") for axis, v, tc in points]


def _timed_sweep(way: str, quick: bool, out: Path) -> dict:
    """One sweep, this process (a fresh one): wall seconds of the ``sweep`` call, costs and trials."""
    import concurrent.futures
    import multiprocessing

    import jaxrl_approx as ja
    from jaxrl_approx.learning import BiasCorrectedDDP, LineSearch, SequentialSearch

    scenarios = _scenarios(quick)
    kwargs = dict(budget=6 if quick else 30, solver=BiasCorrectedDDP(search=LineSearch(flying=SequentialSearch())),
                  out=out, progress=False)
    t = time.perf_counter()
    if way == "pool2":
        with concurrent.futures.ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
            table = ja.sweep(scenarios, executor=pool, **kwargs)
    elif way == "dask2":
        from dask.distributed import Client, LocalCluster

        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
                Client(cluster) as client:
            table = ja.sweep(scenarios, executor=client.get_executor(), **kwargs)
    elif way == "ray2":
        with ja.pilots.RayExecutor(init={"num_cpus": 2, "log_to_driver": False}) as executor:
            table = ja.sweep(scenarios, executor=executor, **kwargs)
    else:
        table = ja.sweep(scenarios, mode="serial" if way == "loop" else "lockstep", **kwargs)
    seconds = time.perf_counter() - t
    return dict(sweep_s=seconds, points=len(scenarios), budget=kwargs["budget"],
                costs=[None if c != c else c for c in table["learned_cost"]], trials=table["trials"],
                errors=[e for e in table["error"] if e is not None])


def _worker(way: str, quick: bool, cache: str, out: str) -> None:
    import jax

    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    print("RESULT " + json.dumps(_timed_sweep(way, quick, Path(out))), flush=True)


def _fresh(way: str, quick: bool, cache: Path, log) -> dict:
    """``way`` in a fresh process with the persistent compilation cache ``cache``; its record."""
    with tempfile.TemporaryDirectory(prefix="many-problems-") as tmp:
        load = list(os.getloadavg())
        t = time.perf_counter()
        cmd = [sys.executable, __file__, "--worker", way, "--cache", str(cache), "--sweep-out", str(Path(tmp) / "s")]
        proc = subprocess.run(cmd + (["--quick"] if quick else []), capture_output=True, text=True, cwd=ROOT,
                              timeout=WORKER_TIMEOUT_S, env={**os.environ, "JAX_PLATFORMS": "cpu"})
        process_s = time.perf_counter() - t
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        sys.stderr.write(proc.stderr[-4000:])
        raise RuntimeError(f"{way} failed (exit {proc.returncode})")
    rec = {**json.loads(lines[-1][len("RESULT "):]), "way": way, "process_s": process_s, "load_average": load}
    log(f"  {way:8s} {rec['sweep_s']:7.1f} s in sweep, {process_s:7.1f} s process (load {load[0]:.1f})")
    return rec


def _agreement(rec: dict, ref: dict) -> dict:
    pairs = [(a, b) for a, b in zip(rec["costs"], ref["costs"]) if a is not None and b is not None]
    return dict(max_rel_cost_diff=max((abs(a - b) / abs(b) for a, b in pairs), default=0.0),
                same_trials=sum(a == b for a, b in zip(rec["trials"], ref["trials"])),
                compared=len(pairs))


def run(quick: bool, ways, log) -> dict:
    rows = []
    for way in ways:
        with tempfile.TemporaryDirectory(prefix="many-problems-xla-") as cache:
            for state in ("cold", "warm"):
                log(f"{way}, {state} cache")
                rows.append({**_fresh(way, quick, Path(cache), log), "cache": state})
    for state in ("cold", "warm"):
        ref = next((r for r in rows if r["way"] == "loop" and r["cache"] == state), None)
        for r in rows:
            if r["cache"] == state and ref is not None:
                r["vs_loop"] = {**_agreement(r, ref), "speedup_sweep": ref["sweep_s"] / r["sweep_s"],
                                "speedup_process": ref["process_s"] / r["process_s"]}
    return dict(quick=quick, cores=os.cpu_count(), rows=rows)


def report(data: dict) -> str:
    head = (f"# Many learning problems: {data['rows'][0]['points']}-point sweep, budget {data['rows'][0]['budget']}"
            f"{' (--quick)' if data['quick'] else ''}\n\n{data['cores']} CPU cores; each way in a fresh process; "
            "cold = an empty persistent compilation cache, warm = the cache the cold run filled. Seconds are wall "
            "time on a loaded machine (load average before the run in the last column).\n\n")
    lines = ["| way | cache | sweep s | process s | × loop (process) | max rel cost diff | same trials | load |",
             "|---|---|---|---|---|---|---|---|"]
    for r in data["rows"]:
        v = r.get("vs_loop", {})
        lines.append(f"| {r['way']} | {r['cache']} | {r['sweep_s']:.1f} | {r['process_s']:.1f} | "
                     f"{v.get('speedup_process', float('nan')):.2f} | {v.get('max_rel_cost_diff', float('nan')):.1e} | "
                     f"{v.get('same_trials', '-')} / {r['points']} | {r['load_average'][0]:.1f} |")
    return head + "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="3 points, budget 6")
    parser.add_argument("--ways", default=",".join(WAYS), help=f"comma-separated, of {', '.join(WAYS)}")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"), help="output folder")
    parser.add_argument("--worker", choices=WAYS, help=argparse.SUPPRESS)
    parser.add_argument("--cache", help=argparse.SUPPRESS)
    parser.add_argument("--sweep-out", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        _worker(args.worker, args.quick, args.cache, args.sweep_out)
        return 0
    ways = [w.strip() for w in args.ways.split(",") if w.strip()]
    if not set(ways) <= set(WAYS):
        parser.error(f"--ways takes {', '.join(WAYS)}, got {args.ways!r}")
    data = run(args.quick, ways, lambda m: print(m, flush=True))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = "many_problems_quick" if args.quick else "many_problems"
    (out / f"{stem}.json").write_text(json.dumps(data, indent=2) + "\n")
    (out / f"{stem}.md").write_text(report(data))
    print(report(data))
    return 0


if __name__ == "__main__":
    sys.exit(main())
