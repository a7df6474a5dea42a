"""The trajectory and the affine feedback policy: the data types that the checks and the simulation
loop (``_rollout``) both use."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike


class Trajectory(eqx.Module):
    """A state and control sequence: ``xs (H+1, n)``, ``us (H, m)`` (``None`` for a state-only log)."""

    xs: Array
    us: Array | None

    @property
    def horizon(self) -> int:
        return self.xs.shape[-2] - 1


class Policy(eqx.Module):
    """Time-varying affine feedback ``u[t] = us[t] + K[t] @ (x - xs[t])``.

    Fields: ``us (H, m)`` nominal controls, ``xs (H+1, n)`` nominal states (the
    last one is unused by the policy but kept so a policy is also a
    trajectory), ``K (H, m, n)`` feedback gains.
    """

    us: Array
    xs: Array
    K: Array

    def __call__(self, x: Array, t: Array) -> Array:
        return self.us[t] + self.K[t] @ (x - self.xs[t])

    @classmethod
    def open_loop(cls, us: ArrayLike, xs: ArrayLike) -> "Policy":
        """A policy with zero gains: it replays ``us`` whatever the state."""
        us = jnp.asarray(us)
        xs = jnp.asarray(xs)
        return cls(us=us, xs=xs, K=jnp.zeros(us.shape + xs.shape[-1:], us.dtype))

    @property
    def horizon(self) -> int:
        return self.us.shape[-2]

    @property
    def trajectory(self) -> Trajectory:
        return Trajectory(xs=self.xs, us=self.us)
