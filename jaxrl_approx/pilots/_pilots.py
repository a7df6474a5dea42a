r"""Pilot objects: every way of flying a scenario, behind one method.

A pilot has a ``name`` and [`Pilot.fly`][jaxrl_approx.pilots.Pilot.fly], which flies the scenario on the
real system (every real flight through a [`TrialRecorder`][jaxrl_approx.systems.TrialRecorder])
and returns a [`PilotResult`][jaxrl_approx.pilots.PilotResult]. A pilot may build on others
flown before it: ``Pilot.uses`` names them, and [`Pilot.fly`][jaxrl_approx.pilots.Pilot.fly] finds
their results in ``context`` (by name) when they were flown; without them it
does the work itself. [`compare_pilots`][jaxrl_approx.pilots.compare_pilots] flies a list of
pilots in an order that respects ``uses``; adding a pilot is adding an object
to that list.

- [`ApproxModelPilot`][jaxrl_approx.pilots.ApproxModelPilot]: ``pi_0``, DDP in the crude model, flown once (the
  learned pilot's first trial when that was flown).
- [`LearnedPilot`][jaxrl_approx.pilots.LearnedPilot]: the learning loop ([`learn`][jaxrl_approx.learning.learn]).
- [`OraclePilot`][jaxrl_approx.pilots.OraclePilot]: iLQR on the true simulator (full DDP where it does not
  converge), warm-started from earlier pilots (the learned policy, the autopilot), one trial; in wind the
  sample-average oracle ([`sample_average_oracle`][jaxrl_approx.pilots.sample_average_oracle]).
- [`ModelFreePilot`][jaxrl_approx.pilots.ModelFreePilot]: SPSA policy search from ``pi_0``.
- [`AutopilotPilot`][jaxrl_approx.pilots.AutopilotPilot]: the hand-tuned cascaded PD tracker, one flight.
- [`DemonstrationPilot`][jaxrl_approx.pilots.DemonstrationPilot]: a control file replayed open loop, one flight.
"""

from __future__ import annotations

import abc
import dataclasses
import os
from collections.abc import Mapping

import jax
import jax.numpy as jnp

from ..core import Policy
from ..craft import Autopilot, Scenario
from ..craft import io as craft_io
from ..learning import FLAT_OPTIONS, BiasCorrectedDDP, NoiseAware, learn
from ..systems import AbstractRealSystem
from ._baselines import approximate_model, fly_once, model_free, oracle, warm_start
from ._result import PilotResult, from_trial
from ._stochastic import sample_average_oracle


class Pilot(abc.ABC):
    """A way of flying a scenario (see the module docstring).

    Attributes:
        name: the pilot's name in results and reports, and its folder under ``trials/``.
        uses: names of pilots whose results [`fly`][jaxrl_approx.pilots.Pilot.fly] reads from ``context``
            when they were flown (they are flown first).

    Examples:
        >>> from jaxrl_approx import Policy
        >>> from jaxrl_approx.pilots import fly_once
        >>> class Hover(Pilot):  # the hover controls, open loop: one recorded real trial
        ...     name = "hover"
        ...     def fly(self, scenario, system, context, run_dir=None, resume=False, progress=None):
        ...         us = scenario.hover_controls()
        ...         policy = Policy.open_loop(us, jnp.zeros((us.shape[0] + 1, scenario.x0.shape[0])))
        ...         return fly_once(self.name, policy, scenario.problem(), system, run_dir=run_dir, resume=resume)
        >>> # compare_pilots(scenario, pilots=[*default_pilots(), Hover()])
    """

    name: str
    uses: tuple[str, ...] = ()

    def prepare(self, scenario: Scenario) -> None:  # noqa: B027 - a hook with nothing to do by default
        """Check, before any pilot flies, that this one can fly ``scenario`` (default: nothing to check)."""

    @abc.abstractmethod
    def fly(self, scenario: Scenario, system: AbstractRealSystem, context: Mapping[str, PilotResult], run_dir=None,
            resume: bool = False, progress=None) -> PilotResult:
        """Fly ``scenario`` on ``system``.

        Args:
            scenario: the task.
            system: its real system (``scenario.real_system()``).
            context: results of the pilots flown before, by name.
            run_dir: this pilot's folder for its trials (``None``: memory only).
            resume: reuse the trials recorded in ``run_dir``.
            progress: progress meter for pilots of many trials.
        """


@dataclasses.dataclass
class ApproxModelPilot(Pilot):
    """``pi_0``: DDP in the crude model, flown once.

    When the pilot ``learned`` was flown, its first trial is ``pi_0`` (no
    trial is flown again); otherwise [`approximate_model`][jaxrl_approx.pilots.approximate_model].
    """

    learned: str | None = "learned"
    name: str = "approx_model"

    @property
    def uses(self) -> tuple[str, ...]:
        return () if self.learned is None else (self.learned,)

    def fly(self, scenario, system, context, run_dir=None, resume=False, progress=None) -> PilotResult:
        learning = getattr(context.get(self.learned), "learning", None)
        if learning is None:
            return dataclasses.replace(approximate_model(scenario.problem(), system, run_dir=run_dir, resume=resume),
                                       name=self.name)
        pi0 = learning.trials[0]
        return from_trial(self.name, pi0, [pi0], solution=learning.model_solution)


@dataclasses.dataclass
class LearnedPilot(Pilot):
    """The learning loop, [`learn`][jaxrl_approx.learning.learn], within ``budget`` real trials.

    Attributes:
        budget: real trials.
        options: further keyword arguments of [`learn`][jaxrl_approx.learning.learn]
            (for example ``{"solver": BiasCorrectedDDP(...)}``); the flat option names of
            ``FLAT_OPTIONS`` (``{"line_search": "sequential"}``) build the solver.
        noise: noise-aware learning ([`NoiseAware`][jaxrl_approx.learning.NoiseAware]) plugged into the
            solver the options build; ``None``: learning as on a deterministic system.
    """

    budget: int = 30
    options: dict = dataclasses.field(default_factory=dict)
    name: str = "learned"
    noise: NoiseAware | None = None

    def fly(self, scenario, system, context, run_dir=None, resume=False, progress=None) -> PilotResult:
        options = dict(self.options)
        flat = {k: options.pop(k) for k in list(options) if k in FLAT_OPTIONS}
        if flat or self.noise is not None:  # the flat options build the solver; the noise parts plug into it
            if flat and options.get("solver") is not None:
                raise TypeError(f"give either solver= or the flat options ({', '.join(sorted(flat))}), not both.")
            solver = options.pop("solver", None) or BiasCorrectedDDP.from_options(**flat)
            options["solver"] = solver if self.noise is None else self.noise.apply(solver)
        res = learn(scenario.problem(), system, budget=self.budget, run_dir=run_dir, resume=resume, progress=progress,
                    **options)
        return PilotResult(self.name, res.policy, res.cost, res.trajectory, list(res.trials), learning=res,
                           searches=True)


@dataclasses.dataclass
class OraclePilot(Pilot):
    """iLQR, or full DDP where iLQR does not converge, on the true simulator ([`oracle`][jaxrl_approx.pilots.oracle]),
    one trial.

    Attributes:
        warm_from: pilots whose best flight warm-starts a solve (a policy as
            it is; a feedback controller, the autopilot, flown in the true
            simulator); those not flown are skipped, and with none the
            problem's initial guess is the warm start.
        options: further keyword arguments of [`oracle`][jaxrl_approx.pilots.oracle].
        sample_average: in wind ([`Scenario.windy`][jaxrl_approx.craft.Scenario.windy]), the number of training keys of
            the sample-average oracle (its gains planned in the mean wind); twice as many more validate it.
        seed: seed of those training keys.
    """

    warm_from: tuple[str, ...] = ("learned", "autopilot")
    options: dict = dataclasses.field(default_factory=dict)
    name: str = "oracle"
    sample_average: int = 8
    seed: int = 1

    @property
    def uses(self) -> tuple[str, ...]:
        return tuple(self.warm_from)

    def fly(self, scenario, system, context, run_dir=None, resume=False, progress=None) -> PilotResult:
        problem = scenario.problem(scenario.true)
        starts = tuple(context[n].policy for n in self.warm_from if n in context) or None
        if scenario.windy:
            mean = scenario.problem(scenario.mean_wind_dynamics())
            keys = jax.random.split(jax.random.PRNGKey(self.seed), 3 * self.sample_average)
            starts = None if starts is None else tuple(warm_start(s, mean) for s in starts)
            policy, info = sample_average_oracle(mean, scenario.random_dynamics(), keys[: self.sample_average],
                                                 warm_starts=starts, validation_keys=keys[self.sample_average:])
            return fly_once(self.name, policy, problem, system, run_dir=run_dir, resume=resume,
                            solution=info["mean_solution"])
        res = oracle(problem, system, warm_starts=starts, run_dir=run_dir, resume=resume, **self.options)
        return dataclasses.replace(res, name=self.name)


@dataclasses.dataclass
class ModelFreePilot(Pilot):
    """SPSA policy search on the real system ([`model_free`][jaxrl_approx.pilots.model_free]).

    Attributes:
        budget: real trials.
        seed: seed of the perturbations.
        options: further keyword arguments of [`model_free`][jaxrl_approx.pilots.model_free].
        start: the pilot whose policy it starts from (``pi_0`` when not flown).
    """

    budget: int = 30
    seed: int = 0
    options: dict = dataclasses.field(default_factory=dict)
    start: str = "approx_model"
    name: str = "model_free"

    @property
    def uses(self) -> tuple[str, ...]:
        return (self.start,)

    def fly(self, scenario, system, context, run_dir=None, resume=False, progress=None) -> PilotResult:
        init = context[self.start].policy if self.start in context else None
        res = model_free(scenario.problem(), system, init, budget=self.budget, seed=self.seed, run_dir=run_dir,
                         resume=resume, progress=progress, **self.options)
        return dataclasses.replace(res, name=self.name)


@dataclasses.dataclass
class AutopilotPilot(Pilot):
    """The hand-tuned cascaded PD tracker ([`Autopilot`][jaxrl_approx.craft.Autopilot]), one recorded flight.

    Attributes:
        gains: keyword arguments of [`from_scenario`][jaxrl_approx.craft.Autopilot.from_scenario].
    """

    gains: dict = dataclasses.field(default_factory=dict)
    name: str = "autopilot"

    def fly(self, scenario, system, context, run_dir=None, resume=False, progress=None) -> PilotResult:
        controller = Autopilot.from_scenario(scenario, **self.gains)
        return fly_once(self.name, controller, scenario.problem(), system, run_dir=run_dir, resume=resume)


@dataclasses.dataclass
class DemonstrationPilot(Pilot):
    """A control file (``time_s thrust_N torque_N_m`` per line) replayed open loop, one flight.

    Attributes:
        path: the control file; one line per control step of the scenario.
    """

    path: str | os.PathLike
    name: str = "demonstration"

    def controls(self, scenario: Scenario) -> jnp.ndarray:
        """The file's controls ``(H, m)``, checked against the scenario's step and horizon.

        Raises:
            ValueError: when the file steps at another ``dt`` or has another number of steps.
        """
        us, dt = craft_io.read_controls(self.path)
        if abs(dt - scenario.dt_s) > 1e-9 * scenario.dt_s:
            raise ValueError(f"demonstration '{self.path}' steps at {dt!r} s but the scenario at {scenario.dt_s!r} s.")
        if us.shape[0] != scenario.horizon:
            raise ValueError(f"demonstration '{self.path}' has {us.shape[0]} steps but the scenario horizon is "
                             f"{scenario.horizon}; give one control line per step.")
        return jnp.asarray(us)

    def prepare(self, scenario: Scenario) -> None:  # noqa: B027 - a hook with nothing to do by default
        self.controls(scenario)

    def fly(self, scenario, system, context, run_dir=None, resume=False, progress=None) -> PilotResult:
        us = self.controls(scenario)
        policy = Policy.open_loop(us, jnp.zeros((scenario.horizon + 1, scenario.x0.shape[0])))
        return fly_once(self.name, policy, scenario.problem(), system, run_dir=run_dir, resume=resume)


def default_pilots(budget: int = 30, *, seed: int = 0, model_free_budget: int | None = None,
                   learn_options: dict | None = None, demonstration: str | os.PathLike | None = None,
                   noise: NoiseAware | None = None) -> list[Pilot]:
    """The pilots of ``jaxrl-approx run``: approximate model, learned, oracle, model-free, autopilot
    (and a demonstration, given its control file). ``noise``: the learned pilot learns noise-aware.

    Examples:
        >>> [p.name for p in default_pilots(budget=10)]
        ['approx_model', 'learned', 'oracle', 'model_free', 'autopilot']
    """
    pilots = [ApproxModelPilot(), LearnedPilot(budget, dict(learn_options or {}), noise=noise), OraclePilot(),
              ModelFreePilot(model_free_budget or budget, seed), AutopilotPilot()]
    return pilots + ([] if demonstration is None else [DemonstrationPilot(demonstration)])
