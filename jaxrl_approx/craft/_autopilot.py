r"""A hand-tuned autopilot: the cascaded PD tracker an engineer would write by hand.

It follows the scenario's reference with the nominal (approximate-model)
parameters only, and is the "what you get without learning or optimisation"
pilot of the comparisons. With reference position ``p_ref[t]``, velocity
``v_ref[t]`` and acceleration ``a_ref[t]`` (forward difference of ``v_ref``):

- outer loop (position), the desired acceleration::

      a_des = ff a_ref + kp_pos (p_ref - p) + kd_pos (v_ref - v) + (0, g_model)

- thrust, the desired acceleration projected on the body axis
  ``b(theta) = (-sin theta, cos theta)``::

      T = m_model max(a_des . b(theta), 0)

- desired attitude, the tilt that points the thrust along ``a_des``, clipped to
  ``|theta_des| <= max_tilt_rad``::

      theta_des = atan2(-a_des_x, a_des_y)

- inner loop (attitude)::

      tau = I_model (kp_theta wrap(theta_des - theta) - kd_theta omega)

Both controls are then clipped to the actuator box by
[`simulate`][jaxrl_approx.core.simulate]. In the approximate model, at rest on a constant
reference, the autopilot commands exactly the hover control ``(m g, 0)``.
Being a static feedback ``u = pi(x, t)`` without integral action, it leaves a
steady altitude error of about ``(m_true g_true / m_model - g_model) / kp_pos``
on the true craft.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..core._rollout import Dynamics, Trajectory, simulate
from ._craft import CraftParams
from ._reference import Reference


def _f(v) -> Array:
    return jnp.asarray(v, dtype=jnp.result_type(float))


class Autopilot(eqx.Module):
    """Cascaded PD tracker of a reference, a controller ``u = autopilot(x, t)``.

    Attributes:
        reference: the reference to follow (``xy``, ``vxy`` of shape ``(H+1, 2)``);
            past its end the last point is held.
        params: nominal craft parameters (mass, inertia, the model's gravity).
        kp_pos: position gains ``(x, y)`` (1/s^2); a number sets both.
        kd_pos: velocity gains ``(x, y)`` (1/s); a number sets both. The vertical
            loop acts through the thrust directly and can be stiffer than the
            horizontal one, which acts through the attitude loop.
        kp_theta: attitude gain (1/s^2).
        kd_theta: angular-rate gain (1/s).
        max_tilt_rad: largest commanded tilt from upright.
        feedforward: weight (0..1) of the reference acceleration in ``a_des``.
        axy: reference acceleration ``(H+1, 2)`` (m/s^2), derived from ``reference``.
    """

    reference: Reference
    params: CraftParams
    kp_pos: Array
    kd_pos: Array
    kp_theta: Array
    kd_theta: Array
    max_tilt_rad: Array
    feedforward: Array
    axy: Array

    def __init__(
        self,
        reference: Reference,
        params: CraftParams,
        kp_pos=(1.0, 9.0),
        kd_pos=(1.6, 6.0),
        kp_theta=25.0,
        kd_theta=8.0,
        max_tilt_rad=0.6,
        feedforward=1.0,
    ):
        if not isinstance(reference, Reference):
            raise TypeError(f"reference must be a Reference, got {type(reference).__name__}.")
        if not isinstance(params, CraftParams):
            raise TypeError(f"params must be CraftParams (the nominal craft), got {type(params).__name__}.")
        for name, v in (("kp_pos", kp_pos), ("kd_pos", kd_pos), ("kp_theta", kp_theta),
                        ("kd_theta", kd_theta), ("max_tilt_rad", max_tilt_rad)):
            try:
                arr = np.asarray(v, dtype=float)
            except TypeError:  # traced: cannot check
                continue
            if arr.shape not in ((), (2,)) or (arr.shape == (2,) and name not in ("kp_pos", "kd_pos")):
                raise ValueError(f"{name} must be a number{' or (x, y) pair' if name in ('kp_pos', 'kd_pos') else ''}, "
                                 f"got shape {arr.shape}.")
            if not np.all(np.isfinite(arr) & (arr >= 0.0)):
                raise ValueError(f"{name} must be finite and >= 0, got {arr.tolist()}.")
        self.reference = reference
        self.params = params
        self.kp_pos = jnp.broadcast_to(_f(kp_pos), (2,))
        self.kd_pos = jnp.broadcast_to(_f(kd_pos), (2,))
        self.kp_theta, self.kd_theta = _f(kp_theta), _f(kd_theta)
        self.max_tilt_rad, self.feedforward = _f(max_tilt_rad), _f(feedforward)
        vxy = jnp.asarray(reference.vxy)
        acc = jnp.diff(vxy, axis=0) / params.dt_s
        self.axy = jnp.concatenate([acc, jnp.zeros_like(vxy[:1])], axis=0)

    @classmethod
    def from_scenario(cls, scenario, **gains) -> "Autopilot":
        """The autopilot for ``scenario.reference`` with its nominal craft."""
        return cls(scenario.reference, scenario.approx.params, **gains)

    def desired_acceleration(self, x: Array, t) -> Array:
        """``a_des`` (m/s^2) for state ``x`` at step ``t``."""
        k = jnp.minimum(jnp.asarray(t), self.reference.xy.shape[0] - 1)
        g = jnp.stack([jnp.zeros_like(self.params.gravity_m_s2), self.params.gravity_m_s2])
        return (
            self.feedforward * self.axy[k]
            + self.kp_pos * (self.reference.xy[k] - x[:2])
            + self.kd_pos * (self.reference.vxy[k] - x[3:5])
            + g
        )

    def __call__(self, x: Array, t) -> Array:
        p = self.params
        a = self.desired_acceleration(x, t)
        theta, omega = x[2], x[5]
        body = jnp.stack([-jnp.sin(theta), jnp.cos(theta)])
        thrust = p.mass_kg * jnp.maximum(a @ body, 0.0)
        theta_des = jnp.clip(jnp.arctan2(-a[0], a[1]), -self.max_tilt_rad, self.max_tilt_rad)
        err = jnp.arctan2(jnp.sin(theta_des - theta), jnp.cos(theta_des - theta))
        torque = p.inertia_kg_m2 * (self.kp_theta * err - self.kd_theta * omega)
        return jnp.stack([thrust, torque])


def fly_autopilot(scenario, dynamics: Dynamics | None = None, autopilot: Autopilot | None = None) -> Trajectory:
    """Fly the scenario's reference with the autopilot.

    Args:
        scenario: the task (reference, nominal craft, start state, horizon, actuator box).
        dynamics: the dynamics to simulate instead, for example ``scenario.approx`` (no ground, no crash
            test); default: the scenario's real system ([`real_system`][jaxrl_approx.craft.Scenario.real_system]: the
            true craft with its ground and crash test, in wind the draw of its stream seeded 0), as
            ``jaxrl-approx run`` flies the ``autopilot`` pilot, so [`evaluate`][jaxrl_approx.craft.evaluate] of this
            flight gives the report's criteria.
        autopilot: the controller; default ``Autopilot.from_scenario(scenario)``.

    Returns:
        The flown [`Trajectory`][jaxrl_approx.core.Trajectory] (controls clipped to
        ``[scenario.lower, scenario.upper]``); on the real system a crash holds the state from the crash on.
    """
    autopilot = Autopilot.from_scenario(scenario) if autopilot is None else autopilot
    if dynamics is None:
        flown = scenario.real_system().fly(autopilot)
        return Trajectory(xs=jnp.asarray(flown.xs), us=jnp.asarray(flown.us))
    return simulate(dynamics, jnp.asarray(scenario.x0), autopilot, scenario.horizon, scenario.lower, scenario.upper)
