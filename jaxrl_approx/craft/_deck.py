r"""The deck: piecewise-linear terrain, pads, hull, signed distance and clearance.

The terrain is the polyline through ``vertices (N, 2)`` (metres, ``x`` strictly
increasing), extended flat beyond its ends. A point's signed distance is its
Euclidean distance to the polyline, positive above the terrain and negative
below it. The craft's hull is a few body-frame points (the corners of a box
and two landing feet); the hull's signed distance is the smallest over its
points, and the hull collides when that is negative.

[`Deck.clearance_penalty`][jaxrl_approx.craft.Deck.clearance_penalty] is a smooth function of the state, usable
inside a differentiable cost: ``softplus(s (margin - g)) / s`` squared, summed
over the vertical gaps ``g`` under the craft's footprint
([`Deck.footprint_clearance`][jaxrl_approx.craft.Deck.footprint_clearance]), so it is ~0 well clear of the deck and
grows quadratically inside the safety margin. It uses vertical gaps rather
than the Euclidean distance so that it stays convex in the state.

[`DeckContact`][jaxrl_approx.craft.DeckContact] gives a dynamics a ground: a craft that comes down on a
pad gently enough comes to rest on it (and can take off again); any other
contact leaves the state inside the deck, where a real system's crash test
([`Deck.collides`][jaxrl_approx.craft.Deck.collides]) ends the trial.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array


class Pad(eqx.Module):
    """A flat pad on the terrain: centre ``x_m`` and half width ``half_width_m``."""

    x_m: float = eqx.field(static=True)
    half_width_m: float = eqx.field(static=True)

    def __check_init__(self):
        if not np.isfinite(self.x_m):
            raise ValueError(f"Pad x_m must be finite, got {self.x_m}.")
        if not self.half_width_m > 0:
            raise ValueError(f"Pad half_width_m must be > 0, got {self.half_width_m}.")


def default_hull() -> np.ndarray:
    """Body-frame hull points (m): box corners (2 m x 1 m) and two feet."""
    return np.array(
        [[-1.0, -0.5], [1.0, -0.5], [1.0, 0.5], [-1.0, 0.5], [-0.7, -0.7], [0.7, -0.7]]
    )


class Deck(eqx.Module):
    """Terrain, start and landing pads, and the craft's hull points.

    Attributes:
        vertices: terrain polyline ``(N, 2)`` in metres, ``x`` strictly increasing.
        start_pad: where the flight begins.
        landing_pad: where it must end.
        hull: body-frame hull points ``(P, 2)`` in metres; the centre of mass is
            the origin and ``+y`` is the thrust axis.
    """

    vertices: Array
    start_pad: Pad
    landing_pad: Pad
    hull: Array

    def __init__(self, vertices, start_pad: Pad, landing_pad: Pad, hull=None):
        v = np.asarray(vertices, dtype=float)
        if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 2:
            raise ValueError(f"vertices must have shape (N >= 2, 2), got {v.shape}.")
        if not np.all(np.isfinite(v)):
            raise ValueError("vertices must be finite.")
        if not np.all(np.diff(v[:, 0]) > 0):
            bad = int(np.argmin(np.diff(v[:, 0]) > 0)) + 1
            raise ValueError(
                f"vertices must have strictly increasing x; vertex {bad} (x = {v[bad, 0]}) "
                f"does not come after vertex {bad - 1} (x = {v[bad - 1, 0]})."
            )
        for name, pad in (("start_pad", start_pad), ("landing_pad", landing_pad)):
            if not isinstance(pad, Pad):
                raise TypeError(f"{name} must be a Pad, got {type(pad).__name__}.")
            lo, hi = pad.x_m - pad.half_width_m, pad.x_m + pad.half_width_m
            if lo < v[0, 0] or hi > v[-1, 0]:
                raise ValueError(
                    f"{name} spans x in [{lo}, {hi}] m, off the terrain [{v[0, 0]}, {v[-1, 0]}] m; "
                    "move the pad or extend the terrain."
                )
            xs = np.concatenate([[lo, hi], v[(v[:, 0] > lo) & (v[:, 0] < hi), 0]])
            hs = np.interp(xs, v[:, 0], v[:, 1])
            if np.ptp(hs) > 1e-9:
                raise ValueError(
                    f"{name} at x = {pad.x_m} m is not on flat terrain (heights {hs.min()}..{hs.max()} m); "
                    "place it on a level segment."
                )
        h = default_hull() if hull is None else np.asarray(hull, dtype=float)
        if h.ndim != 2 or h.shape[1] != 2 or h.shape[0] < 1:
            raise ValueError(f"hull must have shape (P >= 1, 2), got {h.shape}.")
        self.vertices = jnp.asarray(v)
        self.start_pad = start_pad
        self.landing_pad = landing_pad
        self.hull = jnp.asarray(h)

    # -- geometry --------------------------------------------------------
    def height(self, x_m: Array) -> Array:
        """Terrain height under ``x_m`` (flat beyond the ends)."""
        return jnp.interp(x_m, self.vertices[:, 0], self.vertices[:, 1])

    def pad_height(self, pad: Pad) -> Array:
        return self.height(jnp.asarray(pad.x_m, self.vertices.dtype))

    def point_signed_distance(self, p: Array) -> Array:
        """Signed distance (m) of a point ``(2,)``: ``> 0`` above the terrain."""
        v = self.vertices
        big = jnp.asarray(1e6, v.dtype)
        # Flat extensions beyond the ends so the polyline covers every x.
        a = jnp.concatenate([v[:1] - jnp.stack([big, 0.0 * big])[None], v], axis=0)
        b = jnp.concatenate([v, v[-1:] + jnp.stack([big, 0.0 * big])[None]], axis=0)
        ab = b - a
        s = jnp.clip(jnp.sum((p[None] - a) * ab, axis=1) / jnp.sum(ab * ab, axis=1), 0.0, 1.0)
        closest = a + s[:, None] * ab
        d2 = jnp.min(jnp.sum((p[None] - closest) ** 2, axis=1))
        # sqrt with a safe gradient at 0.
        d = jnp.sqrt(jnp.maximum(d2, 1e-24))
        above = p[1] >= self.height(p[0])
        return jnp.where(above, d, -d)

    def hull_points(self, state: Array) -> Array:
        """World-frame hull points ``(P, 2)`` for a state ``(x, y, theta, ...)``."""
        c, s = jnp.cos(state[2]), jnp.sin(state[2])
        rot = jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])
        return state[None, :2] + self.hull @ rot.T

    def clearance(self, state: Array) -> Array:
        """Hull signed distance (m): the smallest over the hull points."""
        return jnp.min(jax.vmap(self.point_signed_distance)(self.hull_points(state)))

    @eqx.filter_jit
    def clearances(self, states: Array) -> Array:
        """``clearance`` of each state of ``states`` ``(N, n)``: ``(N,)``, one compiled program (evaluated op by op,
        ``clearance`` under ``vmap`` is some thirty small programs, each compiled on a first run)."""
        return jax.vmap(self.clearance)(states)

    def collides(self, state: Array) -> Array:
        """True when any hull point is below the terrain surface."""
        return self.clearance(state) < 0.0

    def footprint_clearance(self, state: Array) -> Array:
        """Vertical gaps (m) under the craft's footprint, ``(F,)``.

        For footprint offsets ``dx`` spanning the hull's width, the gap is
        ``y - reach - h(x + dx)``, with ``reach`` the hull's lowest point below the
        centre. It ignores the attitude, so it is (piecewise) linear in the
        position: a penalty that is convex in the gap stays convex in the state,
        which keeps DDP's cost Hessians positive semi-definite (the Euclidean
        distance to a corner is not).
        """
        half = jnp.max(jnp.abs(self.hull[:, 0]))
        offsets = jnp.linspace(-1.0, 1.0, 5) * half
        reach = -jnp.min(self.hull[:, 1])
        return state[1] - reach - self.height(state[0] + offsets)

    def clearance_penalty(self, state: Array, margin_m=2.0, sharpness_per_m=4.0) -> Array:
        """Smooth penalty (m^2): ``sum_f (softplus(k (margin - g_f)) / k)^2`` over the footprint gaps ``g_f``."""
        g = self.footprint_clearance(state)
        z = jax.nn.softplus(sharpness_per_m * (margin_m - g)) / sharpness_per_m
        return jnp.sum(z * z)

    @property
    def landing_xy(self) -> Array:
        """Centre of mass position when resting on the landing pad."""
        return self.resting_xy(self.landing_pad)

    @property
    def start_xy(self) -> Array:
        return self.resting_xy(self.start_pad)

    def resting_xy(self, pad: Pad) -> Array:
        """Centre-of-mass position of the upright craft resting on ``pad``."""
        lowest = -jnp.min(self.hull[:, 1])
        return jnp.stack([jnp.asarray(pad.x_m, self.vertices.dtype), self.pad_height(pad) + lowest])


def default_deck() -> Deck:
    """The default deck: a start pad, a ramp, a tall block to climb over, a valley,
    and a landing pad on a raised plateau (about 300 m end to end)."""
    vertices = [
        (-20.0, 0.0), (12.0, 0.0),      # start pad around x = 5
        (35.0, 8.0), (80.0, 8.0),       # ramp and shelf
        (95.0, 40.0), (120.0, 40.0),    # the block that forces a climb
        (135.0, 8.0), (170.0, 8.0),
        (185.0, 0.0), (215.0, 0.0),     # valley
        (230.0, 18.0), (265.0, 18.0),   # landing plateau, pad around x = 250
        (280.0, 18.0), (300.0, 30.0),
    ]
    return Deck(vertices, start_pad=Pad(5.0, 5.0), landing_pad=Pad(250.0, 6.0))


LANDING_SPEED_M_S = 1.5
"""Largest descent speed of a gentle touchdown (the real craft's undercarriage; the metrics use it too)."""


class DeckContact(eqx.Module):
    """A dynamics with a ground: gentle touchdowns on a pad come to rest there.

    After each step of ``dynamics``, if the hull is below the terrain while the
    centre is over a pad, descending no faster than ``landing_speed_m_s`` and
    tilted less than ``max_tilt_rad``, the craft rests on the pad: upright, at
    the pad's resting height, at rest (its ``x`` is kept). Any other contact is
    left as it is (a crash). A craft resting on a pad lifts off when its thrust
    beats its weight.
    """

    dynamics: object
    deck: Deck
    landing_speed_m_s: float = LANDING_SPEED_M_S
    max_tilt_rad: float = 0.3

    def __call__(self, x: Array, u: Array, t) -> Array:
        x_next = self.dynamics(x, u, t)
        deck = self.deck
        touching = deck.clearance(x_next) < 0.0
        gentle = (x_next[4] >= -self.landing_speed_m_s) & (jnp.abs(x_next[2]) <= self.max_tilt_rad)
        rest_y = -jnp.min(deck.hull[:, 1])
        out = x_next
        for pad in (deck.start_pad, deck.landing_pad):
            over = jnp.abs(x_next[0] - pad.x_m) <= pad.half_width_m
            rest = jnp.stack([x_next[0], deck.pad_height(pad) + rest_y, 0.0 * x_next[2],
                              0.0 * x_next[3], 0.0 * x_next[4], 0.0 * x_next[5]])
            out = jnp.where(touching & gentle & over, rest, out)
        return out
