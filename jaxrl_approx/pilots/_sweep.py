r"""A sweep over scenarios: learn each one's real craft from its approximate model; a table of the results.

[`sweep`][jaxrl_approx.pilots.sweep] learns every ``Scenario.problem()`` / ``Scenario.real_system()``
pair with [`learn`][jaxrl_approx.learning.learn] and returns a table: a plain dict of
equal-length columns (``pandas.DataFrame(table)`` reads it as it is). How the
runs share the machine is the ``mode``:

- ``"serial"``: a loop of single runs in this process.
- ``"executor"``: every scenario is a task of a ``concurrent.futures.Executor``
  (a ``ProcessPoolExecutor`` with spawned workers, a ``dask.distributed.Client``'s
  ``get_executor()``, Ray's tasks through [`RayExecutor`][jaxrl_approx.pilots.RayExecutor], any other): the
  task is [`learn_scenario`][jaxrl_approx.pilots.learn_scenario], a module-level function of plain data
  (the scenario's configuration, its run folder, the solver), so it pickles; each worker takes this
  process's float64 setting and persistent compilation cache, so a program compiled once is loaded by every
  worker.
- ``"lockstep"``: all at once, one ``jax.vmap`` per rendezvous
  ([`learn_batch`][jaxrl_approx.learning.learn_batch]): for an accelerator.
- ``"auto"`` (default): ``"executor"`` when an executor is given, else
  ``"lockstep"`` where JAX's default backend is an accelerator and ``"serial"``
  on a CPU (there lockstep is slower than the loop: ``benchmarks/README.md``,
  "Many learning problems").

With ``out`` every scenario learns in its own run folder ``out/<NNN>-<name>/``
(trials and state as in [`learn`][jaxrl_approx.learning.learn]), and a finished scenario
writes its row there (``row.json``, with a checksum and a fingerprint of its
scenario, budget and solver). A rerun with the same ``out`` skips the scenarios
with a row, and resumes the others from their recorded trials (none is flown
again); a scenario that failed (an exception, a killed worker) is a row with its
``error`` and is tried again on the next run.
"""

from __future__ import annotations

import concurrent.futures
import json
import re
from collections.abc import Sequence
from pathlib import Path

import jax

from ..core._files import atomic_write_json, fingerprint, json_checksum, json_value
from ..craft import Scenario, evaluate
from ..learning import LearningError, learn, learn_batch
from ..learning._batch import resolve_devices
from ..learning._learn import solver_from_options
from ..learning._solver import BiasCorrectedDDP
from ..systems import progress_meter
from ..systems._progress import TextProgressMeter, TqdmProgressMeter

#: The columns of [`sweep`][jaxrl_approx.pilots.sweep]'s table, in order.
SWEEP_COLUMNS = ("name", "learned_cost", "pi0_cost", "improvement", "trials", "stop_reason", "collision",
                 "landing_error_m", "error", "run_dir", "result")
#: How [`sweep`][jaxrl_approx.pilots.sweep] runs its scenarios (module docstring).
SWEEP_MODES = ("auto", "serial", "executor", "lockstep")
ROW_FILE = "row.json"
_ROW_COLUMNS = tuple(c for c in SWEEP_COLUMNS if c not in ("run_dir", "result"))


def default_sweep_mode(executor=None) -> str:
    """The mode ``"auto"`` picks: ``"executor"`` with an executor, ``"lockstep"`` on an accelerator, else
    ``"serial"``."""
    if executor is not None:
        return "executor"
    return "serial" if jax.default_backend() == "cpu" else "lockstep"


def _jax_settings() -> dict:
    """What a worker process takes from this one: float64, and the persistent compilation cache."""
    return {"jax_enable_x64": bool(jax.config.jax_enable_x64),
            "jax_compilation_cache_dir": jax.config.jax_compilation_cache_dir,
            "jax_persistent_cache_min_compile_time_secs": jax.config.jax_persistent_cache_min_compile_time_secs}


def _apply_jax_settings(settings: dict) -> None:
    for name, value in settings.items():
        if value is not None and getattr(jax.config, name) != value:
            jax.config.update(name, value)


def _row(scenario: Scenario, outcome, run_dir) -> dict:
    """The table row of a finished run (a LearningResult) or of a failed one (its exception)."""
    if isinstance(outcome, BaseException):
        nan = float("nan")
        return dict(name=scenario.name, learned_cost=nan, pi0_cost=nan, improvement=nan, trials=0,
                    stop_reason="plan_failed" if isinstance(outcome, LearningError) else "error", collision=None,
                    landing_error_m=nan, error=str(outcome) if isinstance(outcome, LearningError)
                    else f"{type(outcome).__name__}: {outcome}", run_dir=run_dir, result=None)
    m = evaluate(outcome.trajectory, scenario)
    return dict(name=scenario.name, learned_cost=float(outcome.cost), pi0_cost=float(outcome.pi0_cost),
                improvement=float(outcome.pi0_cost / outcome.cost), trials=int(outcome.trials_used),
                stop_reason=outcome.stop_reason, collision=bool(m["collision"]),
                landing_error_m=float(m["landing_error_m"]), error=None, run_dir=run_dir, result=outcome)


def _setup(config: dict, budget: int, solver: BiasCorrectedDDP) -> str:
    return fingerprint(json.dumps(config, sort_keys=True, default=repr), int(budget), repr(solver))


def _write_row(run_dir, row: dict, setup: str) -> None:
    """A finished scenario's row in its folder, which marks it finished (failed ones write none)."""
    if run_dir is None or row["error"] is not None:
        return
    rec = {"row": {c: json_value(row[c]) for c in _ROW_COLUMNS}, "setup": setup}
    atomic_write_json(Path(run_dir) / ROW_FILE, {**rec, "checksum": json_checksum(rec)})


def _read_row(run_dir: Path, setup: str) -> dict | None:
    """The row a finished scenario left in ``run_dir`` (``None`` if it has none, or a broken or other one)."""
    path = run_dir / ROW_FILE
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
        checksum = rec.pop("checksum")
    except (OSError, ValueError, AttributeError, KeyError):
        return None
    if checksum != json_checksum(rec) or rec.get("setup") != setup or set(rec.get("row", {})) != set(_ROW_COLUMNS):
        return None  # edited, half-written, or another setup: learned again (learn's resume checks the trials)
    row = {c: (float("nan") if v is None and c in ("learned_cost", "pi0_cost", "improvement", "landing_error_m")
               else v) for c, v in rec["row"].items()}
    return {**row, "run_dir": str(run_dir), "result": None}


def learn_scenario(task: dict) -> dict:
    """One scenario of a sweep, learned (resuming its run folder): the task an executor runs.

    Args:
        task: plain data: ``config`` (``Scenario.to_config()``), ``run_dir`` (``str`` or ``None``),
            ``budget``, ``solver`` (a [`BiasCorrectedDDP`][jaxrl_approx.learning.BiasCorrectedDDP]), ``event_costs``,
            ``setup`` (the row's fingerprint) and ``jax`` (settings to apply first in a worker process); in
            this process, ``scenario`` (the object itself, instead of rebuilding it from ``config``).

    Returns:
        The scenario's table row (columns ``SWEEP_COLUMNS``); an exception of the run is its ``error``.
    """
    _apply_jax_settings(task.get("jax") or {})
    scenario = task.get("scenario") or Scenario.from_config(task["config"])
    try:
        outcome = learn(scenario.problem(), scenario.real_system(), budget=task["budget"], solver=task["solver"],
                        run_dir=task["run_dir"], resume=task["run_dir"] is not None, progress=False,
                        event_costs=task.get("event_costs"))
    except Exception as e:  # noqa: BLE001 - a failed scenario is a row; the others go on
        outcome = e
    row = _row(scenario, outcome, task["run_dir"])
    _write_row(task["run_dir"], row, task["setup"])
    return row


def _folder_name(index: int, name: str) -> str:
    return f"{index:03d}-{re.sub(r'[^A-Za-z0-9._-]+', '_', name).strip('_')[:60] or 'scenario'}"


def _check(scenarios, mode, executor) -> list[Scenario]:
    scenarios = list(scenarios)
    if not scenarios:
        raise ValueError("sweep needs at least one scenario.")
    for i, sc in enumerate(scenarios):
        if not isinstance(sc, Scenario):
            raise ValueError(f"scenarios[{i}] must be a jaxrl_approx.Scenario, got {type(sc).__name__}; build "
                             "variants with Scenario.default().variant(true_craft={...}).")
    if mode not in SWEEP_MODES:
        raise ValueError(f"mode must be one of {', '.join(map(repr, SWEEP_MODES))}, got {mode!r}.")
    if executor is not None and not isinstance(executor, concurrent.futures.Executor):
        raise TypeError(f"executor must be a concurrent.futures.Executor (a ProcessPoolExecutor, a Dask client's "
                        f"client.get_executor(), jaxrl_approx.pilots.RayExecutor()), got {type(executor).__name__}.")
    if mode == "executor" and executor is None:
        raise ValueError("mode='executor' needs executor=, e.g. concurrent.futures.ProcessPoolExecutor(2, "
                         "mp_context=multiprocessing.get_context('spawn')).")
    if executor is not None and mode in ("serial", "lockstep"):
        raise ValueError(f"executor= runs the scenarios as tasks; with mode={mode!r} leave it out, or mode='auto'.")
    return scenarios


class _Meter:
    """The progress meter over scenarios: one step per finished (or skipped) scenario."""

    def __init__(self, progress, total: int):
        self.meter = progress_meter(progress)
        builtin = isinstance(self.meter, (TqdmProgressMeter, TextProgressMeter))
        self.handle = (self.meter.start(total, "sweep", unit="scenario") if builtin
                       else self.meter.start(total, "sweep"))
        self.best = float("inf")

    def step(self, row: dict) -> None:
        last = row["learned_cost"]
        self.best = min(self.best, last) if last == last else self.best
        self.meter.update(self.handle, self.best, last)

    def close(self) -> None:
        self.meter.close(self.handle)


def _run_executor(tasks: dict, executor, meter: _Meter, scenarios) -> dict:
    rows = {}
    futures = {executor.submit(learn_scenario, task): i for i, task in tasks.items()}
    for future in concurrent.futures.as_completed(futures):
        i = futures[future]
        try:
            rows[i] = future.result()
        except Exception as e:  # noqa: BLE001 - the executor lost the task (a killed worker): a row
            rows[i] = _row(scenarios[i], e, tasks[i]["run_dir"])
        meter.step(rows[i])
    return rows


def _run_lockstep(tasks: dict, meter: _Meter, scenarios, devices) -> dict:
    order = list(tasks)
    scs = [scenarios[i] for i in order]
    results = learn_batch([sc.problem() for sc in scs], [sc.real_system() for sc in scs],
                          budget=[tasks[i]["budget"] for i in order], solver=tasks[order[0]]["solver"],
                          mode="lockstep", devices=devices, run_dirs=[tasks[i]["run_dir"] for i in order],
                          resume=tasks[order[0]]["run_dir"] is not None, event_costs=tasks[order[0]]["event_costs"],
                          return_exceptions=True)
    rows = {}
    for i, sc, r in zip(order, scs, results):
        rows[i] = _row(sc, r, tasks[i]["run_dir"])
        _write_row(tasks[i]["run_dir"], rows[i], tasks[i]["setup"])
        meter.step(rows[i])
    return rows


def sweep(scenarios: Sequence[Scenario], *, budget: int = 30, solver=None, mode: str = "auto", executor=None,
          out=None, devices=None, progress=None, event_costs: dict | None = None, **options) -> dict[str, list]:
    """Learn every scenario (its true craft from its approximate model); a table of the results.

    Args:
        scenarios: [`Scenario`][jaxrl_approx.craft.Scenario] objects (for example ``base.variant(true_craft=...)``).
        budget: real trials per scenario (``pi_0``'s included).
        solver: the [`BiasCorrectedDDP`][jaxrl_approx.learning.BiasCorrectedDDP] of every run (default: ``learn``'s).
        mode: ``"auto"`` (default), ``"serial"``, ``"executor"`` or ``"lockstep"`` (module docstring).
        executor: a ``concurrent.futures.Executor`` that runs one task per scenario: for processes
            ``ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn"))`` (spawn, not fork, in
            a process that has run JAX), for Dask ``client.get_executor()``, for Ray
            [`RayExecutor`][jaxrl_approx.pilots.RayExecutor].
        out: the sweep's folder: each scenario learns in ``out/<NNN>-<name>/`` and a rerun resumes
            (module docstring); ``None``: nothing written.
        devices: for ``"lockstep"``, the devices the batch is sharded over (``None`` or ``"all"``).
        progress: a progress meter over scenarios, ``True`` / ``False`` / ``None`` (a bar
            when interactive, else a plain line per scenario).
        event_costs: the event penalties of [`learn`][jaxrl_approx.learning.learn], for every scenario.
        **options: deprecated (a ``DeprecationWarning``), as in [`learn`][jaxrl_approx.learning.learn]: the
            solver's options by their flat names; pass ``solver=BiasCorrectedDDP.from_options(...)`` instead.

    Returns:
        ``{column: [value per scenario]}`` with the columns ``SWEEP_COLUMNS``: ``name``;
        ``learned_cost`` and ``pi0_cost`` (real costs; ``nan`` where the run failed); ``improvement``
        (``pi0_cost / learned_cost``); ``trials`` (real trials used); ``stop_reason`` (``"plan_failed"``
        for a model plan that did not converge, ``"error"`` for another exception); ``collision`` and
        ``landing_error_m`` of the learned flight (the thesis's criteria, [`evaluate`][jaxrl_approx.craft.evaluate]);
        ``error`` (``None``, or what went wrong); ``run_dir`` (the scenario's folder, or ``None``);
        ``result`` (the [`LearningResult`][jaxrl_approx.learning.LearningResult]; ``None`` where the run failed, or was
        finished by an earlier run and skipped: ``learn(..., run_dir=row's run_dir, resume=True)`` rebuilds
        it without a trial).

    Raises:
        ValueError: for an empty list, an item that is not a ``Scenario``, or a mode that does not fit.

    Examples:
        >>> import jaxrl_approx as ja
        >>> base = ja.Scenario.default()
        >>> table = ja.sweep([base.variant(true_craft={"mass_kg": m}, name=f"mass {m}") for m in (1.1, 1.2)],
        ...                  budget=4, out="mass_sweep")  # doctest: +SKIP
        >>> list(table)[:3], len(table["name"])  # doctest: +SKIP
        (['name', 'learned_cost', 'pi0_cost'], 2)
    """
    scenarios = _check(scenarios, mode, executor)
    solver = solver_from_options("sweep", solver, options)
    mode = default_sweep_mode(executor) if mode == "auto" else mode
    devices = resolve_devices(devices)
    rows, tasks = {}, {}
    meter = _Meter(progress, len(scenarios))
    try:
        for i, sc in enumerate(scenarios):
            config = sc.to_config()
            setup = _setup(config, budget, solver)
            run_dir = None if out is None else Path(out) / _folder_name(i, sc.name)
            done = None if run_dir is None else _read_row(run_dir, setup)
            if done is not None:
                rows[i] = done
                meter.step(done)
                continue
            tasks[i] = dict(config=config, run_dir=None if run_dir is None else str(run_dir), budget=budget,
                            solver=solver, event_costs=event_costs, setup=setup,
                            jax=_jax_settings() if mode == "executor" else None)
        if tasks and mode == "executor":
            rows.update(_run_executor(tasks, executor, meter, scenarios))
        elif tasks and mode == "lockstep":
            rows.update(_run_lockstep(tasks, meter, scenarios, devices))
        for i, task in tasks.items() if mode == "serial" else ():
            rows[i] = learn_scenario({**task, "scenario": scenarios[i]})
            meter.step(rows[i])
    finally:
        meter.close()
    return {c: [rows[i][c] for i in range(len(scenarios))] for c in SWEEP_COLUMNS}
