"""Control files and state logs: round trips, replay, and errors with line numbers."""

import os

import numpy as np
import pytest

from jaxrl_approx import Scenario, rollout
from jaxrl_approx.craft.io import (
    DataFileError,
    read_controls,
    read_states,
    replay_controls,
    state_trajectory,
    write_controls,
    write_states,
)
from jaxrl_approx.craft.metrics import evaluate


@pytest.fixture(scope="module")
def sc():
    return Scenario.default()


def random_controls(H=40, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(0.0, 20.0, H), rng.uniform(-1.0, 1.0, H)])


def test_controls_round_trip_exactly(tmp_path):
    us = random_controls()
    path = write_controls(tmp_path / "flight.dat", us, 0.1)
    back, dt = read_controls(path)
    np.testing.assert_array_equal(back, us)  # repr: exact float64
    assert dt == 0.1
    lines = path.read_text().splitlines()
    assert lines[0].startswith("#") and "time_s thrust_N torque_N_m" in lines[0]
    assert len(lines) == 41 and lines[1].split()[0] == "0.0"


def test_controls_are_written_in_the_shortest_exact_text(tmp_path):
    """Issue 36, item 14: ``%.17g`` wrote ``59.700000000000003`` for 59.7; ``repr`` writes the shortest text that
    reads back to the same float64."""
    us = np.tile([9.81, -0.1], (600, 1))
    path = write_controls(tmp_path / "c.dat", us, 0.1)
    lines = path.read_text().splitlines()
    assert lines[598] == "59.7 9.81 -0.1" and lines[-1] == "59.9 9.81 -0.1"  # 599 * 0.1 is 59.900000000000006
    back, _ = read_controls(path)
    np.testing.assert_array_equal(back, us)


def test_states_round_trip_exactly(tmp_path):
    xs = np.random.default_rng(1).normal(size=(31, 6))
    write_states(tmp_path / "log.dat", xs, 0.05)
    back, dt = read_states(tmp_path / "log.dat")
    np.testing.assert_array_equal(back, xs)
    assert dt == 0.05


def test_hand_written_file_with_comments_and_blank_lines(tmp_path):
    p = tmp_path / "joystick.dat"
    p.write_text("# from the game\n\n0 9 0   # hover\n0.1 9.5 -0.25\n\n  0.2\t10 0.5\n")
    us, dt = read_controls(p)
    np.testing.assert_array_equal(us, [[9.0, 0.0], [9.5, -0.25], [10.0, 0.5]])
    assert dt == pytest.approx(0.1)


def test_replay_of_a_file_equals_replay_of_the_array(tmp_path, sc):
    us = np.tile(np.asarray(sc.approx.params.hover_control), (30, 1)) + random_controls(30) * 0.05
    path = write_controls(tmp_path / "c.dat", us, sc.dt_s)
    from_file = replay_controls(path, sc)
    from_array = replay_controls(us, sc)
    np.testing.assert_array_equal(np.asarray(from_file.xs), np.asarray(from_array.xs))
    assert from_file.xs.shape == (31, 6)  # as long as the file, not the scenario's horizon
    direct = rollout(sc.true, sc.x0, us)
    np.testing.assert_allclose(np.asarray(from_file.xs), np.asarray(direct.xs), rtol=0, atol=1e-12)


def test_replay_rejects_another_time_step(tmp_path, sc):
    path = write_controls(tmp_path / "c.dat", random_controls(5), 0.05)
    with pytest.raises(ValueError, match="dt_s = 0.05"):
        replay_controls(path, sc)
    with pytest.raises(ValueError, match=r"shape \(H, 2\)"):
        replay_controls(np.zeros((5, 3)), sc)


def test_state_log_evaluates_without_work(tmp_path, sc):
    tr = replay_controls(random_controls(20) * 0.0 + np.array([11.0, 0.0])[None], sc)
    write_states(tmp_path / "s.dat", np.asarray(tr.xs), sc.dt_s)
    xs, _ = read_states(tmp_path / "s.dat")
    m = evaluate(state_trajectory(xs), sc)
    assert np.isnan(m["work_thrust_J"]) and m["length_m"] > 0


@pytest.mark.parametrize(
    "text, line, what",
    [
        ("0 9 0\n0.1 9\n", 2, "expected 3 columns"),
        ("# c\n0 9 0\n0.1 9 0 1\n", 3, "expected 3 columns"),
        ("0 9 0\n0.1 nine 0\n", 2, "thrust_N = 'nine' is not a number"),
        ("0 9 0\n\n0.1 9 nan\n", 3, "torque_N_m = 'nan' is not finite"),
        ("0 9 0\n0.1 inf 0\n", 2, "not finite"),
        ("0.1 9 0\n0.2 9 0\n", 1, "first time must be 0"),
        ("0 9 0\n0.1 9 0\n0.1 9 0\n", 3, "does not come after"),
        ("0 9 0\n0.1 9 0\n0.25 9 0\n", 3, "uniform step"),
        ("# dt_s = 0.1\n0 9 0\n0.2 9 0\n", 3, "uniform step"),
        ("# dt_s = -1\n0 9 0\n", 1, "header dt_s"),
    ],
)
def test_malformed_lines_are_reported_with_their_number(tmp_path, text, line, what):
    p = tmp_path / "bad.dat"
    p.write_text(text)
    with pytest.raises(DataFileError) as info:
        read_controls(p)
    msg = str(info.value)
    assert "bad.dat" in msg and f"line {line}:" in msg and what in msg


def test_state_log_column_count(tmp_path):
    p = tmp_path / "s.dat"
    p.write_text("0 1 2 3 4 5 6\n0.1 1 2 3 4 5\n")
    with pytest.raises(DataFileError, match=r"line 2: expected 7 columns \(time_s x_m y_m"):
        read_states(p)


def test_unreadable_files(tmp_path):
    with pytest.raises(DataFileError, match="does not exist"):
        read_controls(tmp_path / "missing.dat")
    with pytest.raises(DataFileError, match="is a directory"):
        read_controls(tmp_path)
    (tmp_path / "bin.dat").write_bytes(b"\x00\xff\xfe\x81")
    with pytest.raises(DataFileError, match="not a UTF-8 text file"):
        read_controls(tmp_path / "bin.dat")
    (tmp_path / "empty.dat").write_text("# nothing\n\n")
    with pytest.raises(DataFileError, match="no data lines"):
        read_controls(tmp_path / "empty.dat")
    (tmp_path / "one.dat").write_text("0 9 0\n")
    with pytest.raises(DataFileError, match="time step is unknown"):
        read_controls(tmp_path / "one.dat")
    assert issubclass(DataFileError, ValueError)


def test_writes_are_atomic_and_check_their_input(tmp_path):
    p = tmp_path / "c.dat"
    write_controls(p, random_controls(3), 0.1)
    before = p.read_text()
    with pytest.raises(ValueError, match="us is not finite at row 1"):
        write_controls(p, np.array([[1.0, 0.0], [np.nan, 0.0]]), 0.1)
    with pytest.raises(ValueError, match=r"us must have shape"):
        write_controls(p, np.zeros((3, 3)), 0.1)
    with pytest.raises(ValueError, match="dt_s"):
        write_controls(p, np.zeros((3, 2)), 0.0)
    assert p.read_text() == before  # a failed write leaves the old file
    assert sorted(os.listdir(tmp_path)) == ["c.dat"]  # and no temporary files
    with pytest.raises(FileNotFoundError):
        write_controls(tmp_path / "no" / "such" / "dir.dat", np.zeros((3, 2)), 0.1)


def test_sniff_tells_controls_from_states(tmp_path):
    from jaxrl_approx.craft import io as jio

    c = jio.write_controls(tmp_path / "c.dat", np.zeros((3, 2)), 0.1)
    s = jio.write_states(tmp_path / "s.dat", np.zeros((4, 6)), 0.1)
    assert jio.sniff(c) == "controls" and jio.sniff(s) == "states"
    bad = tmp_path / "b.dat"
    bad.write_text("# header\n\n0 1 2 3\n")
    with pytest.raises(jio.DataFileError, match="line 3: expected 3 columns"):
        jio.sniff(bad)
    with pytest.raises(jio.DataFileError, match="does not exist"):
        jio.sniff(tmp_path / "missing.dat")


def test_control_file_errors_print_plain_numbers(tmp_path):
    """Issue 36, item 9: control-file errors printed ``np.float64(0.1)``."""
    p = tmp_path / "c.dat"
    p.write_text("0 9 0\n0.1 9 0\n0.25 9 0\n")
    with pytest.raises(DataFileError) as e:
        read_controls(p)
    assert "line 3: time 0.25 s breaks the uniform step dt = 0.1 s (expected 0.2 s)" in str(e.value)
    p.write_text("0.5 9 0\n0.6 9 0\n")
    with pytest.raises(DataFileError, match=r"the first time must be 0 s, got 0\.5\.$"):
        read_controls(p)
    p.write_text("0 9 0\n0.1 9 0\n0.1 9 0\n")
    with pytest.raises(DataFileError, match=r"time 0\.1 s does not come after 0\.1 s"):
        read_controls(p)
    with pytest.raises(ValueError, match=r"got -0\.1\.$"):
        write_controls(p, np.zeros((3, 2)), np.float64(-0.1))
