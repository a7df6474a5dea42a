r"""Cost terms for the craft, as equinox Modules.

The DDP objective is ``J = sum_t l(x[t], u[t], t) + l_f(x[H])`` with
``l = tracking + effort + smoothness + clearance`` ([`RunningCost`][jaxrl_approx.craft.RunningCost]) and
``l_f`` the landing cost ([`LandingCost`][jaxrl_approx.craft.LandingCost]). Every term is a pure function
of ``(x, u, t)``; weights are array fields, so changing them never recompiles.
Concrete weights are checked on construction: finite and non-negative, of the
right shape (a NaN weight would otherwise surface only as a failed solve).

- Tracking: ``w_pos |p - p_ref[t]|^2 + w_vel |v - v_ref[t]|^2 + w_theta theta^2``.
- Effort: ``sum_i w_i (u_i - u_hover_i)^2`` (thrust measured from hover).
- Smoothness: the part of the jerk a stage can see. The thrust vector
  ``T b(theta)`` turns at ``T omega``, so its jerk contribution is
  ``T omega / m`` (m/s^3); smoothness is ``w_jerk (T omega / m)^2 + w_omega omega^2``.
  (The thrust-rate part ``dT/dt`` needs the previous control, which a stage
  cost ``l(x, u, t)`` does not see.)
- Clearance: ``w sum_f (softplus(k (margin - g_f)) / k)^2`` over the vertical
  gaps ``g_f`` under the craft's footprint ([`Deck.footprint_clearance`][jaxrl_approx.craft.Deck.footprint_clearance]);
  the margin ramps linearly to zero over the pads (within ``pad_fade_m`` of
  their edges) so that taking off and landing are not penalised. Both choices
  keep the term convex in the state almost everywhere, so the DDP backward
  pass is not fighting negative curvature that the task does not have.
- Landing: ``w_pos |p - p_pad|^2 + w_vel |v|^2 + w_theta theta^2 + w_omega omega^2``
  at the final state.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ._deck import Deck
from ._reference import Reference


def _f(v) -> Array:
    return jnp.asarray(v, dtype=jnp.result_type(float))


def _w(v, name: str, shape: tuple = (), positive: bool = False) -> Array:
    """A weight as an array, checked where it is concrete: the shape, finite, ``>= 0`` (``> 0``)."""
    a = _f(v)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}.")
    if isinstance(a, jax.core.Tracer):
        return a
    values = np.asarray(a)
    if not (np.all(np.isfinite(values)) and np.all(values > 0 if positive else values >= 0)):
        raise ValueError(f"{name} must be finite and {'> 0' if positive else '>= 0'}, got {values.tolist()}.")
    return a


class TrackingCost(eqx.Module):
    """Squared deviation from the reference position and velocity, and attitude.

    Attributes:
        reference: the reference on the control grid.
        w_pos: weight on position error (1/m^2 per step).
        w_vel: weight on velocity error (s^2/m^2 per step).
        w_theta: weight on attitude (1/rad^2 per step).
    """

    reference: Reference
    w_pos: Array
    w_vel: Array
    w_theta: Array

    def __init__(self, reference: Reference, w_pos=0.02, w_vel=0.02, w_theta=1.0):
        self.reference = reference
        self.w_pos, self.w_vel, self.w_theta = _w(w_pos, "w_pos"), _w(w_vel, "w_vel"), _w(w_theta, "w_theta")

    def __call__(self, x: Array, u: Array, t: Array) -> Array:
        dp = x[:2] - self.reference.xy[t]
        dv = x[3:5] - self.reference.vxy[t]
        return self.w_pos * dp @ dp + self.w_vel * dv @ dv + self.w_theta * x[2] ** 2


class EffortCost(eqx.Module):
    """Quadratic control effort about the hover control.

    Attributes:
        u_hover: the control about which effort is measured ``(m,)``.
        weights: per-control weights ``(m,)`` (1/N^2 and 1/(N m)^2 per step).
    """

    u_hover: Array
    weights: Array

    def __init__(self, u_hover, weights=(0.1, 1.0)):
        self.u_hover = _f(u_hover)
        self.weights = _w(weights, "weights", self.u_hover.shape)

    def __call__(self, x: Array, u: Array, t: Array) -> Array:
        du = u - self.u_hover
        return jnp.sum(self.weights * du * du)


class SmoothnessCost(eqx.Module):
    """Rotational jerk ``T omega / m`` and angular rate.

    Attributes:
        mass_kg: mass used to turn thrust into acceleration.
        w_jerk: weight on ``(T omega / m)^2`` (s^6/m^2 per step).
        w_omega: weight on ``omega^2`` (s^2/rad^2 per step).
    """

    mass_kg: Array
    w_jerk: Array
    w_omega: Array

    def __init__(self, mass_kg, w_jerk=0.01, w_omega=1.0):
        self.mass_kg = _w(mass_kg, "mass_kg", positive=True)
        self.w_jerk, self.w_omega = _w(w_jerk, "w_jerk"), _w(w_omega, "w_omega")

    def __call__(self, x: Array, u: Array, t: Array) -> Array:
        jerk = u[0] * x[5] / self.mass_kg
        return self.w_jerk * jerk**2 + self.w_omega * x[5] ** 2


class ClearanceCost(eqx.Module):
    """Smooth penalty for coming within ``margin_m`` of the deck (m^2 times ``weight``).

    Attributes:
        deck: the terrain and hull.
        weight: penalty weight (1/m^2 per step).
        margin_m: safety margin away from the pads.
        sharpness_per_m: softplus sharpness ``k``.
        pad_fade_m: distance from a pad's edge over which the margin fades out.
    """

    deck: Deck
    weight: Array
    margin_m: Array
    sharpness_per_m: Array
    pad_fade_m: Array

    def __init__(self, deck: Deck, weight=50.0, margin_m=2.0, sharpness_per_m=4.0, pad_fade_m=4.0):
        self.deck = deck
        self.weight, self.margin_m = _w(weight, "weight"), _w(margin_m, "margin_m")
        self.sharpness_per_m = _w(sharpness_per_m, "sharpness_per_m", positive=True)
        self.pad_fade_m = _w(pad_fade_m, "pad_fade_m", positive=True)

    def margin(self, x_m: Array) -> Array:
        """Margin at horizontal position ``x_m``: ``margin_m`` away from pads, 0 over them.

        It ramps linearly over ``pad_fade_m`` from a pad's edge. Being piecewise
        linear in ``x`` keeps the penalty convex in the state almost everywhere
        (a smooth fade would add negative curvature near the pads).
        """
        scale = jnp.ones_like(x_m)
        for pad in (self.deck.start_pad, self.deck.landing_pad):
            outside = jnp.maximum(jnp.abs(x_m - pad.x_m) - pad.half_width_m, 0.0)
            scale = jnp.minimum(scale, jnp.minimum(outside / self.pad_fade_m, 1.0))
        return self.margin_m * scale

    def __call__(self, x: Array, u: Array, t: Array) -> Array:
        return self.weight * self.deck.clearance_penalty(x, self.margin(x[0]), self.sharpness_per_m)


class RunningCost(eqx.Module):
    """Sum of the stage terms: ``l(x, u, t) = sum_i term_i(x, u, t)``."""

    terms: tuple

    def __init__(self, *terms):
        self.terms = tuple(terms)

    def __call__(self, x: Array, u: Array, t: Array) -> Array:
        return sum(term(x, u, t) for term in self.terms)

    def breakdown(self, x: Array, u: Array, t: Array) -> dict[str, Array]:
        """Each term's value, keyed by its class name."""
        return {type(term).__name__: term(x, u, t) for term in self.terms}


class LandingCost(eqx.Module):
    """Terminal cost ``l_f(x[H])``: land on the pad, still and upright.

    Attributes:
        target_xy: resting centre-of-mass position on the landing pad (m).
        w_pos, w_vel, w_theta, w_omega: weights on position (1/m^2), velocity
            (s^2/m^2), attitude (1/rad^2) and angular rate (s^2/rad^2).
    """

    target_xy: Array
    w_pos: Array
    w_vel: Array
    w_theta: Array
    w_omega: Array

    def __init__(self, target_xy, w_pos=200.0, w_vel=100.0, w_theta=100.0, w_omega=10.0):
        self.target_xy = _f(target_xy)
        self.w_pos, self.w_vel = _w(w_pos, "w_pos"), _w(w_vel, "w_vel")
        self.w_theta, self.w_omega = _w(w_theta, "w_theta"), _w(w_omega, "w_omega")

    def __call__(self, x: Array) -> Array:
        dp = x[:2] - self.target_xy
        return (
            self.w_pos * dp @ dp
            + self.w_vel * x[3:5] @ x[3:5]
            + self.w_theta * x[2] ** 2
            + self.w_omega * x[5] ** 2
        )
