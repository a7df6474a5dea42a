r"""Receding-horizon re-planning in a fitted model, flown on the real system from the measured state.

The controller, [`RecedingHorizon`][jaxrl_approx.learning.RecedingHorizon], is in ``_horizon``.

[`learn_receding`][jaxrl_approx.learning.learn_receding] is the learning loop around it with the one trial counter
([`TrialRecorder`][jaxrl_approx.systems.TrialRecorder]): fly ``pi_0`` (the model plan), then repeatedly fit the model's
learnable leaves to every trial so far ([`ParameterFit`][jaxrl_approx.learning.ParameterFit]) and fly one
receding-horizon episode in the fitted model (trial label ``"receding"``; its first window warm-started from
the whole-horizon plan in that fitted model, made as ``pi_0``'s plan is), until the budget, ``patience``
episodes without a lower real cost, or a trial that passes ``success(trial)``. On dm_control's cartpole
swing-up from a textbook model 20-30 % off this swings up on every seed measured where ``learn``'s
defaults mostly do not, and on the torque-limited pendulum's (``benchmarks/README.md``,
MuJoCo section).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from .. import ddp
from ..core import ControlProblem, check_int
from ..core._files import fingerprint
from ..systems import RunDirectoryError, Trial, TrialRecorder
from ._corrections import ParameterFit
from ._horizon import RecedingHorizon
from ._learn import real_cost_function
from ._results import LearningError
from ._solver import plan_in_model

_STOPS = {"success": "a trial passed success(trial)", "converged": "patience episodes without a lower real cost",
          "budget": "the trial budget is spent; raise budget to keep trying"}


@dataclasses.dataclass
class RecedingResult:
    """What [`learn_receding`][jaxrl_approx.learning.learn_receding] produced.

    Attributes:
        controller: what the best trial flew (``pi_0``'s [`Policy`][jaxrl_approx.core.Policy], or a
            [`RecedingHorizon`][jaxrl_approx.learning.RecedingHorizon] in the model fitted before it); fly it again with
            ``system.run([controller])``.
        cost: the best trial's real cost.
        trials: every real trial, in order (``pi_0`` is trial 0, then the ``"receding"`` episodes).
        model: the model fitted to every trial (the problem's model without a fit).
        leaves: ``model``'s learnable leaves; ``nominal``: the problem model's.
        stop_reason: ``"success"``, ``"converged"`` or ``"budget"`` (``STOPS`` says what each means).
        model_solution: the model plan behind ``pi_0``.
        budget: the trial budget.
    """

    controller: Any
    cost: float
    trials: list[Trial]
    model: Any
    leaves: tuple
    nominal: tuple
    stop_reason: str
    model_solution: ddp.Solution
    budget: int

    @property
    def trials_used(self) -> int:
        return len(self.trials)

    @property
    def pi0_cost(self) -> float:
        return self.trials[0].cost

    @property
    def best(self) -> Trial:
        """The trial with the lowest real cost (the first of equals)."""
        return min(self.trials, key=lambda t: t.cost)


#: What each ``RecedingResult.stop_reason`` means.
STOPS = _STOPS


def _check_setup(recorder: TrialRecorder, setup: str, resume: bool) -> None:
    """Save the run's settings in its run directory; on resume, refuse a directory of other settings."""
    if recorder.directory is None:
        return
    saved = recorder.directory.load_state() if resume else None
    if saved is not None and saved.get("setup") != setup:
        raise RunDirectoryError(f"{recorder.run_dir} holds a receding-horizon run of another problem or other "
                                "settings (window, every, iterations, restart, patience, fit); pick another folder, or "
                                "resume with that run's settings.")
    recorder.directory.save_state({"setup": setup})


def _plan_in(problem: ControlProblem, model, fallback) -> np.ndarray:
    """The controls of the whole-horizon plan in ``model`` (``pi_0``'s solver), the episode's first window's warm
    start: a plan in the model the pilot flies, not in the crude one; ``fallback`` where it is not finite."""
    try:
        us = np.asarray(plan_in_model(problem.with_dynamics(model), solver=ddp.DDP(max_iter=200)).us)
    except LearningError:
        return fallback
    return us if np.all(np.isfinite(us)) else fallback


def _episodes(problem, recorder, plan, fit, settings: dict, patience, success) -> str:
    """Fly ``pi_0``'s successors until a stop rule holds; the stop reason."""
    best, since, model = recorder.trials[0].cost, 0, problem.dynamics
    while True:
        if success is not None and success(recorder.trials[-1]):
            return "success"
        if recorder.remaining == 0:
            return "budget"
        if patience is not None and since >= patience:
            return "converged"
        warm = plan.us
        if fit is not None:
            model = fit.fit(problem.dynamics, recorder.trials, learnable=problem.learnable)
            warm = _plan_in(problem, model, plan.us)
        controller = RecedingHorizon(problem, model, warm_us=warm, **settings)
        (trial,) = recorder.run([controller], iteration=len(recorder.trials), label="receding")
        since = 0 if trial.cost < best else since + 1
        best = min(best, trial.cost)


_FIT = ParameterFit()


def learn_receding(problem: ControlProblem, system, *, budget: int = 20, window: int = 150, every: int = 5,
                   iterations: int = 10, restart: bool = True, patience: int | None = 3,
                   success: Callable[[Trial], bool] | None = None, fit: ParameterFit | None = _FIT, run_dir=None,
                   resume: bool = False, progress=None, event_costs: dict | None = None) -> RecedingResult:
    """Fly ``pi_0``, then receding-horizon episodes in the model fitted to every trial so far (module docstring).

    Args:
        problem: the problem in the crude model, with ``learnable=`` naming the leaves to fit.
        system: a sequential real system ([`BlackBoxSystem`][jaxrl_approx.systems.BlackBoxSystem], a
            [`DmControlSystem`][jaxrl_approx.systems.DmControlSystem], ...); a
            [`JaxSystem`][jaxrl_approx.systems.JaxSystem] is refused.
        budget: real trials allowed, ``pi_0``'s included; never exceeded.
        window, every, iterations, restart: the [`RecedingHorizon`][jaxrl_approx.learning.RecedingHorizon] setting.
        patience: stop after this many receding episodes without a lower real cost than the best so far
            (``None``: never; then only the budget or ``success`` stop).
        success: ``success(trial) -> bool``; the loop stops after the first trial (``pi_0``'s included) it passes.
        fit: how the model is fitted to the trials (``None``: every episode flies the problem's own model).
        run_dir, resume: the run directory (every trial written as it happens) and whether to continue the run
            in it (its trials are replayed, none flown again).
        progress: a progress meter, or ``True`` / ``False`` / ``None`` (a bar when interactive,
            else a plain line per trial).
        event_costs: ``{event: penalty}`` added to the real cost of a trial that ended with that event.

    Returns:
        A [`RecedingResult`][jaxrl_approx.learning.RecedingResult].

    Raises:
        LearningError: when the model plan behind ``pi_0`` is not finite (before any trial).
    """
    if not getattr(system, "flies_controllers", False):
        raise TypeError(f"learn_receding flies its controller step by step in Python, on a sequential system "
                        f"(BlackBoxSystem, GymnasiumSystem without vector=, DmControlSystem, MujocoSystem); got "
                        f"{type(system).__name__}, which flies Policy objects or traced controllers only.")
    if fit is not None and fit.picker(problem.learnable) is None:
        raise ValueError("learn_receding fits the model's learnable leaves, and this problem has none: build the "
                         "ControlProblem with learnable=lambda m: (m.a, m.b), give fit=ParameterFit(where=...), or "
                         "pass fit=None to fly the problem's own model.")
    patience = None if patience is None else check_int(patience, "patience", what="episodes without improvement")
    settings = {"window": window, "every": every, "iterations": iterations, "restart": restart}
    RecedingHorizon(problem, **settings)  # the settings checked before any solve or trial
    plan = plan_in_model(problem, solver=ddp.DDP(max_iter=200))
    if not bool(np.all(np.isfinite(plan.us))):
        raise LearningError("the model plan behind pi_0 is not finite; no trial was spent. Check the model, the costs "
                            "and us0.")
    recorder = TrialRecorder(system, real_cost_function(problem.running_cost, problem.terminal_cost), budget,
                             run_dir=run_dir, resume=resume, name="receding", progress=progress,
                             event_costs=event_costs, x0=problem.x0)
    try:
        _check_setup(recorder, fingerprint(problem, repr(sorted(settings.items())), repr(patience), repr(fit),
                                           repr(sorted(recorder.event_costs.items()))), resume)
        recorder.run([plan.policy], label="pi0")
        reason = _episodes(problem, recorder, plan, fit, settings, patience, success)
    finally:
        recorder.close()
    trials = list(recorder.trials)
    model = problem.dynamics if fit is None else fit.fit(problem.dynamics, trials, learnable=problem.learnable)
    values = (lambda m: ()) if fit is None else (lambda m: fit.values(m, learnable=problem.learnable))
    best = min(trials, key=lambda t: t.cost)
    return RecedingResult(controller=best.policy, cost=best.cost, trials=trials, model=model, leaves=values(model),
                          nominal=values(problem.dynamics), stop_reason=reason, model_solution=plan, budget=budget)
