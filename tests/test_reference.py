import numpy as np
import pytest

from jaxrl_approx.craft import Waypoints, default_waypoints, resample


def test_curve_passes_through_waypoints_at_their_times():
    wp = Waypoints([0.0, 2.0, 5.0], [(0.0, 0.0), (4.0, 2.0), (10.0, 0.0)])
    ref = resample(wp, 0.1)
    assert ref.horizon == 50
    np.testing.assert_allclose(ref.xy[0], [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(ref.xy[20], [4.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(ref.xy[50], [10.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(ref.vxy[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(ref.vxy[50], 0.0, atol=1e-12)


def test_velocity_is_the_derivative_of_position():
    ref = resample(default_waypoints(), 0.01)
    xy, v = np.asarray(ref.xy), np.asarray(ref.vxy)
    fd = (xy[2:] - xy[:-2]) / 0.02
    # C1 curve: a central difference straddling a knot is O(h) off (second derivative jumps)
    np.testing.assert_allclose(v[1:-1], fd, atol=1e-2)


def test_default_reference_is_about_a_minute_and_300_m():
    ref = resample(default_waypoints(), 0.1)
    assert ref.horizon == 600
    assert 250.0 < float(ref.length_m) < 350.0


def test_holds_still_past_the_last_waypoint():
    wp = Waypoints([0.0, 1.0], [(0.0, 0.0), (1.0, 1.0)])
    ref = resample(wp, 0.1, horizon=20)
    np.testing.assert_allclose(ref.xy[10:], np.tile([1.0, 1.0], (11, 1)), atol=1e-12)
    np.testing.assert_allclose(ref.vxy[11:], 0.0)


@pytest.mark.parametrize(
    "t, xy, match",
    [
        ([0.0, 2.0, 1.0], [(0, 0), (1, 1), (2, 2)], "time order: waypoint 2"),
        ([1.0, 2.0], [(0, 0), (1, 1)], "t_s = 0"),
        ([0.0, 1.0], [(0, 0)], "shape"),
        ([0.0, float("nan")], [(0, 0), (1, 1)], "finite"),
    ],
)
def test_bad_waypoints(t, xy, match):
    with pytest.raises(ValueError, match=match):
        Waypoints(t, xy)


def test_bad_resampling_arguments():
    wp = default_waypoints()
    with pytest.raises(ValueError, match="dt_s"):
        resample(wp, 0.0)
    with pytest.raises(ValueError, match="horizon"):
        resample(wp, 0.1, horizon=0)
