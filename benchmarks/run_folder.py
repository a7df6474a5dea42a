"""What a run folder holds on disk: ``jaxrl-approx run`` into a fresh folder, its bytes by part.

    python benchmarks/run_folder.py                      # the default scenario
    python benchmarks/run_folder.py --wind moderate      # and a wind run (several minutes)

Writes ``benchmarks/results/run_folder.json`` and ``.md``: per run, the bytes of each pilot's trials (their
records, arrays and shared arrays), the figures and the rest, and the whole folder (file sizes, not disk
blocks).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

from _common import RESULTS, Stopwatch, dirty_library, git_commit, md_table, write_json


def _bytes(folder: Path, pattern: str = "*") -> int:
    return sum(p.stat().st_size for p in folder.rglob(pattern) if p.is_file())


def measure(folder: Path) -> dict:
    """Bytes of ``folder`` by part."""
    trials = {}
    for pilot in sorted(p for p in (folder / "trials").iterdir() if p.is_dir()):
        t = pilot / "trials"
        trials[pilot.name] = {"records": len(list(t.glob("*.json"))), "arrays": len(list(t.glob("*.npz"))),
                              "bytes": _bytes(pilot)}
    total = _bytes(folder)
    figures = _bytes(folder / "figures")
    return {"total_bytes": total, "figures_bytes": figures, "trials": trials,
            "other_bytes": total - figures - sum(v["bytes"] for v in trials.values())}


def run(extra: list[str]) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        clock = Stopwatch()
        subprocess.run([sys.executable, "-m", "jaxrl_approx", "run", "--out", str(out), "--quiet", *extra],
                       check=True, cwd=tmp)
        return {"args": extra, "seconds": round(clock(), 1), **measure(out)}


def table(rows: list[dict]) -> str:
    lines = []
    for r in rows:
        command = " ".join(["jaxrl-approx run", *r["args"]])
        lines.append(f"### `{command}`: {r['total_bytes'] / 1e6:.2f} MB in {r['seconds']} s\n")
        body = [[f"trials/{name}", v["records"], v["arrays"], f"{v['bytes'] / 1e6:.3f}"]
                for name, v in r["trials"].items()]
        body += [["figures", "", "", f"{r['figures_bytes'] / 1e6:.3f}"],
                 ["the rest (report, controls, command)", "", "", f"{r['other_bytes'] / 1e6:.3f}"],
                 ["**total**", "", "", f"**{r['total_bytes'] / 1e6:.3f}**"]]
        lines.append(md_table(["part", "trial records", "trials with arrays", "MB"], body) + "\n")
    return "\n".join(lines)


def report(data: dict) -> str:
    """The readable report of the JSON :func:`main` writes."""
    commit = (data["commit"] or "unknown")[:7]
    dirty = " (with uncommitted library changes)" if data["uncommitted"] else ""
    return (f"# Run-folder sizes\n\nMade by `python benchmarks/run_folder.py` at commit `{commit}`{dirty}. Bytes "
            "are file sizes (1 MB = 10^6 bytes); the seconds are the run's wall time.\n\n" + table(data["runs"]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--wind", default=None, help="also measure a run with this --wind level")
    parser.add_argument("--out", default=str(RESULTS), help="output folder")
    args = parser.parse_args()
    dirty = dirty_library()
    rows = [run([])] + ([run(["--wind", args.wind])] if args.wind else [])
    data = {"commit": git_commit(), "uncommitted": dirty, "runs": rows}
    out = Path(args.out)
    write_json(out / "run_folder.json", data)
    (out / "run_folder.md").write_text(report(data))
    print(report(data))


if __name__ == "__main__":
    main()
