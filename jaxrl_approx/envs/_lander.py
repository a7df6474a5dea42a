"""A crude model of Gymnasium's ``LunarLanderContinuous-v3`` (Box2D), its crash test, and the environment
with the reason each episode ended.

The model is what a user writes in a few lines from the Gymnasium docs and the source
(``gymnasium/envs/box2d/lunar_lander.py``): a rigid body in the environment's observation units, thrust
along the body axis, gravity, a side thrust that also turns the body; no legs, no ground, no engine dead
zones, no dispersion; mass and inertia from the hull polygon in the source, nothing fitted.

Its controls are ``u = (p, s)``: main-engine power ``p`` in ``[0, 1]`` (action ``2 p - 1``: the real
engine fires only above 50 %, so the model is right above it and wrong below) and side power ``s`` in
``[-1, 1]`` (action ``s``; the real side engines fire only for ``|s| > 0.5``).

Gymnasium and Box2D are imported only when an environment is made
([`make_lander_env`][jaxrl_approx.envs.make_lander_env], [`lander_system`][jaxrl_approx.envs.lander_system]), so the
model needs neither.
"""

from __future__ import annotations

import functools
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

# The constants of gymnasium/envs/box2d/lunar_lander.py.
_SCALE, _FPS = 30.0, 50.0
_HULL = np.array([(-14, 17), (-17, 0), (-17, -10), (17, -10), (17, 0), (14, 17)], float) / _SCALE  # LANDER_POLY
_AREA_M2 = 0.5 * abs(_HULL[:, 0] @ np.roll(_HULL[:, 1], -1) - _HULL[:, 1] @ np.roll(_HULL[:, 0], -1))
_MASS_KG = 5.0 * _AREA_M2  # density 5 (the legs are left out)
_MAIN_IMPULSE_N_S = 13.0 * 4 / _SCALE  # MAIN_ENGINE_POWER x the engine's offset, per step at full power
_GRAVITY_M_S2 = 10.0


class Lander(eqx.Module):
    """The crude lander: state ``(x, y, vx, vy, theta, omega)`` in observation units, ``u = (p, s)``.

    Its gravity and the two engines' impulses per step are leaves
    ([`lander_learnable`][jaxrl_approx.envs.lander_learnable] marks them
    learnable: a user who guessed constants from the docs knows these are the uncertain ones); the shapes
    are fixed. The class attributes are the environment's constants the model is built from.

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxrl_approx.envs import Lander
        >>> rest = jnp.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.0])
        >>> bool(jnp.allclose(Lander()(rest, jnp.array([Lander.HOVER_POWER, 0.0]), 0), rest))  # hover holds it
        True
    """

    ENV_ID: ClassVar[str] = "LunarLanderContinuous-v3"
    SCALE: ClassVar[float] = _SCALE  # pixels per metre
    FPS: ClassVar[float] = _FPS  # steps per second
    HULL: ClassVar[np.ndarray] = _HULL  # LANDER_POLY in metres
    MASS_KG: ClassVar[float] = float(_MASS_KG)
    INERTIA_KG_M2: ClassVar[float] = float(_MASS_KG * ((34 / _SCALE) ** 2 + (27 / _SCALE) ** 2) / 12)  # 34 x 27 px box
    SIDE_IMPULSE_N_S: ClassVar[float] = 0.6 * 12 / _SCALE  # SIDE_ENGINE_POWER x SIDE_ENGINE_AWAY
    MAIN_IMPULSE_N_S: ClassVar[float] = _MAIN_IMPULSE_N_S
    GRAVITY_M_S2: ClassVar[float] = _GRAVITY_M_S2
    SIDE_LEVER_M: ClassVar[float] = 14 / _SCALE  # SIDE_ENGINE_HEIGHT
    LEG_DOWN_M: ClassVar[float] = 18 / _SCALE  # the observation's zero height is the pad's plus LEG_DOWN
    # observation units: x / 10 m, y / (20/3) m, vx / 5 m/s, vy / 7.5 m/s, theta in rad, omega / 2.5 rad/s
    X_M: ClassVar[float] = 10.0
    Y_M: ClassVar[float] = 20.0 / 3.0
    VX_M_S: ClassVar[float] = 5.0
    VY_M_S: ClassVar[float] = 7.5
    OMEGA_RAD_S: ClassVar[float] = 2.5
    HOVER_POWER: ClassVar[float] = float(_GRAVITY_M_S2 / _FPS * _MASS_KG / _MAIN_IMPULSE_N_S)
    LOWER: ClassVar[np.ndarray] = np.array([0.0, -1.0])  # the control box of u = (p, s)
    UPPER: ClassVar[np.ndarray] = np.array([1.0, 1.0])

    gravity_m_s2: jax.Array = eqx.field(converter=jnp.asarray, default=_GRAVITY_M_S2)
    main_impulse_n_s: jax.Array = eqx.field(converter=jnp.asarray, default=_MAIN_IMPULSE_N_S)
    side_impulse_n_s: jax.Array = eqx.field(converter=jnp.asarray, default=0.6 * 12 / _SCALE)

    def __call__(self, x, u, t):
        s, c = jnp.sin(x[4]), jnp.cos(x[4])
        main, side = self.main_impulse_n_s * u[0], self.side_impulse_n_s * u[1]
        vx = self.VX_M_S * x[2] + (-s * main + c * side) / self.MASS_KG  # impulses change the velocity, then Euler
        vy = self.VY_M_S * x[3] + (c * main + s * side) / self.MASS_KG - self.gravity_m_s2 / self.FPS
        omega = self.OMEGA_RAD_S * x[5] - side * self.SIDE_LEVER_M / self.INERTIA_KG_M2
        dt = 1.0 / self.FPS
        return jnp.stack([x[0] + vx * dt / self.X_M, x[1] + vy * dt / self.Y_M, vx / self.VX_M_S, vy / self.VY_M_S,
                          x[4] + omega * dt, omega / self.OMEGA_RAD_S])

    @staticmethod
    def to_state(obs) -> np.ndarray:
        """The model's state of an observation: its first six entries (the leg contacts are left out)."""
        return np.asarray(obs[:6], dtype=float)

    @staticmethod
    def to_action(u) -> np.ndarray:
        """The environment's action of a model control: ``(2 p - 1, s)``."""
        return np.array([2.0 * u[0] - 1.0, u[1]], dtype=np.float32)


def lander_learnable(model: Lander):
    """The leaves the learning loop identifies (``ControlProblem(learnable=...)``): gravity and the engines'
    impulses."""
    return model.gravity_m_s2, model.main_impulse_n_s, model.side_impulse_n_s


def hull_touches(x):
    """The crash test a user derives from the source, for the model (``ControlProblem(events={"crash":
    hull_touches})``): a corner of the hull at or below the pad's height (the ground is flat there), or the
    lander off the screen (``|x| >= 1``). Upright, the hull touches at ``y = -0.04``; the legs are not
    modelled."""
    s, c = jnp.sin(x[4]), jnp.cos(x[4])
    hull = Lander.HULL
    lowest = jnp.min(jnp.asarray(hull[:, 0]) * s + jnp.asarray(hull[:, 1]) * c)  # Box2D: y' = x sin + y cos
    return (Lander.Y_M * x[1] + Lander.LEG_DOWN_M + lowest <= 0.0) | (jnp.abs(x[0]) >= 1.0)


def make_lander_env(**env_kw):
    """``LunarLanderContinuous-v3`` wrapped in ``LanderEvents``; ``env_kw`` go to
    ``gym.make`` (for example the environment's wind, ``enable_wind=True``). Needs Box2D:
    ``python -m pip install -e '.[box2d]'``."""
    import gymnasium as gym

    from ._lander_gym import LanderEvents

    return LanderEvents(gym.make(Lander.ENV_ID, **env_kw), x_unit_m=Lander.X_M)


def lander_system(seed: int, horizon: int, env_kw: dict | None = None, **kw):
    """A [`GymnasiumSystem`][jaxrl_approx.systems.GymnasiumSystem] of the lander for the model's state and controls.

    Args:
        seed: the environment's reset seed (terrain, initial push, engine dispersion) of every episode.
        horizon: steps per episode (the environment's limit is 1000; 50 steps are one second).
        env_kw: keyword arguments of ``gym.make`` (``None``: the environment as registered).
        **kw: more of ``GymnasiumSystem``'s arguments, for example ``vector=3`` to fly three episodes at once.
    """
    from ..systems import GymnasiumSystem

    make = functools.partial(make_lander_env, **(env_kw or {}))
    return GymnasiumSystem(make if kw.get("vector") else make(), Lander.to_state, Lander.to_action, horizon,
                           seed=seed, lower=Lander.LOWER, upper=Lander.UPPER, **kw)
