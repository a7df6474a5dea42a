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
  projected-Newton box QP (:mod:`._boxqp`) gives ``k`` on ``[lower - u_bar,
  upper - u_bar]`` and the rows of ``K`` of clamped controls are zero;
- improved value, with the unregularised ``Q``:
  ``V_x = Q_x + Kᵀ Q_uu k + Kᵀ Q_u + Q_uxᵀ k``,
  ``V_xx = Q_xx + Kᵀ Q_uu K + Kᵀ Q_ux + Q_uxᵀ K`` (symmetrised).

The pass fails when ``Q̃_uu`` (on the free controls) is not positive
definite. The expected cost reduction of the step ``α`` is
``ΔJ(α) = -(α Σ kᵀQ_u + ½ α² Σ kᵀQ_uu k)``.

:func:`improvement` is the public entry point (one backward pass, no line
search); :func:`jaxrl_approx.ddp.solve` and the learning loop both use it, so
there is exactly one backward pass in the package.
"""

from __future__ import annotations

import functools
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

    The recursion runs on homogeneous quadratics: with ``z = (x, u)`` and the
    value ``½ [1 δx]ᵀ V̂ [1 δx]``, ``V̂ = [[·, V_xᵀ], [V_x, V_xx]]``, one step is
    ``Q̂ = L̂ + F̂ᵀ V̂ F̂`` (``F̂ = [[1, 0], [0, f_z]]``, ``L̂ = [[0, l_zᵀ], [l_z, l_zz]]``)
    and, with ``T = [[I], [k K]]`` (``δu = k + K δx``), ``V̂ ← Tᵀ Q̂ T``: the
    formulas of the module docstring in four small matrix products, which
    keeps the scan body (and its compile time) small. ``V̂[0, 0]`` accumulates
    ``Σ (2 kᵀQ_u + kᵀQ_uu k)`` and is not used.

    On CPU the scan runs as one XLA kernel where :mod:`._kernel` allows it (each
    fusion of a step is otherwise its own launch); DDP's runs in chunks
    that stop at the first failed step, so that a failed pass costs one chunk.

    Args:
        dynamics: ``f(x, u, t)``, used only by full DDP for ``(V_x·f)``'s Hessian.
        derivs: :class:`Derivatives` along ``(xs, us)``.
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
    eye = jnp.eye(1 + n, dtype=dtype)
    # In one kernel the homogeneous blocks are built inside the step (cheap there); on XLA's usual
    # path, for all steps at once before the scan (per-step they would be more kernels per step).
    per_step = _kernel.enabled()
    blocks = (d.fz, d.lz, d.lzz, jnp.zeros((horizon, n), dtype) if defects is None else defects)
    if not per_step:
        blocks = jax.vmap(functools.partial(_homogeneous, n))(*blocks)

    def step(v_hat, inp):
        block, z, t, lo, hi, kw = inp
        f_t, l_t, reg_t = _homogeneous(n, *block) if per_step else block
        q_hat = l_t + mm(f_t.T, mm(v_hat, f_t))
        if second_order:
            hzz = dynamics_curvature_z(dynamics, v_hat[1:, 0], z, t)
            q_hat = q_hat + jnp.pad(hzz, ((1, 0), (1, 0)))
        q_hat = 0.5 * (q_hat + q_hat.T)
        rows = q_hat[1 + n :]  # [Q_u | Q_ux | Q_uu], (m, 1+p)
        rows_reg = rows + mu * reg_t
        quu_reg, rhs = rows_reg[:, 1 + n :], rows_reg[:, : 1 + n]  # rhs = [Q_u | Q̃_ux]
        qu, quu = rows[:, 0], rows[:, 1 + n :]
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
        k = gains[:, 0]
        t_mat = jnp.concatenate([eye, gains], axis=0)  # (1+p, 1+n)
        v_hat = mm(t_mat.T, mm(q_hat, t_mat))
        v_hat = 0.5 * (v_hat + v_hat.T)
        ok = ok & jnp.all(jnp.isfinite(gains)) & jnp.all(jnp.isfinite(v_hat))
        stats = jnp.stack([vv(k, qu), vv(k, mv(quu, k)), jnp.sqrt(vv(qu, qu))])
        return v_hat, (gains, stats, free, ok)

    v_hat0 = jnp.pad(d.vxx, ((1, 0), (1, 0)))
    v_hat0 = v_hat0.at[1:, 0].set(d.vx).at[0, 1:].set(d.vx)
    inputs = (blocks, zs, ts, du_lower, du_upper, k_warm)
    if second_order:
        # DDP's (V_x·f)_uu makes Q̃_uu indefinite near t = H until μ is large: its failed passes stop after
        # one chunk. Gauss–Newton Q_uu is positive definite when l_uu is: iLQR runs one unchunked scan
        # (chunks cost it ~20 % on the planar craft, ``benchmarks/ddp_throughput.py``).
        chunk = max(32, -(-horizon // 12))
        gains, stats, free, ok = _kernel.scan_until_failure(step, v_hat0, inputs, lambda y: y[3], chunk=chunk)
    else:
        _, (gains, stats, free, ok) = _kernel.scan(step, v_hat0, inputs, reverse=True)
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


def _homogeneous(n: int, fz: Array, lz: Array, lzz: Array, defect: Array) -> tuple:
    """One step's ``F̂ (1+n, 1+p)``, ``L̂ (1+p, 1+p)`` and ``μ``'s ``f_uᵀ [0 f_x f_u] (m, 1+p)``.

    ``defect`` is the affine column of ``F̂`` (multiple shooting: ``δx[t+1] = f̄[t] + f_z δz``; zeros
    otherwise). Built from concatenations only (no scatter), so that it can run inside one kernel."""
    one = jnp.ones((1, 1), fz.dtype)
    f_hat = jnp.concatenate([jnp.pad(one, ((0, 0), (0, fz.shape[1]))), jnp.concatenate([defect[:, None], fz], 1)])
    l_hat = jnp.concatenate([jnp.pad(lz, (1, 0))[None, :], jnp.concatenate([lz[:, None], lzz], axis=1)], axis=0)
    reg = jnp.pad(mm(fz[:, n:].T, fz), ((0, 0), (1, 0)))
    return f_hat, l_hat, reg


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

    This is the backward pass of :func:`jaxrl_approx.ddp.solve`, without the
    forward pass or line search. The trajectory need not be a rollout of
    ``dynamics``: the learning loop passes the real trajectory and a
    bias-corrected model that reproduces it.

    Args:
        dynamics: ``f(x, u, t) -> x_next`` (function or equinox Module).
        running_cost: ``l(x, u, t) -> scalar``.
        terminal_cost: ``l_f(x) -> scalar``.
        trajectory: a :class:`~jaxrl_approx.Trajectory`, a
            :class:`~jaxrl_approx.Policy` (its ``xs``, ``us``) or a tuple
            ``(xs (H+1, n), us (H, m))``.
        method: ``"ddp"`` (second-order dynamics terms, the default) or ``"ilqr"``.
        solver: instead of ``method``, a :class:`~jaxrl_approx.ddp.DDP` or
            :class:`~jaxrl_approx.ddp.ILQR`; only its method is used (``mu``
            is given here, and there is no line search).
        lower, upper: control box, ``(m,)`` or ``(H, m)``; ``None`` or
            ``±inf`` for unbounded. The step ``k`` keeps ``u_bar + k`` inside.
        mu: regularisation ``μ ≥ 0`` added to ``V_xx`` in ``Q_uu`` and ``Q_ux``.
        k_init: ``(H, m)`` warm start for the box QP (e.g. the previous ``k``).

    Returns:
        A :class:`Direction`; check ``success`` (false: raise ``mu``).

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
