r"""Derivatives of the model and the cost along a trajectory.

Notation (``DESIGN.md`` §1): ``x[t+1] = f(x[t], u[t], t)``, cost
``J = Σ_t l(x[t], u[t], t) + l_f(x[H])``. Along ``(x_bar, u_bar)``:

- ``f_x (H, n, n)``, ``f_u (H, n, m)`` by ``jax.jacfwd``;
- ``l_x (H, n)``, ``l_u (H, m)``, ``l_xx (H, n, n)``, ``l_uu (H, m, m)``,
  ``l_ux (H, m, n)`` by ``jax.grad`` and ``jax.hessian``;
- ``V_x = ∂l_f/∂x``, ``V_xx = ∂²l_f/∂x²`` at ``x[H]``, the start of the
  backward recursion.

All ``H`` steps are differentiated in one ``jax.vmap`` over time. The
second-order dynamics terms of full DDP, ``(V_x · f)_xx``, ``(V_x · f)_uu``
and ``(V_x · f)_ux``, depend on the next step's value gradient ``V_x`` and are
computed by :func:`dynamics_curvature` inside the backward scan, as the
Hessian of the scalar ``V_x · f(x, u, t)``: the ``n × n × n`` tensor ``f_xx``
is never built.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array


class Derivatives(eqx.Module):
    """First derivatives of ``f``, first and second of ``l`` and ``l_f``.

    Shapes are in the field comments; ``H`` steps, ``n`` states, ``m`` controls.
    """

    fx: Array  # (H, n, n)
    fu: Array  # (H, n, m)
    lx: Array  # (H, n)
    lu: Array  # (H, m)
    lxx: Array  # (H, n, n)
    luu: Array  # (H, m, m)
    lux: Array  # (H, m, n)
    vx: Array  # (n,)   terminal value gradient
    vxx: Array  # (n, n) terminal value Hessian

    def all_finite(self) -> Array:
        """True when every derivative is finite."""
        leaves = jax.tree_util.tree_leaves(self)
        return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in leaves]))


def linearise(
    dynamics: Callable,
    running_cost: Callable,
    terminal_cost: Callable,
    xs: Array,
    us: Array,
) -> Derivatives:
    """Derivatives of model and cost along ``xs (H+1, n)``, ``us (H, m)``."""
    ts = jnp.arange(us.shape[0])
    x, xf = xs[:-1], xs[-1]
    fx, fu = jax.vmap(jax.jacfwd(dynamics, argnums=(0, 1)))(x, us, ts)
    lx, lu = jax.vmap(jax.grad(running_cost, argnums=(0, 1)))(x, us, ts)
    (lxx, _), (lux, luu) = jax.vmap(jax.hessian(running_cost, argnums=(0, 1)))(x, us, ts)
    vx = jax.grad(terminal_cost)(xf)
    vxx = jax.hessian(terminal_cost)(xf)
    return Derivatives(
        fx=fx,
        fu=fu,
        lx=lx,
        lu=lu,
        lxx=_sym(lxx),
        luu=_sym(luu),
        lux=lux,
        vx=vx,
        vxx=_sym(vxx),
    )


def dynamics_curvature(
    dynamics: Callable, vx: Array, x: Array, u: Array, t: Array
) -> tuple[Array, Array, Array]:
    """Hessian of ``V_x · f(x, u, t)``: ``((V_x·f)_xx, (V_x·f)_uu, (V_x·f)_ux)``.

    Args:
        dynamics: ``f(x, u, t) -> x_next``.
        vx: the next step's value gradient ``V_x``, ``(n,)``.
        x, u, t: the point of expansion.

    Returns:
        ``(n, n)``, ``(m, m)`` and ``(m, n)`` arrays.
    """

    def contracted(x_, u_):
        return jnp.sum(vx * dynamics(x_, u_, t))

    (hxx, _), (hux, huu) = jax.hessian(contracted, argnums=(0, 1))(x, u)
    return _sym(hxx), _sym(huu), hux


def _sym(a: Array) -> Array:
    return 0.5 * (a + jnp.swapaxes(a, -1, -2))
