r"""Wind, gusts and actuator noise on the true craft: a seeded random real system.

Per axis ``j`` (x and y), the air's velocity at control step ``t`` is the mean wind plus a gust,
an Ornstein–Uhlenbeck process sampled exactly on the control grid::

    w_j[t] = mean_j + g_j[t],      g_j[0] ~ N(0, sigma^2),
    g_j[t+1] = a g_j[t] + sigma sqrt(1 - a^2) eps_j[t],      a = exp(-dt / tau),  eps ~ N(0, 1)

so the gust is stationary with mean 0, variance ``sigma^2`` (``gust_std_m_s``) and autocorrelation
``exp(-|lag| dt / tau)`` (``tau``: ``correlation_time_s``) at every step. Optionally the wind grows
with height by a power law, ``w * (max(y, 0.1 h_ref) / h_ref)^p`` (``shear_exponent`` ``p``,
``reference_height_m`` ``h_ref``; ``p = 0``: the same wind at every height). The wind acts
through the true craft's drag on the velocity relative to the air, ``-drag (v - w)``
([`advance`][jaxrl_approx.craft.TrueCraft.advance]). Actuator noise is white, ``N(0, thrust_noise_N^2)``
and ``N(0, torque_noise_N_m^2)`` added to each command before the actuators clip it.

Randomness comes only from an explicit ``jax.random`` key: [`WindParams.sample`][jaxrl_approx.craft.WindParams.sample]
is a pure function of the key (the same key, the same gusts; ``jax.vmap`` over keys gives a batch), and
[`WindyCraft`][jaxrl_approx.craft.WindyCraft] is the real system's random dynamics
([`AbstractRandomDynamics`][jaxrl_approx.systems.AbstractRandomDynamics]): ``realise(key)`` is the true craft in one
draw of the wind, [`GustyCraft`][jaxrl_approx.craft.GustyCraft].

``WIND_LEVELS`` are the named levels of a scenario's ``[wind]`` section.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..core import check_int
from ..core._checks import check_key
from ..systems import AbstractRandomDynamics
from ._craft import TrueCraft, _as_float, _check_nonnegative, _check_positive

#: The wind levels a scenario names (``[wind] level = "moderate"``): the values of
#:     [`WindParams`][jaxrl_approx.craft.WindParams].
WIND_LEVELS: dict[str, dict] = {
    "none": dict(mean_m_s=[0.0, 0.0], gust_std_m_s=0.0, correlation_time_s=2.0, shear_exponent=0.0,
                 reference_height_m=10.0, thrust_noise_N=0.0, torque_noise_N_m=0.0),
    "light": dict(mean_m_s=[3.0, 0.0], gust_std_m_s=2.0, correlation_time_s=2.0, shear_exponent=0.0,
                  reference_height_m=10.0, thrust_noise_N=0.05, torque_noise_N_m=0.002),
    "moderate": dict(mean_m_s=[6.0, 0.0], gust_std_m_s=4.0, correlation_time_s=2.0, shear_exponent=0.14,
                     reference_height_m=10.0, thrust_noise_N=0.1, torque_noise_N_m=0.005),
    "strong": dict(mean_m_s=[10.0, 0.0], gust_std_m_s=7.0, correlation_time_s=2.0, shear_exponent=0.14,
                   reference_height_m=10.0, thrust_noise_N=0.2, torque_noise_N_m=0.01),
}


def wind_level(level) -> dict:
    """The values of a named wind level (``WIND_LEVELS``); an unknown name is a ``ValueError``."""
    if not isinstance(level, str) or level not in WIND_LEVELS:
        raise ValueError(f"wind level must be one of {', '.join(WIND_LEVELS)}, got {level!r}; pick one of those "
                         "(and override single values in the [wind] section).")
    return {k: list(v) if isinstance(v, list) else v for k, v in WIND_LEVELS[level].items()}


class WindSample(eqx.Module):
    """One draw of the noise over a horizon: ``wind_m_s (H, 2)`` air velocity at the reference height
    and ``actuator (H, 2)`` command noise (thrust N, torque N m)."""

    wind_m_s: Array
    actuator: Array


class WindParams(eqx.Module):
    """The wind process and the actuator noise (module docstring); every field an array, so sweeps
    do not recompile.

    Attributes:
        mean_m_s: mean wind ``(2,)`` (x, y), m/s.
        gust_std_m_s: standard deviation of the gust on each axis (>= 0), m/s.
        correlation_time_s: the gust's correlation time ``tau`` (> 0), s.
        shear_exponent: power-law growth of the wind with height (>= 0; 0: none).
        reference_height_m: the height at which the wind is as sampled (> 0), m.
        thrust_noise_N, torque_noise_N_m: standard deviations of the white command noise (>= 0).
    """

    mean_m_s: Array
    gust_std_m_s: Array
    correlation_time_s: Array
    shear_exponent: Array
    reference_height_m: Array
    thrust_noise_N: Array
    torque_noise_N_m: Array

    def __init__(self, mean_m_s=(0.0, 0.0), gust_std_m_s=0.0, correlation_time_s=2.0, shear_exponent=0.0,
                 reference_height_m=10.0, thrust_noise_N=0.0, torque_noise_N_m=0.0):
        mean = jnp.asarray(mean_m_s, dtype=jnp.result_type(float))
        if mean.shape != (2,) or not bool(np.all(np.isfinite(mean))):
            raise ValueError(f"mean_m_s must be a finite wind [x, y] in m/s (2 numbers), got {mean_m_s!r}.")
        for name, v in (("gust_std_m_s", gust_std_m_s), ("shear_exponent", shear_exponent),
                        ("thrust_noise_N", thrust_noise_N), ("torque_noise_N_m", torque_noise_N_m)):
            _check_nonnegative(v, name)
        _check_positive(correlation_time_s, "correlation_time_s")
        _check_positive(reference_height_m, "reference_height_m")
        self.mean_m_s = mean
        self.gust_std_m_s = _as_float(gust_std_m_s, "gust_std_m_s")
        self.correlation_time_s = _as_float(correlation_time_s, "correlation_time_s")
        self.shear_exponent = _as_float(shear_exponent, "shear_exponent")
        self.reference_height_m = _as_float(reference_height_m, "reference_height_m")
        self.thrust_noise_N = _as_float(thrust_noise_N, "thrust_noise_N")
        self.torque_noise_N_m = _as_float(torque_noise_N_m, "torque_noise_N_m")

    @classmethod
    def level(cls, name: str) -> "WindParams":
        """The named level of ``WIND_LEVELS``."""
        return cls(**wind_level(name))

    def mean_only(self) -> "WindParams":
        """The same mean wind and height profile without gusts or actuator noise (a deterministic draw)."""
        zero = jnp.zeros_like(self.gust_std_m_s)
        return eqx.tree_at(lambda w: (w.gust_std_m_s, w.thrust_noise_N, w.torque_noise_N_m), self, (zero, zero, zero))

    def is_calm(self) -> bool:
        """No wind and no noise at all (concrete values only): the real craft is deterministic."""
        leaves = (self.mean_m_s, self.gust_std_m_s, self.thrust_noise_N, self.torque_noise_N_m)
        return all(bool(np.all(np.asarray(v) == 0)) for v in leaves)

    def sample(self, key, horizon: int, dt_s) -> WindSample:
        """One draw of the wind and the actuator noise over ``horizon`` steps of ``dt_s`` from ``key``."""
        key = check_key(key, "key")
        horizon = check_int(horizon, "horizon", what="control steps")
        k_gust, k_act = jax.random.split(key)
        eps = jax.random.normal(k_gust, (horizon, 2), self.mean_m_s.dtype)
        a = jnp.exp(-dt_s / self.correlation_time_s)
        sigma = self.gust_std_m_s
        innovation = sigma * jnp.sqrt(1.0 - a * a)

        def ou(g, e):
            g_next = a * g + innovation * e
            return g_next, g_next

        _, rest = jax.lax.scan(ou, sigma * eps[0], eps[1:])
        gust = jnp.concatenate([sigma * eps[:1], rest], axis=0)
        scale = jnp.stack([self.thrust_noise_N, self.torque_noise_N_m])
        actuator = scale[None] * jax.random.normal(k_act, (horizon, 2), self.mean_m_s.dtype)
        return WindSample(wind_m_s=self.mean_m_s[None] + gust, actuator=actuator)


class GustyCraft(eqx.Module):
    """The true craft in one draw of the wind: ``f(x, u, t)`` with the air at ``sample.wind_m_s[t]``
    (scaled with height) and ``sample.actuator[t]`` added to the command."""

    true: TrueCraft
    sample: WindSample
    shear_exponent: Array
    reference_height_m: Array

    @property
    def dt_s(self) -> Array:
        return self.true.dt_s

    def __call__(self, x: Array, u: Array, t) -> Array:
        w = self.sample.wind_m_s[t]
        h = self.reference_height_m

        def air(s):
            return w * (jnp.maximum(s[1], 0.1 * h) / h) ** self.shear_exponent

        return self.true.advance(x, u, air_m_s=air, actuator_noise=self.sample.actuator[t])


class WindyCraft(AbstractRandomDynamics):
    """The true craft in a random wind, as the random dynamics of a real system.

    ``realise(key)`` is [`GustyCraft`][jaxrl_approx.craft.GustyCraft] for the key's draw, wrapped by
    ``contact(dynamics)`` when given (the scenario's ground, [`DeckContact`][jaxrl_approx.craft.DeckContact]).
    """

    true: TrueCraft
    wind: WindParams
    horizon: int = eqx.field(static=True)
    contact: object = None

    def gusts(self, key) -> GustyCraft:
        """The true craft in the wind drawn from ``key`` (no ground)."""
        return GustyCraft(self.true, self.wind.sample(key, self.horizon, self.true.dt_s), self.wind.shear_exponent,
                          self.wind.reference_height_m)

    def realise(self, key):
        craft = self.gusts(key)
        return craft if self.contact is None else eqx.tree_at(lambda c: c.dynamics, self.contact, craft)
