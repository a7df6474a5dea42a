"""A model of Gymnasium's ``Pendulum-v1``: the environment's equation of motion in its observation
``(cos θ, sin θ, ω)``, with gravity and mass as leaves to learn, and the environment as a real system.

The environment is the classic torque-limited pendulum: ``θ = 0`` upright, ``|torque| <= 2``, the speed
clipped at 8 rad/s, a random start at every ``reset(seed=seed)``. Gymnasium is imported only when the
environment is made ([`pendulum_system`][jaxrl_approx.envs.pendulum_system]).
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


class Pendulum(eqx.Module):
    """``(cos θ, sin θ, ω)``, torque ``u``: the environment's equation of motion, with gravity ``g`` and mass
    ``m`` as leaves; ``max_speed`` is the environment's speed clip (``inf``, the default, for a crude model
    that has none; ``Pendulum(max_speed=8.0)`` with ``g = 10`` and ``m = 1`` is the environment itself).

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxrl_approx.envs import Pendulum
        >>> x = Pendulum(g=9.0, m=1.4)(jnp.array([1.0, 0.0, 0.0]), jnp.array([2.0]), 0)  # upright, pushed
        >>> bool(x[2] > 0)
        True
    """

    ENV_ID: ClassVar[str] = "Pendulum-v1"
    DT: ClassVar[float] = 0.05  # seconds per step
    LOWER: ClassVar[np.ndarray] = np.array([-2.0])  # the torque box
    UPPER: ClassVar[np.ndarray] = np.array([2.0])

    g: jax.Array = eqx.field(converter=jnp.asarray, default=10.0)
    m: jax.Array = eqx.field(converter=jnp.asarray, default=1.0)
    max_speed: float = eqx.field(static=True, default=float("inf"))

    def __call__(self, x, u, t):
        theta = jnp.arctan2(x[1], x[0])
        w = jnp.clip(x[2] + (1.5 * self.g * jnp.sin(theta) + 3.0 / self.m * u[0]) * self.DT, -self.max_speed,
                     self.max_speed)
        return jnp.stack([jnp.cos(theta + w * self.DT), jnp.sin(theta + w * self.DT), w])

    @staticmethod
    def to_state(obs) -> np.ndarray:
        """The model's state of an observation (the observation itself, in float64)."""
        return np.asarray(obs, float)

    @staticmethod
    def to_action(u) -> np.ndarray:
        """The environment's action of a model control (the torque, in float32)."""
        return np.asarray(u, np.float32)


def pendulum_system(seed: int, horizon: int, **kw):
    """A [`GymnasiumSystem`][jaxrl_approx.systems.GymnasiumSystem] of ``Pendulum-v1``: every episode reset with
    ``seed``, ``horizon`` steps (at most the environment's 200); ``**kw`` go to ``GymnasiumSystem``."""
    import gymnasium as gym

    from ..systems import GymnasiumSystem

    return GymnasiumSystem(gym.make(Pendulum.ENV_ID), Pendulum.to_state, Pendulum.to_action, horizon, seed=seed,
                           lower=Pendulum.LOWER, upper=Pendulum.UPPER, **kw)
