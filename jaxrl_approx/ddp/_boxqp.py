r"""Projected-Newton box QP (Tassa, Mansard & Todorov, ICRA 2014).

Solves, for one time step of the control-limited backward pass,

    minimise  ½ xᵀ H x + gᵀ x   subject to  lower ≤ x ≤ upper,

with ``H = Q_uu`` (regularised), ``g = Q_u`` and the box for ``δu``,
``[lower - u_bar, upper - u_bar]``. Each iteration:

1. gradient ``∇ = g + H x``; a coordinate is *clamped* when it sits on a
   bound (to round-off) and ``∇`` pushes it outwards, otherwise it is
   *free* (``f``);
2. Newton step on the free set with the clamped coordinates held,
   ``x_f ← -H_ff⁻¹ (g + H x_c)_f`` (a Cholesky factor of ``H_ff``);
3. projected Armijo line search along that step (step sizes ``0.6^j``,
   all evaluated at once); stop when nothing is free, the free gradient or
   the relative improvement is tiny, or no descent direction is left.

Free sets are boolean masks, never dynamic shapes: ``H_ff`` is ``H`` with the
clamped rows and columns replaced by the identity, so its Cholesky factor
solves the free subsystem and leaves clamped coordinates at zero. The loop is
a ``lax.while_loop`` with a fixed iteration cap, so the solver jits and vmaps.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from ._linalg import cho_solve, cholesky, mv, vv


class BoxQPStatus(eqx.Enumeration):
    """How a box QP ended. Only ``indefinite`` makes the result unusable."""

    converged = "The box QP converged."
    max_iterations = "The box QP reached its iteration cap; the iterate is feasible but inexact."
    indefinite = "The Hessian restricted to the free coordinates is not positive definite."


class BoxQPResult(eqx.Module):
    """Solution of a box QP.

    Fields:
        x: the minimiser, ``(m,)``, inside the box.
        free: boolean ``(m,)``; false where ``x`` is clamped to a bound with
            the gradient pushing outwards.
        chol: ``(m, m)`` lower Cholesky factor of ``H`` on the free set
            (identity on clamped rows and columns).
        status: a :class:`BoxQPStatus` item.
        iterations: number of projected-Newton iterations taken.
    """

    x: Array
    free: Array
    chol: Array
    status: BoxQPStatus
    iterations: Array


def free_hessian(hess: Array, free: Array) -> Array:
    """``H`` with the rows and columns of non-free coordinates replaced by the identity."""
    both = free[:, None] & free[None, :]
    return jnp.where(both, hess, jnp.eye(hess.shape[-1], dtype=hess.dtype))


def _clamp(x, grad, lower, upper):
    """Clamped set and ``x`` snapped onto the bounds it is clamped to.

    A coordinate within a round-off tolerance of a bound counts as on it
    (Bertsekas' ε-active set): otherwise a box much narrower than the Newton
    step would stall the projected line search.
    """
    eps = 1e3 * jnp.finfo(x.dtype).eps
    at_lower = (x - lower <= eps * (1 + jnp.abs(lower))) & jnp.isfinite(lower) & (grad > 0)
    at_upper = (upper - x <= eps * (1 + jnp.abs(upper))) & jnp.isfinite(upper) & (grad < 0)
    x = jnp.where(at_lower, lower, jnp.where(at_upper, upper, x))
    return at_lower | at_upper, x


def _value(x, hess, g):
    return vv(g, x) + 0.5 * vv(x, mv(hess, x))


def boxqp(
    hess: Array,
    g: Array,
    lower: Array,
    upper: Array,
    x0: Array | None = None,
    *,
    max_iter: int = 20,
    grad_tol: float = 1e-10,
    rel_improve_tol: float = 1e-12,
    armijo: float = 0.1,
    step_decrease: float = 0.6,
    num_steps: int = 24,
) -> BoxQPResult:
    """Minimise ``½ xᵀ H x + gᵀ x`` over ``lower ≤ x ≤ upper``.

    Args:
        hess: ``(m, m)`` symmetric Hessian ``H``.
        g: ``(m,)`` linear term.
        lower: ``(m,)`` lower bounds (``-inf`` for none).
        upper: ``(m,)`` upper bounds (``+inf`` for none), ``lower ≤ upper``.
        x0: ``(m,)`` warm start (clipped into the box); zeros when ``None``.
        max_iter: static iteration cap.
        grad_tol: stop when the free gradient's norm is below this.
        rel_improve_tol: stop when an iteration improves the value by less
            than this fraction of it.
        armijo: sufficient-decrease constant of the projected line search.
        step_decrease: ratio between successive trial steps.
        num_steps: static number of trial steps (evaluated together).

    Returns:
        A :class:`BoxQPResult`.

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxrl_approx.ddp import boxqp
        >>> r = boxqp(jnp.eye(2), jnp.array([-2.0, 1.0]), -jnp.ones(2), jnp.ones(2))
        >>> r.x.tolist(), r.free.tolist()
        ([1.0, -1.0], [False, False])
    """
    dtype = jnp.result_type(hess, g)
    hess = jnp.asarray(hess, dtype)
    g = jnp.asarray(g, dtype)
    lower = jnp.asarray(lower, dtype)
    upper = jnp.asarray(upper, dtype)
    x = jnp.zeros_like(g) if x0 is None else jnp.asarray(x0, dtype)
    x = jnp.clip(x, lower, upper)
    steps = jnp.asarray(step_decrease, dtype) ** jnp.arange(num_steps, dtype=dtype)

    def body(carry):
        it, x, value, _, _ = carry
        grad = g + mv(hess, x)
        clamped, x = _clamp(x, grad, lower, upper)
        value = _value(x, hess, g)
        grad = g + mv(hess, x)
        free = ~clamped
        factor, ok = cholesky(free_hessian(hess, free))
        free_grad_norm = jnp.sqrt(jnp.sum(jnp.where(free, grad, 0) ** 2))
        # Newton point of the free coordinates with the clamped ones held.
        grad_held = g + mv(hess, jnp.where(free, 0, x))
        search = jnp.where(free, -cho_solve(factor, jnp.where(free, grad_held, 0)) - x, 0)
        slope = vv(search, grad)
        trial = jnp.clip(x[None, :] + steps[:, None] * search[None, :], lower[None, :], upper[None, :])
        trial_value = jax.vmap(_value, in_axes=(0, None, None))(trial, hess, g)
        sufficient = (trial_value - value) <= armijo * steps * slope
        found = jnp.any(sufficient)
        first = jnp.argmax(sufficient)
        new_x, new_value = trial[first], trial_value[first]
        stop_before = (
            ~ok | jnp.all(~free) | (free_grad_norm < grad_tol) | (slope >= 0) | ~found
        )
        small = (value - new_value) <= rel_improve_tol * jnp.abs(value)
        x = jnp.where(stop_before, x, new_x)
        value = jnp.where(stop_before, value, new_value)
        return it + 1, x, value, stop_before | small, ~ok

    def cond(carry):
        it, _, _, done, _ = carry
        return (~done) & (it < max_iter)

    init = (jnp.array(0), x, _value(x, hess, g), jnp.array(False), jnp.array(False))
    it, x, _, done, _ = jax.lax.while_loop(cond, body, init)
    clamped, x = _clamp(x, g + mv(hess, x), lower, upper)
    free = ~clamped
    factor, ok = cholesky(free_hessian(hess, free))
    status = BoxQPStatus.where(done, BoxQPStatus.converged, BoxQPStatus.max_iterations)
    status = BoxQPStatus.where(ok, status, BoxQPStatus.indefinite)
    return BoxQPResult(x=x, free=free, chol=factor, status=status, iterations=it)
