r"""Many independent learning problems at once: [`learn_batch`][jaxrl_approx.learning.learn_batch].

Every problem runs the one driver, [`learn`][jaxrl_approx.learning.learn] (its own
[`TrialRecorder`][jaxrl_approx.systems.TrialRecorder], budget, run directory and resume), as a
worker. How the workers share the machine is the ``mode``:

- ``"lockstep"`` (default): all problems step together; the jitted calls of
  every iteration (model solves, backward passes, screens, parameter fits, the
  rollouts of the real trials on a [`JaxSystem`][jaxrl_approx.systems.JaxSystem], the real
  costs) meet at a rendezvous and run as one ``jax.vmap`` per group of equal
  shapes (``jaxrl_approx.core._lockstep``), sharded over ``devices`` with a
  ``Mesh`` / ``NamedSharding``. Each vmapped call equals the single call up to
  rounding; a learning run compares costs and some of its solves amplify
  rounding (on the craft, the first re-plan from a crashed flight), so a run can
  part from its single run after such a step (``benchmarks/ddp_throughput.py``
  counts how often).
- ``"serial"``: one after another, each exactly a single run.

Several processes or hosts: the learning problems are independent, so no
collective is needed: [`sweep`][jaxrl_approx.pilots.sweep] with ``executor=`` (a process
pool, a Dask client's executor) runs each as a task, with its own run folder
and resume (``docs/many.md``).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import jax
import numpy as np

from ..core import check_int
from ..core._lockstep import run_workers
from ..systems import AbstractRealSystem
from ._learn import learn, solver_from_options
from ._solver import BiasCorrectedDDP

MODES = ("lockstep", "serial")


def resolve_devices(devices) -> list | None:
    """``None`` (the default device), ``"all"`` (every local device), or a sequence of devices."""
    if devices is None:
        return None
    if isinstance(devices, str):
        if devices != "all":
            raise ValueError(f"devices must be None, 'all' or a sequence of jax devices, got {devices!r}.")
        return list(jax.local_devices())
    devices = list(devices)
    if not devices or not all(isinstance(d, jax.Device) for d in devices):
        raise ValueError(f"devices must be None, 'all' or a non-empty sequence of jax devices, got {devices!r}.")
    return devices


def resolve_mode(mode: str, devices: list | None) -> str:
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(repr(m) for m in MODES)}, got {mode!r}.")
    if devices is not None and len(devices) > 1 and mode != "lockstep":
        raise ValueError(f"devices= shards a lockstep batch; with mode={mode!r} pass devices=None, or mode='lockstep'.")
    return mode


def learn_batch(
    problems: Sequence,
    systems: Sequence[AbstractRealSystem],
    *,
    budget: int | Sequence[int] = 30,
    solver: BiasCorrectedDDP | None = None,
    mode: str = "lockstep",
    devices=None,
    run_dirs: Sequence | None = None,
    resume: bool = False,
    event_costs: dict | None = None,
    return_exceptions: bool = False,
    return_stats: bool = False,
    **options,
):
    """[`learn`][jaxrl_approx.learning.learn] on each ``(problems[i], systems[i])``, batched.

    Args:
        problems: [`ControlProblem`][jaxrl_approx.core.ControlProblem] objects, one per learning problem.
        systems: their real systems (a distinct object per problem: each keeps its own episodes).
        budget: real trials per problem, one number or one per problem.
        solver: the [`BiasCorrectedDDP`][jaxrl_approx.learning.BiasCorrectedDDP] shared by all (default
            ``BiasCorrectedDDP()``).
        mode: ``"lockstep"`` or ``"serial"`` (module docstring).
        devices: for ``"lockstep"``, the devices the batch is sharded over: ``None`` (the default
            device) or ``"all"`` (every local device) or a sequence of ``jax.Device``.
        run_dirs: one run directory per problem (or ``None``), with ``resume`` as in ``learn``.
        event_costs: the event penalties of ``learn``, for every problem.
        return_exceptions: put a problem's exception (for example a
            [`LearningError`][jaxrl_approx.learning.LearningError] when its model plan does not converge) in its place
            in the result instead of raising the first one after all have finished.
        return_stats: also return a dict of how the batch ran (``mode``, ``devices``; in lockstep
            ``rounds``, ``batched_calls`` (calls that ran vmapped with others), ``single_calls`` and
            ``sharded_calls`` (batched calls sharded over several devices), ``lane_counts`` (the padded
            group sizes the vmapped programs ran with: one, the batch's bucket)).
        **options: deprecated (a ``DeprecationWarning``), as in ``learn``: the solver's options by their flat
            names (``FLAT_OPTIONS``); pass ``solver=BiasCorrectedDDP.from_options(...)`` or the solver's parts
            instead.

    Returns:
        One [`LearningResult`][jaxrl_approx.learning.LearningResult] per problem, in order (and the stats dict with
        ``return_stats``).

    Examples:
        >>> import jax.numpy as jnp
        >>> import jaxrl_approx as ja
        >>> from jaxrl_approx.learning import learn_batch
        >>> model = lambda x, u, t: x + 0.1 * u
        >>> problem = ja.ControlProblem(model, lambda x, u, t: (x[0] - 1) ** 2 + 0.1 * u @ u,
        ...                             lambda x: 10 * (x[0] - 1) ** 2, jnp.zeros(1), jnp.zeros((20, 1)))
        >>> systems = [ja.JaxSystem(lambda x, u, t, c=c: x + 0.1 * u + c, jnp.zeros(1), 20) for c in (0.02, 0.05)]
        >>> results = learn_batch([problem, problem], systems, budget=8)
        >>> [r.cost < r.pi0_cost for r in results]
        [True, True]
    """
    problems, systems = list(problems), list(systems)
    if len(problems) != len(systems):
        raise ValueError(f"give one real system per problem: {len(problems)} problems, {len(systems)} systems.")
    if len({id(s) for s in systems}) != len(systems):
        raise ValueError("systems must be distinct objects (each records its own episodes); build one per problem.")
    count = len(problems)
    budgets = [budget] * count if np.ndim(budget) == 0 else list(budget)
    if len(budgets) != count:
        raise ValueError(f"budget must be one number or one per problem ({count}), got {len(budgets)}.")
    for b in budgets:
        check_int(b, "budget", what="real trials")
    run_dirs = [None] * count if run_dirs is None else list(run_dirs)
    if len(run_dirs) != count:
        raise ValueError(f"run_dirs must give one folder (or None) per problem ({count}), got {len(run_dirs)}.")
    solver = solver_from_options("learn_batch", solver, options)
    devices = resolve_devices(devices)
    mode = resolve_mode(mode, devices)
    if devices is not None and len(devices) > 1 and all(d.platform == "cpu" for d in devices):
        warnings.warn("learn_batch on several host CPU devices: they share one machine's cores, so the batch is not "
                      "faster than on one device (benchmarks/results/ddp_throughput.md, 'Batched learning'); on a "
                      "CPU, use one device.", UserWarning, stacklevel=2)

    def task(i):
        return lambda: learn(problems[i], systems[i], budget=budgets[i], solver=solver, run_dir=run_dirs[i],
                             resume=resume, progress=False, event_costs=event_costs)

    tasks = [task(i) for i in range(count)]
    if mode == "serial":
        results, errors = [], []
        for t in tasks:
            try:
                results.append(t())
            except Exception as e:  # noqa: BLE001 - raised below, after the others, or returned
                results.append(e)
                errors.append(e)
        if errors and not return_exceptions:
            raise errors[0]
        lock = None
    else:
        results, lock = run_workers(tasks, devices=devices, return_exceptions=return_exceptions)
    if not return_stats:
        return results
    stats = {"mode": mode, "devices": len(devices) if devices else 1}
    if lock is not None:
        stats.update(rounds=lock.rounds, batched_calls=lock.batched_calls, single_calls=lock.single_calls,
                     sharded_calls=lock.sharded_calls, lane_counts=sorted(lock.lane_counts))
    return results, stats
