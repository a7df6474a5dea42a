"""The first ``jaxrl-approx run``: wall time from an empty compilation cache and from a warm one, and where the
compiling goes, program by program.

    python benchmarks/first_run.py                 # the default scenario, cold then warm (~2 min on 2 cores)
    python benchmarks/first_run.py --top 30        # more programs in the table

Each run is the command's own main job (``jaxrl-approx run --quiet`` into a fresh folder) in a fresh Python
process whose persistent compilation cache (``$JAXRL_APPROX_CACHE_DIR``) is empty for the cold run and the one
the cold run filled for the warm run. JAX's monitoring events (``jax.monitoring``) time every program's tracing,
its lowering to MLIR, XLA's compile and the cache's retrieval; each event is charged to the innermost frame of
the package that asked for it (the jit wrappers ``ddp/_jit.py`` and ``core/_lockstep.py`` left out), so a
program compiled for several shapes or settings counts once per variant.

Writes ``first_run.json`` and ``first_run.md`` to ``--out`` (default ``benchmarks/results``). The seconds are
wall times on the machine as it was loaded (the load average before each run is recorded).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from _common import RESULTS, git_commit, md_table, write_json

#: The events timed, by the phase they belong to.
PHASES = {"/jax/core/compile/jaxpr_trace_duration": "trace",
          "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
          "/jax/core/compile/backend_compile_duration": "compile",
          "/jax/compilation_cache/cache_retrieval_time_sec": "retrieve"}
#: Frames that only forward a call to jit; the program is charged to their caller.
WRAPPERS = ("ddp/_jit.py", "core/_lockstep.py")


def _site(stack) -> str:
    """``room/file.py:function`` of the innermost package frame in ``stack`` that is not a jit wrapper."""
    here = [fr for fr in stack if "/jaxrl_approx/" in fr.filename]
    for fr in reversed(here):
        name = fr.filename.split("/jaxrl_approx/")[-1]
        if not name.endswith(WRAPPERS):
            return f"{name}:{fr.name}"
    return "(outside the package)"


def worker(out: str, record: str) -> None:
    """The command in this process, its compile events recorded into ``record`` (JSON)."""
    import time
    import traceback

    from jax import monitoring

    programs: dict[str, dict] = {}
    phases = {p: 0.0 for p in PHASES.values()}

    def listen(event, duration, **kwargs):
        phase = PHASES.get(event)
        if phase is None:
            return
        phases[phase] += duration
        entry = programs.setdefault(_site(traceback.extract_stack()[:-1]),
                                    {"variants": 0, "names": set(), **{p: 0.0 for p in PHASES.values()}})
        entry[phase] += duration
        if phase == "lower":  # one lowering per compiled program
            entry["variants"] += 1
            entry["names"].add(str(kwargs.get("fun_name", "?")))

    monitoring.register_event_duration_secs_listener(listen)
    from jaxrl_approx import cli

    start = time.perf_counter()
    rc = cli.main(["run", "--out", out, "--quiet"])
    seconds = time.perf_counter() - start
    rows = [{"site": site, **{k: v for k, v in e.items() if k != "names"}, "names": sorted(e["names"])[:4]}
            for site, e in programs.items()]
    Path(record).write_text(json.dumps({"rc": rc, "seconds": seconds, "phases": phases, "programs": rows}))


def _one(cache: Path, label: str) -> dict:
    with tempfile.TemporaryDirectory(prefix="first-run-") as tmp:
        record = Path(tmp) / "record.json"
        load = os.getloadavg()[0]
        env = {**os.environ, "JAXRL_APPROX_CACHE_DIR": str(cache), "JAX_PLATFORMS": "cpu"}
        env.pop("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", None)  # the command's own threshold
        proc = subprocess.run([sys.executable, __file__, "--worker", str(Path(tmp) / "run"), str(record)], env=env,
                              capture_output=True, text=True, cwd=tmp)
        if proc.returncode != 0 or not record.exists():
            sys.stderr.write(proc.stderr[-4000:])
            raise RuntimeError(f"the {label} run failed (exit {proc.returncode})")
        data = json.loads(record.read_text())
    programs = sorted(data["programs"], key=lambda r: -(r["trace"] + r["lower"] + r["compile"] + r["retrieve"]))
    print(f"  {label}: {data['seconds']:.1f} s (load {load:.1f})", flush=True)
    return {"label": label, "load_average": load, "seconds": data["seconds"], "phases": data["phases"],
            "programs_compiled": sum(r["variants"] for r in programs), "programs": programs}


def report(data: dict) -> str:
    """The readable report of the JSON :func:`main` writes (its ``top`` programs listed)."""
    (cold, warm), top = data["runs"], data["top"]
    total = lambda r: r["trace"] + r["lower"] + r["compile"] + r["retrieve"]  # noqa: E731
    lines = ["# The first `jaxrl-approx run`\n",
             f"Made by `python benchmarks/first_run.py` at commit `{(data['commit'] or 'unknown')[:7]}` (jax "
             f"{data['jax']}, {data['cores']} CPU cores). The command's main job on the built-in scenario, each "
             "run in a fresh process: cold from an empty persistent compilation cache, warm from the cache the "
             "cold run filled. Seconds are wall times (the load average before each run in the table).\n",
             md_table(["run", "wall s", "load", "programs", "trace s", "lower s", "XLA compile s", "cache retrieval s"],
                      [[r["label"], f"{r['seconds']:.1f}", f"{r['load_average']:.1f}", r["programs_compiled"],
                        *(f"{r['phases'][p]:.1f}" for p in ("trace", "lower", "compile", "retrieve"))]
                       for r in data["runs"]]),
             "",
             "Programs by the package function that asked for them (variants: the shapes or settings it was "
             "compiled for; seconds: tracing, lowering, XLA's compile or the cache's retrieval, together). The "
             "persistent cache skips XLA's compile of a program that took at least the command's threshold "
             "(0.2 s) to compile; tracing and lowering happen in every process.\n"]
    warm_by = {r["site"]: r for r in warm["programs"]}
    rows = []
    for r in cold["programs"][:top]:
        w = warm_by.get(r["site"], {"variants": 0, "trace": 0, "lower": 0, "compile": 0, "retrieve": 0})
        rows.append([f"`{r['site']}`", r["variants"], f"{total(r):.2f}", f"{r['compile']:.2f}", f"{total(w):.2f}",
                     ", ".join(r["names"][:2])])
    rest, shown = cold["programs"][top:], {r["site"] for r in cold["programs"][:top]}
    rows.append([f"the other {len(rest)} call sites", sum(r["variants"] for r in rest),
                 f"{sum(total(r) for r in rest):.2f}", f"{sum(r['compile'] for r in rest):.2f}",
                 f"{sum(total(w) for w in warm['programs'] if w['site'] not in shown):.2f}", ""])
    lines.append(md_table(["call site", "variants", "cold s", "cold: XLA compile s", "warm s", "programs"], rows))
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(RESULTS), help="output folder (default benchmarks/results)")
    parser.add_argument("--top", type=int, default=20, help="programs listed in the table (default 20)")
    parser.add_argument("--worker", nargs=2, metavar=("OUT", "RECORD"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        worker(*args.worker)
        return 0
    import jax

    with tempfile.TemporaryDirectory(prefix="first-run-cache-") as cache:
        runs = [_one(Path(cache), "cold"), _one(Path(cache), "warm")]
    data = {"commit": git_commit(), "jax": jax.__version__, "cores": os.cpu_count(), "top": args.top, "runs": runs}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "first_run.json", data)
    (out / "first_run.md").write_text(report(data))
    print(f"wrote {out / 'first_run.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
