"""The oracle of a MuJoCo task and DDP's timing through a model: pieces the benchmarks share.

- [`mjx_oracle`][jaxrl_approx.envs.mjx_oracle]: DDP in the *true* XML's MJX model (the plan a perfect model gives from
  the same start), the reference a learned policy is compared with;
- [`time_solve`][jaxrl_approx.envs.time_solve]: one DDP or iLQR solve timed twice, the first call's compile time apart
  from the solve, and the solve per knot and iteration.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .. import ddp
from ._mjx import MjxModel


def mjx_oracle(true_model: MjxModel, running_cost: Callable, terminal_cost: Callable, x0, us0,
               solver: ddp.AbstractDDPSolver | None = None, lower=None, upper=None) -> ddp.Solution:
    """DDP in the true XML's MJX model from ``x0`` and the initial controls ``us0`` (``(H, nu)``).

    Args:
        true_model: the [`MjxModel`][jaxrl_approx.envs.MjxModel] of the real system's own XML (its true field values).
        running_cost, terminal_cost: the task's costs ``l(x, u, t)``, ``l_f(x)``.
        x0, us0: the start ``(nq + nv,)`` and the initial guess.
        solver: default ``ddp.ILQR(max_iter=300)``: iLQR compiles in a fraction of full DDP's time through
            MJX (whose second derivatives are forward over forward where the model has constraints).
        lower, upper: the control box; default the XML's ``ctrlrange``
            ([`MjxModel.bounds`][jaxrl_approx.envs.MjxModel.bounds]).

    Returns:
        The [`Solution`][jaxrl_approx.ddp.Solution] (``throw=False``: read its ``result``); ``sol.policy``
        flies it on the real system.
    """
    if not isinstance(true_model, MjxModel):
        raise TypeError(f"true_model must be an MjxModel of the real system's XML, got {type(true_model).__name__}.")
    default_lower, default_upper = true_model.bounds()
    lower = default_lower if lower is None else lower
    upper = default_upper if upper is None else upper
    solver = ddp.ILQR(max_iter=300) if solver is None else solver
    return ddp.solve(true_model, running_cost, terminal_cost, jnp.asarray(x0), jnp.asarray(us0), solver,
                     lower=lower, upper=upper, throw=False)


def _timed(fun):
    start = time.perf_counter()
    out = fun()
    jax.block_until_ready(out)
    return out, time.perf_counter() - start


def time_solve(dynamics: Callable, running_cost: Callable, terminal_cost: Callable, x0, us0,
               solver: ddp.AbstractDDPSolver, lower=None, upper=None) -> dict:
    """Time one solve: the first call (compile and solve) and a second (solve only).

    Returns:
        ``{"first_call_s", "solve_s", "compile_s", "iterations", "knots", "us_per_knot_iteration",
        "cost", "result"}``: ``compile_s`` is the first call less the second; ``us_per_knot_iteration`` is the
        second call's time per control step (knot) and iteration, in microseconds. Wall-clock times:
        on a shared machine they include its load.
    """

    def run():
        return ddp.solve(dynamics, running_cost, terminal_cost, jnp.asarray(x0), jnp.asarray(us0), solver,
                         lower=lower, upper=upper, throw=False)

    _, first = _timed(run)
    sol, second = _timed(run)
    iterations = int(np.asarray(sol.iterations))
    knots = int(np.shape(us0)[0])
    return {"first_call_s": first, "solve_s": second, "compile_s": max(first - second, 0.0),
            "iterations": iterations, "knots": knots,
            "us_per_knot_iteration": 1e6 * second / max(knots * max(iterations, 1), 1),
            "cost": float(sol.cost), "result": str(ddp.RESULTS[sol.result])}
