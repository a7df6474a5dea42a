r"""The receding-horizon controller: re-planning in a model, flown on the real system from the measured state.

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

[`learn_receding`][jaxrl_approx.learning.learn_receding] flies it as a learning loop, and
[`ClosedLoop`][jaxrl_approx.learning.ClosedLoop] flies a re-plan of [`learn`][jaxrl_approx.learning.learn] through it.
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
from ..systems import AbstractEpisodeController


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
