"""The chapter-5 criteria on hand-made trajectories with known answers.

Trajectories are built directly with numpy on the default scenario's deck; they
need not be dynamically consistent. Tolerances: exact identities to 1e-9;
finite-difference approximations to the stated relative error of the stencil.
"""

import math

import numpy as np
import pytest

from jaxrl_approx import Scenario, Trajectory
from jaxrl_approx.craft import resample
from jaxrl_approx.craft.metrics import METRIC_KEYS, Thresholds, evaluate, evaluate_flight, evaluate_series

DT = 0.1


@pytest.fixture(scope="module")
def sc():
    return Scenario.default()


def traj(p, v, theta=None, omega=None, us=None):
    """A Trajectory from positions (K+1, 2), velocities (K+1, 2), and optional attitude/controls."""
    K1 = p.shape[0]
    theta = np.zeros(K1) if theta is None else np.broadcast_to(theta, (K1,))
    omega = np.zeros(K1) if omega is None else np.broadcast_to(omega, (K1,))
    xs = np.column_stack([p[:, 0], p[:, 1], theta, v[:, 0], v[:, 1], omega])
    return Trajectory(xs=xs, us=us)


def straight(K=100, start=(20.0, 100.0), vel=(5.0, 0.0), theta=-0.3, thrust=10.0, torque=0.5):
    t = np.arange(K + 1) * DT
    p = np.asarray(start)[None] + t[:, None] * np.asarray(vel)[None]
    v = np.tile(np.asarray(vel), (K + 1, 1))
    us = np.tile([thrust, torque], (K, 1))
    return traj(p, v, theta=theta, us=us)


def test_keys_and_plain_python_types(sc):
    m = evaluate(straight(), sc)
    assert tuple(m) == METRIC_KEYS
    assert isinstance(m["stop_error"], bool) and isinstance(m["collision"], bool)
    assert all(type(m[k]) is float for k in METRIC_KEYS[2:])


def test_straight_line_at_constant_speed(sc):
    K, speed, theta, thrust = 100, 5.0, -0.3, 10.0
    tr = straight(K=K, vel=(speed, 0.0), theta=theta, thrust=thrust)
    m = evaluate(tr, sc)
    assert m["length_m"] == pytest.approx(speed * K * DT, rel=1e-12)
    assert m["duration_s"] == pytest.approx(K * DT)
    assert m["mean_jerk_m_s3"] == pytest.approx(0.0, abs=1e-9)
    # P = T b(theta).v with b = (-sin theta, cos theta): T * speed * sin(0.3), for K dt seconds.
    assert m["work_thrust_J"] == pytest.approx(thrust * speed * math.sin(0.3) * K * DT, rel=1e-12)
    assert m["work_torque_J"] == 0.0  # omega = 0
    assert m["theta_std_rad"] == pytest.approx(0.0, abs=1e-15)
    assert m["omega_std_rad_s"] == 0.0
    assert not m["stop_error"] and not m["collision"]
    # Deviation against the reference on the same grid (first 10 s of the default flight).
    ref = np.asarray(resample(sc.waypoints, DT, K).xy)
    d = np.linalg.norm(np.asarray(tr.xs)[:, :2] - ref, axis=1)
    assert m["deviation_mean_m"] == pytest.approx(d.mean(), rel=1e-12)
    assert m["deviation_max_m"] == pytest.approx(d.max(), rel=1e-12)
    end = np.asarray(tr.xs)[-1, :2]
    assert m["landing_error_m"] == pytest.approx(np.linalg.norm(end - np.array([250.0, 18.7])), rel=1e-12)


def test_series_and_energy(sc):
    tr = straight(K=40, thrust=10.0, theta=-0.3)
    s = evaluate_series(tr, sc)
    assert s.time_s.shape == (41,) and s.step_time_s.shape == (40,) and s.jerk_m_s3.shape == (38,)
    np.testing.assert_allclose(s.jerk_time_s[0], 1.5 * DT)
    np.testing.assert_allclose(s.speed_m_s, 5.0)
    np.testing.assert_allclose(s.work_thrust_J, 10.0 * 5.0 * math.sin(0.3) * DT, rtol=1e-12)
    assert s.energy_thrust_J == pytest.approx(np.sum(s.work_thrust_J))
    # Flying backwards: the net work is negative, the energy spent is the same.
    back = straight(K=40, vel=(-5.0, 0.0), start=(200.0, 100.0), theta=-0.3)
    sb = evaluate_series(back, sc)
    assert float(np.sum(sb.work_thrust_J)) == pytest.approx(-s.energy_thrust_J)
    assert sb.energy_thrust_J == pytest.approx(s.energy_thrust_J)


def test_circle_jerk_and_length(sc):
    r, w, K = 10.0, 0.5, 125
    t = np.arange(K + 1) * DT
    c = np.array([150.0, 100.0])
    p = c[None] + r * np.column_stack([np.cos(w * t), np.sin(w * t)])
    v = r * w * np.column_stack([-np.sin(w * t), np.cos(w * t)])
    m = evaluate(traj(p, v, us=np.tile([9.0, 0.0], (K, 1))), sc)
    # The 3rd difference of r e^{iwt} is r w^3 (sinc(w dt / 2))^3: 3e-4 relative at w dt = 0.05.
    assert m["mean_jerk_m_s3"] == pytest.approx(r * w**3, rel=1e-3)
    assert m["length_m"] == pytest.approx(r * w * K * DT, rel=1e-3)
    assert not m["stop_error"] and not m["collision"]
    # Thrust along y, velocity tangent: P = T vy, which integrates to ~T (y_end - y_0).
    assert m["work_thrust_J"] == pytest.approx(9.0 * np.sum(v[:-1, 1]) * DT, rel=1e-12)


def test_hover_has_no_length_no_work_and_is_a_stop(sc):
    K = 50
    p = np.tile([150.0, 100.0], (K + 1, 1))
    m = evaluate(traj(p, np.zeros((K + 1, 2)), us=np.tile([9.0, 0.0], (K, 1))), sc)
    assert m["length_m"] == 0.0 and m["work_thrust_J"] == 0.0 and m["work_torque_J"] == 0.0
    assert m["mean_jerk_m_s3"] == 0.0
    assert m["stop_error"]  # in the air, off the start pad, not moving


def _climb_then_cruise(hold_steps):
    """At rest on the start pad, climb at 2 m/s for 5 s, hold still, then cruise at 5 m/s."""
    rest = np.array([5.0, 0.7])
    ps, vs = [rest], [np.zeros(2)]
    for _ in range(50):
        ps.append(ps[-1] + DT * np.array([0.0, 2.0]))
        vs.append(np.array([0.0, 2.0]))
    for _ in range(hold_steps):
        ps.append(ps[-1].copy())
        vs.append(np.zeros(2))
    for _ in range(30):
        ps.append(ps[-1] + DT * np.array([5.0, 0.0]))
        vs.append(np.array([5.0, 0.0]))
    return traj(np.array(ps), np.array(vs))


def test_stop_error(sc):
    assert evaluate(_climb_then_cruise(hold_steps=10), sc)["stop_error"]
    flown = evaluate_flight(_climb_then_cruise(hold_steps=0), sc)
    assert not flown.stop_error  # resting on the start pad before lift-off is not a stop
    assert not flown.collision  # nor is sitting on the pad
    assert flown.series.lift_index == 6  # 0.2 m per step: 1.2 m is the first height above 1 m
    # A stop slower than a looser threshold is caught, a strict one misses it.
    slow = _climb_then_cruise(hold_steps=10)
    xs = np.asarray(slow.xs).copy()
    xs[51:61, 4] = 0.03
    assert evaluate(Trajectory(xs=xs, us=None), sc)["stop_error"]
    assert not evaluate(Trajectory(xs=xs, us=None), sc, stop_speed_m_s=0.01)["stop_error"]


def test_never_leaving_the_start_pad_is_a_stop(sc):
    K = 20
    p = np.tile([5.0, 0.7], (K + 1, 1))
    assert evaluate(traj(p, np.zeros((K + 1, 2))), sc)["stop_error"]


def _descent(vy, K=140):
    t = np.arange(K + 1) * DT
    p = np.column_stack([np.full(K + 1, 250.0), 18.7 + 5.03 + vy * t])
    return traj(p, np.tile([0.0, vy], (K + 1, 1)), us=np.tile([9.0, 0.0], (K, 1)))


def test_gentle_landing_on_the_pad(sc):
    e = evaluate_flight(_descent(-0.5), sc)
    # Touchdown: first sample within contact_tol_m = 0.1 m of the pad: y <= 18.8, k = 99.
    assert e.series.touchdown_index == 99 and e.series.end_index == 99
    assert not e.collision and not e.stop_error
    assert e.duration_s == pytest.approx(9.9)
    assert e.landing_error_m == pytest.approx(5.03 - 0.05 * 99, abs=1e-9)  # 0.08 m above rest
    assert e.length_m == pytest.approx(0.5 * 9.9, rel=1e-9)
    # What follows touchdown (here the craft sinks through the pad) is not evaluated.
    assert e.series.time_s.shape == (100,)


def test_crash_into_the_pad(sc):
    e = evaluate_flight(_descent(-3.0, K=40), sc)
    assert e.collision
    # The flight ends at the first sample below the pad (clearance < 0: y = 23.73 - 3 t < 18.7 at t = 1.7 s),
    # where the real system's crash test ends the trial, not at the end of the record (4 s).
    assert e.series.touchdown_index is None and e.duration_s == pytest.approx(1.7)


def test_crash_into_the_block(sc):
    # Level flight at 20 m into the block (x 95..120, 40 m tall).
    tr = straight(K=100, start=(60.0, 20.0), vel=(5.0, 0.0), theta=0.0)
    assert evaluate(tr, sc)["collision"]


def test_collision_between_samples(sc):
    # Two samples on either side of the block, both clear of the deck: the
    # straight line between them goes through it.
    p = np.array([[70.0, 30.0], [130.0, 30.0]])
    v = np.tile([600.0, 0.0], (2, 1))
    tr = traj(p, v)
    assert evaluate(tr, sc)["collision"]
    assert not evaluate(tr, sc, collision_substeps=1)["collision"]


def test_state_log_without_controls(sc):
    tr = straight(K=30)
    m_states = evaluate(Trajectory(xs=tr.xs, us=None), sc)
    m_full = evaluate(tr, sc)
    assert math.isnan(m_states["work_thrust_J"]) and math.isnan(m_states["work_torque_J"])
    for k in METRIC_KEYS:
        if not k.startswith("work"):
            assert m_states[k] == m_full[k]


def test_bad_input_names_the_argument(sc):
    tr = straight(K=10)
    with pytest.raises(ValueError, match="trajectory.xs"):
        evaluate(Trajectory(xs=np.zeros((11, 5)), us=None), sc)
    with pytest.raises(ValueError, match="trajectory.us"):
        evaluate(Trajectory(xs=tr.xs, us=np.zeros((9, 2))), sc)
    xs = np.asarray(tr.xs).copy()
    xs[4, 1] = np.nan
    with pytest.raises(ValueError, match="sample 4"):
        evaluate(Trajectory(xs=xs, us=None), sc)
    with pytest.raises(TypeError, match="Trajectory"):
        evaluate(np.zeros((11, 6)), sc)
    with pytest.raises(ValueError, match="stop_speed_m_s"):
        Thresholds(stop_speed_m_s=-1.0)
