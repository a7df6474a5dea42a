r"""The DDP / iLQR backward pass and the improvement direction it yields.

Around a nominal ``(x_bar, u_bar)`` (any trajectory: it need not be a rollout
of ``f``) and with ``V_x, V_xx`` of the next step, for ``t = H-1 .. 0``
(Tassa, Erez & Todorov 2012):

- ``Q_x = l_x + f_xᵀ V_x``, ``Q_u = l_u + f_uᵀ V_x``
- ``Q_xx = l_xx + f_xᵀ V_xx f_x + (V_x·f)_xx``
- ``Q_uu = l_uu + f_uᵀ V_xx f_u + (V_x·f)_uu``
- ``Q_ux = l_ux + f_uᵀ V_xx f_x + (V_x·f)_ux``; iLQR drops the ``(V_x·f)`` terms.
- regularised: ``Q̃_uu = Q_uu + μ f_uᵀ f_u``, ``Q̃_ux = Q_ux + μ f_uᵀ f_x``
  (``μ`` added to ``V_xx``);
- ``k = -Q̃_uu⁻¹ Q_u``, ``K = -Q̃_uu⁻¹ Q̃_ux``; with a control box the
  projected-Newton box QP (``_boxqp``) gives ``k`` on ``[lower - u_bar,
  upper - u_bar]`` and the rows of ``K`` of clamped controls are zero;
- improved value, with the unregularised ``Q``:
  ``V_x = Q_x + Kᵀ Q_uu k + Kᵀ Q_u + Q_uxᵀ k``,
  ``V_xx = Q_xx + Kᵀ Q_uu K + Kᵀ Q_ux + Q_uxᵀ K`` (symmetrised).

The pass fails when ``Q̃_uu`` (on the free controls) is not positive
definite. The expected cost reduction of the step ``α`` is
``ΔJ(α) = -(α Σ kᵀQ_u + ½ α² Σ kᵀQ_uu k)``.

[`improvement`][jaxrl_approx.ddp.improvement] is the public entry point (one backward pass, no line
search); [`jaxrl_approx.ddp.solve`][jaxrl_approx.ddp.solve] and the learning loop both use it, so
there is exactly one backward pass in the package.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from ..core._checks import as_bounds, check_method, check_trajectory
from ..core._lockstep import batchable
from ..core._rollout import Policy, Trajectory
from . import _kernel
from ._boxqp import BoxQPStatus, boxqp
from ._derivatives import Derivatives, dynamics_curvature_z, linearise
from ._jit import filter_jit
from ._options import AbstractDDPSolver
from .linalg import cho_solve, cholesky, mm, mv, vv


class Direction(eqx.Module):
    """An improvement direction: the output of one backward pass.

    Fields:
        k: ``(H, m)`` feed-forward step ``k[t]``.
        K: ``(H, m, n)`` feedback gains ``K[t]``.
        kQu: scalar ``Σ_t k[t]ᵀ Q_u[t]``.
        kQuuk: scalar ``Σ_t k[t]ᵀ Q_uu[t] k[t]`` (unregularised ``Q_uu``).
        Qu_norm: ``(H,)`` Euclidean norm of ``Q_u[t]``.
        free: ``(H, m)`` boolean, false for controls clamped by the box.
        grad_norm: scalar gradient measure ``mean_t max_i |k[t,i]| / (|u_bar[t,i]| + 1)``.
        mu: the regularisation ``μ`` used.
        success: boolean scalar, false when ``Q̃_uu`` was not positive
            definite at some step (raise ``mu`` and try again) or a
            derivative was not finite.

    The new controls for a step ``α`` are
    ``u[t] = u_bar[t] + α k[t] + K[t] (x[t] - x_bar[t])``
    (``Policy(us=u_bar + α k, xs=x_bar, K=K)``).
    """

    k: Array
    K: Array
    kQu: Array
    kQuuk: Array
    Qu_norm: Array
    free: Array
    grad_norm: Array
    mu: Array
    success: Array

    def expected_reduction(self, alpha: ArrayLike) -> Array:
        """Predicted decrease of the cost for step ``α``: ``-(α Σ kᵀQ_u + ½ α² Σ kᵀQ_uu k)``."""
        alpha = jnp.asarray(alpha, self.kQu.dtype)
        return -(alpha * self.kQu + 0.5 * alpha**2 * self.kQuuk)

    def policy(self, trajectory: Trajectory, alpha: ArrayLike = 1.0) -> Policy:
        """The policy ``Policy(us=u_bar + α k, xs=x_bar, K=K)`` around ``trajectory``."""
        alpha = jnp.asarray(alpha, self.k.dtype)
        return Policy(us=trajectory.us + alpha * self.k, xs=trajectory.xs, K=self.K)


def backward_pass(
    dynamics: Callable,
    derivs: Derivatives,
    xs: Array,
    us: Array,
    mu: Array,
    du_lower: Array | None,
    du_upper: Array | None,
    k_warm: Array,
    second_order: bool,
    defects: Array | None = None,
) -> Direction:
    """One regularised backward pass (traced code; no argument checks).

    One step is the formulas of the module docstring in blocks of ``z = (x, u)``: ``Q_z = l_z + f_zᵀ V_x``
    and ``Q_zz = l_zz + f_zᵀ V_xx f_z`` (plus ``(V_x·f)_zz`` for DDP) in two small matrix products, the
    gains from a Cholesky factor of ``Q̃_uu``, and the new ``V_x, V_xx`` from the ``m``-row products
    with ``K``; with ``defects`` (multiple shooting, ``δx[t+1] = f̄[t] + f_z δz``) the gradient is taken
    at the defect, ``Q_z = l_z + f_zᵀ (V_x + V_xx f̄)``. On the planar craft this is under half the
    arithmetic of a homogeneous ``(1+n)``-square recursion (``benchmarks/README.md``, "Per knot").

    On CPU the scan runs as one XLA kernel where ``_kernel`` allows it (each
    fusion of a step is otherwise its own launch); DDP's skips its steps after
    the first failed one, so that a failed pass costs little more than those steps.

    Args:
        dynamics: ``f(x, u, t)``, used only by full DDP for ``(V_x·f)``'s Hessian.
        derivs: [`Derivatives`][jaxrl_approx.ddp.Derivatives] along ``(xs, us)``.
        xs, us: the nominal trajectory, ``(H+1, n)`` and ``(H, m)``.
        mu: regularisation ``μ ≥ 0``.
        du_lower, du_upper: ``(H, m)`` box on ``δu`` or both ``None``.
        k_warm: ``(H, m)`` warm start of the box QP.
        second_order: keep ``(V_x·f)_zz`` (DDP) or drop it (iLQR); static.
    """
    horizon, m = us.shape
    n = xs.shape[-1]
    dtype = us.dtype
    bounded = du_lower is not None
    d = derivs
    ts = jnp.arange(horizon)
    zs = jnp.concatenate([xs[:-1], us], axis=1)
    if not bounded:
        du_lower = du_upper = jnp.zeros((horizon, 0), dtype)
    # μ's term f_uᵀ [f_x f_u] (m, p): in one kernel built inside the step (cheap there); on XLA's usual
    # path for all steps at once before the scan (per step it would be more kernels per step).
    per_step = _kernel.enabled()
    regs = None if per_step else jax.vmap(lambda fz: mm(fz[:, n:].T, fz))(d.fz)

    def step(carry, inp):
        vx, vxx = carry
        fz, lz, lzz, defect, reg_t, z, t, lo, hi, kw = inp
        if per_step:
            reg_t = mm(fz[:, n:].T, fz)
        g = vx if defects is None else vx + mv(vxx, defect)  # δx' = f̄ + f_z δz (multiple shooting)
        qz = lz + mv(fz.T, g)
        qzz = lzz + mm(fz.T, mm(vxx, fz))
        if second_order:
            qzz = qzz + dynamics_curvature_z(dynamics, vx, z, t)
        qzz = 0.5 * (qzz + qzz.T)
        qx, qu = qz[:n], qz[n:]
        qxx, qux, quu = qzz[:n, :n], qzz[n:, :n], qzz[n:, n:]
        quu_reg = quu + mu * reg_t[:, n:]
        rhs = jnp.concatenate([qu[:, None], qux + mu * reg_t[:, :n]], axis=1)  # [Q_u | Q̃_ux], (m, 1+n)
        factor, ok = cholesky(quu_reg)
        gains = -cho_solve(factor, rhs)  # [k | K], (m, 1+n)
        free = jnp.ones((m,), bool)
        if bounded:
            # The unconstrained minimiser solves the box QP when it is inside
            # the box; only otherwise run the projected-Newton iterations.
            def constrained(_):
                qp = boxqp(quu_reg, qu, lo, hi, kw)
                masked = jnp.where(qp.free[:, None], rhs[:, 1:], 0)
                K_qp = jnp.where(qp.free[:, None], -cho_solve(qp.chol, masked), 0)
                gains_qp = jnp.concatenate([qp.x[:, None], K_qp], axis=1)
                return gains_qp, qp.free, qp.status != BoxQPStatus.indefinite

            k = gains[:, 0]
            inside = ok & jnp.all((k >= lo) & (k <= hi))
            gains, free, ok = jax.lax.cond(inside, lambda _: (gains, free, ok), constrained, None)
        k, K = gains[:, 0], gains[:, 1:]
        quu_k = mv(quu, k)
        vx = qx + mv(K.T, quu_k + qu) + mv(qux.T, k)
        vxx = qxx + mm(K.T, mm(quu, K) + qux) + mm(qux.T, K)
        vxx = 0.5 * (vxx + vxx.T)
        ok = ok & jnp.all(jnp.isfinite(gains)) & jnp.all(jnp.isfinite(vx)) & jnp.all(jnp.isfinite(vxx))
        stats = jnp.stack([vv(k, qu), vv(k, quu_k), jnp.sqrt(vv(qu, qu))])
        return (vx, vxx), (gains, stats, free, ok)

    blocks = (d.fz, d.lz, d.lzz, jnp.zeros((horizon, 0), dtype) if defects is None else defects,
              jnp.zeros((horizon, 0), dtype) if per_step else regs)  # fmt: skip
    inputs = (*blocks, zs, ts, du_lower, du_upper, k_warm)
    v0 = (d.vx, d.vxx)
    if second_order:
        # DDP's (V_x·f)_uu makes Q̃_uu indefinite near t = H until μ is large: its failed passes stop at the
        # failed step. Gauss–Newton Q_uu is positive definite when l_uu is: iLQR runs the plain scan.
        gains, stats, free, ok = _kernel.scan_until_failure(step, v0, inputs, lambda y: y[3])
    else:
        _, (gains, stats, free, ok) = _kernel.scan(step, v0, inputs, reverse=True)
    k, K = gains[:, :, 0], gains[:, :, 1:]
    grad_norm = jnp.mean(jnp.max(jnp.abs(k) / (jnp.abs(us) + 1), axis=1))
    return Direction(
        k=k,
        K=K,
        kQu=jnp.sum(stats[:, 0]),
        kQuuk=jnp.sum(stats[:, 1]),
        Qu_norm=stats[:, 2],
        free=free,
        grad_norm=grad_norm,
        mu=mu,
        success=jnp.all(ok) & derivs.all_finite(),
    )


@batchable
@filter_jit
def _improvement(dynamics, running_cost, terminal_cost, xs, us, lower, upper, mu, k_warm, second_order):
    derivs = linearise(dynamics, running_cost, terminal_cost, xs, us)
    du_lower = None if lower is None else lower - us
    du_upper = None if upper is None else upper - us
    return backward_pass(dynamics, derivs, xs, us, mu, du_lower, du_upper, k_warm, second_order)


def improvement(
    dynamics: Callable,
    running_cost: Callable,
    terminal_cost: Callable,
    trajectory: Trajectory | Policy | tuple[ArrayLike, ArrayLike],
    *,
    method: str | None = None,
    solver: AbstractDDPSolver | None = None,
    lower: ArrayLike | None = None,
    upper: ArrayLike | None = None,
    mu: ArrayLike = 0.0,
    k_init: ArrayLike | None = None,
) -> Direction:
    """One backward pass around a given trajectory: the improvement direction.

    This is the backward pass of [`jaxrl_approx.ddp.solve`][jaxrl_approx.ddp.solve], without the
    forward pass or line search. The trajectory need not be a rollout of
    ``dynamics``: the learning loop passes the real trajectory and a
    bias-corrected model that reproduces it.

    Args:
        dynamics: ``f(x, u, t) -> x_next`` (function or equinox Module).
        running_cost: ``l(x, u, t) -> scalar``.
        terminal_cost: ``l_f(x) -> scalar``.
        trajectory: a [`Trajectory`][jaxrl_approx.core.Trajectory], a
            [`Policy`][jaxrl_approx.core.Policy] (its ``xs``, ``us``) or a tuple
            ``(xs (H+1, n), us (H, m))``.
        method: ``"ddp"`` (second-order dynamics terms, the default) or ``"ilqr"``.
        solver: instead of ``method``, a [`DDP`][jaxrl_approx.ddp.DDP] or
            [`ILQR`][jaxrl_approx.ddp.ILQR]; only its method is used (``mu``
            is given here, and there is no line search).
        lower, upper: control box, ``(m,)`` or ``(H, m)``; ``None`` or
            ``±inf`` for unbounded. The step ``k`` keeps ``u_bar + k`` inside.
        mu: regularisation ``μ ≥ 0`` added to ``V_xx`` in ``Q_uu`` and ``Q_ux``.
        k_init: ``(H, m)`` warm start for the box QP (e.g. the previous ``k``).

    Returns:
        A [`Direction`][jaxrl_approx.ddp.Direction]; check ``success`` (false: raise ``mu``).

    Raises:
        ValueError: for malformed arguments, or both ``method`` and ``solver``.

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxrl_approx import Trajectory, ddp
        >>> f = lambda x, u, t: x + 0.1 * u
        >>> l = lambda x, u, t: 0.5 * (x @ x + u @ u)
        >>> traj = Trajectory(xs=jnp.ones((4, 1)), us=jnp.zeros((3, 1)))
        >>> d = ddp.improvement(f, l, lambda x: 0.5 * x @ x, traj, solver=ddp.ILQR())
        >>> bool(d.success), d.k.shape, bool(d.expected_reduction(1.0) > 0)
        (True, (3, 1), True)
    """
    second_order = _second_order(method, solver)
    xs, us = check_trajectory(trajectory)
    horizon, m = us.shape
    lower, upper = as_bounds(lower, upper, horizon, m, us.dtype)
    mu = jnp.asarray(mu, us.dtype)
    k_warm = jnp.zeros_like(us) if k_init is None else jnp.broadcast_to(jnp.asarray(k_init, us.dtype), us.shape)
    return _improvement(dynamics, running_cost, terminal_cost, xs, us, lower, upper, mu, k_warm, second_order)


def _second_order(method: str | None, solver: AbstractDDPSolver | None) -> bool:
    """Whether the backward pass is DDP's, from ``method`` or from ``solver`` (not both)."""
    if solver is None:
        method = "ddp" if method is None else method
        check_method(method)
        return method == "ddp"
    if method is not None:
        raise ValueError(f"give method or solver, not both: got method={method!r} and solver={solver!r}.")
    if not isinstance(solver, AbstractDDPSolver):
        raise TypeError(f"solver must be ddp.DDP(...) or ddp.ILQR(...), got {solver!r}.")
    return solver.second_order
