r"""DDP / iLQR: the solve loop (backward pass, line search, regularisation).

One iteration around the current ``(x_bar, u_bar)`` (``DESIGN.md`` §1):

1. derivatives along the trajectory (one ``vmap`` over time) and the
   backward pass with regularisation ``μ`` (:mod:`._backward`); a failed pass
   (``Q̃_uu`` not positive definite) raises ``μ`` and repeats;
2. stop if converged: the last accepted step changed ``J`` by less than
   ``rtol·|J|``, or the gradient measure ``mean_t max_i |k| / (|u| + 1)``
   is below ``gtol`` or the expected reduction ``ΔJ(1)`` is below
   ``rtol·|J|`` — one of them with ``μ ≤ 10 μ_min``, or both at any ``μ``;
3. forward pass for every step size ``α`` at once (``jax.vmap``): the policy
   ``u = u_bar + α k + K (x - x_bar)``, clipped to the box, rolled through
   the model by :func:`jaxrl_approx.rollout_policy`;
4. accept the lowest-cost ``α`` among those whose ratio of actual to
   expected reduction ``(J - J(α)) / ΔJ(α)``, with
   ``ΔJ(α) = -(α Σ kᵀQ_u + ½ α² Σ kᵀQ_uu k)``, exceeds ``min_ratio``.

Regularisation schedule (Tassa, Erez & Todorov 2012), factor ``Δ₀``:
increase ``Δ ← max(Δ·Δ₀, Δ₀)``, ``μ ← max(μ·Δ, μ_min)``; decrease
``Δ ← min(Δ/Δ₀, 1/Δ₀)``, ``μ ← μ·Δ`` (``0`` below ``μ_min``). ``μ > μ_max``
ends the solve.

The whole solve is one ``lax.while_loop`` under ``eqx.filter_jit``: callables
are pytree arguments, so the array fields of an equinox Module (parameters,
biases) are traced and changing them does not recompile; ``jax.vmap(solve)``
solves a batch (use ``throw=False``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from .._rollout import Policy, Trajectory, rollout_policy
from ._backward import backward_pass
from ._checks import as_bounds, check_controls, check_method, check_x0, float_dtype
from ._derivatives import linearise
from ._solution import RESULTS, History, Solution

DEFAULT_ALPHAS = tuple(2.0**-i for i in range(10))


def total_cost(running_cost: Callable, terminal_cost: Callable, trajectory: Trajectory) -> Array:
    """``J = Σ_t l(x[t], u[t], t) + l_f(x[H])``."""
    ts = jnp.arange(trajectory.us.shape[0])
    running = jax.vmap(running_cost)(trajectory.xs[:-1], trajectory.us, ts)
    return jnp.sum(running) + terminal_cost(trajectory.xs[-1])


class _Params(NamedTuple):
    rtol: Array
    gtol: Array
    mu_min: Array
    mu_max: Array
    mu_factor: Array
    min_ratio: Array


class _Carry(NamedTuple):
    xs: Array
    us: Array
    cost: Array
    k: Array
    K: Array
    grad_norm: Array
    mu: Array
    delta: Array
    it: Array
    small_change: Array
    done: Array
    result: RESULTS
    history: tuple


def _increase(mu, delta, p: _Params):
    delta = jnp.maximum(delta * p.mu_factor, p.mu_factor)
    return jnp.maximum(mu * delta, p.mu_min), delta


def _decrease(mu, delta, p: _Params):
    delta = jnp.minimum(delta / p.mu_factor, 1 / p.mu_factor)
    mu = mu * delta
    return jnp.where(mu >= p.mu_min, mu, 0), delta


@eqx.filter_jit
def _solve(
    dynamics, running_cost, terminal_cost, x0, init, k0, lower, upper, mu0, p: _Params,
    method, max_iter, alphas,
):  # fmt: skip
    dtype = x0.dtype
    alphas = jnp.asarray(alphas, dtype)
    n_alpha = alphas.shape[0]

    def cost_of(traj):
        return total_cost(running_cost, terminal_cost, traj)

    def roll(policy):
        return rollout_policy(dynamics, x0, policy, lower, upper)

    traj0 = roll(init)
    cost0 = cost_of(traj0)
    finite0 = jnp.isfinite(cost0) & jnp.all(jnp.isfinite(traj0.xs))
    horizon, m = traj0.us.shape
    n = x0.shape[0]
    nan = jnp.full((max_iter,), jnp.nan, dtype)

    def body(c: _Carry) -> _Carry:
        derivs = linearise(dynamics, running_cost, terminal_cost, c.xs, c.us)
        finite = derivs.all_finite()
        du_lower = None if lower is None else lower - c.us
        du_upper = None if upper is None else upper - c.us
        d = backward_pass(dynamics, derivs, c.xs, c.us, c.mu, du_lower, du_upper, c.k, method)
        ok = d.success
        exp1 = d.expected_reduction(1.0)
        small_grad = d.grad_norm < p.gtol
        small_gain = (exp1 >= 0) & (exp1 <= p.rtol * jnp.abs(c.cost))
        # A small step means convergence only when μ is not what made it small,
        # or when it also promises nothing (e.g. every control clamped: k = 0).
        small_mu = c.mu <= 10 * p.mu_min
        converged = ok & (c.small_change | ((small_grad | small_gain) & small_mu) | (small_grad & small_gain))
        cap = c.it >= max_iter
        go = ok & ~converged & ~cap

        def forward(_):
            def one(alpha):
                traj = roll(Policy(us=c.us + alpha * d.k, xs=c.xs, K=d.K))
                return traj.xs, traj.us, cost_of(traj)

            return jax.vmap(one)(alphas)

        def skip(_):
            return (
                jnp.zeros((n_alpha, horizon + 1, n), dtype),
                jnp.zeros((n_alpha, horizon, m), dtype),
                jnp.full((n_alpha,), jnp.inf, dtype),
            )

        xs_a, us_a, cost_a = jax.lax.cond(go, forward, skip, None)
        expected = d.expected_reduction(alphas)
        actual = c.cost - cost_a
        ratio = jnp.where(expected > 0, actual / jnp.where(expected > 0, expected, 1), jnp.sign(actual))
        finite_a = jnp.isfinite(cost_a) & jnp.all(jnp.isfinite(xs_a), axis=(1, 2))
        acceptable = finite_a & (ratio > p.min_ratio)
        best = jnp.argmin(jnp.where(acceptable, cost_a, jnp.inf))
        best_any = jnp.argmin(jnp.where(finite_a, cost_a, jnp.inf))
        accepted = go & jnp.any(acceptable)
        shown = jnp.where(accepted, best, best_any)
        rejected = go & ~accepted

        failed_pass = finite & ~ok
        raise_mu = rejected | failed_pass
        mu_up, delta_up = _increase(c.mu, c.delta, p)
        mu_down, delta_down = _decrease(c.mu, c.delta, p)
        mu = jnp.where(accepted, mu_down, jnp.where(raise_mu, mu_up, c.mu))
        delta = jnp.where(accepted, delta_down, jnp.where(raise_mu, delta_up, c.delta))
        exhausted = raise_mu & ~(mu_up <= p.mu_max)

        result = RESULTS.where(converged, RESULTS.successful, c.result)
        result = RESULTS.where(ok & cap & ~converged, RESULTS.max_iterations, result)
        result = RESULTS.where(failed_pass & exhausted, RESULTS.regularisation_exhausted, result)
        result = RESULTS.where(rejected & exhausted, RESULTS.line_search_failed, result)
        result = RESULTS.where(~finite, RESULTS.nonfinite, result)
        done = ~finite | converged | (ok & cap) | exhausted

        new_cost = jnp.where(accepted, cost_a[best], c.cost)
        small_change = jnp.where(
            accepted, actual[best] <= p.rtol * jnp.abs(c.cost), c.small_change
        )
        record = (
            new_cost,
            d.grad_norm,
            jnp.where(accepted, alphas[best], 0),
            c.mu,
            expected[shown],
            actual[shown],
        )
        history = tuple(
            jnp.where(go, h.at[c.it].set(v.astype(dtype)), h) for h, v in zip(c.history, record)
        )
        return _Carry(
            xs=jnp.where(accepted, xs_a[best], c.xs),
            us=jnp.where(accepted, us_a[best], c.us),
            cost=new_cost,
            k=jnp.where(ok, d.k, c.k),
            K=jnp.where(ok, d.K, c.K),
            grad_norm=jnp.where(ok, d.grad_norm, c.grad_norm),
            mu=mu,
            delta=delta,
            it=c.it + go.astype(c.it.dtype),
            small_change=small_change,
            done=done,
            result=result,
            history=history,
        )

    carry = _Carry(
        xs=traj0.xs,
        us=traj0.us,
        cost=cost0,
        k=k0,
        K=jnp.zeros((horizon, m, n), dtype),
        grad_norm=jnp.array(jnp.nan, dtype),
        mu=mu0,
        delta=jnp.ones((), dtype),
        it=jnp.array(0),
        small_change=jnp.array(False),
        done=~finite0,
        result=RESULTS.where(finite0, RESULTS.successful, RESULTS.nonfinite),
        history=(nan,) * 6,
    )
    c = jax.lax.while_loop(lambda c: ~c.done, body, carry)
    history = History(*c.history, initial_cost=cost0, length=c.it)
    return Solution(
        xs=c.xs,
        us=c.us,
        k=c.k,
        K=c.K,
        cost=c.cost,
        iterations=c.it,
        result=c.result,
        mu=c.mu,
        grad_norm=c.grad_norm,
        history=history,
    )


def solve(
    dynamics: Callable,
    running_cost: Callable,
    terminal_cost: Callable,
    x0: ArrayLike,
    us0: ArrayLike | Solution | Policy | Trajectory,
    *,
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
    throw: bool = True,
) -> Solution:
    """Minimise ``J = Σ_t l(x[t], u[t], t) + l_f(x[H])`` by DDP or iLQR.

    Args:
        dynamics: ``f(x, u, t) -> x_next``; ``t`` is the integer step index.
            A plain function or an equinox Module (its array fields are traced:
            changing their values does not recompile).
        running_cost: ``l(x, u, t) -> scalar``.
        terminal_cost: ``l_f(x) -> scalar``.
        x0: ``(n,)`` initial state.
        us0: the initial guess: controls ``(H, m)`` (clipped to the box), or a
            warm start: a previous :class:`Solution` or a
            :class:`~jaxrl_approx.Policy`, whose closed-loop rollout from ``x0``
            gives the initial trajectory (a ``Solution`` also warm-starts the
            box QP with its ``k``), or a :class:`~jaxrl_approx.Trajectory`
            (its controls).
        method: ``"ddp"`` (full second-order DDP) or ``"ilqr"`` (Gauss–Newton).
        lower, upper: control box, ``(m,)`` or ``(H, m)``; ``None`` / ``±inf``
            for unbounded.
        max_iter: iteration cap (static: the history has this length).
        rtol: relative cost-change tolerance.
        gtol: tolerance on the gradient measure ``mean_t max_i |k|/(|u|+1)``.
        mu0: initial regularisation ``μ``.
        mu_min, mu_max, mu_factor: the regularisation schedule (``μ_min``,
            ``μ_max``, ``Δ₀``).
        min_ratio: accept a step when actual / expected reduction exceeds this.
        alphas: static tuple of trial step sizes, evaluated together.
        throw: raise on any status other than ``RESULTS.successful`` (works
            under ``jit``); with ``False`` read ``Solution.result`` instead
            (per lane under ``vmap``).

    Returns:
        A :class:`Solution`.

    Raises:
        ValueError: for malformed arguments (the message names the fix).
        EquinoxRuntimeError: with ``throw=True``, when the solve fails.

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxrl_approx import ddp
        >>> f = lambda x, u, t: x + 0.1 * u
        >>> l = lambda x, u, t: 0.5 * (x @ x + u @ u)
        >>> sol = ddp.solve(f, l, lambda x: 0.5 * x @ x, jnp.ones(1), jnp.zeros((10, 1)))
        >>> int(sol.iterations), bool(sol.result == ddp.RESULTS.successful)
        (1, True)
    """
    check_method(method)
    if not isinstance(max_iter, (int, np.integer)) or isinstance(max_iter, bool) or max_iter < 1:
        raise ValueError(f"max_iter must be an integer >= 1, got {max_iter!r}.")
    alphas = tuple(float(a) for a in alphas)
    if not alphas or not all(a > 0 for a in alphas):
        raise ValueError(f"alphas must be a non-empty tuple of positive step sizes, got {alphas}.")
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
        init = Policy(
            us=us.astype(dtype),
            xs=jnp.zeros((us.shape[0] + 1, x0.shape[0]), dtype),
            K=jnp.zeros(us.shape + x0.shape, dtype),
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
    x0 = x0.astype(dtype)
    horizon, m = init.us.shape
    k0 = jnp.zeros((horizon, m), dtype) if k0 is None else jnp.asarray(k0, dtype)
    lower, upper = as_bounds(lower, upper, horizon, m, dtype)
    eps = float(jnp.finfo(dtype).eps)
    params = _Params(
        rtol=jnp.asarray(max(rtol, 16 * eps), dtype),
        gtol=jnp.asarray(max(gtol, 16 * eps), dtype),
        mu_min=jnp.asarray(mu_min, dtype),
        mu_max=jnp.asarray(mu_max, dtype),
        mu_factor=jnp.asarray(mu_factor, dtype),
        min_ratio=jnp.asarray(min_ratio, dtype),
    )
    mu0 = jnp.asarray(mu0, dtype)
    sol = _solve(
        dynamics, running_cost, terminal_cost, x0, init, k0, lower, upper, mu0, params,
        method, max_iter, alphas,
    )  # fmt: skip
    if throw:
        sol = sol.result.error_if(sol, sol.result != RESULTS.successful)
    return sol
