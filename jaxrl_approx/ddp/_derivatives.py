r"""Derivatives of the model and the cost along a trajectory.

Notation (as in [`jaxrl_approx.core`][jaxrl_approx.core]): ``x[t+1] = f(x[t], u[t], t)``, cost
``J = Σ_t l(x[t], u[t], t) + l_f(x[H])``. Along ``(x_bar, u_bar)``, with
``z = (x, u)`` of size ``p = n + m``:

- ``f_z = [f_x f_u]`` ``(H, n, p)`` by ``jax.jacfwd``;
- ``l_z = [l_x; l_u]`` ``(H, p)`` and ``l_zz = [[l_xx, l_uxᵀ], [l_ux, l_uu]]``
  ``(H, p, p)`` from one forward-over-reverse pass (``jax.jacfwd`` of
  ``jax.grad``, the gradient riding along as the primal output);
- ``V_x = ∂l_f/∂x``, ``V_xx = ∂²l_f/∂x²`` at ``x[H]``, the start of the
  backward recursion.

All ``H`` steps are differentiated in one ``jax.vmap`` over time. The
second-order dynamics terms of full DDP, ``(V_x · f)_zz``, depend on the next
step's value gradient ``V_x`` and are computed by [`dynamics_curvature`][jaxrl_approx.ddp.dynamics_curvature]
inside the backward scan, as the Hessian of the scalar ``V_x · f(x, u, t)``:
the ``n × n × p`` tensor ``f_zz`` is never built. That Hessian is forward over
reverse (``jax.hessian``) unless reverse mode cannot pass through ``f``: a
``lax.while_loop`` with a dynamic trip count (MuJoCo MJX's constraint solver
in ``mjx.step``) cannot be transposed, and there it is taken forward over
forward (``hessian``), decided once per trace.

Working in ``z`` keeps the traced graph small (one Jacobian, one Hessian
instead of separate ``x`` and ``u`` blocks), which is most of DDP's compile
time; the blocks ``f_x, f_u, l_x, …`` are views of the joint arrays.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array


class Derivatives(eqx.Module):
    """First derivatives of ``f``, first and second of ``l`` and ``l_f``, in ``z = (x, u)``.

    Fields (``H`` steps, ``n`` states, ``m`` controls, ``p = n + m``):
        fz: ``(H, n, p)`` ``[f_x f_u]``.
        lz: ``(H, p)`` ``[l_x; l_u]``.
        lzz: ``(H, p, p)`` symmetric ``[[l_xx, l_xu], [l_ux, l_uu]]``.
        vx: ``(n,)`` terminal value gradient.
        vxx: ``(n, n)`` terminal value Hessian.

    The blocks ``fx, fu, lx, lu, lxx, luu, lux`` are properties.
    """

    fz: Array
    lz: Array
    lzz: Array
    vx: Array
    vxx: Array

    @property
    def n(self) -> int:
        return self.fz.shape[-2]

    @property
    def fx(self) -> Array:  # (H, n, n)
        return self.fz[..., : self.n]

    @property
    def fu(self) -> Array:  # (H, n, m)
        return self.fz[..., self.n :]

    @property
    def lx(self) -> Array:  # (H, n)
        return self.lz[..., : self.n]

    @property
    def lu(self) -> Array:  # (H, m)
        return self.lz[..., self.n :]

    @property
    def lxx(self) -> Array:  # (H, n, n)
        return self.lzz[..., : self.n, : self.n]

    @property
    def luu(self) -> Array:  # (H, m, m)
        return self.lzz[..., self.n :, self.n :]

    @property
    def lux(self) -> Array:  # (H, m, n)
        return self.lzz[..., self.n :, : self.n]

    def all_finite(self) -> Array:
        """True when every derivative is finite."""
        leaves = jax.tree_util.tree_leaves(self)
        return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in leaves]))


def _split(fun: Callable, n: int, t) -> Callable:
    return lambda z: fun(z[:n], z[n:], t)


def grad_and_hessian(fun: Callable, z: Array) -> tuple[Array, Array]:
    """``(∇fun(z), ∇²fun(z))`` of a scalar function from one forward-over-reverse pass."""

    def grad_twice(z_):
        g = jax.grad(fun)(z_)
        return g, g

    hess, grad = jax.jacfwd(grad_twice, has_aux=True)(z)
    return grad, _sym(hess)


def linearise(
    dynamics: Callable,
    running_cost: Callable,
    terminal_cost: Callable,
    xs: Array,
    us: Array,
) -> Derivatives:
    """Derivatives of model and cost along ``xs (H+1, n)``, ``us (H, m)``."""
    n = xs.shape[-1]
    ts = jnp.arange(us.shape[0])
    zs = jnp.concatenate([xs[:-1], us], axis=-1)

    def stage(z, t):
        fz = jax.jacfwd(_split(dynamics, n, t))(z)
        lz, lzz = grad_and_hessian(_split(running_cost, n, t), z)
        return fz, lz, lzz

    fz, lz, lzz = jax.vmap(stage)(zs, ts)
    vx, vxx = grad_and_hessian(terminal_cost, xs[-1])
    return Derivatives(fz=fz, lz=lz, lzz=lzz, vx=vx, vxx=vxx)


def dynamics_curvature(
    dynamics: Callable, vx: Array, x: Array, u: Array, t: Array
) -> tuple[Array, Array, Array]:
    """Hessian of ``V_x · f(x, u, t)``: ``((V_x·f)_xx, (V_x·f)_uu, (V_x·f)_ux)``.

    Args:
        dynamics: ``f(x, u, t) -> x_next``.
        vx: the next step's value gradient ``V_x``, ``(n,)``.
        x, u, t: the point of expansion.

    Returns:
        ``(n, n)``, ``(m, m)`` and ``(m, n)`` arrays (blocks of
        ``dynamics_curvature_z``).
    """
    n = x.shape[-1]
    hzz = dynamics_curvature_z(dynamics, vx, jnp.concatenate([x, u]), t)
    return hzz[:n, :n], hzz[n:, n:], hzz[n:, :n]


def dynamics_curvature_z(dynamics: Callable, vx: Array, z: Array, t: Array) -> Array:
    """``(p, p)`` Hessian of ``V_x · f`` in ``z = (x, u)`` (symmetric)."""
    n = vx.shape[-1]

    def contracted(z_):
        return jnp.sum(vx * dynamics(z_[:n], z_[n:], t))

    return _sym(hessian(contracted, z))


#: The start of JAX's message when reverse mode meets a ``lax.while_loop`` it cannot transpose.
_NO_REVERSE = "Reverse-mode differentiation does not work"


def hessian(fun: Callable, z: Array) -> Array:
    """``∇²fun(z)`` of a scalar function: ``jax.hessian`` (forward over reverse), or forward over forward
    (``jax.jacfwd(jax.jacfwd(fun))``) when reverse mode cannot pass through ``fun``.

    Reverse mode fails, when the function is traced, through a ``lax.while_loop`` with a dynamic trip count,
    such as the constraint solver inside MuJoCo MJX's ``mjx.step``; the choice is made there, once per trace,
    so a model that reverse mode passes (the craft) keeps the forward-over-reverse program it always had.
    Forward over forward costs ``p`` times more tangents (``p = z.size``; small for DDP's ``z = (x, u)``).
    """
    try:
        return jax.hessian(fun)(z)
    except ValueError as e:
        if _NO_REVERSE not in str(e):
            raise
    return jax.jacfwd(jax.jacfwd(fun))(z)


def _sym(a: Array) -> Array:
    return 0.5 * (a + jnp.swapaxes(a, -1, -2))
