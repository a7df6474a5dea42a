r"""The learning driver: :func:`learn` runs :class:`~jaxrl_approx.learning.BiasCorrectedDDP`.

``init``, then ``step`` until ``terminate``, then ``postprocess``, with every
real trial in one :class:`~jaxrl_approx.TrialRecorder`. With a run directory
the loop state is saved after every iteration (``state/state.json``, the model
plan in ``state/plan.npz``); ``resume=True`` restores it, takes the trials of
finished iterations as they are, and replays only the trials of the iteration
that was interrupted, so a resumed run makes no solve of a finished iteration.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .. import ddp
from ..core import ControlProblem
from ..core._deprecation import deprecated
from ..core._dtype import warn_if_float32
from ..core._files import fingerprint
from ..systems import AbstractRealSystem, RunDirectoryError, TrialRecorder
from ._results import HISTORY_KEYS, NORMAL, RESULTS, LearningError, LearningResult, status
from ._solver import BiasCorrectedDDP, LearnState, _objective


def real_cost_function(running_cost, terminal_cost) -> Callable[[np.ndarray, np.ndarray], float]:
    """``cost(xs, us) -> float``: the objective evaluated on a recorded trial (jitted once)."""
    return lambda xs, us: float(_objective(running_cost, terminal_cost, jnp.asarray(xs), jnp.asarray(us)))


def _plan_treedef():
    z = jnp.zeros(())
    history = ddp.History(z, z, z, z, z, z, initial_cost=z, length=z)
    template = ddp.Solution(xs=z, us=z, k=z, K=z, cost=z, iterations=z, result=ddp.RESULTS.successful, mu=z,
                            grad_norm=z, history=history)
    return jax.tree_util.tree_structure(template)


def setup_fingerprint(problem: ControlProblem, solver: BiasCorrectedDDP, event_costs: dict | None = None) -> str:
    """What a saved state belongs to: the problem's values and callables, the solver's options and the event
    penalties."""
    if not event_costs:
        return fingerprint(problem, repr(solver))
    return fingerprint(problem, repr(solver), repr(sorted(event_costs.items())))


def save_state(recorder: TrialRecorder, state: LearnState, setup: str = "") -> None:
    """Write ``state`` to the recorder's run directory (nothing without one)."""
    if recorder.directory is None:
        return
    leaves = jax.tree_util.tree_leaves(state.plan)
    recorder.directory.save_arrays("plan", {f"leaf_{i}": np.asarray(a) for i, a in enumerate(leaves)})
    fields = state._asdict()
    fields.pop("plan")
    fields["steps"] = list(fields["steps"])
    fields["fitted_at"] = list(fields["fitted_at"])
    fields["history"] = [{k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in row.items()}
                         for row in fields["history"]]
    recorder.directory.save_state({"learn_state": fields, "setup": setup})


def restore_state(recorder: TrialRecorder, setup: str = "") -> LearnState | None:
    """The state saved in the recorder's run directory, with its finished trials taken as done (or ``None``).

    Raises:
        RunDirectoryError: when the state was saved for another ``setup`` (:func:`setup_fingerprint`).
    """
    saved = None if recorder.directory is None else recorder.directory.load_state()
    arrays = None if saved is None else recorder.directory.load_arrays("plan")
    if saved is None or arrays is None or "learn_state" not in saved:
        return None
    if saved.get("setup") != setup:
        raise RunDirectoryError(
            f"{recorder.run_dir} holds a run of another problem or other solver settings (its trials were run "
            "with another policy); pick another folder, or resume with the settings of that run.")
    try:
        f = saved["learn_state"]
        leaves = [jnp.asarray(arrays[f"leaf_{i}"]) for i in range(len(arrays))]
        plan = jax.tree_util.tree_unflatten(_plan_treedef(), leaves)
        history = tuple({k: (float("nan") if row[k] is None else row[k]) for k in HISTORY_KEYS} for row in f["history"])
        state = LearnState(iteration=int(f["iteration"]), incumbent=int(f["incumbent"]), mu=float(f["mu"]),
                           steps=tuple(float(a) for a in f["steps"]), failures=int(f["failures"]),
                           stalled=int(f["stalled"]), result=f["result"], history=history, trials=int(f["trials"]),
                           plan=plan, fitted_at=tuple(float(v) for v in f["fitted_at"]),
                           replans_failed=int(f["replans_failed"]), probed=bool(f.get("probed", False)))
        if state.result is not None:
            status(state.result)  # a known status name
    except (KeyError, TypeError, ValueError) as e:
        raise RunDirectoryError(f"{recorder.run_dir}/state/state.json does not hold a learning state this version "
                                f"can read ({type(e).__name__}: {e}); pick another folder.") from None
    recorder.restore(state.trials)
    return state


def _as_problem(problem, running_cost, terminal_cost, x0, us0, lower, upper) -> ControlProblem:
    if isinstance(problem, ControlProblem):
        given = [n for n, v in (("running_cost", running_cost), ("terminal_cost", terminal_cost), ("x0", x0),
                                ("us0", us0), ("lower", lower), ("upper", upper)) if v is not None]
        if given:
            raise TypeError(f"learn(problem, real_system, ...) takes them from the problem; do not pass "
                            f"{', '.join(given)} as well.")
        return problem
    if running_cost is None or terminal_cost is None or x0 is None or us0 is None:
        raise TypeError("learn takes a ControlProblem: learn(ControlProblem(approx_dynamics, running_cost, "
                        "terminal_cost, x0, us0, lower, upper), real_system, ...).")
    deprecated("learn(approx_dynamics, real_system, running_cost, terminal_cost, x0, us0, lower=, upper=)",
               "learn(ControlProblem(approx_dynamics, running_cost, terminal_cost, x0, us0, lower, upper), "
               "real_system)", stacklevel=4)
    return ControlProblem(problem, running_cost, terminal_cost, x0, us0, lower, upper)


def learn(
    problem,
    real_system: AbstractRealSystem,
    running_cost=None,
    terminal_cost=None,
    x0=None,
    us0=None,
    *,
    budget: int = 30,
    solver: BiasCorrectedDDP | None = None,
    lower=None,
    upper=None,
    run_dir=None,
    resume: bool = False,
    progress=None,
    throw: bool = False,
    event_costs: dict | None = None,
    **options,
) -> LearningResult:
    """Learn a policy for ``real_system`` from a crude model and few real trials.

    Called as ``learn(problem, real_system, solver=..., budget=..., run_dir=...,
    resume=..., progress=...)`` with a :class:`~jaxrl_approx.ControlProblem`
    (for the craft, :meth:`~jaxrl_approx.Scenario.problem`). The older form
    ``learn(approx_dynamics, real_system, running_cost, terminal_cost, x0, us0,
    lower=..., upper=...)`` still runs, with a ``DeprecationWarning``.

    Args:
        problem: the problem in the approximate model ``f_hat(x, u, t)``.
        real_system: where trials run (:class:`~jaxrl_approx.JaxSystem`,
            :class:`~jaxrl_approx.BlackBoxSystem`, :class:`~jaxrl_approx.GymnasiumSystem`).
        running_cost, terminal_cost, x0, us0: the deprecated form only (put them in the ``ControlProblem``).
        budget: real trials allowed, ``pi_0``'s included; never exceeded.
        solver: a :class:`~jaxrl_approx.learning.BiasCorrectedDDP` (its fields
            are the options); default built from ``options``.
        lower, upper: the deprecated form only (the problem's ``lower`` and ``upper``).
        run_dir: folder where every trial and the loop state are written as they happen.
        resume: continue the run in ``run_dir`` without repeating its trials or its finished iterations.
        progress: a progress meter, or ``True`` / ``False`` / ``None`` (a bar when interactive,
            else a plain line per trial).
        throw: raise :class:`~jaxrl_approx.learning.LearningError` when the run
            stops on a failure (``line_search_failed``, ``regularisation_exhausted``)
            instead of returning it in ``result``.
        event_costs: ``{event: penalty}`` added to the real cost of every trial that
            ended with that event (for example ``{"crash": 1e4}`` or a negative
            ``{"success": -100.0}``); the system must report those events
            (:class:`~jaxrl_approx.systems.TrialRecorder`).
        **options: the solver's options by their flat names, instead of
            ``solver``: ``method`` ("ddp" or "ilqr"), ``alphas``, ``line_search``
            ("auto", "parallel", "sequential"), ``min_improvement``, ``patience``,
            ``accept_only_improvements``, ``screen_in_model``, ``shrink``,
            ``max_failures``, ``mu0``, ``mu_factor``, ``mu_max``, ``min_ratio``,
            ``solve_options`` (see :class:`~jaxrl_approx.learning.BiasCorrectedDDP`).

    Returns:
        A :class:`~jaxrl_approx.LearningResult`.

    Raises:
        LearningError: when the model plan is not finite (before any trial), or with ``throw=True``.

    Examples:
        >>> import jax.numpy as jnp
        >>> import jaxrl_approx as ja
        >>> model = lambda x, u, t: x + 0.1 * u                 # the crude model
        >>> real = ja.JaxSystem(lambda x, u, t: x + 0.1 * u + 0.05, jnp.zeros(1), 20)
        >>> problem = ja.ControlProblem(model, lambda x, u, t: (x[0] - 1) ** 2 + 0.1 * u @ u,
        ...                             lambda x: 10 * (x[0] - 1) ** 2, jnp.zeros(1), jnp.zeros((20, 1)))
        >>> result = ja.learn(problem, real, budget=10, progress=False)
        >>> result.trials_used <= 10, result.cost < result.pi0_cost
        (True, True)
    """
    warn_if_float32("learn")
    problem = _as_problem(problem, running_cost, terminal_cost, x0, us0, lower, upper)
    if solver is not None and options:
        raise TypeError(f"give either solver= or the flat options ({', '.join(sorted(options))}), not both.")
    if solver is not None and not isinstance(solver, BiasCorrectedDDP):
        hint = (f" (a DDP solver is the plan's: BiasCorrectedDDP(plan={type(solver).__name__}(...)))"
                if isinstance(solver, ddp.AbstractDDPSolver) else "")
        raise TypeError(f"solver must be a jaxrl_approx.learning.BiasCorrectedDDP, got {type(solver).__name__}"
                        f"{hint}.")
    solver = solver if solver is not None else BiasCorrectedDDP.from_options(**options)
    recorder = TrialRecorder(real_system, real_cost_function(problem.running_cost, problem.terminal_cost), budget,
                             run_dir=run_dir, resume=resume, name="learn", progress=progress, event_costs=event_costs,
                             x0=problem.x0)
    try:
        setup = setup_fingerprint(problem, solver, recorder.event_costs)
        state = restore_state(recorder, setup) if resume else None
        if state is None:
            state = solver.init(problem, recorder)
            save_state(recorder, state, setup)
        while not solver.terminate(state):
            state = solver.step(problem, recorder, state)
            save_state(recorder, state, setup)
    finally:
        recorder.close()
    result = solver.postprocess(problem, recorder, state)
    if throw and result.stop_reason not in NORMAL:
        raise LearningError(f"learning stopped: {result.stop_reason}: {RESULTS[result.result]}")
    return result



