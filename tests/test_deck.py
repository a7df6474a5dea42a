import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrl_approx.craft import Deck, Pad, default_deck


def flat_deck(hull=None):
    return Deck([(-50.0, 0.0), (50.0, 0.0)], Pad(-40.0, 5.0), Pad(40.0, 5.0), hull)


def vee_deck():
    # A valley: slopes of 45 degrees meeting at (0, 0), flat pads at height 10.
    return Deck([(-30.0, 10.0), (-10.0, 10.0), (0.0, 0.0), (10.0, 10.0), (30.0, 10.0)],
                Pad(-20.0, 5.0), Pad(20.0, 5.0), [[0.0, 0.0]])


def test_point_signed_distance_flat():
    d = flat_deck()
    assert float(d.point_signed_distance(jnp.array([3.0, 4.0]))) == pytest.approx(4.0)
    assert float(d.point_signed_distance(jnp.array([3.0, -2.5]))) == pytest.approx(-2.5)
    # beyond the ends the terrain continues flat
    assert float(d.point_signed_distance(jnp.array([80.0, 7.0]))) == pytest.approx(7.0)


def test_point_signed_distance_vee():
    d = vee_deck()
    # above the valley bottom: the nearest points are on both slopes, at distance y / sqrt(2)
    assert float(d.point_signed_distance(jnp.array([0.0, 4.0]))) == pytest.approx(4.0 / np.sqrt(2))
    p = jnp.array([-8.0, 5.0])  # the slope is y = -x here: signed distance (y + x)/sqrt(2) = -3/sqrt(2)
    assert float(d.point_signed_distance(p)) == pytest.approx(-3.0 / np.sqrt(2))


def test_convex_corner_uses_vertex_distance():
    d = vee_deck()
    # (-12, 12) lies above the flat part left of the corner (-10, 10): distance 2 straight down.
    assert float(d.point_signed_distance(jnp.array([-12.0, 12.0]))) == pytest.approx(2.0)
    # (-9, 12) is beyond both segments' ends near the corner: distance to the corner itself
    # (the slope's closest point is the corner since (p - a).(b - a) < 0 there).
    assert float(d.point_signed_distance(jnp.array([-9.0, 12.0]))) == pytest.approx(np.hypot(1.0, 2.0))


def test_hull_clearance_and_collision_with_rotation():
    hull = [[-1.0, -0.5], [1.0, -0.5], [1.0, 0.5], [-1.0, 0.5]]
    d = flat_deck(hull)
    upright = jnp.array([0.0, 2.0, 0.0, 0.0, 0.0, 0.0])
    assert float(d.clearance(upright)) == pytest.approx(1.5)
    tilted = upright.at[2].set(np.pi / 2)  # long axis vertical: lowest corner at y = 2 - 1
    assert float(d.clearance(tilted)) == pytest.approx(1.0)
    assert not bool(d.collides(upright))
    assert bool(d.collides(upright.at[1].set(0.4)))
    assert not bool(d.collides(upright.at[1].set(0.5 + 1e-9)))


def test_clearance_penalty_is_smooth_and_small_far_away():
    d = default_deck()
    far = jnp.array([60.0, 30.0, 0.0, 0.0, 0.0, 0.0])
    assert float(d.clearance_penalty(far)) < 1e-20
    near = jnp.array([60.0, 9.2, 0.1, 0.0, 0.0, 0.0])
    g = jax.grad(d.clearance_penalty)(near)
    eps = 1e-6
    fd = (d.clearance_penalty(near.at[1].add(eps)) - d.clearance_penalty(near.at[1].add(-eps))) / (2 * eps)
    assert float(g[1]) < 0  # rising reduces the penalty
    np.testing.assert_allclose(g[1], fd, rtol=1e-6)
    # monotone: deeper is worse
    vals = [float(d.clearance_penalty(near.at[1].set(y))) for y in (12.0, 10.0, 9.0, 8.5)]
    assert vals == sorted(vals)


def test_default_deck_has_a_climb_and_pads():
    d = default_deck()
    assert float(d.height(jnp.array(110.0))) >= 30.0  # the block that forces a climb
    assert float(d.pad_height(d.start_pad)) == 0.0
    np.testing.assert_allclose(d.landing_xy, [250.0, 18.7])


@pytest.mark.parametrize(
    "vertices, start, landing, match",
    [
        ([(0.0, 0.0), (0.0, 1.0)], Pad(0.0, 1.0), Pad(0.0, 1.0), "strictly increasing"),
        ([(0.0, 0.0), (10.0, 0.0)], Pad(-5.0, 1.0), Pad(5.0, 1.0), "start_pad .* off the terrain"),
        ([(0.0, 0.0), (10.0, 0.0)], Pad(2.0, 1.0), Pad(9.5, 1.0), "landing_pad .* off the terrain"),
        ([(0.0, 0.0), (10.0, 5.0)], Pad(2.0, 1.0), Pad(8.0, 1.0), "not on flat terrain"),
        ([(0.0, 0.0)], Pad(2.0, 1.0), Pad(8.0, 1.0), "shape"),
    ],
)
def test_bad_decks_are_rejected_with_a_reason(vertices, start, landing, match):
    with pytest.raises(ValueError, match=match):
        Deck(vertices, start, landing)


def test_bad_pad():
    with pytest.raises(ValueError, match="half_width_m"):
        Pad(1.0, 0.0)


def test_deck_contact_rests_gentle_pad_touchdowns_and_leaves_crashes():
    from jaxrl_approx.craft import DeckContact

    d = flat_deck([[-1.0, -0.5], [1.0, -0.5], [1.0, 0.5], [-1.0, 0.5]])

    def fall(x, u, t):  # plain kinematics: move by the velocity for one step
        return x.at[:2].add(x[3:5])

    ground = DeckContact(fall, d)
    gentle = jnp.array([40.5, 1.0, 0.1, 0.2, -0.8, 0.0])  # over the landing pad, 0.8 m/s down
    np.testing.assert_allclose(ground(gentle, jnp.zeros(2), 0), [40.7, 0.5, 0.0, 0.0, 0.0, 0.0], atol=1e-12)
    hard = gentle.at[4].set(-3.0)
    out = ground(hard, jnp.zeros(2), 0)
    assert bool(d.collides(out))  # left inside the deck: a crash
    off_pad = gentle.at[0].set(0.0)
    assert bool(d.collides(ground(off_pad, jnp.zeros(2), 0)))
    flying = jnp.array([0.0, 5.0, 0.0, 1.0, -1.0, 0.0])
    np.testing.assert_allclose(ground(flying, jnp.zeros(2), 0), fall(flying, None, 0))


def test_footprint_penalty_is_convex_in_position():
    d = default_deck()
    hess = jax.hessian(d.clearance_penalty)
    for x, y in [(60.0, 9.0), (96.0, 41.0), (243.0, 18.8), (25.0, 5.0)]:
        ev = np.linalg.eigvalsh(np.asarray(hess(jnp.array([x, y, 0.3, 1.0, 0.0, 0.0]))))
        assert ev.min() > -1e-9, (x, y, ev)
