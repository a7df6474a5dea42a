r"""Batched DDP with lane refill: many problems that share a model and costs.

``jax.vmap(solve)`` runs every lane until the slowest has converged, so one
hard start sets the cost of the whole batch. [`solve_batch`][jaxrl_approx.ddp.solve_batch] keeps
``lanes`` problems in flight instead: it runs the vmapped iteration of
[`solve`][jaxrl_approx.ddp.solve] (the same ``_solve.step``) for at most
``chunk`` iterations, takes out the lanes that have finished (converged or
failed), puts waiting problems in their place, and repeats. Each problem
follows exactly the iterations it would follow alone: only the schedule
changes. The host synchronises once per chunk.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from ..core import check_int
from ..core._checks import check_controls, compute_dtype, float_dtype
from ..core._rollout import Policy
from . import _kernel
from ._jit import filter_jit
from ._options import AbstractDDPSolver, as_solver
from ._problem import Problem, prepare
from ._solution import Solution
from ._solve import State, cut_history, final, init_state, step


@filter_jit
def _start(problem: Problem, x0s, us) -> State:
    def one(x0, u):
        n = x0.shape[0]
        init = Policy(us=u, xs=jnp.zeros((u.shape[0] + 1, n), u.dtype), K=jnp.zeros(u.shape + (n,), u.dtype))
        return init_state(problem, x0, init, jnp.zeros_like(u))

    with _kernel.allowing(False):  # batched scan bodies are beyond the single-kernel emitter
        return jax.vmap(one)(x0s, us)


@filter_jit
def _run(problem: Problem, state: State, chunk) -> State:
    def one(c):
        def cond(s):
            return ~s[0].done & (s[1] < chunk)

        def body(s):
            return step(problem, s[0]), s[1] + 1

        return jax.lax.while_loop(cond, body, (c, jnp.zeros((), chunk.dtype)))[0]

    with _kernel.allowing(False):
        return jax.vmap(one)(state)


@filter_jit
def _refill(state: State, fresh: State, mask) -> State:
    def pick(old, new):
        m = mask.reshape(mask.shape + (1,) * (old.ndim - 1))
        return jnp.where(m, new, old)

    return jax.tree_util.tree_map(pick, state, fresh)


def _batch_inputs(x0s, us0) -> tuple[Array, Array]:
    """Checked ``(B, n)`` starts and ``(B, H, m)`` initial controls, in one float dtype."""
    x0s = jnp.asarray(x0s)
    if x0s.ndim != 2 or x0s.shape[0] == 0 or x0s.shape[1] == 0:
        raise ValueError(f"x0s must have shape (B, n) with B, n >= 1, got {x0s.shape}; stack one start per row.")
    batch = x0s.shape[0]
    us0 = jnp.asarray(us0)
    if us0.ndim == 2:
        check_controls(us0)
        us0 = jnp.broadcast_to(us0, (batch,) + us0.shape)
    elif us0.ndim != 3 or us0.shape[0] != batch:
        raise ValueError(f"us0 must have shape (H, m) or (B, H, m) = ({batch}, H, m), got {us0.shape}.")
    else:
        check_controls(us0[0])
    dtype = float_dtype(x0s, us0)
    return x0s.astype(dtype), us0.astype(dtype)


def _refilled(problem: Problem, x0s: Array, us0: Array, lanes: int, chunk: int) -> Solution:
    """Run ``lanes`` problems at a time, ``chunk`` iterations between refills; the solutions in order."""
    batch = x0s.shape[0]
    chunk_arr = jnp.asarray(chunk)
    slot = np.arange(lanes)  # problem in each lane, -1 when idle
    upcoming = lanes
    state = _start(problem, x0s[:lanes], us0[:lanes])
    finished: list = [None] * batch
    while np.any(slot >= 0):
        state = _run(problem, state, chunk_arr)
        done = np.asarray(state.done) & (slot >= 0)
        if not done.any():
            continue
        host = jax.device_get(state)
        for lane in np.flatnonzero(done):
            finished[slot[lane]] = jax.tree_util.tree_map(lambda a, i=lane: a[i], host)
            slot[lane] = upcoming if upcoming < batch else -1
            upcoming += 1
        refill = done & (slot >= 0)
        if refill.any():
            pick = np.where(refill, slot, 0)
            fresh = _start(problem, x0s[pick], us0[pick])
            state = _refill(state, fresh, jnp.asarray(refill))
    stacked = jax.tree_util.tree_map(lambda *a: jnp.asarray(np.stack(a)), *finished)
    return final(stacked)


def solve_batch(
    dynamics: Callable,
    running_cost: Callable,
    terminal_cost: Callable,
    x0s: ArrayLike,
    us0: ArrayLike,
    solver: AbstractDDPSolver | None = None,
    *,
    lanes: int | None = None,
    chunk: int = 10,
    lower: ArrayLike | None = None,
    upper: ArrayLike | None = None,
    **options,
) -> Solution:
    """Solve ``B`` problems that differ in start state and initial guess, refilling lanes.

    Args:
        dynamics, running_cost, terminal_cost: as for [`solve`][jaxrl_approx.ddp.solve],
            shared by every problem.
        x0s: ``(B, n)`` start states.
        us0: ``(H, m)`` initial controls for every problem, or ``(B, H, m)``.
        solver: [`DDP`][jaxrl_approx.ddp.DDP] (the default) or
            [`ILQR`][jaxrl_approx.ddp.ILQR], as for [`solve`][jaxrl_approx.ddp.solve].
        lanes: problems solved at once (the vmapped width, static); default
            ``min(B, 16)``. ``lanes = B`` with a large ``chunk`` is
            ``jax.vmap(solve)``.
        chunk: iterations between refills (a traced value: changing it does
            not recompile).
        lower, upper: the control box, as for [`solve`][jaxrl_approx.ddp.solve].
        **options: instead of ``solver``, the flat keywords of
            [`options`][jaxrl_approx.ddp.options] (``method``, ``max_iter``,
            ``rtol``, ``gtol``, ``mu0``, ``mu_min``, ``mu_max``,
            ``mu_factor``, ``min_ratio``, ``alphas``, ``alpha_batch``).

    Returns:
        A [`Solution`][jaxrl_approx.ddp.Solution] whose fields have a leading axis of size ``B``, in
        the order of ``x0s``, as from ``jax.vmap(solve, throw=False)``: read
        each problem's status from ``result``. Nothing is raised for a failed
        problem.

    Raises:
        ValueError: for malformed arguments, or both ``solver`` and ``**options``.
        TypeError: for an unknown keyword.

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxrl_approx import ddp
        >>> f = lambda x, u, t: x + 0.1 * u
        >>> l = lambda x, u, t: 0.5 * (x @ x + u @ u)
        >>> sols = ddp.solve_batch(f, l, lambda x: 0.5 * x @ x, jnp.ones((3, 1)), jnp.zeros((10, 1)), lanes=2)
        >>> sols.cost.shape, sols.success.tolist()
        ((3,), [True, True, True])
        >>> sols = ddp.solve_batch(f, l, lambda x: 0.5 * x @ x, jnp.ones((3, 1)), jnp.zeros((10, 1)), ddp.ILQR())
        >>> sols.iterations.tolist()
        [1, 1, 1]
    """
    x0s, us0 = _batch_inputs(x0s, us0)
    batch = x0s.shape[0]
    lanes = check_int(min(batch, 16) if lanes is None else lanes, "lanes", 1)
    chunk = check_int(chunk, "chunk", 1)
    solver = as_solver(solver, options)
    horizon, m = us0.shape[1:]
    dtype = compute_dtype(dynamics, running_cost, terminal_cost, x0s.shape[1], m, x0s.dtype)  # as in solve
    x0s, us0 = x0s.astype(dtype), us0.astype(dtype)
    problem = prepare(dynamics, running_cost, terminal_cost, solver, horizon, m, dtype, lower, upper)
    return cut_history(_refilled(problem, x0s, us0, min(lanes, batch), chunk), solver.max_iter)
