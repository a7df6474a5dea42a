r"""Trajectories, the affine feedback policy, and the one simulation loop.

Notation, used throughout the package: discrete time ``t = 0..H-1``, state ``x`` of size
``n``, control ``u`` of size ``m``, dynamics ``x[t+1] = f(x[t], u[t], t)``.

- [`Trajectory`][jaxrl_approx.core.Trajectory] holds ``xs`` of shape ``(H+1, n)`` and ``us`` of shape
  ``(H, m)`` (both types live in ``_trajectory``, which the checks import too).
- [`Policy`][jaxrl_approx.core.Policy] is the time-varying affine feedback that DDP produces,
  ``u[t] = u_bar[t] + K[t] @ (x[t] - x_bar[t])``, with fields ``us`` (``u_bar``,
  ``(H, m)``), ``xs`` (``x_bar``, ``(H+1, n)``) and ``K`` (``(H, m, n)``).
- [`rollout`][jaxrl_approx.core.rollout] runs open-loop controls and
  [`rollout_policy`][jaxrl_approx.core.rollout_policy] runs a policy (clipped to the actuator box);
  [`rollout_policies`][jaxrl_approx.core.rollout_policies] runs several policies from one start, side by side. All are
  the same ``lax.scan`` ([`simulate`][jaxrl_approx.core.simulate]); nothing else in the package simulates a trajectory.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from ._checks import check_control_count, check_model, float_dtype
from ._trajectory import Policy, Trajectory

__all__ = ["Dynamics", "Policy", "Trajectory", "clip_control", "rollout", "rollout_policies", "rollout_policy",
           "simulate"]

Dynamics = Callable[[Array, Array, Array], Array]


def _check_x0_us(x0: Array, us: Array, name_us: str = "us") -> None:
    if x0.ndim != 1:
        raise ValueError(f"x0 must have shape (n,), got {x0.shape}; pass one state vector.")
    if us.ndim != 2:
        raise ValueError(
            f"{name_us} must have shape (H, m), got {us.shape}; stack one control row per step."
        )
    if us.shape[0] <= 0:
        raise ValueError(f"{name_us} must hold at least one step (horizon H >= 1), got H = 0.")


def clip_control(u: Array, t: Array, lower: Any = None, upper: Any = None) -> Array:
    """Clip a control to the box at time ``t``; bounds are ``None``, ``(m,)`` or ``(H, m)``."""
    if lower is not None:
        u = jnp.maximum(u, lower[t] if jnp.ndim(lower) == 2 else lower)
    if upper is not None:
        u = jnp.minimum(u, upper[t] if jnp.ndim(upper) == 2 else upper)
    return u


def simulate(
    dynamics: Dynamics,
    x0: Array,
    controller: Callable[[Array, Array], Array],
    horizon: int,
    lower: Any = None,
    upper: Any = None,
) -> Trajectory:
    """The one simulation loop: ``u = clip(controller(x, t))``, ``x <- f(x, u, t)``.

    ``lower`` / ``upper`` are ``None`` (unbounded), ``(m,)`` or ``(H, m)``.
    The clipped controls are what is recorded in the returned trajectory.
    """

    def step(x, t):
        u = clip_control(controller(x, t), t, lower, upper)
        x_next = dynamics(x, u, t)
        return x_next, (x_next, u)

    ts = jnp.arange(horizon)
    _, (xs, us) = jax.lax.scan(step, x0, ts)
    return Trajectory(xs=jnp.concatenate([x0[None], xs], axis=0), us=us)


def rollout(dynamics: Dynamics, x0: ArrayLike, us: ArrayLike) -> Trajectory:
    """Roll open-loop controls ``us (H, m)`` through ``dynamics`` from ``x0 (n,)``."""
    x0 = jnp.asarray(x0)
    us = jnp.asarray(us)
    _check_x0_us(x0, us)
    return simulate(dynamics, x0, lambda x, t: us[t], us.shape[0])


def _checked_policy(dynamics: Dynamics, x0: Array, policy: Policy, lower, upper) -> tuple:
    """``(lower, upper)`` as arrays, after checking the policy's shapes, the box's control count and the
    shape ``f`` returns against ``x0`` (``ValueError`` naming what does not fit)."""
    _check_x0_us(x0, policy.us, "policy.us")
    if policy.xs.shape[-1] != x0.shape[0]:
        raise ValueError(
            f"policy.xs has state size {policy.xs.shape[-1]} but x0 has {x0.shape[0]}; "
            "the policy was built for another system."
        )
    horizon, m = policy.us.shape
    n = x0.shape[0]
    if policy.K.shape != (horizon, m, n) or policy.xs.shape[0] != horizon + 1:
        raise ValueError(f"policy.K must have shape (H, m, n) = ({horizon}, {m}, {n}) and policy.xs (H+1, n) = "
                         f"({horizon + 1}, {n}), got {policy.K.shape} and {policy.xs.shape}.")
    lower = None if lower is None else jnp.asarray(lower)
    upper = None if upper is None else jnp.asarray(upper)
    check_control_count(m, lower, upper, "policy.us")
    check_model(dynamics, None, None, n, m, float_dtype(x0, policy.us))
    return lower, upper


def rollout_policy(
    dynamics: Dynamics,
    x0: ArrayLike,
    policy: Policy,
    lower: ArrayLike | None = None,
    upper: ArrayLike | None = None,
) -> Trajectory:
    """Roll a feedback [`Policy`][jaxrl_approx.core.Policy] through ``dynamics`` from ``x0``.

    Controls are clipped to ``[lower, upper]`` (``(m,)`` or ``(H, m)``; ``None``
    for unbounded) before they are applied and recorded. The policy's shapes,
    the box's control count and the shape ``f`` returns are checked first
    (``ValueError`` naming what does not fit).
    """
    x0 = jnp.asarray(x0)
    lower, upper = _checked_policy(dynamics, x0, policy, lower, upper)
    return simulate(dynamics, x0, policy, policy.us.shape[0], lower, upper)


def rollout_policies(
    dynamics: Dynamics,
    x0: ArrayLike,
    policies: Sequence[Policy],
    lower: ArrayLike | None = None,
    upper: ArrayLike | None = None,
) -> Trajectory:
    """Roll several feedback policies from one start ``x0``: [`rollout_policy`][jaxrl_approx.core.rollout_policy] of
    each, as one [`simulate`][jaxrl_approx.core.simulate] whose state holds every lane side by side (``(B, n)``), so
    that the loop body has no batch axis.

    That is the form XLA:CPU can compile as one kernel (``jaxrl_approx.ddp``'s line search rolls out
    its step sizes so); for many lanes ``jax.vmap`` of [`rollout_policy`][jaxrl_approx.core.rollout_policy] is the
    better choice. Each lane's feedback ``K[t] (x - xs[t])`` is a product and a sum, not a dot (that kernel has no
    dots), so a lane equals its [`rollout_policy`][jaxrl_approx.core.rollout_policy] to rounding. Same arguments and
    checks as [`rollout_policy`][jaxrl_approx.core.rollout_policy] (the policies must share their shapes).

    Returns:
        a [`Trajectory`][jaxrl_approx.core.Trajectory] with ``xs (B, H+1, n)`` and ``us (B, H, m)`` (clipped), lane
        ``i`` that of ``policies[i]``.
    """
    x0 = jnp.asarray(x0)
    if not policies:
        raise ValueError("policies is empty; pass at least one Policy.")
    shapes = {tuple(a.shape for a in (p.us, p.xs, p.K)) for p in policies}
    if len(shapes) != 1:
        raise ValueError(f"policies must share their shapes (us, xs, K), got {sorted(shapes)}.")
    lower, upper = _checked_policy(dynamics, x0, policies[0], lower, upper)

    def controller(x, t):  # clipped lane by lane (the box is per lane; no broadcasting across ranks)
        return jnp.stack([clip_control(p.us[t] + jnp.sum(p.K[t] * (x[i] - p.xs[t])[None, :], axis=-1), t, lower, upper)
                          for i, p in enumerate(policies)])  # fmt: skip

    def lanes(x, u, t):
        return jnp.stack([dynamics(x[i], u[i], t) for i in range(len(policies))])

    x0s = jnp.broadcast_to(x0, (len(policies), *x0.shape))
    traj = simulate(lanes, x0s, controller, policies[0].us.shape[0])
    return Trajectory(xs=jnp.swapaxes(traj.xs, 0, 1), us=jnp.swapaxes(traj.us, 0, 1))
