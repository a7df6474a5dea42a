r"""The learning driver: [`learn`][jaxrl_approx.learning.learn] runs
[`BiasCorrectedDDP`][jaxrl_approx.learning.BiasCorrectedDDP].

``init``, then ``step`` until ``terminate``, then ``postprocess``, with every
real trial in one [`TrialRecorder`][jaxrl_approx.systems.TrialRecorder]. With a run directory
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
from ._results import NORMAL, RESULTS, LearningError, LearningResult, history_row, status
from ._solver import BiasCorrectedDDP, LearnState, _objective


def real_cost_function(running_cost, terminal_cost) -> Callable[[np.ndarray, np.ndarray], float]:
    """``cost(xs, us) -> float``: the objective evaluated on a recorded trial (jitted once)."""
    return lambda xs, us: float(_objective(running_cost, terminal_cost, jnp.asarray(xs), jnp.asarray(us)))


#: The layout of ``state/state.json``'s learning state (3: the state's pytree flattened, the re-plan's fitted
#: leaves one array; 2: those leaves a tuple of floats, which a noisy run could not resume; 1: field by field).
STATE_FORMAT = 3


def _plan_template() -> ddp.Solution:
    z = jnp.zeros(())
    history = ddp.History(z, z, z, z, z, z, initial_cost=z, length=z)
    return ddp.Solution(xs=z, us=z, k=z, K=z, cost=z, iterations=z, result=ddp.RESULTS.successful, mu=z,
                        grad_norm=z, history=history)


def state_template(solver: BiasCorrectedDDP, problem: ControlProblem, rows: int) -> LearnState:
    """A state of the structure ``solver`` makes for ``problem`` with ``rows`` history rows (placeholder values;
    what a saved state is unflattened into)."""
    row = history_row(0, 0.0)
    return LearnState(iteration=0, incumbent=0, result=None, history=(row,) * rows, trials=0, plan=_plan_template(),
                      mu=0.0, search=solver.search.init_state(), stalled=0,
                      hooks=solver.hooks.init_state(solver.model, problem, solver.evaluation))


def setup_fingerprint(problem: ControlProblem, solver: BiasCorrectedDDP, event_costs: dict | None = None) -> str:
    """What a saved state belongs to: the problem's values and callables, the solver's parts and the event
    penalties."""
    if not event_costs:
        return fingerprint(problem, repr(solver))
    return fingerprint(problem, repr(solver), repr(sorted(event_costs.items())))


def _is_leaf(x) -> bool:
    return x is None


def _encode(leaf):
    """A scalar leaf as tagged JSON (``None`` for an array leaf, saved in the npz)."""
    if leaf is None:
        return ["none", None]
    if isinstance(leaf, (bool, np.bool_)):
        return ["bool", bool(leaf)]
    if isinstance(leaf, (int, np.integer)):
        return ["int", int(leaf)]
    if isinstance(leaf, (float, np.floating)):
        return ["float", float(leaf) if np.isfinite(leaf) else repr(float(leaf))]
    if isinstance(leaf, str):
        return ["str", leaf]
    return None


def _decode(tagged):
    kind, value = tagged
    if kind == "none":
        return None
    if kind == "float":
        return float(value)
    return {"bool": bool, "int": int, "str": str}[kind](value)


def save_state(recorder: TrialRecorder, state: LearnState, setup: str = "") -> None:
    """Write ``state`` to the recorder's run directory (nothing without one): its pytree flattened, the scalar
    leaves in ``state.json``, the array leaves in ``state/plan.*.npz``."""
    if recorder.directory is None:
        return
    leaves, treedef = jax.tree_util.tree_flatten(state, is_leaf=_is_leaf)
    encoded = [_encode(leaf) for leaf in leaves]
    recorder.directory.save_arrays("plan", {f"leaf_{i}": np.asarray(leaf) for i, (leaf, e) in
                                            enumerate(zip(leaves, encoded)) if e is None})
    recorder.directory.save_state({"learn_state": {"format": STATE_FORMAT, "rows": len(state.history),
                                                   "trials": state.trials, "treedef": str(treedef),
                                                   "leaves": encoded},
                                   "setup": setup})


def restore_state(recorder: TrialRecorder, setup: str, *, solver: BiasCorrectedDDP,
                  problem: ControlProblem) -> LearnState | None:
    """The state saved in the recorder's run directory, with its finished trials taken as done (or ``None``);
    ``solver`` and ``problem`` give its structure (``state_template``).

    Raises:
        RunDirectoryError: when the state was saved for another ``setup`` (``setup_fingerprint``), or by an
            earlier version in another layout.
    """
    saved = None if recorder.directory is None else recorder.directory.load_state()
    arrays = None if saved is None else recorder.directory.load_arrays("plan")
    if saved is None or arrays is None or "learn_state" not in saved:
        return None
    f = saved["learn_state"]
    if not isinstance(f, dict) or f.get("format") != STATE_FORMAT:
        raise RunDirectoryError(
            f"{recorder.run_dir}/state/state.json holds a learning state of an earlier version of jaxrl_approx "
            f"(format {f.get('format', 1) if isinstance(f, dict) else '?'}, this version reads {STATE_FORMAT}); "
            "finish that run with the version that started it, or start a new run in another folder (or without "
            "resume=True).")
    if saved.get("setup") != setup:
        raise RunDirectoryError(
            f"{recorder.run_dir} holds a run of another problem or other solver settings (its trials were run "
            "with another policy); pick another folder, or resume with the settings of that run.")
    try:
        template = state_template(solver, problem, int(f["rows"]))
        treedef = jax.tree_util.tree_structure(template, is_leaf=_is_leaf)
        if str(treedef) != f["treedef"] or treedef.num_leaves != len(f["leaves"]):
            raise ValueError("its structure is not the one this solver makes")
        leaves = [jnp.asarray(arrays[f"leaf_{i}"]) if e is None else _decode(e) for i, e in enumerate(f["leaves"])]
        state = jax.tree_util.tree_unflatten(treedef, leaves)
        if state.result is not None:
            status(state.result)  # a known status name
    except (KeyError, TypeError, ValueError, AttributeError) as e:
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


def solver_from_options(caller: str, solver, options: dict, stacklevel: int = 4) -> BiasCorrectedDDP:
    """The solver of a ``caller(..., solver=...)`` call, or of its deprecated flat options (``FLAT_OPTIONS``, a
    ``DeprecationWarning`` naming them and their replacement, ``stacklevel`` 4: the caller of ``caller``);
    ``BiasCorrectedDDP()`` when neither is given.

    Raises:
        TypeError: for both at once, or a ``solver`` that is not a ``BiasCorrectedDDP``.
    """
    if solver is not None and options:
        raise TypeError(f"give either solver= or the flat options ({', '.join(sorted(options))}), not both.")
    if solver is not None and not isinstance(solver, BiasCorrectedDDP):
        hint = (f" (a DDP solver is the plan's: BiasCorrectedDDP(plan=Plan(solver={type(solver).__name__}(...))))"
                if isinstance(solver, ddp.AbstractDDPSolver) else "")
        raise TypeError(f"solver must be a jaxrl_approx.learning.BiasCorrectedDDP, got {type(solver).__name__}"
                        f"{hint}.")
    if options:
        deprecated(f"{caller}(..., {', '.join(f'{k}=' for k in sorted(options))}...)",
                   f"solver=BiasCorrectedDDP.from_options({', '.join(f'{k}=...' for k in sorted(options))}), or the "
                   "parts (solver=BiasCorrectedDDP(search=LineSearch(alphas=...), ...))", stacklevel=stacklevel)
    return solver if solver is not None else BiasCorrectedDDP.from_options(**options)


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
    resume=..., progress=...)`` with a [`ControlProblem`][jaxrl_approx.core.ControlProblem]
    (for the craft, [`problem`][jaxrl_approx.craft.Scenario.problem]). The older form
    ``learn(approx_dynamics, real_system, running_cost, terminal_cost, x0, us0,
    lower=..., upper=...)`` still runs, with a ``DeprecationWarning``.

    Args:
        problem: the problem in the approximate model ``f_hat(x, u, t)``.
        real_system: where trials run ([`JaxSystem`][jaxrl_approx.systems.JaxSystem],
            [`BlackBoxSystem`][jaxrl_approx.systems.BlackBoxSystem],
            [`GymnasiumSystem`][jaxrl_approx.systems.GymnasiumSystem]).
        running_cost, terminal_cost, x0, us0: the deprecated form only (put them in the ``ControlProblem``).
        budget: real trials allowed, ``pi_0``'s included; never exceeded.
        solver: a [`BiasCorrectedDDP`][jaxrl_approx.learning.BiasCorrectedDDP] (its parts
            are the options); default ``BiasCorrectedDDP()``.
        lower, upper: the deprecated form only (the problem's ``lower`` and ``upper``).
        run_dir: folder where every trial and the loop state are written as they happen.
        resume: continue the run in ``run_dir`` without repeating its trials or its finished iterations.
        progress: a progress meter, or ``True`` / ``False`` / ``None`` (a bar when interactive,
            else a plain line per trial).
        throw: raise [`LearningError`][jaxrl_approx.learning.LearningError] when the run
            stops on a failure (``line_search_failed``, ``regularisation_exhausted``)
            instead of returning it in ``result``.
        event_costs: ``{event: penalty}`` added to the real cost of every trial that
            ended with that event (for example ``{"crash": 1e4}`` or a negative
            ``{"success": -100.0}``); the system must report those events
            ([`TrialRecorder`][jaxrl_approx.systems.TrialRecorder]).
        **options: deprecated (a ``DeprecationWarning``): the solver's options by their flat names
            (``FLAT_OPTIONS``); pass
            ``solver=BiasCorrectedDDP.from_options(...)`` or the solver's parts instead.

    Returns:
        A [`LearningResult`][jaxrl_approx.learning.LearningResult].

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
    solver = solver_from_options("learn", solver, options)
    recorder = TrialRecorder(real_system, real_cost_function(problem.running_cost, problem.terminal_cost), budget,
                             run_dir=run_dir, resume=resume, name="learn", progress=progress, event_costs=event_costs,
                             x0=problem.x0)
    try:
        setup = setup_fingerprint(problem, solver, recorder.event_costs)
        state = restore_state(recorder, setup, solver=solver, problem=problem) if resume else None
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



