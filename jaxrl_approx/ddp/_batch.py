r"""Batched DDP with lane refill: many problems that share a model and costs.

``jax.vmap(solve)`` runs every lane until the slowest has converged, so one
hard start sets the cost of the whole batch. :func:`solve_batch` keeps
``lanes`` problems in flight instead: it runs the vmapped iteration of
:func:`~jaxrl_approx.ddp.solve` (the same :func:`._solve.step`) for at most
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
from jax.typing import ArrayLike

from ..core._rollout import Policy
from ..core._checks import check_controls, float_dtype
from ._jit import filter_jit
from ._solution import Solution
from ._solve import DEFAULT_ALPHA_BATCH, DEFAULT_ALPHAS, Problem, State, final, init_state, prepare, step


@filter_jit
def _start(problem: Problem, x0s, us, mu0) -> State:
    def one(x0, u):
        n = x0.shape[0]
        init = Policy(us=u, xs=jnp.zeros((u.shape[0] + 1, n), u.dtype), K=jnp.zeros(u.shape + (n,), u.dtype))
        return init_state(problem, x0, init, jnp.zeros_like(u), mu0)

    return jax.vmap(one)(x0s, us)


@filter_jit
def _run(problem: Problem, state: State, chunk) -> State:
    def one(c):
        def cond(s):
            return ~s[0].done & (s[1] < chunk)

        def body(s):
            return step(problem, s[0]), s[1] + 1

        return jax.lax.while_loop(cond, body, (c, jnp.zeros((), chunk.dtype)))[0]

    return jax.vmap(one)(state)


@filter_jit
def _refill(state: State, fresh: State, mask) -> State:
    def pick(old, new):
        m = mask.reshape(mask.shape + (1,) * (old.ndim - 1))
        return jnp.where(m, new, old)

    return jax.tree_util.tree_map(pick, state, fresh)


def solve_batch(
    dynamics: Callable,
    running_cost: Callable,
    terminal_cost: Callable,
    x0s: ArrayLike,
    us0: ArrayLike,
    *,
    lanes: int | None = None,
    chunk: int = 10,
    method: str = "ddp",
    lower: ArrayLike | None = None,
    upper: ArrayLike | None = None,
    max_iter: int = 100,
    rtol: float = 1e-10,
    gtol: float = 1e-7,
    mu0: float = 0.0,
    mu_min: float = 1e-6,
    mu_max: float = 1e10,
    mu_factor: float = 2.0,
    min_ratio: float = 0.0,
    alphas: tuple[float, ...] = DEFAULT_ALPHAS,
    alpha_batch: int | None = DEFAULT_ALPHA_BATCH,
) -> Solution:
    """Solve ``B`` problems that differ in start state and initial guess, refilling lanes.

    Args:
        dynamics, running_cost, terminal_cost: as for :func:`~jaxrl_approx.ddp.solve`,
            shared by every problem.
        x0s: ``(B, n)`` start states.
        us0: ``(H, m)`` initial controls for every problem, or ``(B, H, m)``.
        lanes: problems solved at once (the vmapped width, static); default
            ``min(B, 16)``. ``lanes = B`` with a large ``chunk`` is
            ``jax.vmap(solve)``.
        chunk: iterations between refills (a traced value: changing it does
            not recompile).
        method, lower, upper, max_iter, rtol, gtol, mu0, mu_min, mu_max,
            mu_factor, min_ratio, alphas, alpha_batch: as for
            :func:`~jaxrl_approx.ddp.solve`.

    Returns:
        A :class:`Solution` whose fields have a leading axis of size ``B``, in
        the order of ``x0s``, as from ``jax.vmap(solve, throw=False)``: read
        each problem's status from ``result``. Nothing is raised for a failed
        problem.

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxrl_approx import ddp
        >>> f = lambda x, u, t: x + 0.1 * u
        >>> l = lambda x, u, t: 0.5 * (x @ x + u @ u)
        >>> sols = ddp.solve_batch(f, l, lambda x: 0.5 * x @ x, jnp.ones((3, 1)), jnp.zeros((10, 1)), lanes=2)
        >>> sols.cost.shape, sols.success.tolist()
        ((3,), [True, True, True])
    """
    x0s = jnp.asarray(x0s)
    if x0s.ndim != 2 or x0s.shape[0] == 0 or x0s.shape[1] == 0:
        raise ValueError(f"x0s must have shape (B, n) with B, n >= 1, got {x0s.shape}; stack one start per row.")
    batch, n = x0s.shape
    us0 = jnp.asarray(us0)
    if us0.ndim == 2:
        check_controls(us0)
        us0 = jnp.broadcast_to(us0, (batch,) + us0.shape)
    elif us0.ndim != 3 or us0.shape[0] != batch:
        raise ValueError(f"us0 must have shape (H, m) or (B, H, m) = ({batch}, H, m), got {us0.shape}.")
    else:
        check_controls(us0[0])
    if lanes is None:
        lanes = min(batch, 16)
    if not isinstance(lanes, (int, np.integer)) or isinstance(lanes, bool) or lanes < 1:
        raise ValueError(f"lanes must be an integer >= 1, got {lanes!r}.")
    if not isinstance(chunk, (int, np.integer)) or isinstance(chunk, bool) or chunk < 1:
        raise ValueError(f"chunk must be an integer >= 1, got {chunk!r}.")
    lanes = min(int(lanes), batch)
    dtype = float_dtype(x0s, us0)
    x0s, us0 = x0s.astype(dtype), us0.astype(dtype)
    horizon, m = us0.shape[1:]
    problem = prepare(
        dynamics, running_cost, terminal_cost, horizon, m, dtype, method=method, lower=lower, upper=upper,
        max_iter=max_iter, rtol=rtol, gtol=gtol, mu_min=mu_min, mu_max=mu_max, mu_factor=mu_factor,
        min_ratio=min_ratio, alphas=alphas, alpha_batch=alpha_batch,
    )  # fmt: skip
    mu0 = jnp.asarray(mu0, dtype)
    chunk_arr = jnp.asarray(chunk)

    slot = np.arange(lanes)  # problem in each lane, -1 when idle
    upcoming = lanes
    state = _start(problem, x0s[:lanes], us0[:lanes], mu0)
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
            fresh = _start(problem, x0s[pick], us0[pick], mu0)
            state = _refill(state, fresh, jnp.asarray(refill))
    stacked = jax.tree_util.tree_map(lambda *a: jnp.asarray(np.stack(a)), *finished)
    return final(stacked)
