r"""Receding-horizon re-planning in a fitted model, flown on the real system from the measured state.

[`RecedingHorizon`][jaxrl_approx.learning.RecedingHorizon] is a controller with per-episode state
([`AbstractEpisodeController`][jaxrl_approx.systems.AbstractEpisodeController]) that a sequential system flies step by
step: every ``every`` steps it solves a ``window``-step iLQR problem in its model from the MEASURED state
(``iterations`` iterations, the problem's box, warm-started from the last window's plan shifted by the
steps flown since and rolled out with that plan's gains, the first window from ``warm_us``), and between
re-plans it flies that plan with its time-varying LQR gains, clipped to the box. With ``restart`` (the default)
every later window is also solved from the problem's ``us0`` (open loop) and the plan of lower model cost is
kept: a warm start keeps iLQR in its plan's basin, which is what holds an unstable balance, and also what keeps
a swing-up in a plan that no longer fits the measured state (a torque-limited pendulum that the last plan meant to
swing round once more, now near upright and slow; a plan leaning on the box that the measured swing has left).
Every window has the same length and ends with the problem's terminal cost, also near the end of the horizon
(the plan then reaches past ``H``; one window shape, one compile). The costs and the model see the window's own
step index (0 to ``window - 1``): use time-invariant costs and dynamics. A window solve with a non-finite plan keeps
flying the previous window's plan (its count is ``Outcome.info["controller"]["kept"]``).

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
from typing import Any, NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .. import ddp
from ..core import ControlProblem, Policy, check_int
from ..core._files import fingerprint
from ..systems import AbstractEpisodeController, BlackBoxSystem, RunDirectoryError, Trial, TrialRecorder
from ._corrections import ParameterFit
from ._learn import real_cost_function
from ._results import LearningError
from ._solver import plan_in_model


class _Plan(NamedTuple):
    """One window's plan in NumPy: controls ``us (W, m)``, states ``xs (W+1, n)``, gains ``K (W, m, n)``."""

    us: np.ndarray
    xs: np.ndarray
    K: np.ndarray


@dataclasses.dataclass
class EpisodeState:
    """A receding-horizon episode as it is flown: the plan in use, the step it was made at, and counts."""

    plan: _Plan | None = None
    k0: int = 0
    solves: int = 0
    kept: int = 0  # window solves whose plan was not finite: the previous plan kept flying


def _rows(box, t: int, window: int, horizon: int):
    """The box rows of a window starting at ``t``: ``(m,)`` as it is, ``(H, m)`` sliced (past ``H``: the last row)."""
    if box is None or box.ndim == 1:
        return box
    return box[np.minimum(np.arange(t, t + window), horizon - 1)]


class RecedingHorizon(eqx.Module, AbstractEpisodeController):
    """Re-plan a ``window``-step iLQR problem every ``every`` steps from the measured state (module docstring).

    Args:
        problem: the [`ControlProblem`][jaxrl_approx.core.ControlProblem]: its costs, box and horizon (and model, unless
            ``dynamics`` is given).
        dynamics: the model to plan in (default the problem's), e.g. one fitted to real trials.
        window: steps per window (1 to the horizon).
        every: steps flown between re-plans (1 to ``window``).
        iterations: iLQR iterations per window (warm-started, so a few suffice).
        warm_us: the first window's initial controls ``(k, m)`` (padded with zeros or cut to ``window``);
            default the problem's ``us0`` (for a swing-up, the model plan ``pi_0``'s controls work well).
        restart: also solve every later window from the problem's ``us0`` at the window's steps (past the horizon:
            its last row), open loop, and keep the cheaper of the two plans in the model (twice the solves).
    """

    dynamics: Any
    running_cost: Callable
    terminal_cost: Callable
    warm_us: jnp.ndarray
    lower: jnp.ndarray | None
    upper: jnp.ndarray | None
    horizon: int = eqx.field(static=True)
    window: int = eqx.field(static=True)
    every: int = eqx.field(static=True)
    iterations: int = eqx.field(static=True)
    restart: bool = eqx.field(static=True)
    restart_us: jnp.ndarray | None = None

    def __init__(self, problem: ControlProblem, dynamics=None, *, window: int = 150, every: int = 5,
                 iterations: int = 10, warm_us=None, restart: bool = True):
        if not isinstance(problem, ControlProblem):
            raise TypeError(f"RecedingHorizon takes a ControlProblem (its costs, box and horizon), got "
                            f"{type(problem).__name__}.")
        self.horizon = problem.horizon
        self.window = check_int(window, "window", what="steps per window")
        if self.window > self.horizon:
            raise ValueError(f"window={window} is longer than the problem's horizon {self.horizon}; pass "
                             f"window <= {self.horizon}.")
        self.every = check_int(every, "every", what="steps between re-plans")
        if self.every > self.window:
            raise ValueError(f"every={every} is longer than the window ({self.window} steps): the plan would run out "
                             "before the next re-plan; pass every <= window.")
        self.iterations = check_int(iterations, "iterations", what="iLQR iterations per window")
        self.dynamics = problem.dynamics if dynamics is None else dynamics
        self.running_cost, self.terminal_cost = problem.running_cost, problem.terminal_cost
        self.lower, self.upper = problem.lower, problem.upper
        us = np.asarray(getattr(problem.us0, "us", problem.us0) if warm_us is None else getattr(warm_us, "us", warm_us),
                        dtype=float)
        m = problem.control_size
        if us.ndim != 2 or us.shape[1] != m:
            raise ValueError(f"warm_us must have shape (k, {m}), got {us.shape}.")
        self.warm_us = jnp.asarray(np.concatenate([us, np.zeros((self.window, m))])[:self.window])
        if not isinstance(restart, bool):
            raise TypeError(f"restart must be True or False (also solve each window from the problem's us0), got "
                            f"{restart!r}.")
        self.restart = restart
        us0 = np.asarray(getattr(problem.us0, "us", problem.us0), dtype=float)
        self.restart_us = jnp.asarray(us0.reshape(-1, m)) if restart else None

    def start(self, x0) -> EpisodeState:
        return EpisodeState()

    def _initial(self, state: EpisodeState, t: int, n: int) -> Policy:
        """The window's initial guess: the plan in use shifted by the steps flown since it was made, as a
        [`Policy`][jaxrl_approx.core.Policy] (its controls, states and gains; the last step repeated past its end),
        whose closed-loop rollout from the measured state starts the solve. Its open-loop controls alone would start
        from a rollout that diverges from the plan where the plan is unstable (a pendulum held upright falls within the
        window), and the solve would start outside the basin of the plan it came from. The first window starts from
        ``warm_us`` open loop (zero gains: one guess type, one compile)."""
        if state.plan is None:
            return Policy.open_loop(self.warm_us, jnp.zeros((self.window + 1, n), self.warm_us.dtype))
        shift = t - state.k0
        iu = np.minimum(np.arange(self.window) + shift, self.window - 1)
        ix = np.minimum(np.arange(self.window + 1) + shift, self.window)
        p = state.plan
        return Policy(us=jnp.asarray(p.us[iu]), xs=jnp.asarray(p.xs[ix]), K=jnp.asarray(p.K[iu]))

    def replan(self, state: EpisodeState, x, t: int) -> EpisodeState:
        """``state`` with the window solved from ``x`` at step ``t`` (a non-finite plan keeps the old one)."""
        lo, hi = (None if b is None else _rows(b, t, self.window, self.horizon) for b in (self.lower, self.upper))
        n = np.shape(x)[0]
        guesses = [self._initial(state, t, n)]
        if self.restart and state.plan is not None:  # the first window's guess is already an open-loop start
            us = jnp.asarray(_rows(np.asarray(self.restart_us), t, self.window, self.restart_us.shape[0]))
            guesses.append(Policy.open_loop(us, jnp.zeros((self.window + 1, n), us.dtype)))
        best, solves = None, state.solves + 1
        for guess in guesses:
            sol = ddp.solve(self.dynamics, self.running_cost, self.terminal_cost, jnp.asarray(x), guess,
                            ddp.ILQR(max_iter=self.iterations), lower=lo, upper=hi, throw=False)
            plan, cost = _Plan(np.asarray(sol.us), np.asarray(sol.xs), np.asarray(sol.K)), float(sol.cost)
            if all(np.all(np.isfinite(a)) for a in plan) and np.isfinite(cost) and (best is None or cost < best[1]):
                best = (plan, cost)
        if best is not None:
            return EpisodeState(best[0], t, solves, state.kept)
        if state.plan is None:  # the first window failed: fly the warm start open loop until a window succeeds
            fallback = _Plan(np.asarray(self.warm_us), np.zeros((self.window + 1, n)),
                             np.zeros((self.window, self.warm_us.shape[1], n)))
            return EpisodeState(fallback, t, solves, state.kept + 1)
        return dataclasses.replace(state, solves=solves, kept=state.kept + 1)

    def control(self, state: EpisodeState, x, t: int):
        if t % self.every == 0:
            state = self.replan(state, x, t)
        p, i = state.plan, min(t - state.k0, self.window - 1)
        return p.us[i] + p.K[i] @ (np.asarray(x, dtype=float) - p.xs[i]), state

    def finish(self, state: EpisodeState) -> dict:
        return {"solves": state.solves, "kept": state.kept}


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
    if not isinstance(system, BlackBoxSystem) or getattr(system, "vector", None) is not None:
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
    if not bool(jnp.all(jnp.isfinite(plan.us))):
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
