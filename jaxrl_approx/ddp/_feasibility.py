r"""A start that need not roll out: a feasibility-driven first phase (multiple shooting, FDDP).

Single shooting rolls the initial controls out open loop. A guess whose
rollout spins out (noise on an unstable craft) gives a trajectory around which
no backward pass succeeds, and the solve stops at iteration 0. Multiple
shooting keeps a state guess ``x̄`` beside the controls ``ū`` and lets the
trajectory be infeasible, with *gaps* ``f̄[t] = f(x̄[t], ū[t], t) - x̄[t+1]``.
The gaps enter the linear model, ``δx[t+1] = f̄[t] + f_z δz[t]`` (the affine
column of the backward pass's ``F̂``), and a step ``α`` closes a fraction ``α``
of every gap (Mastalli et al. 2020, *Crocoddyl*: FDDP)::

    x̂[0] = x0,   û[t] = clip(ū[t] + α k[t] + K[t] (x̂[t] - x̄[t])),
    x̂[t+1] = f(x̂[t], û[t], t) - (1 - α) f̄[t].

The gaps of the new trajectory are ``(1 - α) f̄``: an accepted full step makes
it feasible, a rollout of the feedback policy around a trajectory that never
spun out. The phase stops there and the ordinary solve continues from it.

- State guess ([`preferred_states`][jaxrl_approx.ddp.preferred_states]): at each step, the state the running
  cost prefers for that step's control (a few Newton steps from ``x0`` on
  ``x ↦ l(x, ū[t], t)``; ``l_f`` at the end); for a tracking cost, the
  reference. Directions the cost does not shape keep ``x0``'s value.
- Backward pass: iLQR's (no dynamics curvature, whose ``V_x`` means little across gaps).
- Line search: every step of the solver's ``alphas`` at once; the largest is
  taken that gains more than ``min_ratio`` of a predicted gain, or, where closing
  the gaps is predicted to cost something, costs at most twice the prediction
  (Crocoddyl's rule; the acceptance and ``μ`` update are the solve's,
  ``_acceptance``). The prediction is the linear model's,
  ``α d₁ + ½ α² d₂``, from one linear rollout of ``δz`` with the gaps.
- ``μ`` follows the solver's [`Regularisation`][jaxrl_approx.ddp.Regularisation]; the
  phase ends after ``max_iter`` iterations or when ``μ`` passes ``μ_max``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from ..core._lockstep import batchable
from ..core._objective import trajectory_cost
from ..core._rollout import Policy
from ._acceptance import judge_steps, update_mu
from ._backward import Direction, backward_pass
from ._derivatives import Derivatives, linearise
from ._jit import filter_jit
from ._options import AbstractDDPSolver, as_solver
from ._problem import as_initial_guess, prepare
from .linalg import eigh, mv, vv

#: Iterations of the feasibility phase before it gives up (a start it cannot make feasible).
PHASE_MAX_ITER = 100
_NEWTON_STEPS = 8


class FeasibleStart(eqx.Module):
    """What the feasibility phase ends with.

    Attributes:
        policy: the trajectory as a warm start for [`solve`][jaxrl_approx.ddp.solve]
            (``xs``, ``us`` and the last gains ``K``).
        feasible: whether the trajectory is a rollout of the dynamics (the phase succeeded).
        iterations: phase iterations taken.
        cost: the objective of the trajectory.
    """

    policy: Policy
    feasible: Array
    iterations: Array
    cost: Array


class _Phase(NamedTuple):
    xs: Array  # (H+1, n), xs[0] = x0
    us: Array  # (H, m)
    gaps: Array  # (H, n): f(xs[t], us[t], t) - xs[t+1]
    cost: Array
    K: Array  # (H, m, n)
    mu: Array
    delta: Array
    it: Array
    feasible: Array
    done: Array


def _clip(u, lo, hi):
    return u if lo is None else jnp.clip(u, lo, hi)


def _newton_min(fun: Callable, x: Array) -> Array:
    """Newton steps on ``fun`` from ``x`` with the curvature ``|w| + λ`` of each eigen-direction (saddle-free,
    ``λ`` = 1e-8 of the curvature's scale); ``x`` itself where the result is not finite.

    Full steps on purpose: a step into a penalty (under the terrain) is climbed out of by the next ones.
    """

    def newton(_, x):
        g, h = jax.grad(fun)(x), jax.hessian(fun)(x)
        w, v = eigh(0.5 * (h + h.T))  # one matrix per LAPACK call (ddp.linalg)
        lam = 1e-8 * (jnp.sum(jnp.abs(w)) + 1)
        return x - v @ ((v.T @ g) / (jnp.abs(w) + lam))

    found = jax.lax.fori_loop(0, _NEWTON_STEPS, newton, x)
    return jnp.where(jnp.all(jnp.isfinite(found)), found, x)


def preferred_states(running_cost: Callable, terminal_cost: Callable, x0: Array, us: Array) -> Array:
    """``(H+1, n)`` state guess: ``x0``, then the state each stage cost prefers (module docstring)."""
    ts = jnp.arange(us.shape[0])
    stages = jax.vmap(lambda u, t: _newton_min(lambda x: running_cost(x, u, t), x0))(us[1:], ts[1:])
    last = _newton_min(terminal_cost, x0)
    return jnp.concatenate([x0[None], stages, last[None]])


def _linear_change(d: Derivatives, direction: Direction, gaps: Array) -> tuple[Array, Array]:
    """``(d₁, d₂)``: the linear model's cost change ``α d₁ + ½ α² d₂`` along the step."""

    def step(carry, inp):
        dx, d1, d2 = carry
        fz, lz, lzz, k, K, gap = inp
        dz = jnp.concatenate([dx, k + mv(K, dx)])
        return (mv(fz, dz) + gap, d1 + vv(lz, dz), d2 + vv(dz, mv(lzz, dz))), None

    zero = jnp.zeros((), gaps.dtype)
    inputs = (d.fz, d.lz, d.lzz, direction.k, direction.K, gaps)
    (dx, d1, d2), _ = jax.lax.scan(step, (jnp.zeros_like(gaps[0]), zero, zero), inputs)
    return d1 + vv(d.vx, dx), d2 + vv(dx, mv(d.vxx, dx))


def _try_steps(problem, x0: Array, c: _Phase, direction: Direction, alphas: Array):
    """The multiple-shooting rollout of every step size at once: ``(xs, us, cost)``, each batched."""
    lo, hi = problem.lower, problem.upper
    ts = jnp.arange(c.us.shape[0])

    def one(alpha):
        def step(x, inp):
            xb, ub, k, K, gap, t = inp
            u = _clip(ub + alpha * k + mv(K, x - xb), None if lo is None else lo[t], None if hi is None else hi[t])
            x_next = problem.dynamics(x, u, t) - (1 - alpha) * gap
            return x_next, (x_next, u)

        _, (xs, us) = jax.lax.scan(step, x0, (c.xs[:-1], c.us, direction.k, direction.K, c.gaps, ts))
        xs = jnp.concatenate([x0[None], xs])
        return xs, us, trajectory_cost(problem.running_cost, problem.terminal_cost, xs, us)

    return jax.vmap(one)(alphas)


def _phase_step(problem, x0: Array, c: _Phase, max_iter) -> _Phase:
    """One FDDP iteration: backward pass with the gaps, line search, regularisation."""
    p, reg = problem.solver, problem.solver.regularisation
    derivs = linearise(problem.dynamics, problem.running_cost, problem.terminal_cost, c.xs, c.us)
    bounded = problem.lower is not None
    du_lo, du_hi = (problem.lower - c.us, problem.upper - c.us) if bounded else (None, None)
    d = backward_pass(problem.dynamics, derivs, c.xs, c.us, c.mu, du_lo, du_hi, jnp.zeros_like(c.us), False,
                      c.gaps)
    d1, d2 = _linear_change(derivs, d, c.gaps)
    alphas = jnp.asarray(p.alphas, c.cost.dtype)
    xs_a, us_a, cost_a = _try_steps(problem, x0, c, d, alphas)
    expected = -(alphas * d1 + 0.5 * alphas**2 * d2)
    acceptable = d.success & judge_steps(c.cost, cost_a, xs_a, expected, p.min_ratio, rise=2).acceptable
    best = jnp.argmax(acceptable)  # the largest acceptable step: alphas come largest first
    found = jnp.any(acceptable)
    alpha = alphas[best]
    mu, delta, exhausted = update_mu(reg, c.mu, c.delta, found, ~found)
    feasible = found & (alpha == 1)
    it = c.it + 1
    return _Phase(
        xs=jnp.where(found, xs_a[best], c.xs),
        us=jnp.where(found, us_a[best], c.us),
        gaps=jnp.where(found, (1 - alpha) * c.gaps, c.gaps),
        cost=jnp.where(found, cost_a[best], c.cost),
        K=jnp.where(d.success, d.K, c.K),
        mu=mu,
        delta=delta,
        it=it,
        feasible=feasible,
        done=feasible | exhausted | (it >= max_iter),
    )


@batchable
@filter_jit
def _phase(problem, x0: Array, xs: Array | None, us: Array, max_iter) -> FeasibleStart:
    us = _clip(us, problem.lower, problem.upper)
    xs = preferred_states(problem.running_cost, problem.terminal_cost, x0, us) if xs is None else xs.at[0].set(x0)
    gaps = jax.vmap(problem.dynamics)(xs[:-1], us, jnp.arange(us.shape[0])) - xs[1:]
    cost = trajectory_cost(problem.running_cost, problem.terminal_cost, xs, us)
    dtype = x0.dtype
    start = _Phase(xs=xs, us=us, gaps=gaps, cost=cost, K=jnp.zeros(us.shape + x0.shape, dtype),
                   mu=problem.solver.regularisation.mu0, delta=jnp.ones((), dtype), it=jnp.array(0),
                   feasible=jnp.all(gaps == 0), done=jnp.all(gaps == 0))
    c = jax.lax.while_loop(lambda c: ~c.done, lambda c: _phase_step(problem, x0, c, max_iter), start)
    return FeasibleStart(policy=Policy(us=c.us, xs=c.xs, K=c.K), feasible=c.feasible, iterations=c.it, cost=c.cost)


def run_phase(problem, x0: Array, us: Array, xs: Array | None = None, max_iter: int = PHASE_MAX_ITER):
    """The phase on a prepared problem (``Problem``)."""
    return _phase(problem, x0, xs, us, jnp.asarray(max_iter))


def feasible_start(
    dynamics: Callable,
    running_cost: Callable,
    terminal_cost: Callable,
    x0: ArrayLike,
    us0: ArrayLike,
    solver: AbstractDDPSolver | None = None,
    *,
    xs: ArrayLike | None = None,
    lower: ArrayLike | None = None,
    upper: ArrayLike | None = None,
    max_iter: int = PHASE_MAX_ITER,
) -> FeasibleStart:
    """A feasible, benign trajectory from controls whose rollout need not be (the module docstring).

    [`solve`][jaxrl_approx.ddp.solve] runs this by itself when a start cannot be
    improved at all; call it to give your own state guess ``xs`` or to look
    at the phase's result.

    Args:
        dynamics, running_cost, terminal_cost, x0: as for [`solve`][jaxrl_approx.ddp.solve].
        us0: controls ``(H, m)`` (clipped to the box).
        solver: its ``alphas``, ``min_ratio`` and regularisation are used (default ``DDP()``).
        xs: state guess ``(H+1, n)`` (default [`preferred_states`][jaxrl_approx.ddp.preferred_states]); ``xs[0]`` is
            replaced by ``x0``.
        lower, upper: control box, ``(m,)`` or ``(H, m)``.
        max_iter: phase iterations at most.

    Returns:
        A [`FeasibleStart`][jaxrl_approx.ddp.FeasibleStart]; pass its ``policy`` to ``solve`` as ``us0``.
    """
    x0, init, _ = as_initial_guess(x0, us0)
    horizon, m = init.us.shape
    problem = prepare(dynamics, running_cost, terminal_cost, as_solver(solver, {}), horizon, m, x0.dtype, lower,
                      upper)
    if xs is not None:
        xs = jnp.asarray(xs, x0.dtype)
        if xs.shape != (horizon + 1, x0.shape[0]):
            raise ValueError(f"xs must have shape (H+1, n) = ({horizon + 1}, {x0.shape[0]}), got {xs.shape}.")
    return run_phase(problem, x0, init.us, xs, max_iter)

