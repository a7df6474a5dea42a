"""The jaxrl-approx command end to end on a short scenario."""

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import jaxrl_approx as ja
from jaxrl_approx import cli
from jaxrl_approx.systems import JaxSystem, TextProgressMeter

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
    # iteration 0 is pi0's trial, and a second flight of the plan when pi0 crashed (the hop's does)
    assert lr["history"][0]["iteration"] == 0 and lr["history"][0]["trials"] == 2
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
    from jaxrl_approx import Policy, Scenario, trajectory_cost
    from jaxrl_approx.craft import io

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
    # every pilot that flies goes through a trial recorder (the autopilot too); approx_model is learned's trial 0
    assert ran["n"] == (learned_total - recorded) + full["methods"]["oracle"]["trials"] \
        + full["methods"]["model_free"]["trials"] + full["methods"]["autopilot"]["trials"]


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
        cli.main(["teleport"])  # an unknown command ("fly" is a command now)
    assert e.value.code == 2


# -- pilots, the comparison and the report room -------------------------------------------------------------------

def test_every_pilot_returns_a_pilot_result_and_a_finished_run_flies_nothing_again(finished_run, tmp_path, monkeypatch):
    import shutil

    from jaxrl_approx import PilotResult, Scenario, compare_pilots, report

    out = tmp_path / "run"
    shutil.copytree(finished_run, out)
    ran = {"n": 0}
    original = JaxSystem.run

    def counting(self, policies):
        ran["n"] += len(policies)
        return original(self, policies)

    monkeypatch.setattr(JaxSystem, "run", counting)
    comparison = compare_pilots(Scenario.from_file(HOP), budget=4, out_dir=out, resume=True, progress=False,
                                demonstration=out / "learned_controls.dat")
    assert ran["n"] == 1  # only the new pilot, the demonstration, flies
    assert list(comparison.pilots) == ["approx_model", "learned", "oracle", "model_free", "autopilot", "demonstration"]
    for name, result in comparison.pilots.items():
        assert type(result) is PilotResult and result.name == name and result.trials_used >= 1
        assert result.cost == min(t.cost for t in result.trials)
    assert comparison.pilots["learned"].learning is comparison.learning
    assert comparison.pilots["approx_model"].trials == comparison.learning.trials[:1]
    new = report.as_json(comparison)
    old = json.loads((finished_run / "report.json").read_text())
    for name in METHODS:
        np.testing.assert_allclose(new["methods"][name]["real_cost"], old["methods"][name]["real_cost"], rtol=1e-12)
        assert new["methods"][name]["metrics"] == pytest.approx(old["methods"][name]["metrics"], rel=1e-12)
    np.testing.assert_allclose(new["methods"]["demonstration"]["real_cost"], old["methods"]["learned"]["real_cost"],
                               rtol=1e-9)
    assert (out / "trials" / "demonstration" / "trials" / "000000.npz").exists()


def test_the_autopilot_flight_is_recorded_and_resumes_without_flying_again(finished_run, monkeypatch):
    from jaxrl_approx import Autopilot, Scenario
    from jaxrl_approx.pilots import AutopilotPilot, fly_pilots

    trials = finished_run / "trials" / "autopilot" / "trials"
    assert sorted(p.name for p in trials.iterdir()) == ["000000.json", "000000.npz"]
    assert json.loads((trials / "000000.json").read_text())["label"] == "autopilot"
    full = json.loads((finished_run / "report.json").read_text())
    assert full["methods"]["autopilot"]["trials"] == 1

    def refuse(self, *args):
        raise AssertionError("the recorded autopilot flight was flown again")

    monkeypatch.setattr(JaxSystem, "run", refuse)
    monkeypatch.setattr(JaxSystem, "fly", refuse)
    (result,) = fly_pilots(Scenario.from_file(HOP), [AutopilotPilot()], out_dir=finished_run, resume=True).values()
    assert isinstance(result.policy, Autopilot) and result.trials_used == 1
    np.testing.assert_allclose(result.cost, full["methods"]["autopilot"]["real_cost"], rtol=1e-12)


def test_a_pilot_added_to_the_list_is_flown_after_those_it_uses_and_reported(tmp_path):
    from jaxrl_approx import Pilot, PilotResult, Policy, Scenario, compare_pilots, report
    from jaxrl_approx.pilots import ApproxModelPilot, LearnedPilot, fly_once

    class ReplayLearned(Pilot):
        """The learned flight's controls, replayed open loop: one real trial."""

        name, uses = "replay", ("learned",)

        def fly(self, scenario, system, context, run_dir=None, resume=False, progress=None):
            us = np.asarray(context["learned"].trajectory.us)
            policy = Policy.open_loop(us, np.zeros((us.shape[0] + 1, 6)))
            return fly_once(self.name, policy, scenario.problem(), system, run_dir=run_dir, resume=resume)

    pilots = [ReplayLearned(), LearnedPilot(budget=2), ApproxModelPilot()]
    comparison = compare_pilots(Scenario.from_file(HOP), pilots=pilots, out_dir=tmp_path, progress=False)
    assert list(comparison.pilots) == ["replay", "learned", "approx_model"]
    assert all(isinstance(r, PilotResult) for r in comparison.pilots.values())
    written = report.write(comparison, tmp_path)
    doc = json.loads(written["report.json"].read_text())
    assert list(doc["methods"]) == ["approx_model", "learned", "replay"]  # key-sorted
    assert doc["methods"]["replay"]["trials"] == 1 and doc["learning"]["trials_used"] == 2
    np.testing.assert_allclose(doc["methods"]["replay"]["real_cost"], doc["methods"]["learned"]["real_cost"], rtol=1e-9)
    assert (tmp_path / "trials" / "replay" / "trials" / "000000.npz").exists()
    assert "| replay |" in written["report.md"].read_text()
    with pytest.raises(ValueError, match="distinct"):
        compare_pilots(Scenario.from_file(HOP), pilots=[ApproxModelPilot(), ApproxModelPilot()])


NAN, INF = float("nan"), float("inf")
SPEC = {  # name: (real cost, trials, metrics); the metrics mix NumPy and Python scalars, NaN and inf
    "approx_model": (1.4217e5, 1, {"stop_error": np.bool_(True), "collision": True, "deviation_mean_m": np.float64(10.123456),  # noqa: E501
                                   "deviation_max_m": 22.53, "mean_jerk_m_s3": np.float32(2.328), "work_thrust_J": INF,
                                   "work_torque_J": 123456.789, "duration_s": np.int64(12), "length_m": 60.0,
                                   "theta_std_rad": NAN, "omega_std_rad_s": 1e-7, "landing_error_m": 21.75}),
    "learned": (262.123456789, 4, {"stop_error": False, "collision": np.bool_(False), "deviation_mean_m": 0.3,
                                   "deviation_max_m": 1.113, "mean_jerk_m_s3": 0.3006, "work_thrust_J": 99999.5,
                                   "work_torque_J": 0.0, "duration_s": 12.0, "length_m": 59.9,
                                   "theta_std_rad": 0.01, "omega_std_rad_s": 0.02, "landing_error_m": 0.1205}),
    "autopilot": (INF, 1, {"stop_error": False, "collision": False, "deviation_mean_m": 1.0, "deviation_max_m": 2.0,
                           "mean_jerk_m_s3": 3.0, "work_thrust_J": 4.0, "work_torque_J": 5.0, "duration_s": 6.0,
                           "length_m": 7.0, "theta_std_rad": 8.0, "omega_std_rad_s": 9.0, "landing_error_m": 10.0}),
}
HISTORY = [{"iteration": np.int64(0), "trials": 1, "real_cost": np.float64(1.4217e5), "alpha": NAN, "mu": 0.0},
           {"iteration": 1, "trials": np.int64(3), "real_cost": 300.5, "alpha": 0.5, "mu": 1.0},
           {"iteration": 2, "trials": 4, "real_cost": 262.123456789, "alpha": np.float64(1.0), "mu": 0.0}]


def synthetic_comparison():
    """A comparison made by hand (no flight): the report's input, with every kind of value."""
    from types import SimpleNamespace

    from jaxrl_approx import Comparison, PilotResult, Scenario, Trajectory
    from jaxrl_approx.systems import Trial

    traj = Trajectory(xs=np.zeros((121, 6)), us=np.zeros((120, 2)))

    def trials(k, cost):
        return [Trial(index=i, iteration=0, alpha=NAN, cost=cost, xs=traj.xs, us=traj.us, done_at=None, policy=None)
                for i in range(k)]

    learning = SimpleNamespace(trials_used=4, iterations=2, stop_reason="budget", history=HISTORY, trajectory=traj)
    pilots = {n: PilotResult(n, None, c, traj, trials(k, c), learning=learning if n == "learned" else None,
                             searches=n == "learned") for n, (c, k, _) in SPEC.items()}
    return Comparison(Scenario.from_file(HOP), pilots, {n: m for n, (_, _, m) in SPEC.items()})


# What Comparison.as_json / table / markdown gave for synthetic_comparison() before the report room existed.
REPORT_JSON = {
    "scenario": {"name": "hop", "horizon": 120, "dt_s": 0.1},
    "methods": {
        "approx_model": {"real_cost": 142170.0, "trials": 1, "metrics": {
            "stop_error": True, "collision": True, "deviation_mean_m": 10.123456, "deviation_max_m": 22.53,
            "mean_jerk_m_s3": 2.328000068664551, "work_thrust_J": None, "work_torque_J": 123456.789, "duration_s": 12,
            "length_m": 60.0, "theta_std_rad": None, "omega_std_rad_s": 1e-07, "landing_error_m": 21.75}},
        "learned": {"real_cost": 262.123456789, "trials": 4, "metrics": {
            "stop_error": False, "collision": False, "deviation_mean_m": 0.3, "deviation_max_m": 1.113,
            "mean_jerk_m_s3": 0.3006, "work_thrust_J": 99999.5, "work_torque_J": 0.0, "duration_s": 12.0,
            "length_m": 59.9, "theta_std_rad": 0.01, "omega_std_rad_s": 0.02, "landing_error_m": 0.1205}},
        "autopilot": {"real_cost": None, "trials": 1, "metrics": {
            "stop_error": False, "collision": False, "deviation_mean_m": 1.0, "deviation_max_m": 2.0,
            "mean_jerk_m_s3": 3.0, "work_thrust_J": 4.0, "work_torque_J": 5.0, "duration_s": 6.0, "length_m": 7.0,
            "theta_std_rad": 8.0, "omega_std_rad_s": 9.0, "landing_error_m": 10.0}},
    },
    "learning": {"trials_used": 4, "iterations": 2, "stop_reason": "budget", "history": [
        {"iteration": 0, "trials": 1, "real_cost": 142170.0, "alpha": None},
        {"iteration": 1, "trials": 3, "real_cost": 300.5, "alpha": 0.5},
        {"iteration": 2, "trials": 4, "real_cost": 262.123456789, "alpha": 1.0}]},
}
TABLE = [  # at most 100 columns (issue 13); no "/ oracle" column without an oracle
    "pilot           real cost trials collision landing (m) max dev (m) jerk (m/s³) flight (s)",
    "-----------------------------------------------------------------------------------------",
    "approx_model    1.422e+05      1       yes       21.75       22.53       2.328         12",
    "learned             262.1      4        no      0.1205       1.113      0.3006         12",
    "autopilot               —      1        no          10           2           3          6",
]
MARKDOWN = [
    "# jaxrl_approx report: scenario `hop`", "", "Horizon 120 steps of 0.1 s; reference 50.1 m; model mismatch scale 1.",  # noqa: E501
    "", "## Pilots", "", "| pilot | real cost | real trials |", "|---|---:|---:|", "| approx_model | 1.422e+05 | 1 |",
    "| learned | 262.1 | 4 |", "| autopilot | — | 1 |", "", "## Criteria (thesis, chapter 5)", "",
    "| criterion | approx_model | learned | autopilot |", "|---|---:|---:|---:|", "| stop_error | yes | no | no |",
    "| collision | yes | no | no |", "| deviation_mean_m | 10.12 | 0.3 | 1 |", "| deviation_max_m | 22.53 | 1.113 | 2 |",  # noqa: E501
    "| mean_jerk_m_s3 | 2.328 | 0.3006 | 3 |", "| work_thrust_J | — | 1e+05 | 4 |", "| work_torque_J | 1.235e+05 | 0 | 5 |",  # noqa: E501
    "| duration_s | 12 | 12 | 6 |", "| length_m | 60 | 59.9 | 7 |", "| theta_std_rad | — | 0.01 | 8 |",
    "| omega_std_rad_s | 1e-07 | 0.02 | 9 |", "| landing_error_m | 21.75 | 0.1205 | 10 |", "", "## Learning", "",
    "4 real trials, 2 iterations, stopped: budget.", "", "| iteration | trials | real cost | alpha |", "|---:|---:|---:|---:|",  # noqa: E501
    "| 0 | 1 | 1.422e+05 | — |", "| 1 | 3 | 300.5 | 0.5 |", "| 2 | 4 | 262.1 | 1 |",
]
FIGURES_MD = ["", "## Figures", "", "![deck](figures/deck.png)", "![learning_curves](figures/learning_curves.png)",
              "![jerk](figures/jerk.png)", "",
              "The learned policy's controls: `learned_controls.dat` (time_s thrust_N torque_N_m)."]


def test_the_report_functions_give_what_the_comparison_methods_gave():
    from jaxrl_approx import report

    comparison = synthetic_comparison()
    doc = report.as_json(comparison)
    assert json.dumps(doc, sort_keys=True) == json.dumps(REPORT_JSON, sort_keys=True)  # types too: 12 is not 12.0
    assert report.table(comparison) == "\n".join(TABLE)
    assert report.markdown(comparison) == "\n".join(MARKDOWN) + "\n"
    written = {"jerk": 1, "deck": 1, "learning_curves": 1}  # figures in the report's order, not this one
    assert report.markdown(comparison, written) == "\n".join(MARKDOWN + FIGURES_MD) + "\n"


# -- a complete command (issue 13) ---------------------------------------------------------------------------------

def test_version_and_python_dash_m(capsys):
    import subprocess
    import sys

    import jaxrl_approx

    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"jaxrl-approx {jaxrl_approx.__version__}"
    done = subprocess.run([sys.executable, "-m", "jaxrl_approx", "--version"], capture_output=True, text=True,
                          check=True)
    assert done.stdout.strip() == f"jaxrl-approx {jaxrl_approx.__version__}"


@pytest.fixture
def no_flying(monkeypatch):
    """compare_pilots replaced by a stand-in that records what the command asked for, and flies nothing."""
    import jaxrl_approx.pilots

    asked = {}

    def record(scenario, **kwargs):
        asked.update(kwargs, scenario=scenario)
        raise KeyboardInterrupt  # stop the command there

    monkeypatch.setattr(jaxrl_approx.pilots, "compare_pilots", record)
    return asked


def test_learning_options_and_progress_reach_the_pilots(no_flying, tmp_path):
    argv = ["run", "--scenario", HOP, "--out", str(tmp_path / "o"), "--line-search", "sequential", "--method", "ilqr",
            "--alphas", "1,0.3", "--patience", "3", "--max-failures", "2", "--min-improvement", "0.01",
            "--model-free-budget", "7"]
    assert cli.main(argv) == cli.EXIT_INTERRUPTED
    assert no_flying["learn_options"] == {"line_search": "sequential", "method": "ilqr", "alphas": (1.0, 0.3),
                                          "patience": 3, "max_failures": 2, "min_improvement": 0.01}
    assert no_flying["model_free_budget"] == 7
    # Not on a terminal (pytest captures stderr): one plain line per real trial, not silence (issue 36, item 13).
    assert isinstance(no_flying["progress"], TextProgressMeter)
    assert cli.main(argv + ["--progress"]) == cli.EXIT_INTERRUPTED and no_flying["progress"] is True
    assert cli.main(argv + ["--quiet"]) == cli.EXIT_INTERRUPTED and no_flying["progress"] is False


def test_progress_off_a_terminal_is_a_line_per_trial(monkeypatch, capsys):
    """Issue 36, item 13: a ``--wind`` run was silent for 3.5 minutes and ``sweep`` for 98 s off a terminal;
    the default meter there (``progress=None``) writes a line per trial (per scenario for ``sweep``)."""
    import sys

    from jaxrl_approx.systems import NoProgressMeter, TrialRecorder, progress_meter

    monkeypatch.delitem(sys.modules, "ipykernel", raising=False)
    assert not sys.stderr.isatty()  # pytest captures it
    assert isinstance(progress_meter(None), TextProgressMeter)
    assert isinstance(progress_meter(False), NoProgressMeter)
    system = JaxSystem(lambda x, u, t: x + u, jnp.zeros(1), 3)
    rec = TrialRecorder(system, lambda xs, us: float(np.sum(np.asarray(xs) ** 2)), 2, name="learned")
    rec.run([ja.Policy.open_loop(jnp.ones((3, 1)), jnp.zeros((4, 1)))])
    rec.close()
    lines = capsys.readouterr().err.splitlines()
    assert lines == ["learned: trial 1/2  last 14  best 14"]  # states 0, 1, 2, 3: cost 14


@pytest.mark.parametrize("argv, needle", [
    (["--line-search", "zigzag"], "invalid choice"), (["--method", "newton"], "invalid choice"),
    (["--alphas", "1,0"], "(0, 1]"), (["--patience", "0"], "positive integer"), (["--progress", "--quiet"], "not allowed"),  # noqa: E501
])
def test_bad_learning_options_exit_2_before_anything_is_built(argv, needle, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["run", *argv])
    assert e.value.code == 2 and needle in capsys.readouterr().err


def test_missing_files_are_reported_before_the_scenario_is_built(monkeypatch, tmp_path, capsys):
    from jaxrl_approx import Scenario

    def never(*args, **kwargs):
        raise AssertionError("the scenario was built before the files were checked")

    monkeypatch.setattr(Scenario, "from_file", never)
    monkeypatch.setattr(Scenario, "default", never)
    for argv in (["--demonstration", str(tmp_path / "none.dat")], ["--scenario", str(tmp_path / "none.toml")],
                 ["--scenario", __file__]):
        assert cli.main(["run", "--out", str(tmp_path / "o"), *argv]) == cli.EXIT_USAGE
        err = capsys.readouterr().err.strip()
        assert err.startswith("jaxrl-approx: error: --") and len(err.splitlines()) == 1
    bad = tmp_path / "bad.dat"
    bad.write_text("# controls\n0 9 0\n0.1 9 x\n")
    assert cli.main(["run", "--out", str(tmp_path / "o"), "--demonstration", str(bad)]) == cli.EXIT_USAGE
    assert "line 3" in capsys.readouterr().err


def test_resume_on_an_empty_folder_starts_a_new_run(no_flying, tmp_path, capsys):
    assert cli.main(["run", "--scenario", HOP, "--out", str(tmp_path / "new"), "--resume"]) == cli.EXIT_INTERRUPTED
    assert "starting a new run" in capsys.readouterr().err and no_flying["resume"] is False


def test_messages_say_resume_in_cli_terms(finished_run, capsys):
    assert cli.main(["run", "--scenario", HOP, "--out", str(finished_run), "--quiet"]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert "--resume" in err and "resume=True" not in err


def test_evaluate_prints_the_real_cost(finished_run, capsys):
    assert cli.main(["evaluate", str(finished_run / "learned_controls.dat"), "--scenario", HOP]) == 0
    out = json.loads(capsys.readouterr().out)
    report = json.loads((finished_run / "report.json").read_text())
    np.testing.assert_allclose(out["real_cost"], report["methods"]["learned"]["real_cost"], rtol=1e-9)
    assert out["crashed_at_s"] is None


def test_the_report_gives_the_ratio_to_the_oracle_and_the_table_fits_100_columns(finished_run):
    md = (finished_run / "report.md").read_text()
    report = json.loads((finished_run / "report.json").read_text())
    ratio = report["methods"]["learned"]["real_cost"] / report["methods"]["oracle"]["real_cost"]
    assert "| pilot | real cost | cost / oracle | real trials |" in md
    from jaxrl_approx import report as rep

    assert f"| learned | {rep.format_value(report['methods']['learned']['real_cost'])} | {rep.format_value(ratio)} |" in md  # noqa: E501
    table = rep.table(synthetic_comparison())
    assert max(len(line) for line in table.splitlines()) <= 100


def test_every_pilot_s_flight_is_recorded(finished_run):
    report = json.loads((finished_run / "report.json").read_text())
    for name in report["methods"]:
        folder = "learned" if name == "approx_model" else name  # pi_0 is the learned pilot's trial 0
        assert (finished_run / "trials" / folder / "trials" / "000000.npz").exists(), name


def test_a_finished_run_leaves_no_lock_files(finished_run):
    """Issue 36, item 14: a ``run.lock`` stayed in the ``--out`` folder and in every ``trials/<pilot>/``."""
    assert sorted(p.relative_to(finished_run).as_posix() for p in finished_run.rglob("run.lock")) == []
    assert (finished_run / "trials" / "learned" / "run.json").exists()


def test_scenario_dump_reads_back_to_the_same_scenario(tmp_path, capsys):
    import tomllib

    from jaxrl_approx import Scenario

    path = tmp_path / "mine.toml"
    assert cli.main(["scenario", "--dump", str(path)]) == 0
    default = Scenario.default().config
    # An edited dump reports its own name (the file's stem: it reported 'default'), and nothing else differs.
    assert Scenario.from_file(path).name == "mine"
    assert Scenario.from_file(path).config == {**default, "name": "mine"}
    assert cli.main(["scenario", "--dump", str(path)]) == cli.EXIT_USAGE  # no silent overwrite
    assert "--force" in capsys.readouterr().err
    assert cli.main(["scenario", "--dump"]) == 0  # to standard output
    assert tomllib.loads(capsys.readouterr().out)["true_craft"] == default["true_craft"]
    hop = tmp_path / "hop.toml"
    assert cli.main(["scenario", "--scenario", HOP, "--dump", str(hop)]) == 0
    assert Scenario.from_file(hop).config == Scenario.from_file(HOP).config
    example = Path(__file__).parent.parent / "scenarios" / "default.toml"
    assert Scenario.from_file(example).config == default  # the example in the repository
    # ... is what the dump writes, to the character (it lacked craft.misalignment_m; issue 36, item 14).
    assert path.read_text() == example.read_text()


def test_float32_is_warned_about_once():
    import subprocess
    import sys

    code = f"""
import warnings
import jaxrl_approx as ja
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    sc = ja.Scenario.from_file({HOP!r})
    ja.compare_pilots(sc, pilots=[])
    ja.compare_pilots(sc, pilots=[])
mine = [w for w in caught if "float32" in str(w.message)]
assert len(mine) == 1 and mine[0].category is UserWarning, [str(w.message) for w in caught]
assert 'jax.config.update("jax_enable_x64", True)' in str(mine[0].message)
"""
    subprocess.run([sys.executable, "-c", code], check=True)


def test_the_compilation_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("JAXRL_APPROX_CACHE_DIR", str(tmp_path / "xla"))
    assert cli.compilation_cache_dir() == tmp_path / "xla"
    monkeypatch.setenv("JAXRL_APPROX_CACHE_DIR", "off")
    assert cli.compilation_cache_dir() is None
    monkeypatch.delenv("JAXRL_APPROX_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cli.compilation_cache_dir() == tmp_path / "jaxrl_approx" / "xla"


@pytest.mark.slow  # heavy (30-150 s on 2 shared cores): run with -m slow
def test_a_second_run_loads_compiled_programs_from_the_cache(tmp_path):
    import os
    import subprocess
    import sys

    # every program is cached (not only those that compile for 0.2 s or more: on a loaded machine a program
    # near that line is written by one run and not the other)
    env = {**os.environ, "JAXRL_APPROX_CACHE_DIR": str(tmp_path / "xla"),
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    cmd = [sys.executable, "-m", "jaxrl_approx", "evaluate", str(tmp_path / "c.dat")]
    from jaxrl_approx.craft import io as craft_io

    craft_io.write_controls(tmp_path / "c.dat", np.tile([9.0, 0.0], (600, 1)), 0.1)
    first = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    entries = sorted(p.name for p in (tmp_path / "xla").iterdir())
    assert entries  # the compiled programs were written
    second = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0 and second.stdout == first.stdout
    assert sorted(p.name for p in (tmp_path / "xla").iterdir()) == entries  # nothing new to compile


# -------------------------------------------------------------- signals stop a real run (issue 36, item 5)
def _learned_trials(out: Path) -> int:
    return len(list((out / "trials" / "learned" / "trials").glob("*.json")))


def _all_trials(out: Path) -> int:
    return len(list((out / "trials").glob("*/trials/*.json")))


#: Moments of a real run to signal it at: once the first trial is recorded, a few trials on, while the later
#: pilots fly, and while the report is written.
MOMENTS = {
    "first_trial": lambda out: _learned_trials(out) >= 1,
    "third_trial": lambda out: _all_trials(out) >= 3,
    "later_pilots": lambda out: (out / "trials" / "model_free").is_dir(),
    "report": lambda out: (out / "figures").is_dir(),
}


def signalled_run(out: Path, signum: int, moment: str, extra=()):
    """Start ``R`` (the hop, budget 4, --quiet) as a subprocess, send ``signum`` at ``moment``; ``(rc, stderr)``,
    or ``None`` when the run ended before the moment came."""
    import os
    import signal as sig
    import subprocess
    import sys
    import time

    argv = ["run", "--scenario", HOP, "--budget", "4", "--quiet", "--out", str(out), *extra]
    child = subprocess.Popen([sys.executable, "-m", "jaxrl_approx", *argv], stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True, env={**os.environ})
    try:
        deadline = time.monotonic() + 600
        while child.poll() is None and not MOMENTS[moment](out) and time.monotonic() < deadline:
            time.sleep(0.02)
        if child.poll() is not None:
            return None
        child.send_signal(signum)
        _, err = child.communicate(timeout=300)
        return child.returncode, err, sig.Signals(signum).name
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()


def check_signalled(result, out: Path) -> None:
    assert result is not None, "the run ended before the moment came"
    rc, err, name = result
    assert rc == {"SIGINT": 130, "SIGTERM": 143}[name], err
    assert f"interrupted ({name})" in err and f"{out}/trials" in err and "--resume" in err, err
    assert "Traceback" not in err and "Exception ignored" not in err, err


def test_sigint_stops_a_real_run_and_says_how_to_resume(tmp_path):
    import signal

    out = tmp_path / "run"
    check_signalled(signalled_run(out, signal.SIGINT, "first_trial"), out)
    assert 1 <= _learned_trials(out) <= 4 and not (out / "report.json").exists()


@pytest.mark.slow
@pytest.mark.parametrize("moment", sorted(MOMENTS))
@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
def test_a_signal_at_any_moment_stops_a_real_run_and_the_resume_finishes_it(tmp_path, moment, signame, finished_run):
    import signal

    out = tmp_path / "run"
    check_signalled(signalled_run(out, getattr(signal, signame), moment), out)
    assert cli.main(["run", "--scenario", HOP, "--budget", "4", "--quiet", "--out", str(out), "--resume"]) == 0
    resumed, full = (json.loads((d / "report.json").read_text()) for d in (out, finished_run))
    assert resumed["learning"]["trials_used"] == full["learning"]["trials_used"]
    assert {k: m["trials"] for k, m in resumed["methods"].items()} == {k: m["trials"] for k, m in
                                                                       full["methods"].items()}


def _swallowed_sigint():
    """SIGINT delivered inside a garbage-collection callback, as XLA's is: Python prints 'Exception ignored in'
    and drops the KeyboardInterrupt."""
    import gc
    import os
    import signal

    def callback(phase, info):
        if phase == "start":
            gc.callbacks.remove(callback)
            os.kill(os.getpid(), signal.SIGINT)  # the handler runs here, inside the callback

    gc.callbacks.append(callback)
    gc.collect()


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # the swallowed interrupt itself
def test_a_sigint_swallowed_by_a_gc_callback_still_stops_the_run(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    original = JaxSystem.run
    calls = {"n": 0}

    def interrupted_once(self, policies, *args, **kwargs):
        calls["n"] += len(policies)
        if calls["n"] == 2:
            _swallowed_sigint()  # the run goes on from here unless something checks
        return original(self, policies, *args, **kwargs)

    monkeypatch.setattr(JaxSystem, "run", interrupted_once)
    code = cli.main(["run", "--scenario", HOP, "--budget", "4", "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 130 and "interrupted (SIGINT)" in err and "--resume" in err
    assert calls["n"] == 2 and _learned_trials(out) == 2  # stopped at the trial it was flying
    assert not (out / "report.json").exists()


# ----------------------------------------------- a second run in the same folder (issue 36, items 10 and 4)
def _copy(finished_run, tmp_path) -> Path:
    import shutil

    out = tmp_path / "run"
    shutil.copytree(finished_run, out)
    return out


def test_the_readme_s_second_run_in_the_same_folder_replaces_the_finished_one(finished_run, tmp_path, capsys):
    # the README runs `jaxrl-approx run` twice in one folder (the second loads the compiled solvers): the
    # second was refused because the folder held a run
    out = _copy(finished_run, tmp_path)
    (out / "figures" / "deck.png").unlink()  # gone from the old run: the new run writes its own
    (out / "notes.txt").write_text("mine")  # a file the command did not write is left alone
    argv = ["run", "--scenario", HOP, "--budget", "4", "--out", str(out), "--quiet"]
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    assert "holds a finished run with these options: replacing it" in err
    again, first = (json.loads((d / "report.json").read_text()) for d in (out, finished_run))
    assert {k: (m["real_cost"], m["trials"]) for k, m in again["methods"].items()} == \
        {k: (m["real_cost"], m["trials"]) for k, m in first["methods"].items()}
    assert _learned_trials(out) == first["learning"]["trials_used"] and (out / "figures" / "deck.png").is_file()
    assert (out / "notes.txt").read_text() == "mine"
    assert json.loads((out / "command.json").read_text())["finished"] is True


def test_a_resume_with_other_options_is_refused_naming_them(finished_run, tmp_path, capsys):
    out = _copy(finished_run, tmp_path)
    before = sorted(p.name for p in (out / "trials" / "learned" / "trials").iterdir())
    argv = ["run", "--scenario", HOP, "--budget", "6", "--seed", "1", "--out", str(out), "--quiet", "--resume"]
    assert cli.main(argv) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert "--budget 6 (the run's: 4)" in err and "--seed 1 (the run's: 0)" in err and "--overwrite" in err
    other = tmp_path / "other.toml"
    other.write_text(Path(HOP).read_text().replace('name = "hop"', 'name = "hop2"'))
    assert cli.main(["run", "--scenario", str(other), "--budget", "4", "--out", str(out), "--resume"]) == 2
    assert "--scenario (another file, or the file changed since)" in capsys.readouterr().err
    # a plain run with other options does not replace the finished run either
    assert cli.main(["run", "--scenario", HOP, "--budget", "6", "--out", str(out), "--quiet"]) == cli.EXIT_USAGE
    assert "a run with other options" in capsys.readouterr().err
    assert sorted(p.name for p in (out / "trials" / "learned" / "trials").iterdir()) == before


def test_overwrite_removes_the_run_and_the_out_folder_is_held_by_one_command(no_flying, finished_run, tmp_path,
                                                                              capsys):
    from jaxrl_approx.systems import lock_folder

    out = _copy(finished_run, tmp_path)
    held = lock_folder(out, "another command")
    assert cli.main(["run", "--scenario", HOP, "--out", str(out), "--resume"]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert "in use by another run" in err and "(another command)" in err
    held.release()
    # no_flying stops the command where the pilots would fly: the old run is gone, a new one is recorded
    assert cli.main(["run", "--scenario", HOP, "--out", str(out), "--overwrite"]) == cli.EXIT_INTERRUPTED
    assert "--overwrite: removing the run" in capsys.readouterr().err
    assert not (out / "trials").exists() and not (out / "report.json").exists()
    assert json.loads((out / "command.json").read_text())["finished"] is False
    assert no_flying["resume"] is False
    with pytest.raises(SystemExit):
        cli.main(["run", "--out", str(out), "--overwrite", "--resume"])
    assert "not allowed" in capsys.readouterr().err
    assert cli.main(["run", "--out", "", "--quiet"]) == cli.EXIT_USAGE
    assert "--out '': give a folder name" in capsys.readouterr().err


def test_sizes_beyond_memory_are_refused_before_anything_flies(no_flying, tmp_path, capsys):
    # --budget 99999999999999999999 flew model-free for ever; --held-out-keys had no bound (issue 36, item 6)
    for argv, needle in ((["--budget", "99999999999999999999"], "--budget = 99,999,999,999,999,999,999 real trials"),
                         (["--model-free-budget", "10000000000"], "--model-free-budget = 10,000,000,000"),
                         (["--wind", "light", "--held-out-keys", "10000000000"], "--held-out-keys = 10,000,000,000")):
        assert cli.main(["run", "--scenario", HOP, "--out", str(tmp_path / "o"), "--quiet", *argv]) == cli.EXIT_USAGE
        err = capsys.readouterr().err
        assert needle in err and "of memory" in err, err
    assert not no_flying  # compare_pilots was never called


# ---------------------------------------------------- the wind report's headline (issue 36, item 2)
def test_in_wind_the_headline_is_the_held_out_expected_cost_with_its_interval():
    from jaxrl_approx import Comparison, PilotResult, Scenario, Trajectory, report
    from jaxrl_approx.pilots import HeldOut

    sc = Scenario.from_file(HOP).variant(wind={"level": "moderate"})
    traj = Trajectory(xs=np.zeros((121, 6)), us=np.zeros((120, 2)))
    # the learned pilot's best of 30 noisy flights is as cheap as the oracle's one flight (1.023x in the
    # issue's run); on the held-out draws its policy costs 1.076x the oracle's
    pilots = {"learned": PilotResult("learned", None, 102.3, traj, []), "oracle": PilotResult("oracle", None, 100.0,
                                                                                             traj, [])}
    rng = np.random.default_rng(0)
    noise = rng.standard_normal(40)
    noise = (noise - noise.mean()) / noise.std(ddof=1)
    held = {n: HeldOut(costs=mean + 5.0 * noise, crashed=np.zeros(40, bool), flights=[traj.xs] * 40,
                       keys=np.zeros((40, 2))) for n, mean in (("learned", 107.6), ("oracle", 100.0))}
    comparison = Comparison(sc, pilots, {"learned": {}, "oracle": {}}, held)
    assert report.oracle_ratios(comparison)["learned"] == pytest.approx(1.076, rel=1e-12)
    table = report.table(comparison).splitlines()
    assert table[0].split()[:3] == ["pilot", "exp.", "cost"]
    assert table[2].split()[:3] == ["learned", "107.6", "1.076"]
    md = report.markdown(comparison)
    half = 1.96 * 5.0 / np.sqrt(40)
    low, high = report.format_value(107.6 - half), report.format_value(107.6 + half)
    assert f"| learned | 107.6 | [{low}, {high}] | 1.076 | 0.0 % | 0 | 102.3 |" in md
    assert "| pilot | expected cost (held out) | 95 % interval | expected / oracle's |" in md
    assert "Best trial's cost: the cheapest of the pilot's own noisy flights" in md


@pytest.mark.slow
def test_a_windy_run_prints_no_xla_warning(tmp_path):
    """Issue 36, item 14: XLA's C++ warning ``Compute function stack is not empty`` reached the console in a
    ``--wind`` run (the sample-average oracle's stacked problem tried the single-kernel emitter, which failed,
    and was compiled again). The hop in moderate wind, compiled afresh, as a user runs it; a minute or two."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "JAXRL_APPROX_CACHE_DIR": "off", "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    env.pop("TF_CPP_MIN_LOG_LEVEL", None)  # XLA's default: its warnings shown
    argv = ["run", "--scenario", HOP, "--wind", "moderate", "--budget", "2", "--held-out-keys", "2", "--quiet",
            "--out", str(tmp_path / "run")]
    done = subprocess.run([sys.executable, "-m", "jaxrl_approx", *argv], env=env, capture_output=True, text=True,
                          timeout=1200)
    assert done.returncode == 0, done.stderr[-4000:]
    assert (tmp_path / "run" / "report.json").is_file()
    assert "Compute function stack" not in done.stderr and "ir_emitter" not in done.stderr, done.stderr[-4000:]


def test_a_full_disk_names_the_file_and_how_to_resume(monkeypatch, tmp_path, capsys):
    import errno

    import jaxrl_approx.pilots

    out = tmp_path / "run"

    def full(scenario, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(out / "trials" / "learned" / "trials" / "x.npz"))

    monkeypatch.setattr(jaxrl_approx.pilots, "compare_pilots", full)
    assert cli.main(["run", "--scenario", HOP, "--out", str(out), "--quiet"]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert f"No space left on device ({out}/trials/learned/trials/x.npz)" in err  # it said [Errno 28] alone
    assert f"every trial recorded so far is in {out}/trials" in err and "--resume" in err


def test_run_dir_of_the_wrong_type_is_named():
    from jaxrl_approx.systems import TrialRecorder

    system = JaxSystem(lambda x, u, t: x + u, np.zeros(1), 5)
    with pytest.raises(TypeError, match="run_dir must be a folder path .* got int 5"):
        TrialRecorder(system, lambda xs, us: 0.0, 2, run_dir=5, progress=False)


def test_the_criteria_figure_shows_the_real_cost_first():
    # metrics_table.png left out the real cost (issue 36, item 14)
    from jaxrl_approx import report
    from jaxrl_approx.report import plotting

    comparison = synthetic_comparison()
    rows = report.table_metrics(comparison)
    assert list(rows["learned"])[0] == "real_cost" and rows["learned"]["real_cost"] == SPEC["learned"][0]
    fig = plotting.plot_metrics_table(rows)
    labels = {cell.get_text().get_text() for (_, col), cell in fig.axes[0].tables[0].get_celld().items() if col == -1}
    assert "real cost J" in labels


def test_scenario_prints_the_true_craft(tmp_path, capsys):
    # `scenario --scenario FILE` printed nothing of the true craft (issue 36, item 14)
    path = tmp_path / "heavy.toml"
    path.write_text(Path(HOP).read_text() + "\n[true_craft]\nmass_kg = 1.3\n")
    assert cli.main(["scenario", "--scenario", str(path)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["true_craft"]["mass_kg"] == 1.3 and summary["name"] == "hop"
    assert {"gravity_m_s2", "inertia_kg_m2", "substeps", "mismatch"} <= set(summary["true_craft"])


def test_scenario_dump_errors_name_the_user_s_file(tmp_path, capsys, monkeypatch):
    """Issue 36, item 9: a failed ``scenario --dump`` named the temporary file beside the target."""
    folder = tmp_path / "folder"
    folder.mkdir()
    assert cli.main(["scenario", "--dump", str(folder), "--force"]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert f"--dump {folder}: is a folder" in err and ".tmp" not in err
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert cli.main(["scenario", "--dump", str(blocker / "x.toml")]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert f"--dump {blocker / 'x.toml'}: cannot write it: " in err and ".tmp" not in err

    import os

    def full(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)  # the temporary file cannot be written out: a full disk
    target = tmp_path / "mine.toml"
    assert cli.main(["scenario", "--dump", str(target)]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert f"--dump {target}: cannot write it: No space left on device." in err and ".tmp" not in err
    assert not target.exists() and list(tmp_path.glob(".*.tmp")) == []
