"""A checked DDP problem and a checked initial guess: what [`solve`][jaxrl_approx.ddp.solve] and the
feasibility phase ([`feasible_start`][jaxrl_approx.ddp.feasible_start]) both start from."""

from __future__ import annotations

import copy
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..core._checks import as_bounds, check_controls, check_x0, float_dtype
from ..core._rollout import Policy, Trajectory
from ._options import AbstractDDPSolver
from ._solution import Solution


class Problem(eqx.Module):
    """A checked DDP problem: everything but the start state and the initial guess.

    Built by ``prepare``. ``solver`` is the caller's [`DDP`][jaxrl_approx.ddp.DDP] /
    [`ILQR`][jaxrl_approx.ddp.ILQR] with its numbers as 0-d arrays of the problem's dtype
    (``rtol`` and ``gtol`` floored at ``16 eps``): traced, while its static
    fields set the shapes and the loop.
    """

    dynamics: Callable
    running_cost: Callable
    terminal_cost: Callable
    lower: Array | None
    upper: Array | None
    solver: AbstractDDPSolver
    max_iter: Array


def history_rows(max_iter: int) -> int:
    """Rows of a solve's history in its compiled program: ``max_iter`` rounded up to a power of two, at least
    256. The cap itself is traced (``Problem.max_iter``), so solves that differ only in ``max_iter`` (the plan's
    200 iterations and the re-plan's 100) share one compiled program; ``solve`` cuts the history back to
    ``max_iter`` rows."""
    return max(256, 1 << (int(max_iter) - 1).bit_length())


def as_initial_guess(x0, us0) -> tuple[Array, Policy, Array | None]:
    """Checked ``x0`` and the initial policy (and box-QP warm start) for ``us0``."""
    x0 = check_x0(x0)
    k0 = None
    if isinstance(us0, Solution):
        k0 = us0.k
        init = us0.policy
    elif isinstance(us0, Policy):
        init = us0
    elif isinstance(us0, Trajectory):
        init = None
        us0 = us0.us
    else:
        init = None
    if init is None:
        us = check_controls(us0)
        dtype = float_dtype(x0, us)
        init = Policy(  # NumPy zeros: no device operation before the solve's one call
            us=us.astype(dtype),
            xs=np.zeros((us.shape[0] + 1, x0.shape[0]), dtype),
            K=np.zeros(us.shape + x0.shape, dtype),
        )
    else:
        check_controls(init.us, "us0.us")
        if init.xs.shape != (init.us.shape[0] + 1, x0.shape[0]):
            raise ValueError(
                f"us0 is a policy for state size {init.xs.shape[-1]} but x0 has size "
                f"{x0.shape[0]}; warm-start from a solution of the same problem."
            )
        dtype = float_dtype(x0, init.us)
        init = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), init)
    return x0.astype(dtype), init, (None if k0 is None else jnp.asarray(k0, dtype))


def traced_solver(solver: AbstractDDPSolver, dtype) -> AbstractDDPSolver:
    """``solver`` with its numbers as 0-d arrays of ``dtype`` (traced under ``jit``: changing them
    does not recompile), ``rtol`` and ``gtol`` floored at ``16 eps``."""
    floor = 16 * float(jnp.finfo(dtype).eps)
    if any(isinstance(v, jax.core.Tracer) for v in jax.tree_util.tree_leaves(solver)):  # under a caller's jit
        xp = jnp
    else:  # NumPy's 0-d arrays: a solve's fixed host work (jax.numpy dispatches one operation per number)
        xp = np
    solver = jax.tree_util.tree_map(lambda v: xp.asarray(v, dtype), solver)
    floored = (xp.maximum(solver.rtol, xp.asarray(floor, dtype)), xp.maximum(solver.gtol, xp.asarray(floor, dtype)))
    return eqx.tree_at(lambda s: (s.rtol, s.gtol), solver, floored)


def prepare(dynamics, running_cost, terminal_cost, solver: AbstractDDPSolver, horizon: int, m: int, dtype,
            lower, upper) -> Problem:  # fmt: skip
    """The ``Problem`` of a checked solver object, with the control box checked and broadcast; the solver's
    static ``max_iter`` is its ``history_rows``, the cap itself ``Problem.max_iter`` (traced)."""
    lower, upper = as_bounds(lower, upper, horizon, m, dtype)
    rows = copy.copy(solver)  # not dataclasses.replace: its checks would refuse a caller's traced numbers
    object.__setattr__(rows, "max_iter", history_rows(solver.max_iter))
    return Problem(dynamics=dynamics, running_cost=running_cost, terminal_cost=terminal_cost, lower=lower,
                   upper=upper, solver=traced_solver(rows, dtype), max_iter=np.asarray(solver.max_iter))  # fmt: skip
