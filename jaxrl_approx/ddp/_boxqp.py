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
3. projected Armijo line search (step sizes ``0.6^j``, all evaluated at
   once) along the Newton step and, as a fallback, along the diagonally
   scaled gradient ``-∇_i / H_ii`` (it moves coordinates that are near, but
   not on, a bound onto it when the box is much narrower than the Newton
   step); sufficient decrease is measured on the projected step, and the
   lowest acceptable trial is taken. Stop when the projected gradient
   ``x - clip(x - ∇)`` or the relative improvement is tiny, or no trial
   decreases the value.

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

from .linalg import cho_solve, cholesky, mv, vv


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
        status: a [`BoxQPStatus`][jaxrl_approx.ddp.BoxQPStatus] item.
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


def _projected_gradient(x, grad, lower, upper):
    return x - jnp.clip(x - grad, lower, upper)


def _clamped(x, grad, lower, upper):
    """On a bound (to round-off) with the gradient pushing outwards."""
    tol = 1e3 * jnp.finfo(x.dtype).eps
    at_lower = (x - lower <= tol * (1 + jnp.abs(lower))) & jnp.isfinite(lower) & (grad > 0)
    at_upper = (upper - x <= tol * (1 + jnp.abs(upper))) & jnp.isfinite(upper) & (grad < 0)
    return at_lower | at_upper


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
        grad_tol: stop when the projected gradient ``x - clip(x - ∇)`` is
            shorter than this.
        rel_improve_tol: stop when an iteration improves the value by less
            than this fraction of it.
        armijo: sufficient-decrease constant of the projected line search.
        step_decrease: ratio between successive trial steps.
        num_steps: static number of trial steps (evaluated together).

    Returns:
        A [`BoxQPResult`][jaxrl_approx.ddp.BoxQPResult].

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxrl_approx.ddp import boxqp
        >>> r = boxqp(jnp.eye(2), jnp.array([-2.0, 2.0]), -jnp.ones(2), jnp.ones(2))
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
        it, x, value, _ = carry
        grad = g + mv(hess, x)
        free = ~_clamped(x, grad, lower, upper)
        factor, ok = cholesky(free_hessian(hess, free))
        pg = _projected_gradient(x, grad, lower, upper)
        # Newton point of the free coordinates with the clamped ones held.
        grad_held = g + mv(hess, jnp.where(free, 0, x))
        newton = jnp.where(free, -cho_solve(factor, jnp.where(free, grad_held, 0)) - x, 0)
        diag = jnp.diagonal(hess)
        gradient_step = -grad / jnp.where(diag > 0, diag, 1)
        searches = jnp.concatenate(
            [steps[:, None] * newton[None, :], steps[:, None] * gradient_step[None, :]]
        )
        trial = jnp.clip(x[None, :] + searches, lower[None, :], upper[None, :])
        trial_value = jax.vmap(_value, in_axes=(0, None, None))(trial, hess, g)
        # Armijo along the projected arc: compare with the first-order change
        # of the step actually taken, not of the unprojected one.
        first_order = jax.vmap(vv, in_axes=(0, None))(trial - x[None, :], grad)
        sufficient = (trial_value < value) & (trial_value - value <= armijo * first_order)
        found = jnp.any(sufficient)
        best = jnp.argmin(jnp.where(sufficient, trial_value, jnp.inf))
        new_x, new_value = trial[best], trial_value[best]
        stop_before = ~ok | (jnp.sqrt(vv(pg, pg)) < grad_tol) | ~found
        small = (value - new_value) <= rel_improve_tol * jnp.abs(value)
        x = jnp.where(stop_before, x, new_x)
        value = jnp.where(stop_before, value, new_value)
        return it + 1, x, value, stop_before | small

    def cond(carry):
        it, _, _, done = carry
        return (~done) & (it < max_iter)

    init = (jnp.array(0), x, _value(x, hess, g), jnp.array(False))
    it, x, _, done = jax.lax.while_loop(cond, body, init)
    free = ~_clamped(x, g + mv(hess, x), lower, upper)
    factor, ok = cholesky(free_hessian(hess, free))
    status = BoxQPStatus.where(done, BoxQPStatus.converged, BoxQPStatus.max_iterations)
    status = BoxQPStatus.where(ok, status, BoxQPStatus.indefinite)
    return BoxQPResult(x=x, free=free, chol=factor, status=status, iterations=it)
