"""The pilot's seat: the true craft flown from the keyboard, headless (Agg), with key events fed to the window."""

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.backend_bases import KeyEvent  # noqa: E402

from jaxrl_approx import Policy, Scenario, cli, trajectory_cost  # noqa: E402
from jaxrl_approx.craft import io  # noqa: E402
from jaxrl_approx.pilots import KEYS, DemonstrationPilot, KeyboardPilot, fly_pilots  # noqa: E402
from jaxrl_approx.report.plotting import FlightWindow  # noqa: E402

HOP = str(Path(__file__).parent / "data" / "hop.toml")


@pytest.fixture(scope="module")
def hop():
    return Scenario.from_file(HOP)


def key(window, kind, name):
    event = f"key_{kind}_event"
    window.fig.canvas.callbacks.process(event, KeyEvent(event, window.fig.canvas, name))


def fly_a_hop(window, steps=(25, 20, 15)):
    """Climb, tilt right while climbing, then level off: what a person might press."""
    key(window, "press", "up")
    for _ in range(steps[0]):
        window.step()
    key(window, "press", "right")
    for _ in range(steps[1]):
        window.step()
    key(window, "release", "right")
    key(window, "release", "up")
    for _ in range(steps[2]):
        window.step()


def test_key_events_fly_the_true_craft_and_the_file_replays_the_flight(hop, tmp_path):
    seat = KeyboardPilot(hop)
    window = FlightWindow(seat)
    window.step()
    assert seat.status == "waiting" and seat.step == 0  # the clock starts at the first key
    fly_a_hop(window)
    assert seat.status == "flying" and seat.step == 60
    x = seat.state
    assert x[1] > hop.x0[1] + 2.0 and x[0] > hop.x0[0] + 1.0  # it climbed, and tilting right moved it right
    assert np.all(seat.controls() >= np.asarray(hop.lower)) and np.all(seat.controls() <= np.asarray(hop.upper))
    key(window, "press", "q")
    assert seat.status == "stopped" and not window.step() and seat.step == 60
    window.fig.canvas.draw()

    path = seat.write(tmp_path / "flight.dat")
    us, dt = io.read_controls(path)
    assert us.shape == (hop.horizon, 2) and dt == pytest.approx(hop.dt_s)
    assert np.all(us[60:] == np.clip(0.0, hop.lower, hop.upper))  # motors off after the stop
    # Replayed open loop on the real system, the file flies exactly what the seat flew.
    (flight,) = hop.real_system().run([Policy.open_loop(us, np.zeros((hop.horizon + 1, 6)))])
    np.testing.assert_allclose(flight.xs[:61], np.stack(seat.xs), rtol=1e-9, atol=1e-9)


def test_the_recorded_file_is_a_demonstration_for_run_and_evaluate(hop, tmp_path, capsys):
    seat = KeyboardPilot(hop)
    window = FlightWindow(seat)
    fly_a_hop(window)
    path = seat.write(tmp_path / "flight.dat")
    (result,) = fly_pilots(hop, [DemonstrationPilot(path)]).values()
    assert cli.main(["evaluate", str(path), "--scenario", HOP]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["kind"] == "controls" and out["steps"] == hop.horizon
    np.testing.assert_allclose(out["real_cost"], result.cost, rtol=1e-12)
    us, _ = io.read_controls(path)
    (flight,) = hop.real_system().run([Policy.open_loop(us, np.zeros((hop.horizon + 1, 6)))])
    np.testing.assert_allclose(result.cost, float(trajectory_cost(hop.running_cost, hop.terminal_cost, flight.xs,
                                                                  flight.us)), rtol=1e-9)


def test_a_crash_ends_the_flight(hop):
    seat = KeyboardPilot(hop)
    seat.press("up")  # climb for 2 s ...
    for _ in range(20):
        seat.tick()
    seat.release("up")  # ... then drop, tilted, back onto the ground
    seat.press("down")
    seat.press("right")
    for _ in range(hop.horizon):
        if not seat.tick():
            break
    assert seat.status == "crashed" and 20 < seat.step < hop.horizon
    assert not seat.tick() and seat.controls().shape == (hop.horizon, 2)


def test_trim_keys_and_unknown_keys(hop):
    seat = KeyboardPilot(hop)
    trim = seat.trim_N
    seat.press("w")
    seat.press("w")
    seat.press("s")
    assert seat.trim_N == pytest.approx(trim + seat.trim_step * seat.hover_N)
    seat.press("x")
    seat.press(None)
    assert seat.status == "flying" and set(KEYS) >= {"up", "down", "left", "right", "w", "s", "q"}


def test_jaxrl_approx_fly_writes_the_control_file(hop, tmp_path, monkeypatch, capsys):
    def headless(cls, seat, view_m=60.0):
        return cls(seat)

    def press_keys(self, speed=1.0):
        fly_a_hop(self)
        self.on_close()

    monkeypatch.setattr(FlightWindow, "open", classmethod(headless))
    monkeypatch.setattr(FlightWindow, "show", press_keys)
    out = tmp_path / "mine.dat"
    assert cli.main(["fly", "--scenario", HOP, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "real cost" in printed and f"--demonstration {out}" in printed
    assert io.read_controls(out)[0].shape == (hop.horizon, 2)


def test_fly_without_a_screen_is_a_one_line_error(tmp_path, capsys):
    assert cli.main(["fly", "--scenario", HOP, "--out", str(tmp_path / "f.dat")]) == cli.EXIT_USAGE
    err = capsys.readouterr().err.strip()
    assert "no window" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "f.dat").exists()


def test_after_q_the_window_says_to_close_it_to_save(hop):
    # nothing is written until the window is closed: the window says so once the flight is over (issue 36, item 12)
    window = FlightWindow(KeyboardPilot(hop))
    window.on_press(type("Key", (), {"key": "up"})())
    window.step()
    assert "close this window" not in window.ax_all.get_title()
    window.on_press(type("Key", (), {"key": "q"})())
    assert window.ax_all.get_title() == "flight over: close this window to write the control file"


def test_a_window_backend_that_could_not_load_is_named(monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "QtAgg")  # the tests run on Agg: as if Qt had failed to load
    with pytest.raises(RuntimeError, match="MPLBACKEND=QtAgg could not be used .* fell back to 'agg'"):
        FlightWindow.check_screen()


def test_fly_without_a_screen_says_so_before_building_the_scenario(tmp_path, capsys, monkeypatch):
    """Issue 36, item 12: with no display ``fly`` built the scenario and compiled the seat's step first and took
    15 s to say so; the screen is checked first now (the patched ``FlightWindow.open`` above still gets a seat)."""
    built = []
    monkeypatch.setattr(cli, "_scenario", lambda path: built.append(path))
    assert cli.main(["fly", "--scenario", HOP, "--out", str(tmp_path / "f.dat")]) == cli.EXIT_USAGE
    assert "no window" in capsys.readouterr().err and built == []
