"""The jaxrl-approx command end to end on a short scenario."""

import json
from pathlib import Path

import numpy as np
import pytest

from jaxrl_approx import cli
from jaxrl_approx.systems import JaxSystem

HOP = str(Path(__file__).parent / "data" / "hop.toml")
METHODS = {"approx_model", "learned", "oracle", "model_free", "autopilot"}
METRIC_KEYS = {"stop_error", "collision", "deviation_mean_m", "deviation_max_m", "mean_jerk_m_s3", "work_thrust_J",
               "work_torque_J", "duration_s", "length_m", "theta_std_rad", "omega_std_rad_s", "landing_error_m"}


def check_report_shape(report):
    assert set(report) == {"scenario", "methods", "learning"}
    assert set(report["scenario"]) == {"name", "horizon", "dt_s"}
    assert report["scenario"]["name"] == "hop" and report["scenario"]["horizon"] == 120
    assert METHODS <= set(report["methods"]) <= METHODS | {"demonstration"}
    for name, m in report["methods"].items():
        assert set(m) == {"real_cost", "trials", "metrics"}, name
        assert isinstance(m["trials"], int) and m["trials"] >= 1
        assert isinstance(m["real_cost"], float) and m["real_cost"] > 0
        assert set(m["metrics"]) == METRIC_KEYS
        assert isinstance(m["metrics"]["collision"], bool)
    lr = report["learning"]
    assert set(lr) == {"trials_used", "iterations", "stop_reason", "history"}
    assert lr["history"][0]["iteration"] == 0 and lr["history"][0]["trials"] == 1
    for h in lr["history"]:
        assert set(h) == {"iteration", "trials", "real_cost", "alpha"}
    costs = [h["real_cost"] for h in lr["history"]]
    assert costs == sorted(costs, reverse=True)
    assert report["methods"]["learned"]["trials"] == lr["trials_used"] <= 4


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "run"
    code = cli.main(["run", "--scenario", HOP, "--budget", "4", "--out", str(out), "--quiet"])
    assert code == 0
    return out


def test_run_writes_the_report_files(finished_run):
    out = finished_run
    report = json.loads((out / "report.json").read_text())
    check_report_shape(report)
    for stem in ("deck", "velocities", "deviation", "jerk", "work", "attitude", "learning_curves", "metrics_table"):
        png = out / "figures" / f"{stem}.png"
        assert png.stat().st_size > 5000 and png.read_bytes()[:4] == b"\x89PNG"
    md = (out / "report.md").read_text()
    assert "## Criteria" in md and "figures/deck.png" in md
    assert len(list((out / "trials" / "learned" / "trials").glob("*.npz"))) == report["learning"]["trials_used"]
    # the learned control file replays to the learned flight's cost
    from jaxrl_approx import Policy, Scenario, io, trajectory_cost

    sc = Scenario.from_file(HOP)
    us, dt = io.read_controls(out / "learned_controls.dat")
    assert dt == pytest.approx(0.1) and us.shape == (120, 2)
    (flight,) = sc.real_system().run([Policy.open_loop(us, np.zeros((121, 6)))])
    cost = float(trajectory_cost(sc.running_cost, sc.terminal_cost, flight.xs, flight.us))
    np.testing.assert_allclose(cost, report["methods"]["learned"]["real_cost"], rtol=1e-9)


def test_evaluate_prints_the_criteria(finished_run, capsys):
    code = cli.main(["evaluate", str(finished_run / "learned_controls.dat"), "--scenario", HOP])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["kind"] == "controls" and out["steps"] == 120
    assert set(out["metrics"]) == METRIC_KEYS


def test_interrupted_run_resumes_without_repeating_trials(tmp_path, monkeypatch, finished_run, capsys):
    out = tmp_path / "run"
    original = JaxSystem.run
    calls = {"n": 0}

    def flaky(self, policies):
        calls["n"] += len(policies)
        if calls["n"] > 3:
            raise KeyboardInterrupt
        return original(self, policies)

    monkeypatch.setattr(JaxSystem, "run", flaky)
    code = cli.main(["run", "--scenario", HOP, "--budget", "4", "--out", str(out), "--quiet"])
    assert code == cli.EXIT_INTERRUPTED
    assert "--resume" in capsys.readouterr().err
    recorded = len(sorted((out / "trials" / "learned" / "trials").glob("*.json")))
    assert 1 <= recorded <= 3

    # Without --resume the folder is refused ...
    monkeypatch.setattr(JaxSystem, "run", original)
    assert cli.main(["run", "--scenario", HOP, "--budget", "4", "--out", str(out), "--quiet"]) == cli.EXIT_USAGE
    assert "resume" in capsys.readouterr().err
    # ... with it the run finishes, running only what was missing, and matches the uninterrupted one.
    ran = {"n": 0}

    def counting(self, policies):
        ran["n"] += len(policies)
        return original(self, policies)

    monkeypatch.setattr(JaxSystem, "run", counting)
    assert cli.main(["run", "--scenario", HOP, "--budget", "4", "--out", str(out), "--quiet", "--resume"]) == 0
    resumed = json.loads((out / "report.json").read_text())
    full = json.loads((finished_run / "report.json").read_text())
    check_report_shape(resumed)
    for name in METHODS:
        np.testing.assert_allclose(resumed["methods"][name]["real_cost"], full["methods"][name]["real_cost"],
                                   rtol=1e-10)
    learned_total = full["learning"]["trials_used"]
    assert ran["n"] == (learned_total - recorded) + full["methods"]["oracle"]["trials"] + full["methods"]["model_free"]["trials"]


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["run", "--scenario", "/nonexistent/s.toml"], "does not exist"),
        (["evaluate", "/nonexistent/c.dat"], "does not exist"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, needle, capsys, tmp_path):
    assert cli.main(argv + (["--out", str(tmp_path / "o")] if argv[0] == "run" else [])) == cli.EXIT_USAGE
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_malformed_files_name_the_line(tmp_path, capsys):
    bad = tmp_path / "bad.dat"
    bad.write_text("# controls\n0 9 0\n0.1 9 x\n")
    assert cli.main(["evaluate", str(bad)]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert "line 3" in err and "not a number" in err
    toml = tmp_path / "bad.toml"
    toml.write_text("[craft]\nmass_kg = \n")
    assert cli.main(["run", "--scenario", str(toml), "--out", str(tmp_path / "o")]) == cli.EXIT_USAGE
    assert "not valid TOML" in capsys.readouterr().err
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[craft]\nmas_kg = 1.0\n")
    assert cli.main(["run", "--scenario", str(unknown), "--out", str(tmp_path / "o")]) == cli.EXIT_USAGE
    assert "craft.mas_kg" in capsys.readouterr().err


def test_bad_options_exit_2(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["run", "--budget", "0"])
    assert e.value.code == 2
    assert "positive integer" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        cli.main(["fly"])
    assert e.value.code == 2
