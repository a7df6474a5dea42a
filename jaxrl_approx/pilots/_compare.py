r"""The main job: every pilot on one scenario, judged on the thesis's criteria.

:func:`compare_pilots` flies, on the scenario's real system
(:meth:`~jaxrl_approx.Scenario.real_system`):

- ``learned``: the learning loop (:func:`~jaxrl_approx.learn`) within ``budget`` trials;
- ``approx_model``: ``pi_0``, the loop's first trial (plain model-based control);
- ``oracle``: DDP on the true simulator, warm-started from the learned policy
  and from the autopilot's flight, the better kept (a lower bound, not a
  learning method), one trial;
- ``model_free``: SPSA policy search from ``pi_0`` with the same budget;
- ``autopilot``: the hand-tuned cascaded PD tracker, one flight;
- ``demonstration``: a user's control file replayed open loop (optional).

Each gets its real cost, trials used and :func:`~jaxrl_approx.evaluate`
metrics. :class:`Comparison` turns them into ``report.json`` / ``report.md``,
figures and the learned policy's control file; with ``out_dir`` every real
trial is written as it happens under ``out_dir/trials/<method>/`` and an
interrupted run resumes from there.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from ..craft import io as _io
from ..craft._autopilot import Autopilot, fly_autopilot
from ._baselines import model_free, oracle
from ..learning._learn import LearningResult, learn, real_cost_function
from ..core._rollout import Policy, Trajectory
from ..craft._scenario import Scenario
from ..core._files import atomic_write_bytes, atomic_write_json
from ..systems import TrialRecorder
from ..craft.metrics import evaluate

@dataclasses.dataclass
class PilotResult:
    """One pilot's flight: ``name``, real ``trajectory``, ``real_cost``, ``trials`` used, ``metrics``."""

    name: str
    trajectory: Trajectory
    real_cost: float | None
    trials: int
    metrics: dict
    curve: tuple[np.ndarray, np.ndarray] | None = None


def _json_value(v):
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if np.isfinite(v) else None
    return v


@dataclasses.dataclass
class Comparison:
    """Every pilot on one scenario (see :func:`compare_pilots`)."""

    scenario: Scenario
    pilots: dict[str, PilotResult]
    learning: LearningResult

    def as_json(self) -> dict[str, Any]:
        """The ``report.json`` document."""
        sc = self.scenario
        hist = [{"iteration": int(h["iteration"]), "trials": int(h["trials"]), "real_cost": _json_value(h["real_cost"]),
                 "alpha": _json_value(h["alpha"])} for h in self.learning.history]
        return {
            "scenario": {"name": sc.name, "horizon": sc.horizon, "dt_s": sc.dt_s},
            "methods": {name: {"real_cost": _json_value(p.real_cost), "trials": p.trials,
                               "metrics": {k: _json_value(v) for k, v in p.metrics.items()}}
                        for name, p in self.pilots.items()},
            "learning": {"trials_used": self.learning.trials_used, "iterations": self.learning.iterations,
                         "stop_reason": self.learning.stop_reason, "history": hist},
        }

    def table(self) -> str:
        """A plain-text summary table (one row per pilot)."""
        cols = ("real_cost", "trials", "collision", "landing_error_m", "deviation_max_m", "mean_jerk_m_s3",
                "duration_s")
        head = f"{'pilot':<14}" + "".join(f"{c:>17}" for c in cols)
        rows = [head, "-" * len(head)]
        for name, p in self.pilots.items():
            vals = {"real_cost": p.real_cost, "trials": p.trials, **p.metrics}
            rows.append(f"{name:<14}" + "".join(f"{_fmt(vals.get(c)):>17}" for c in cols))
        return "\n".join(rows)

    def figures(self) -> dict[str, Any]:
        """The report's figures: ``{file stem: matplotlib Figure}``."""
        from ..report import plotting

        paths = {n: p.trajectory for n, p in self.pilots.items()}
        curves = {n: p.curve for n, p in self.pilots.items() if p.curve is not None}
        oracle_cost = self.pilots["oracle"].real_cost if "oracle" in self.pilots else None
        return {
            "deck": plotting.plot_deck(self.scenario, paths),
            "velocities": plotting.plot_velocities(self.scenario, paths),
            "deviation": plotting.plot_deviation(self.scenario, paths),
            "jerk": plotting.plot_jerk(self.scenario, paths),
            "work": plotting.plot_work(self.scenario, paths),
            "attitude": plotting.plot_attitude(self.scenario, paths),
            "learning_curves": plotting.plot_learning_curves(curves, oracle_cost=oracle_cost),
            "metrics_table": plotting.plot_metrics_table({n: p.metrics for n, p in self.pilots.items()}),
        }

    def write(self, out_dir) -> dict[str, Path]:
        """Write ``report.json``, ``report.md``, ``figures/*.png`` and ``learned_controls.dat``."""
        from ..report import plotting

        out = Path(out_dir)
        (out / "figures").mkdir(parents=True, exist_ok=True)
        written = {}
        for stem, fig in self.figures().items():
            written[stem] = plotting.save_figure(fig, out / "figures" / f"{stem}.png", dpi=110)
        written["controls"] = _io.write_controls(out / "learned_controls.dat", np.asarray(self.learning.trajectory.us),
                                                 self.scenario.dt_s)
        report = self.as_json()
        atomic_write_json(out / "report.json", report)
        written["report.json"] = out / "report.json"
        atomic_write_bytes(out / "report.md", self.markdown(written).encode())
        written["report.md"] = out / "report.md"
        return written

    def markdown(self, written: dict[str, Path] | None = None) -> str:
        sc = self.scenario
        lines = [f"# jaxrl_approx report: scenario `{sc.name}`", "",
                 f"Horizon {sc.horizon} steps of {sc.dt_s:g} s; reference {float(sc.reference.length_m):.1f} m; "
                 f"model mismatch scale {float(sc.true.true.mismatch):g}.", "",
                 "## Pilots", "", "| pilot | real cost | real trials |", "|---|---:|---:|"]
        for n, p in self.pilots.items():
            lines.append(f"| {n} | {_fmt(p.real_cost)} | {p.trials} |")
        lines += ["", "## Criteria (thesis, chapter 5)", ""]
        names = list(self.pilots)
        lines.append("| criterion | " + " | ".join(names) + " |")
        lines.append("|---|" + "---:|" * len(names))
        for key in next(iter(self.pilots.values())).metrics:
            lines.append(f"| {key} | " + " | ".join(_fmt(self.pilots[n].metrics.get(key)) for n in names) + " |")
        lr = self.learning
        lines += ["", "## Learning", "",
                  f"{lr.trials_used} real trials, {lr.iterations} iterations, stopped: {lr.stop_reason}.", "",
                  "| iteration | trials | real cost | alpha |", "|---:|---:|---:|---:|"]
        for h in lr.history:
            lines.append(f"| {h['iteration']} | {h['trials']} | {_fmt(h['real_cost'])} | {_fmt(h['alpha'])} |")
        if written:
            lines += ["", "## Figures", ""]
            for stem in ("deck", "learning_curves", "deviation", "velocities", "jerk", "work", "attitude",
                         "metrics_table"):
                if stem in written:
                    lines.append(f"![{stem}](figures/{stem}.png)")
            lines += ["", "The learned policy's controls: `learned_controls.dat` (time_s thrust_N torque_N_m)."]
        return "\n".join(lines) + "\n"


def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    v = float(v)
    if not np.isfinite(v):
        return "—"
    return f"{v:.4g}" if abs(v) < 1e5 else f"{v:.3e}"


def compare_pilots(scenario: Scenario, *, budget: int = 30, seed: int = 0, out_dir=None, resume: bool = False,
                   progress: bool | None = None, demonstration: str | os.PathLike | None = None,
                   model_free_budget: int | None = None, learn_options: dict | None = None) -> Comparison:
    """Fly every pilot on ``scenario`` (see the module docstring).

    Args:
        scenario: the task.
        budget: real trials for the learning loop (and for model-free search,
            unless ``model_free_budget`` is given).
        seed: seed of the model-free search's perturbations.
        out_dir: run folder; every trial is written under ``out_dir/trials``.
        resume: continue the run in ``out_dir`` without repeating recorded trials.
        progress: progress bars (default: when interactive).
        demonstration: a control file (time_s thrust_N torque_N_m per line) to
            replay on the real system as the ``demonstration`` pilot.
        learn_options: extra keyword arguments for :func:`~jaxrl_approx.learn`.
    """
    trials_dir = None if out_dir is None else Path(out_dir) / "trials"
    sub = (lambda name: None) if trials_dir is None else (lambda name: trials_dir / name)  # noqa: E731
    system = scenario.real_system()
    costs = (scenario.running_cost, scenario.terminal_cost)
    cost_of = real_cost_function(*costs)
    demo_us = None
    if demonstration is not None:
        demo_us, dt = _io.read_controls(demonstration)
        if abs(dt - scenario.dt_s) > 1e-9 * scenario.dt_s:
            raise ValueError(f"demonstration '{demonstration}' steps at {dt!r} s but the scenario at {scenario.dt_s!r} s.")
        if demo_us.shape[0] != scenario.horizon:
            raise ValueError(f"demonstration '{demonstration}' has {demo_us.shape[0]} steps but the scenario horizon is "
                             f"{scenario.horizon}; give one control line per step.")

    learned = learn(scenario.approx, system, *costs, scenario.x0, scenario.initial_controls(), budget=budget,
                    lower=scenario.lower, upper=scenario.upper, run_dir=sub("learned"), resume=resume,
                    progress=progress, **(learn_options or {}))
    pi0 = learned.trials[0]
    autopilot = Autopilot.from_scenario(scenario)
    orc = oracle(scenario.true, system, *costs, scenario.x0, learned.policy,
                 extra_inits=(fly_autopilot(scenario, autopilot=autopilot).us,),
                 lower=scenario.lower, upper=scenario.upper, run_dir=sub("oracle"), resume=resume)
    mf = model_free(system, *costs, pi0.policy, budget=model_free_budget or budget, seed=seed,
                    run_dir=sub("model_free"), resume=resume, progress=progress)
    auto = system.fly(autopilot)

    def pilot(name, xs, us, cost, trials, curve=None):
        traj = Trajectory(xs=jnp.asarray(xs), us=None if us is None else jnp.asarray(us))
        return PilotResult(name, traj, cost, trials, evaluate(traj, scenario), curve)

    pilots = {
        "approx_model": pilot("approx_model", pi0.xs, pi0.us, pi0.cost, 1),
        "learned": pilot("learned", learned.trajectory.xs, learned.trajectory.us, learned.cost,
                         learned.trials_used, learned.curve()),
        "oracle": pilot("oracle", orc.trajectory.xs, orc.trajectory.us, orc.cost, orc.trials_used),
        "model_free": pilot("model_free", mf.trajectory.xs, mf.trajectory.us, mf.cost, mf.trials_used, mf.curve()),
        "autopilot": pilot("autopilot", auto.xs, auto.us, cost_of(auto.xs, auto.us), 1),
    }
    if demo_us is not None:
        rec = TrialRecorder(system, cost_of, 1, run_dir=sub("demonstration"), resume=resume, name="demonstration",
                            progress=False)
        (tr,) = rec.run([Policy.open_loop(jnp.asarray(demo_us), jnp.zeros((scenario.horizon + 1, 6)))],
                        label="demonstration")
        pilots["demonstration"] = pilot("demonstration", tr.xs, tr.us, tr.cost, 1)
    return Comparison(scenario, pilots, learned)


def evaluate_file(path, scenario: Scenario) -> dict[str, Any]:
    """Metrics of a demonstration file: a control file (replayed on the real system) or a state log.

    The kind is read from the file's header line, or from its column count.
    """
    path = Path(path)
    kind = _io.sniff(path)
    if kind == "controls":
        us, dt = _io.read_controls(path)
        if abs(dt - scenario.dt_s) > 1e-9 * scenario.dt_s:
            raise ValueError(f"'{path}' steps at {dt!r} s but the scenario at {scenario.dt_s!r} s.")
        system = scenario.real_system()
        if us.shape[0] != system.horizon:
            system = type(system)(system.dynamics, system.x0, us.shape[0], system.lower, system.upper, system.crashed)
        out = system.run([Policy.open_loop(jnp.asarray(us), jnp.zeros((us.shape[0] + 1, 6)))])[0]
        traj = Trajectory(xs=jnp.asarray(out.xs), us=jnp.asarray(out.us))
    else:
        xs, dt = _io.read_states(path)
        traj = _io.state_trajectory(xs)
    return {"file": str(path), "kind": kind, "steps": int(traj.xs.shape[0] - 1), "metrics": evaluate(traj, scenario)}
