r"""The main job: pilots flown on one scenario, judged on the thesis's criteria.

:func:`compare_pilots` flies a list of pilot objects (by default
:func:`default_pilots`: approximate model, learned, oracle, model-free,
autopilot, and a demonstration when given) on the scenario's real system
(:meth:`~jaxrl_approx.Scenario.real_system`). Each gets its real cost, trials
used and :func:`~jaxrl_approx.evaluate` metrics, gathered in a
:class:`Comparison` (data only: :mod:`jaxrl_approx.report` turns it into
``report.json`` / ``report.md``, figures and the learned policy's control
file). With ``out_dir`` every real trial is written as it happens under
``out_dir/trials/<pilot>/`` and an interrupted run resumes from there.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..core import ControlProblem, Policy, Trajectory
from ..core._dtype import warn_if_float32
from ..craft import Scenario, evaluate
from ..craft import io as craft_io
from ..learning import LearningResult, NoiseAware
from ..systems import JaxSystem
from ._baselines import fly_once
from ._pilots import Pilot, default_pilots
from ._result import PilotResult
from ._stochastic import HeldOut, held_out

#: Seed of the held-out keys of a windy comparison (never used for learning or the oracle's training keys).
HELD_OUT_SEED = 20_061_006


@dataclasses.dataclass
class Comparison:
    """Pilots flown on one scenario (see :func:`compare_pilots`).

    Attributes:
        scenario: the task.
        pilots: ``{name: PilotResult}``, in the order the pilots were listed.
        metrics: ``{name: evaluate(flight, scenario)}`` of each pilot's best flight.
        held_out: in wind, ``{name: HeldOut}``: each pilot's policy flown on the held-out keys
            (expected cost, its 95 % interval, crash rate); empty on a deterministic craft.
    """

    scenario: Scenario
    pilots: dict[str, PilotResult]
    metrics: dict[str, dict[str, Any]]
    held_out: dict[str, HeldOut] = dataclasses.field(default_factory=dict)

    @property
    def learning(self) -> LearningResult | None:
        """The learning solver's result: that of the pilot ``learned``, else of the first pilot that learned."""
        ordered = [self.pilots["learned"]] if "learned" in self.pilots else []
        return next((r.learning for r in ordered + list(self.pilots.values()) if r.learning is not None), None)


def _flying_order(pilots: Sequence[Pilot], known: Mapping) -> list[Pilot]:
    """``pilots`` reordered so that each comes after the listed pilots it uses."""
    names = [p.name for p in pilots]
    if len(set(names)) != len(names) or set(names) & set(known):
        raise ValueError(f"pilot names must be distinct (and not already in context), got {names}.")
    order, done, pending = [], set(known), list(pilots)
    while pending:
        ready = next((p for p in pending if all(u in done or u not in names for u in p.uses)), None)
        if ready is None:
            raise ValueError(f"pilots {[p.name for p in pending]} use each other in a cycle.")
        order.append(ready)
        done.add(ready.name)
        pending.remove(ready)
    return order


def fly_pilots(scenario: Scenario, pilots: Sequence[Pilot], *, out_dir=None, resume: bool = False, progress=None,
               context: Mapping[str, PilotResult] | None = None) -> dict[str, PilotResult]:
    """Fly ``pilots`` on ``scenario``'s real system, each after the pilots it uses.

    Args:
        scenario: the task.
        pilots: pilot objects with distinct names.
        out_dir: run folder; pilot ``p`` records its trials under ``out_dir/trials/<p.name>``.
        resume: continue the run in ``out_dir`` without repeating recorded trials.
        progress: progress meter (default: when interactive).
        context: results flown earlier, by name, that the pilots may use.

    Returns:
        ``{name: PilotResult}`` in the order of ``pilots``.
    """
    warn_if_float32("fly_pilots")
    for p in pilots:
        p.prepare(scenario)
    system = scenario.real_system()
    flown = dict(context or {})
    for p in _flying_order(pilots, flown):
        run_dir = None if out_dir is None else Path(out_dir) / "trials" / p.name
        flown[p.name] = p.fly(scenario, system, dict(flown), run_dir=run_dir, resume=resume, progress=progress)
    return {p.name: flown[p.name] for p in pilots}


def flight_metrics(result: PilotResult, scenario: Scenario) -> dict[str, Any]:
    """:func:`~jaxrl_approx.evaluate` of a pilot's best flight as flown (cut at a crash: :meth:`PilotResult.flight`)."""
    traj = result.flight()
    return evaluate(Trajectory(xs=jnp.asarray(traj.xs), us=None if traj.us is None else jnp.asarray(traj.us)),
                    scenario)


def compare_pilots(scenario: Scenario, *, budget: int = 30, seed: int = 0, out_dir=None, resume: bool = False,
                   progress=None, demonstration: str | os.PathLike | None = None,
                   model_free_budget: int | None = None, learn_options: dict | None = None,
                   pilots: Sequence[Pilot] | None = None, held_out_keys: int = 100,
                   noise: NoiseAware | None = None) -> Comparison:
    """Fly every pilot on ``scenario`` and judge each flight (see the module docstring).

    Args:
        scenario: the task.
        budget: real trials for the learning loop (and for model-free search,
            unless ``model_free_budget`` is given).
        seed: seed of the model-free search's perturbations.
        out_dir: run folder; every trial is written under ``out_dir/trials``.
        resume: continue the run in ``out_dir`` without repeating recorded trials.
        progress: progress meter (default: when interactive).
        demonstration: a control file (time_s thrust_N torque_N_m per line) to
            replay on the real system as the ``demonstration`` pilot.
        learn_options: extra keyword arguments for :func:`~jaxrl_approx.learn`.
        pilots: the pilot objects to fly instead of :func:`default_pilots`
            (which the arguments above configure; in wind the learned pilot learns noise-aware).
        held_out_keys: in wind (:attr:`~jaxrl_approx.Scenario.windy`), how many held-out keys
            every pilot's policy is flown on for :attr:`Comparison.held_out`.
        noise: in wind, the learned pilot's noise-aware parts (default ``NoiseAware()``).

    Examples:
        >>> # comparison = compare_pilots(Scenario.default(), budget=30, out_dir="run")
        >>> # jaxrl_approx.report.write(comparison, "run")
    """
    warn_if_float32("compare_pilots")
    if pilots is None:
        pilots = default_pilots(budget, seed=seed, model_free_budget=model_free_budget, learn_options=learn_options,
                                demonstration=demonstration,
                                noise=(noise or NoiseAware()) if scenario.windy else None)
    results = fly_pilots(scenario, pilots, out_dir=out_dir, resume=resume, progress=progress)
    measured = held_out_evaluation(scenario, results, held_out_keys) if scenario.windy else {}
    return Comparison(scenario, results, {n: flight_metrics(r, scenario) for n, r in results.items()}, measured)


def held_out_evaluation(scenario: Scenario, results: Mapping[str, PilotResult], count: int) -> dict[str, HeldOut]:
    """Every pilot's policy flown on the same ``count`` held-out keys (seed :data:`HELD_OUT_SEED`)."""
    keys = jax.random.split(jax.random.PRNGKey(HELD_OUT_SEED), count)
    system, problem = scenario.real_system(), scenario.problem()
    return {n: held_out(r.policy, problem, system, keys, name=f"{n}_held_out") for n, r in results.items()
            if r.policy is not None}


def _replay_file(path: Path, scenario: Scenario) -> PilotResult:
    """A control file flown open loop on the scenario's real system (any number of steps)."""
    us, dt = craft_io.read_controls(path)
    if abs(dt - scenario.dt_s) > 1e-9 * scenario.dt_s:
        raise ValueError(f"'{path}' steps at {dt!r} s but the scenario at {scenario.dt_s!r} s.")
    system = scenario.real_system()
    if us.shape[0] != system.horizon:
        system = JaxSystem(system.dynamics, system.x0, us.shape[0], system.lower, system.upper, system.crashed)
    policy = Policy.open_loop(jnp.asarray(us), jnp.zeros((us.shape[0] + 1, scenario.x0.shape[0])))
    problem = ControlProblem(scenario.true, scenario.running_cost, scenario.terminal_cost, scenario.x0, us)
    return fly_once("demonstration", policy, problem, system)


def evaluate_file(path, scenario: Scenario) -> dict[str, Any]:
    """Real cost and metrics of a demonstration file: a control file (replayed on the real system) or a state log.

    The kind is read from the file's header line, or from its column count.

    Returns:
        ``{"file", "kind", "steps", "real_cost", "crashed_at_s", "metrics"}``: ``real_cost`` is the
        objective the optimisers minimise, on the replayed flight (``None`` for a state log, which has
        no controls); ``crashed_at_s`` the time the flight ended in a crash (``None`` if it did not).
    """
    path = Path(path)
    kind = craft_io.sniff(path)
    cost, crashed_at = None, None
    if kind == "controls":
        flown = _replay_file(path, scenario)
        cost, steps = flown.cost, int(np.shape(flown.trajectory.us)[0])
        crashed_at = None if flown.done_at is None else flown.done_at * scenario.dt_s
        traj = flown.flight()
        traj = Trajectory(xs=jnp.asarray(traj.xs), us=jnp.asarray(traj.us))
    else:
        xs, dt = craft_io.read_states(path)
        traj = craft_io.state_trajectory(xs)
        steps = int(traj.xs.shape[0] - 1)
    return {"file": str(path), "kind": kind, "steps": steps, "real_cost": cost,
            "crashed_at_s": crashed_at, "metrics": evaluate(traj, scenario)}
