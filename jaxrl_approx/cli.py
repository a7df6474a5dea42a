"""The ``jaxrl-approx`` command.

- ``jaxrl-approx run [--out DIR] [--budget N] [--seed S] [--resume] [--scenario FILE]
  [--demonstration FILE] [--quiet]``: every pilot on the scenario (the built-in
  default unless ``--scenario``), a summary table, and in DIR ``report.json``,
  ``report.md``, ``figures/*.png``, ``learned_controls.dat`` and ``trials/``.
- ``jaxrl-approx evaluate FILE [--scenario FILE]``: the criteria of a
  demonstration (a control file, replayed on the real craft, or a state log).

Bad input is a one-line error and exit status 2; an interrupted run says how
to resume (exit status 130).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="jaxrl-approx",
        description="Learn to fly a craft in a handful of real trials from a crude model "
        "(bias-corrected DDP, Abbeel-Quigley-Ng), and judge it against other pilots.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="{run,evaluate}")
    run = sub.add_parser("run", help="fly every pilot on a scenario and write a report",
                         description="Fly every pilot (learned, approximate model, oracle, model-free, autopilot "
                         "[, demonstration]) on the scenario and write report.json, report.md, figures/, "
                         "learned_controls.dat and trials/ in the output folder.")
    run.add_argument("--out", default="jaxrl-approx-run", metavar="DIR",
                     help="output folder (default: ./jaxrl-approx-run)")
    run.add_argument("--budget", type=_positive_int, default=30, metavar="N",
                     help="real trials for the learning loop and for model-free search (default: 30)")
    run.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the model-free search (default: 0)")
    run.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    run.add_argument("--scenario", metavar="FILE", help="a TOML or JSON scenario (default: the built-in one)")
    run.add_argument("--demonstration", metavar="FILE",
                     help="a control file (time_s thrust_N torque_N_m per line) to compare as a pilot")
    run.add_argument("--quiet", action="store_true", help="no progress bars and no summary table")
    ev = sub.add_parser("evaluate", help="the thesis's criteria for a demonstration file",
                        description="Print the criteria (JSON) of a control file, replayed on the real craft, "
                        "or of a state log.")
    ev.add_argument("file", metavar="FILE", help="control file or state log")
    ev.add_argument("--scenario", metavar="FILE", help="a TOML or JSON scenario (default: the built-in one)")
    return p


def _scenario(path):
    from .craft import Scenario

    return Scenario.default() if path is None else Scenario.from_file(path)


def _run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    from . import report
    from .pilots import compare_pilots

    scenario = _scenario(args.scenario)
    out = Path(args.out)
    if not args.quiet:
        print(f"scenario '{scenario.name}': {scenario.horizon} steps of {scenario.dt_s:g} s; "
              f"budget {args.budget} real trials; writing to {out}/", flush=True)
    comparison = compare_pilots(scenario, budget=args.budget, seed=args.seed, out_dir=out, resume=args.resume,
                                progress=not args.quiet, demonstration=args.demonstration)
    written = report.write(comparison, out)
    if not args.quiet:
        print()
        print(report.table(comparison))
        lr = comparison.learning
        print(f"\nlearning: {lr.trials_used} real trials, {lr.iterations} iterations, stopped: {lr.stop_reason}")
        print(f"report: {written['report.md']}  ({len(list((out / 'figures').glob('*.png')))} figures in {out}/figures)")
    return 0


def _evaluate(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    from .pilots import evaluate_file

    print(json.dumps(evaluate_file(args.file, _scenario(args.scenario)), indent=2, default=float))
    return 0


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    from .craft import ScenarioError
    from .craft.io import DataFileError
    from .systems import RunDirectoryError

    try:
        return _run(args) if args.command == "run" else _evaluate(args)
    except (ScenarioError, DataFileError, RunDirectoryError, ValueError, OSError) as e:
        print(f"jaxrl-approx: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        where = getattr(args, "out", None)
        hint = f"; every finished trial is in {where}/trials — continue with --resume" if where else ""
        print(f"\njaxrl-approx: interrupted{hint}", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
