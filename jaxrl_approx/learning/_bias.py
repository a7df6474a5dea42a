r"""The time-varying bias that makes the crude model reproduce a real trajectory.

Thesis §4.2, step 4: given a real trajectory ``(s[t], a[t])``,

    b[t] = s[t+1] - f_hat(s[t], a[t], t),       f_hat^(i+1)(x, u, t) = f_hat(x, u, t) + b[t].

The corrected model reproduces the real trajectory exactly, and since ``b``
does not depend on ``(x, u)`` its derivatives are the crude model's, taken
along the real trajectory. [`TimeVaryingBias`][jaxrl_approx.learning.TimeVaryingBias] is a pytree holding
``b (H, n)``; [`CorrectedDynamics`][jaxrl_approx.learning.CorrectedDynamics] is usable anywhere a dynamics is.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from ..core._rollout import Trajectory


class TimeVaryingBias(eqx.Module):
    """An additive, time-indexed correction ``b (H, n)`` to a dynamics model."""

    b: Array

    def __check_init__(self):
        if jnp.ndim(self.b) != 2:
            raise ValueError(f"bias b must have shape (H, n), got {jnp.shape(self.b)}.")

    @classmethod
    def zeros(cls, horizon: int, n: int, dtype=None) -> "TimeVaryingBias":
        return cls(jnp.zeros((horizon, n), dtype=dtype or jnp.result_type(float)))

    @classmethod
    def from_trajectory(cls, dynamics, trajectory: Trajectory) -> "TimeVaryingBias":
        """``b[t] = xs[t+1] - dynamics(xs[t], us[t], t)`` along a recorded trajectory."""
        xs, us = trajectory.xs, trajectory.us
        if xs.ndim != 2 or us.ndim != 2 or xs.shape[0] != us.shape[0] + 1:
            raise ValueError(
                f"trajectory must have xs (H+1, n) and us (H, m); got xs {xs.shape}, us {us.shape}."
            )
        ts = jnp.arange(us.shape[0])
        predicted = jax.vmap(dynamics)(xs[:-1], us, ts)
        return cls(xs[1:] - predicted)

    @property
    def horizon(self) -> int:
        return self.b.shape[0]

    def norm(self) -> Array:
        """Root-mean-square bias per step, ``sqrt(mean_t |b[t]|^2)``."""
        return jnp.sqrt(jnp.mean(jnp.sum(self.b**2, axis=-1)))


class CorrectedDynamics(eqx.Module):
    """``f_hat(x, u, t) + b[t]``: the crude model plus a time-varying bias."""

    model: Any
    bias: TimeVaryingBias

    def __call__(self, x: Array, u: Array, t: Array) -> Array:
        return self.model(x, u, t) + self.bias.b[t]


def corrected_model(model, trajectory: Trajectory) -> CorrectedDynamics:
    """The corrected model of thesis §4.2 step 4 for a real ``trajectory``."""
    return CorrectedDynamics(model, TimeVaryingBias.from_trajectory(model, trajectory))
