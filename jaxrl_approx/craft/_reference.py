r"""Timed waypoint references, resampled to the control grid.

A [`Waypoints`][jaxrl_approx.craft.Waypoints] list holds times ``t_s (W,)`` (strictly increasing, from
0) and positions ``xy_m (W, 2)``. [`resample`][jaxrl_approx.craft.resample] evaluates the piecewise
cubic Hermite curve through them, with Catmull–Rom tangents on non-uniform
times and zero velocity at both ends (take-off and landing), at
``t = 0, dt, ..., H dt``. The result is a [`Reference`][jaxrl_approx.craft.Reference] with positions
``xy (H+1, 2)`` and velocities ``vxy (H+1, 2)``.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..core import check_int


@dataclasses.dataclass(frozen=True, eq=False)
class Waypoints:
    """Hand-placed waypoints: times ``t_s (W,)`` and positions ``xy_m (W, 2)``.

    A plain (non-traced) value: waypoints fix the reference before any solve.
    """

    t_s: np.ndarray
    xy_m: np.ndarray

    def __post_init__(self):
        t = np.asarray(self.t_s, dtype=float)
        xy = np.asarray(self.xy_m, dtype=float)
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "xy_m", xy)
        if t.ndim != 1 or t.shape[0] < 2:
            raise ValueError(f"waypoint times t_s must have shape (W >= 2,), got {t.shape}.")
        if xy.shape != (t.shape[0], 2):
            raise ValueError(f"waypoint positions xy_m must have shape ({t.shape[0]}, 2), got {xy.shape}.")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(xy))):
            raise ValueError("waypoints must be finite numbers.")
        if t[0] != 0.0:
            raise ValueError(f"the first waypoint must be at t_s = 0, got {t[0]}.")
        if not np.all(np.diff(t) > 0):
            i = int(np.argmin(np.diff(t) > 0)) + 1
            raise ValueError(
                f"waypoints must be in time order: waypoint {i} at t = {t[i]} s does not come "
                f"after waypoint {i - 1} at t = {t[i - 1]} s."
            )

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])


class Reference(eqx.Module):
    """A reference on the control grid: ``xy (H+1, 2)`` m and ``vxy (H+1, 2)`` m/s."""

    xy: Array
    vxy: Array

    @property
    def horizon(self) -> int:
        return self.xy.shape[0] - 1

    @property
    def length_m(self) -> Array:
        return jnp.sum(jnp.linalg.norm(jnp.diff(self.xy, axis=0), axis=1))


def _tangents(t: np.ndarray, p: np.ndarray) -> np.ndarray:
    m = np.zeros_like(p)
    m[1:-1] = (p[2:] - p[:-2]) / (t[2:] - t[:-2])[:, None]
    return m  # zero velocity at both ends


def resample(waypoints: Waypoints, dt_s: float, horizon: int | None = None) -> Reference:
    """Evaluate the waypoint curve on the grid ``t = k dt_s``, ``k = 0..H``.

    Args:
        waypoints: the timed waypoints.
        dt_s: control step, > 0.
        horizon: number of control steps ``H``; default ``round(duration / dt_s)``.
            Past the last waypoint the reference holds still at it.
    """
    if not (np.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s must be a finite positive number of seconds, got {dt_s}.")
    if horizon is None:
        horizon = int(round(waypoints.duration_s / dt_s))
    horizon = check_int(horizon, "horizon", what="steps")
    t, p = waypoints.t_s, waypoints.xy_m
    m = _tangents(t, p)
    tq = np.minimum(np.arange(horizon + 1) * dt_s, t[-1])
    i = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 2)
    h = (t[i + 1] - t[i])[:, None]
    s = ((tq - t[i]) / h[:, 0])[:, None]
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    xy = h00 * p[i] + h10 * h * m[i] + h01 * p[i + 1] + h11 * h * m[i + 1]
    d00, d10, d01, d11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
    vxy = (d00 * p[i] + d01 * p[i + 1]) / h + d10 * m[i] + d11 * m[i + 1]
    vxy[np.arange(horizon + 1) * dt_s > t[-1]] = 0.0
    return Reference(xy=jnp.asarray(xy), vxy=jnp.asarray(vxy))


def default_waypoints() -> Waypoints:
    """The default flight: lift off at x = 5 m, climb the ramp and over the block
    (top 40 m), drop into the valley, run low over the landing plateau, come to
    a near-hover 4 m above the pad and set down on it at x = 250 m. About 60 s
    and 290 m."""
    t = [0.0, 4.0, 12.0, 22.0, 30.0, 38.0, 46.0, 51.0, 55.0, 60.0]
    xy = [
        (5.0, 0.7), (5.0, 7.0), (30.0, 20.0), (90.0, 56.0), (125.0, 56.0),
        (152.0, 28.0), (200.0, 16.0), (234.0, 23.5), (249.0, 22.0), (250.0, 18.7),
    ]
    return Waypoints(t, xy)
