"""The ``jaxrl-approx`` command (also ``python -m jaxrl_approx``).

- ``jaxrl-approx run [--out DIR] [--budget N] [--scenario FILE] [--demonstration FILE] [--resume | --overwrite]
  [--wind {none,light,moderate,strong}] [--held-out-keys N]
  [--line-search {auto,parallel,sequential}] [--method {ddp,ilqr}] [...]``: every pilot on the
  scenario (the built-in default unless ``--scenario``), a summary table, and in DIR
  ``report.json``, ``report.md``, ``figures/*.png``, ``learned_controls.dat`` and ``trials/``.
  With wind the learned pilot learns noise-aware, the oracle is the sample-average oracle, and
  every pilot is also measured on held-out wind keys. DIR is held by one command at a time and keeps
  the run's options (``command.json``): the same command again replaces a finished run, ``--resume``
  continues an interrupted one (with its options), ``--overwrite`` replaces any.
- ``jaxrl-approx evaluate FILE [--scenario FILE]``: the real cost and the criteria of a control
  file (replayed on the real craft) or a state log, as JSON.
- ``jaxrl-approx scenario [--scenario FILE] [--dump [FILE]]``: a scenario's summary, or the whole
  scenario as an editable TOML file that ``--scenario`` reads back.
- ``jaxrl-approx fly [--scenario FILE] [--out FILE] [--speed X]``: fly the true craft from the
  keyboard in a window, in real time, and record the controls as a control file.

Options are checked, and the files named read, before the scenario is built. Bad input is a
one-line error and exit status 2. SIGINT (Ctrl-C) and SIGTERM always stop a run, even where JAX would swallow
the interrupt (checked again after every real trial); it says how to resume and exits with 130 or 143.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
from pathlib import Path

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130  # SIGINT (Ctrl-C); SIGTERM exits with 143, 128 + its number, as a shell reports it

#: Python names in library messages, and what the command calls them.
_CLI_TERMS = {"resume=True": "--resume", "line_search=": "--line-search ", "budget=": "--budget "}


class UsageError(ValueError):
    """Bad command-line input found after parsing (a file that does not exist, a run folder in use)."""


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def _number(low: float, high: float = math.inf, closed_low: bool = False):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (math.isfinite(v) and (v >= low if closed_low else v > low) and v <= high):
            bound = f"{'>=' if closed_low else '>'} {low:g}" + (f" and <= {high:g}" if high < math.inf else "")
            raise argparse.ArgumentTypeError(f"expected a number {bound}, got {text}")
        return v

    return parse


def _alphas(text: str) -> tuple[float, ...]:
    parse = _number(0.0, 1.0)
    try:
        values = tuple(parse(t) for t in text.split(",") if t.strip())
    except argparse.ArgumentTypeError as e:
        raise argparse.ArgumentTypeError(f"step sizes in (0, 1] separated by commas: {e}") from None
    if not values:
        raise argparse.ArgumentTypeError("expected step sizes in (0, 1] separated by commas, e.g. 1,0.5,0.25")
    return values


def _version() -> str:
    import jaxrl_approx

    return jaxrl_approx.__version__


def _add_scenario(p) -> None:
    p.add_argument("--scenario", metavar="FILE", help="a TOML or JSON scenario (default: the built-in one; "
                   "`jaxrl-approx scenario --dump FILE` writes it to start from)")


def _run_parser(sub) -> None:
    run = sub.add_parser("run", help="fly every pilot on a scenario and write a report",
                         description="Fly every pilot (learned, approximate model, oracle, model-free, autopilot "
                         "[, demonstration]) on the scenario and write report.json, report.md, figures/, "
                         "learned_controls.dat and trials/ in the output folder.")
    run.add_argument("--out", default="jaxrl-approx-run", metavar="DIR",
                     help="output folder (default: ./jaxrl-approx-run)")
    run.add_argument("--budget", type=_positive_int, default=30, metavar="N",
                     help="real trials for the learning loop and for model-free search (default: 30)")
    run.add_argument("--model-free-budget", type=_positive_int, metavar="N",
                     help="real trials for model-free search (default: --budget)")
    run.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the model-free search (default: 0)")
    again = run.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue the run in --out, with its options, without flying its recorded trials "
                       "again (a folder with no recorded trial starts a new run)")
    again.add_argument("--overwrite", action="store_true",
                       help="remove the run --out holds, finished or not, and start a new one (without it, a "
                       "finished run with the same options is replaced and any other run is refused)")
    _add_scenario(run)
    run.add_argument("--wind", choices=("none", "light", "moderate", "strong"), metavar="LEVEL",
                     help="fly in wind: none, light, moderate or strong (default: the scenario's own, none for the "
                     "built-in one); with wind every pilot is also measured on --held-out-keys wind draws")
    run.add_argument("--held-out-keys", type=_positive_int, default=100, metavar="N",
                     help="in wind, the held-out wind draws each pilot is flown on (default: 100)")
    run.add_argument("--repeats", type=_positive_int, default=8, metavar="R",
                     help="in wind, the most real trials per policy the learned pilot evaluates, each on a fresh "
                     "wind draw: two at first, doubling as its steps gain less (default: 8)")
    run.add_argument("--demonstration", metavar="FILE",
                     help="a control file (time_s thrust_N torque_N_m per line; `jaxrl-approx fly` records one) "
                     "to compare as a pilot")
    learn = run.add_argument_group("learning", "options of the learning solver (jaxrl_approx.learn)")
    learn.add_argument("--line-search", choices=("auto", "parallel", "sequential"), default="auto",
                       help="fly each iteration's step sizes all at once (parallel), largest first until one "
                       "improves (sequential), or parallel where the real system can (auto, the default)")
    learn.add_argument("--method", choices=("ddp", "ilqr"), default="ddp",
                       help="second-order DDP or iLQR for the plan and the backward pass (default: ddp)")
    learn.add_argument("--alphas", type=_alphas, metavar="A,B,...", default=(1.0, 0.5, 0.25),
                       help="line-search step sizes in (0, 1] (default: 1,0.5,0.25)")
    learn.add_argument("--min-improvement", type=_number(0.0, closed_low=True), default=1e-4, metavar="R",
                       help="stop when the real cost improves by less than this fraction (default: 1e-4)")
    learn.add_argument("--patience", type=_positive_int, default=2, metavar="N",
                       help="... for N accepted steps in a row (default: 2)")
    learn.add_argument("--max-failures", type=_positive_int, default=3, metavar="N",
                       help="stop after N failed line searches in a row (default: 3)")
    out = run.add_mutually_exclusive_group()
    out.add_argument("--progress", action="store_true",
                     help="progress bars even when not on a terminal (default: bars on a terminal, else a "
                          "plain line per real trial)")
    out.add_argument("--quiet", action="store_true", help="no progress bars and no summary table")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="jaxrl-approx",
        description="Learn to fly a craft in a handful of real trials from a crude model "
        "(bias-corrected DDP, Abbeel-Quigley-Ng), and judge it against other pilots.",
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = p.add_subparsers(dest="command", required=True, metavar="{run,evaluate,scenario,fly}")
    _run_parser(sub)
    ev = sub.add_parser("evaluate", help="the real cost and the thesis's criteria of a control file or state log",
                        description="Print (JSON) the real cost and the criteria of a control file, replayed on the "
                        "real craft, or of a state log (no real cost: it has no controls).")
    ev.add_argument("file", metavar="FILE", help="control file or state log")
    _add_scenario(ev)
    sc = sub.add_parser("scenario", help="a scenario's summary, or the scenario as an editable TOML file",
                        description="Print a scenario's summary; with --dump, write the whole scenario (the "
                        "built-in default unless --scenario) as a TOML file to edit and pass to --scenario.")
    _add_scenario(sc)
    sc.add_argument("--dump", nargs="?", const="-", metavar="FILE",
                    help="write the scenario as TOML to FILE (default: standard output)")
    sc.add_argument("--force", action="store_true", help="overwrite FILE if it exists")
    fly = sub.add_parser("fly", help="fly the true craft from the keyboard and record a control file",
                         description="Open a window and fly the real craft in real time: up/down thrust, "
                         "left/right tilt, w/s trim, q stop. The controls are written as a control file for "
                         "`run --demonstration` and `evaluate`.")
    _add_scenario(fly)
    fly.add_argument("--out", default="flight_controls.dat", metavar="FILE",
                     help="the control file to write (default: ./flight_controls.dat)")
    fly.add_argument("--speed", type=_number(0.0, 4.0), default=1.0, metavar="X",
                     help="time runs X times real time (default: 1; 0.5 is slow motion)")
    return p


# -- checks before anything is built ------------------------------------------------------------------------------

def _check_file(path, option: str, suffixes: tuple[str, ...] | None = None) -> None:
    if path is None:
        return
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"{option} {path}: the file does not exist or is not a file.")
    if suffixes and p.suffix.lower() not in suffixes:
        raise UsageError(f"{option} {path}: a scenario file must end in {' or '.join(suffixes)}.")


def _recorded_trials(out: Path) -> int:
    return len(list((out / "trials").glob("*/trials/*.json"))) if (out / "trials").is_dir() else 0


#: What the command writes in its ``--out`` folder: the files a new run replaces (nothing else is touched).
RUN_FILES = ("trials", "figures", "report.json", "report.md", "learned_controls.dat", "command.json")
#: The options a run's trials depend on: a resume must give the same ones (they are kept in command.json).
RUN_OPTIONS = ("budget", "model_free_budget", "seed", "wind", "held_out_keys", "repeats", "line_search", "method",
               "alphas", "min_improvement", "patience", "max_failures")


def _file_digest(path) -> str | None:
    import hashlib

    return None if path is None else hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _settings(args) -> dict:
    """The run's options and the SHA-256 of the files it reads (``--scenario``, ``--demonstration``)."""
    out = {k: getattr(args, k) for k in RUN_OPTIONS}
    out["alphas"] = list(out["alphas"])
    out["scenario"], out["demonstration"] = _file_digest(args.scenario), _file_digest(args.demonstration)
    return out


def _read_command(out: Path) -> dict | None:
    """The ``command.json`` an earlier run left in ``out`` (``None``: none, or one this version cannot read)."""
    try:
        rec = json.loads((out / "command.json").read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and isinstance(rec.get("settings"), dict) else None


def _differences(old: dict, new: dict) -> str:
    """The options of ``new`` that differ from the recorded ``old``, in command-line terms."""
    out = []
    for k in sorted(set(old) | set(new)):
        if old.get(k) == new.get(k):
            continue
        if k in ("scenario", "demonstration"):
            out.append(f"--{k} (another file, or the file changed since)")
        else:
            out.append(f"--{k.replace('_', '-')} {new.get(k)} (the run's: {old.get(k)})")
    return "; ".join(out)


def _clear_run(out: Path) -> None:
    """Remove the files of the run ``out`` holds (``RUN_FILES``), under the folder's lock."""
    import shutil

    for name in RUN_FILES:
        p = out / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()


def _check_run(args) -> bool:
    """Check the run's files and folder before anything is built, hold the folder (``args.lock``) and
    return whether to resume; a plain rerun of a finished run with the same options replaces it."""
    _check_file(args.scenario, "--scenario", (".toml", ".json"))
    _check_file(args.demonstration, "--demonstration")
    if not str(args.out).strip():
        raise UsageError("--out '': give a folder name (the default is ./jaxrl-approx-run).")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: it is a file, not a folder.")
    from .systems import lock_folder

    args.lock = lock_folder(out, "jaxrl-approx run")
    recorded, command, settings = _recorded_trials(out), _read_command(out), _settings(args)
    if recorded and args.overwrite:
        print(f"jaxrl-approx: --overwrite: removing the run in {out} ({recorded} recorded trials).", file=sys.stderr)
        _clear_run(out)
        recorded = 0
    elif recorded and not args.resume:
        same = command is not None and command["settings"] == settings
        if not (same and command.get("finished")):
            what = ("a run (of an earlier version, which kept no options)" if command is None else
                    "an unfinished run" if same else "a run with other options")
            raise UsageError(f"{out} already holds {what} ({recorded} recorded trials): continue it with --resume, "
                             "replace it with --overwrite, or pick another --out.")
        print(f"jaxrl-approx: {out} holds a finished run with these options: replacing it with a new run "
              "(--resume reuses its trials instead; another --out keeps it).", file=sys.stderr)
        _clear_run(out)
        recorded = 0
    elif recorded and command is not None and command["settings"] != settings:
        raise UsageError(f"--resume: {out} holds a run with other options: "
                         f"{_differences(command['settings'], settings)}. Resume with the run's options, replace "
                         "it with --overwrite, or pick another --out.")
    if args.resume and not recorded:
        print(f"jaxrl-approx: {out} holds no recorded trial to resume: starting a new run.", file=sys.stderr)
    elif args.resume:
        print(f"jaxrl-approx: resuming the run in {out}: {recorded} recorded trials are reused, not flown again.",
              file=sys.stderr)
    if not recorded:
        _write_command(out, settings, finished=False)
    return bool(args.resume and recorded)


def _write_command(out: Path, settings: dict, finished: bool) -> None:
    from .core._files import atomic_write_json

    atomic_write_json(out / "command.json", {"settings": settings, "finished": finished})


def _learn_options(args) -> dict:
    """The learning options, checked by building the solver from them (before the scenario)."""
    from .learning import BiasCorrectedDDP

    options = {"line_search": args.line_search, "method": args.method, "alphas": args.alphas,
               "min_improvement": args.min_improvement, "patience": args.patience,
               "max_failures": args.max_failures}
    BiasCorrectedDDP.from_options(**options)
    return options


def _scenario(path):
    from .craft import Scenario

    return Scenario.default() if path is None else Scenario.from_file(path)


def compilation_cache_dir() -> Path | None:
    """Where the command keeps JAX's persistent compilation cache: ``$JAXRL_APPROX_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/jaxrl_approx/xla`` (``~/.cache/jaxrl_approx/xla``); ``None`` when the variable is ``off``."""
    import os

    value = os.environ.get("JAXRL_APPROX_CACHE_DIR")
    if value is not None:
        return None if value.strip().lower() in ("", "off", "0", "none") else Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "jaxrl_approx" / "xla"


def _x64() -> None:
    import os

    import jax

    jax.config.update("jax_enable_x64", True)
    cache = compilation_cache_dir()
    if cache is not None:  # a second run loads its compiled solvers instead of compiling them again
        jax.config.update("jax_compilation_cache_dir", str(cache))
        if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:  # JAX's own variable wins
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)


# -- the commands -------------------------------------------------------------------------------------------------

def _run(args) -> int:
    resume = _check_run(args)
    _x64()
    from . import report
    from .core._signals import check_interrupt
    from .craft import io as craft_io
    from .pilots import compare_pilots
    from .systems import progress_meter

    if args.demonstration is not None:
        craft_io.read_controls(args.demonstration)  # its format now; its steps once the scenario is known
    learn_options = _learn_options(args)
    scenario = _scenario(args.scenario)
    if args.wind is not None:
        scenario = scenario.variant(wind={"level": args.wind})
    _check_sizes(args, scenario)
    out = Path(args.out)
    if not args.quiet:
        wind = f"; wind {scenario.wind_level}" if scenario.windy else ""
        print(f"scenario '{scenario.name}': {scenario.horizon} steps of {scenario.dt_s:g} s; "
              f"budget {args.budget} real trials{wind}; writing to {out}/", flush=True)
    progress = False if args.quiet else (True if args.progress else progress_meter(None))
    comparison = compare_pilots(scenario, budget=args.budget, seed=args.seed, out_dir=out, resume=resume,
                                progress=progress, demonstration=args.demonstration,
                                model_free_budget=args.model_free_budget, learn_options=learn_options,
                                held_out_keys=args.held_out_keys, noise=_noise(args, scenario))
    check_interrupt()
    written = report.write(comparison, out)
    check_interrupt()
    _write_command(out, _settings(args), finished=True)  # a plain rerun with these options may now replace it
    if not args.quiet:
        _summary(comparison, written, out, report)
    return 0


def _check_sizes(args, scenario) -> None:
    """Every pilot's trials (and, in wind, its held-out flights) against memory, before anything flies."""
    from .core._resources import check_trials_memory

    n, m = len(scenario.x0), 2
    check_trials_memory(args.budget, scenario.horizon, n, m, "--budget")
    if args.model_free_budget is not None:
        check_trials_memory(args.model_free_budget, scenario.horizon, n, m, "--model-free-budget")
    if scenario.windy:
        check_trials_memory(args.held_out_keys, scenario.horizon, n, m, "--held-out-keys")


def _noise(args, scenario):
    from .learning import NoiseAware

    # learn's defaults on a noisy system (NoiseCheck's): two fresh flights per policy at first, paired by replay
    return NoiseAware(repeats=args.repeats, start=min(2, args.repeats), common_keys=False) if scenario.windy else None


def _summary(comparison, written, out: Path, report) -> None:
    print()
    print(report.table(comparison))
    if comparison.held_out:
        print("exp. cost: the mean real cost J (tracking, effort, smoothness, clearance, landing) of each policy on "
              "the held-out wind draws;\n/ oracle: over the sample-average oracle's; the criteria are of each "
              "pilot's best noisy flight.")
    else:
        print("real cost: the objective J minimised (tracking, effort, smoothness, clearance, landing) on the real "
              "flight;\n/ oracle: over the oracle's (iLQR on the true simulator, a bound).")
    for name, h in comparison.held_out.items():
        low, high = h.ci95
        print(f"{name:<14} expected cost {h.expected_cost:.5g} [{low:.5g}, {high:.5g}], crash rate "
              f"{100 * h.crash_rate:.1f} % on {len(h.costs)} held-out wind draws")
    lr = comparison.learning
    if lr is not None:
        print(f"\nlearning: {lr.trials_used} real trials, {lr.iterations} iterations, stopped: {lr.stop_reason}")
    print(f"report: {written['report.md']}  ({len(list((out / 'figures').glob('*.png')))} figures in {out}/figures)")


def _evaluate(args) -> int:
    _check_file(args.file, "FILE")
    _check_file(args.scenario, "--scenario", (".toml", ".json"))
    _x64()
    from .craft import io as craft_io
    from .pilots import evaluate_file

    craft_io.sniff(args.file)
    print(json.dumps(evaluate_file(args.file, _scenario(args.scenario)), indent=2, default=float))
    return 0


def _scenario_command(args) -> int:
    _check_file(args.scenario, "--scenario", (".toml", ".json"))
    if args.dump not in (None, "-") and Path(args.dump).is_dir():
        raise UsageError(f"--dump {args.dump}: is a folder; give the file to write, e.g. "
                         f"--dump {Path(args.dump) / 'scenario.toml'}.")
    if args.dump not in (None, "-") and Path(args.dump).exists() and not args.force:
        raise UsageError(f"--dump {args.dump}: the file exists; pass --force to overwrite it.")
    _x64()
    from . import report

    scenario = _scenario(args.scenario)
    if args.dump is None:
        print(json.dumps(scenario.summary(), indent=2))
        return 0
    source = "The built-in default scenario" if args.scenario is None else f"The scenario of {args.scenario}"
    header = (f"{source}, from jaxrl_approx {_version()}, every key written out.\n"
              "Edit it, then: jaxrl-approx run --scenario THIS_FILE. Keys left out take the built-in defaults.")
    config = scenario.to_config()
    if args.scenario is None:  # the default's name stays a comment: an edited copy is named after its file
        config["name"] = None
    text = report.scenario_toml(config, header,
                                defaults={"horizon": scenario.horizon, "start": list(map(float, scenario.x0))})
    if args.dump == "-":
        sys.stdout.write(text)
    else:
        from .core._files import atomic_write_text

        try:
            atomic_write_text(Path(args.dump), text)
        except OSError as e:  # it named the temporary file beside it (or a folder above it) alone
            above = e.filename is not None and Path(str(e.filename)) in Path(args.dump).parents
            raise UsageError(f"--dump {args.dump}: cannot write it: {e.strerror or e}"
                             f"{f' ({e.filename})' if above else ''}.") from None
        print(f"wrote {args.dump}", file=sys.stderr)
    return 0


def _fly(args) -> int:
    _check_file(args.scenario, "--scenario", (".toml", ".json"))
    _x64()
    from .pilots import KeyboardPilot, evaluate_file
    from .report.plotting import FlightWindow

    try:  # the screen is checked before the scenario is built (seconds): no display is said at once
        window = FlightWindow.open(lambda: KeyboardPilot(_scenario(args.scenario)))
    except RuntimeError as e:
        raise UsageError(f"fly: {e}") from None
    seat = window.seat
    print("fly: up/down thrust, left/right tilt, w/s trim, q stop; the clock starts at the first key. The control "
          "file is written when the window is closed.", file=sys.stderr)
    window.show(speed=args.speed)
    return _flown(seat, args.out, evaluate_file)


def _flown(seat, out, evaluate_file) -> int:
    """After the window: write the control file and say how the flight scores."""
    if seat.step == 0:
        print("fly: nothing was flown; no file written.", file=sys.stderr)
        return 0
    path = seat.write(out)
    result = evaluate_file(path, seat.scenario)
    m = result["metrics"]
    print(f"fly: {seat.status} after {seat.step * seat.scenario.dt_s:.1f} s; wrote {path}\n"
          f"real cost {result['real_cost']:.6g}; landing error {m['landing_error_m']:.3g} m; "
          f"collision {'yes' if m['collision'] else 'no'}\n"
          f"compare it: jaxrl-approx run --demonstration {path}")
    return 0


_COMMANDS = {"run": _run, "evaluate": _evaluate, "scenario": _scenario_command, "fly": _fly}


def _in_cli_terms(message: str) -> str:
    for python, cli in _CLI_TERMS.items():
        message = message.replace(python, cli)
    return message


def _os_error_text(e: Exception, args) -> str:
    """An error's message; a failed write (a full disk) also names the file and, in ``run``, how to go on."""
    if not isinstance(e, OSError):
        return str(e)
    text = f"{e.strerror} ({e.filename})" if e.strerror and e.filename else str(e)
    if args.command == "run":
        text += (f"; every trial recorded so far is in {args.out}/trials: fix the cause, then continue with "
                 "--resume")
    return text


def _interrupted(args, argv, signal_name: str) -> str:
    """What an interrupted command says: the signal, and for ``run`` where its trials are and how to go on."""
    if args.command != "run":
        return f"jaxrl-approx: interrupted ({signal_name})"
    import shlex

    words = list(sys.argv[1:] if argv is None else argv)
    again = shlex.join(["jaxrl-approx", *words, *([] if "--resume" in words else ["--resume"])])
    return (f"jaxrl-approx: interrupted ({signal_name}); every finished trial is in {args.out}/trials. "
            f"Continue the run with --resume:\n  {again}")


def main(argv=None) -> int:
    """Run the command; SIGINT and SIGTERM stop it at once (exit status 130 and 143) and say how to resume."""
    args = _parser().parse_args(argv)
    from .core._signals import hold_signals, pending_interrupt, stop_on_signals
    from .craft import ScenarioError
    from .craft.io import DataFileError
    from .systems import RunDirectoryError

    with stop_on_signals(), contextlib.ExitStack() as held:
        held.callback(lambda: getattr(args, "lock", None) and args.lock.release())  # the --out folder's lock
        try:
            code = _COMMANDS[args.command](args)
            if pending_interrupt() is None:
                return code
            raise pending_interrupt()  # a signal whose KeyboardInterrupt was swallowed: never exit 0 after it
        except (UsageError, ScenarioError, DataFileError, RunDirectoryError, ValueError, OSError) as e:
            if pending_interrupt() is None:
                print(f"jaxrl-approx: error: {_in_cli_terms(_os_error_text(e, args))}", file=sys.stderr)
                return EXIT_USAGE
            interrupt = pending_interrupt()
        except KeyboardInterrupt as e:
            interrupt = pending_interrupt() or e
        hold_signals()
        name = getattr(interrupt, "signal_name", "SIGINT")
        print(f"\n{_interrupted(args, argv, name)}", file=sys.stderr)
        return getattr(interrupt, "exit_status", EXIT_INTERRUPTED)


if __name__ == "__main__":
    sys.exit(main())
