"""The hand-tuned cascaded PD autopilot: hover, step response, the default flight."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrl_approx import Autopilot, Scenario, fly_autopilot, simulate
from jaxrl_approx.craft import Reference
from jaxrl_approx.craft.metrics import evaluate_flight


@pytest.fixture(scope="module")
def sc():
    return Scenario.default()


def hold(xy, H):
    """A reference that holds still at ``xy`` for ``H`` steps."""
    return Reference(xy=jnp.tile(jnp.asarray(xy), (H + 1, 1)), vxy=jnp.zeros((H + 1, 2)))


def test_hover_setpoint_is_held_exactly_in_the_model(sc):
    H = 50
    ap = Autopilot(hold([150.0, 100.0], H), sc.approx.params)
    x0 = jnp.array([150.0, 100.0, 0.0, 0.0, 0.0, 0.0])
    tr = simulate(sc.approx, x0, ap, H, sc.lower, sc.upper)
    np.testing.assert_allclose(tr.xs, jnp.tile(x0, (H + 1, 1)), atol=1e-12)
    np.testing.assert_allclose(tr.us, jnp.tile(sc.approx.params.hover_control, (H, 1)), atol=1e-12)


def test_step_response_settles(sc):
    H = 150  # 15 s
    target = jnp.array([155.0, 105.0])
    ap = Autopilot(hold(target, H), sc.approx.params)
    x0 = jnp.array([150.0, 100.0, 0.0, 0.0, 0.0, 0.0])
    tr = simulate(sc.approx, x0, ap, H, sc.lower, sc.upper)
    err = np.linalg.norm(np.asarray(tr.xs[:, :2] - target[None]), axis=1)
    assert err[-1] < 0.02  # m, after 15 s
    assert np.max(np.abs(np.asarray(tr.xs[-1, 3:]))) < 0.02  # at rest and upright
    assert np.max(err) <= err[0] + 0.1  # no large overshoot away from the target
    assert np.max(np.abs(np.asarray(tr.xs[:, 2]))) <= 0.6 + 0.05  # tilt stays near its limit


def test_controls_stay_in_the_actuator_box(sc):
    tr = fly_autopilot(sc, dynamics=sc.approx)
    us = np.asarray(tr.us)
    assert np.all(us >= np.asarray(sc.lower) - 1e-12) and np.all(us <= np.asarray(sc.upper) + 1e-12)


def test_default_flight_on_the_true_craft(sc):
    e = evaluate_flight(fly_autopilot(sc), sc)
    assert not e.collision and not e.stop_error
    assert e.series.touchdown_index is not None  # it lands on the pad, gently
    assert e.landing_error_m < 1.5  # m (0.65 m at the tuned gains)
    assert e.deviation_max_m < 1.5  # m (0.74 m): the sag from the model's wrong gravity
    assert 55.0 < e.duration_s <= 60.0


def test_gains_are_arrays_no_recompile(sc):
    H = 20
    x0 = jnp.array([150.0, 100.0, 0.0, 0.0, 0.0, 0.0])

    @eqx.filter_jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def final(ap):
        return simulate(sc.approx, x0, ap, H, sc.lower, sc.upper).xs[-1]

    ref = hold([152.0, 101.0], H)
    a = final(Autopilot(ref, sc.approx.params, kp_pos=1.0))
    b = final(Autopilot(ref, sc.approx.params, kp_pos=2.0))
    assert not np.allclose(a, b)
    # Gradient of the final position error with respect to a gain is finite.
    g = jax.grad(lambda k: jnp.sum((final(Autopilot(ref, sc.approx.params, kp_pos=k))[:2] - ref.xy[-1]) ** 2))(1.0)
    assert np.isfinite(g)


def test_bad_gains_are_named(sc):
    with pytest.raises(ValueError, match="kd_theta"):
        Autopilot(sc.reference, sc.approx.params, kd_theta=-1.0)
    with pytest.raises(ValueError, match="kp_pos"):
        Autopilot(sc.reference, sc.approx.params, kp_pos=(1.0, 2.0, 3.0))
    with pytest.raises(TypeError, match="params"):
        Autopilot(sc.reference, sc.true)
