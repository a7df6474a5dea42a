r"""The parts of the learning solver that vary: the real line search, the screen in the corrected
model, the safeguard after a failed search, the stop rule (thesis §4.2, steps 6-7), and the re-plan
in an identified model.

Each is a small equinox Module whose fields are its options, validated when it is built.
"""

from __future__ import annotations

import abc
import os
import sys
import warnings
from collections.abc import Sequence
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import ddp
from ..core import ControlProblem, Policy, Trajectory, check_int, check_real, rollout_policy, trajectory_cost
from ..core._checks import as_bounds
from ..core._deprecation import deprecated
from ..core._lockstep import batchable
from ..ddp._derivatives import grad_and_hessian
from ..systems import Trial, TrialRecorder
from ._bias import CorrectedDynamics, TimeVaryingBias
from ._corrections import FirstOrderCorrection, ParameterFit
from ._events import ModelEvents
from ._horizon import RecedingHorizon
from ._nominal import nominal_trajectory
from ._results import RESULTS, LearningError

_HERE = os.path.dirname(os.path.abspath(__file__))


def caller_level() -> int:
    """The ``stacklevel`` of a warning raised here that names the first caller outside this package's learning
    room and equinox (the line that built the part)."""
    frame, level = sys._getframe(1), 1  # noqa: SLF001 - the frame of the function that warns
    def inside(code) -> bool:  # dataclasses' generated __init__ has no file
        return (code.co_filename.startswith(_HERE) or "equinox" in code.co_filename
                or (code.co_filename.startswith("<") and code.co_name == "__init__"))

    while frame is not None and inside(frame.f_code):
        frame, level = frame.f_back, level + 1
    return level


def _off(part: str, replacement: str) -> None:
    warnings.warn(f"{part}(enabled=False) is deprecated; use {replacement} to switch the part off (see "
                  "docs/jobs.md).", DeprecationWarning, stacklevel=caller_level())


def check_alphas(alphas, name: str = "alphas") -> tuple[float, ...]:
    """Distinct positive step sizes, largest first."""
    try:
        values = tuple(float(a) for a in alphas)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a sequence of positive step sizes, got {alphas!r}.") from None
    if not values or not all(np.isfinite(a) and a > 0 for a in values):
        raise ValueError(f"{name} must be a non-empty sequence of positive step sizes, got {values}.")
    return tuple(sorted(set(values), reverse=True))


class AbstractRealSearch(eqx.Module):
    """How the step sizes of one iteration are flown on the real system (step 6)."""

    @abc.abstractmethod
    def sequential(self, system) -> bool:
        """Whether to fly one step at a time, stopping at the first that improves."""

    def fly(self, recorder: TrialRecorder, policies: Sequence, alphas: Sequence[float], incumbent_cost: float,
            iteration: int) -> list[Trial]:
        """Fly the candidate policies (one real trial each) and return the trials flown."""
        stop = (lambda tr: tr.cost < incumbent_cost) if self.sequential(recorder.system) else None
        return recorder.run(policies, iteration=iteration, alphas=alphas, label="line_search", stop_when=stop)


class ParallelSearch(AbstractRealSearch):
    """Every candidate step size at once (one batch on a JAX system); the best is kept."""

    def sequential(self, system) -> bool:
        return False


class SequentialSearch(AbstractRealSearch):
    """Largest step first; stop at the first that improves on the incumbent."""

    def sequential(self, system) -> bool:
        return True


class AutoSearch(AbstractRealSearch):
    """Parallel on a system that flies a batch at once (``system.parallel``), sequential otherwise."""

    def sequential(self, system) -> bool:
        return not system.parallel


SEARCHES = {"auto": AutoSearch, "parallel": ParallelSearch, "sequential": SequentialSearch}


def search_from_name(name) -> AbstractRealSearch:
    if isinstance(name, AbstractRealSearch):
        return name
    if name not in SEARCHES:
        raise ValueError(f"line_search must be 'auto', 'parallel' or 'sequential', got {name!r}.")
    return SEARCHES[name]()


class ModelScreen(eqx.Module):
    """Step sizes screened in the corrected model for free before any is flown.

    The candidate steps and ``halvings`` successive halvings below the smallest
    are rolled out in the corrected model at once; a step is flown only if it
    improves there and passes the ratio test
    ``(J(0) - J(alpha)) / Delta J(alpha) > min_ratio``. ``Descent(screen=None)``
    flies the candidate steps unscreened (``enabled=False`` is deprecated).

    With the problem's event tests (``ControlProblem(events=...)``) each step is
    also rolled out as the real system would fly it, stopped where a test holds
    and charged that event's cost, and must improve on the incumbent's rollout
    stopped and charged alike. The ratio test stays on the rollouts that fly on:
    ``Delta J`` is the backward pass's prediction of those, which knows nothing
    of the events.
    """

    min_ratio: float = 0.1
    halvings: int = eqx.field(default=8, static=True)
    enabled: bool = eqx.field(default=True, static=True)

    def __check_init__(self):
        check_real(self.min_ratio, "min_ratio")
        check_int(self.halvings, "model_halvings", minimum=0)
        if not self.enabled:
            _off("ModelScreen", "Descent(screen=None)")

    def grid(self, steps: tuple[float, ...]) -> tuple[float, ...]:
        if not self.enabled:
            return tuple(steps)
        return tuple(steps) + tuple(min(steps) * 0.5**k for k in range(1, self.halvings + 1))

    def passing(self, grid, model_now: float, predicted: np.ndarray, expected: np.ndarray, count: int,
                charged: tuple | None = None) -> list:
        """The largest ``count`` steps of ``grid`` that improve in the model and pass the ratio test; with
        ``charged = (now, predicted)``, the costs with the event terms, each must improve on those too."""
        ratio = (model_now - predicted) / np.where(expected > 0, expected, np.inf)
        now_c, predicted_c = (model_now, predicted) if charged is None else charged
        ok = [a for a, r, p, c in zip(grid, ratio, predicted, predicted_c)
              if p < model_now and r > self.min_ratio and c < now_c]
        return ok[:count]


class Safeguard(eqx.Module):
    """What happens after a line search (thesis safeguards).

    Attributes:
        accept_only_improvements: deprecated: what is accepted is the solver's ``acceptance``
            (``Improvement(only_improvements=False)`` takes the best step regardless).
        shrink: after a search that improved nothing, the next steps move below
            every step of the failed set: the largest becomes ``shrink`` times the
            smallest of the set.
        max_failures: failed searches in a row after which the run gives up.
        repeat_tol: a candidate policy within this relative distance of one
            already flown around the incumbent (max-norm of the controls and
            gains) is not flown again: it would only repeat a known cost.
        resume: after an accepted step, the next search's steps are ``alphas``
            scaled to where the real cost said the step belongs (a trust region
            on the step size, never above the largest of ``alphas``): a
            sequential search starts at the accepted step when a larger one of
            the same search failed, at twice it when it was the first flown; a
            parallel search, which flies every step anyway, brackets it from
            above (its largest step twice the accepted one). ``False`` (the
            default): every search after an accepted step flies ``alphas``
            again (measured in ``benchmarks/README.md``, "Measurements behind
            the learning defaults").
    """

    accept_only_improvements: bool = eqx.field(default=True, static=True)
    shrink: float = 0.5
    max_failures: int = eqx.field(default=3, static=True)
    repeat_tol: float = 1e-9
    resume: bool = eqx.field(default=False, static=True)

    def __check_init__(self):
        if not self.accept_only_improvements:
            warnings.warn("Safeguard(accept_only_improvements=False) is deprecated; use "
                          "BiasCorrectedDDP(acceptance=Improvement(only_improvements=False)) (see docs/jobs.md).",
                          DeprecationWarning, stacklevel=caller_level())
        check_real(self.repeat_tol, "repeat_tol", low=0.0)
        check_real(self.shrink, "shrink", low=0.0, high=1.0, low_open=True, high_open=True)
        check_int(self.max_failures, "max_failures", minimum=0)

    def accepts(self, best: Trial | None, incumbent: Trial) -> bool:
        return best is not None and (best.cost < incumbent.cost or not self.accept_only_improvements)

    def resumed(self, alphas: tuple[float, ...], accepted: float, flown: Sequence[float],
                sequential: bool = True) -> tuple[float, ...]:
        """The next steps after a search that accepted step ``accepted`` among the steps ``flown``: ``alphas``
        scaled so that the largest is ``accepted`` (a sequential search in which a larger step failed) or
        ``2 accepted`` (it was the first flown, or the search was parallel), at most ``max(alphas)``."""
        if not self.resume or not np.isfinite(accepted):
            return tuple(alphas)
        top = accepted * (2.0 if accepted >= max(flown) or not sequential else 1.0)
        scale = min(1.0, top / max(alphas))
        return tuple(a * scale for a in alphas)

    def shrunk(self, steps: tuple[float, ...]) -> tuple[float, ...]:
        """The next steps after a failed search."""
        return tuple(a * self.shrink * min(steps) / max(steps) for a in steps)

    def unflown(self, alphas: Sequence[float], policies: Sequence, flown: Sequence) -> tuple[list, list]:
        """The candidates ``(alphas, policies)`` whose policy is not (within ``repeat_tol``) one of ``flown``."""

        def close(p, q) -> bool:
            if not all(hasattr(r, "us") and hasattr(r, "K") for r in (p, q)) or np.shape(p.us) != np.shape(q.us):
                return False
            du = np.max(np.abs(np.asarray(p.us) - np.asarray(q.us))) / (1.0 + np.max(np.abs(np.asarray(q.us))))
            dk = np.max(np.abs(np.asarray(p.K) - np.asarray(q.K)), initial=0.0) / (
                1.0 + np.max(np.abs(np.asarray(q.K)), initial=0.0))
            return max(du, dk) <= self.repeat_tol

        keep = [(a, p) for a, p in zip(alphas, policies) if not any(close(p, q) for q in flown)]
        return [a for a, _ in keep], [p for _, p in keep]

    def gave_up(self, failures: int) -> bool:
        return failures > self.max_failures


class RelativeImprovement(eqx.Module):
    """Stop after ``patience`` accepted steps in a row that gain less than ``min_improvement`` (relative),
    or when the corrected model expects less than that from a full step (step 7)."""

    min_improvement: float = 1e-4
    patience: int = eqx.field(default=2, static=True)

    def __check_init__(self):
        check_real(self.min_improvement, "min_improvement", low=0.0)
        check_int(self.patience, "patience")

    def threshold(self, cost: float) -> float:
        return self.min_improvement * abs(cost)

    def stalled(self, count: int) -> bool:
        return count >= self.patience


class ClosedLoop(eqx.Module):
    """Fly a re-plan closed loop: receding-horizon iLQR in the identified model from the measured state
    ([`RecedingHorizon`][jaxrl_approx.learning.RecedingHorizon], its first window warm-started from the re-plan).

    Used by [`Replan`][jaxrl_approx.learning.Replan] where the real system flies controllers step by step
    ([`BlackBoxSystem`][jaxrl_approx.systems.BlackBoxSystem], [`GymnasiumSystem`][jaxrl_approx.systems.GymnasiumSystem]
    without ``vector=``, [`DmControlSystem`][jaxrl_approx.systems.DmControlSystem],
    [`MujocoSystem`][jaxrl_approx.systems.MujocoSystem]); elsewhere the re-plan flies open loop with its gains.

    Only a re-plan that leans on the box is flown so (``min_clamped``): where a control sits on its limit the
    box QP zeroes that control's feedback gains, so a plan clamped on much of its horizon flies nearly open loop
    and a model error goes uncorrected; a plan whose gains are intact corrects it with its own feedback and is
    flown with them, as the thesis flies it. Measured on ``pi_0``'s plans: dm_control's cart-pole, pendulum and
    acrobot swing-ups have 40-96 % of their control rows clamped, the lunar lander's pad landings 2-8 % and the
    inverted pendulum's none; flown closed loop the swing-ups went from 0 of 10 to 10 of 10 seeds, and the
    lander's pad landings took longer to the first landing (median episode 14 against 11.5)
    (``benchmarks/README.md``, MuJoCo section).

    Attributes:
        window: steps per window (cut to the horizon).
        every: steps flown between re-plans.
        iterations: iLQR iterations per window.
        restart: also solve every later window from the problem's ``us0`` and keep the cheaper plan.
        min_clamped: the share of the re-plan's control rows (step and input) whose feedback the box zeroed
            from which it is flown closed loop (``0.0``: always).
    """

    window: int = eqx.field(default=150, static=True)
    every: int = eqx.field(default=5, static=True)
    iterations: int = eqx.field(default=10, static=True)
    restart: bool = eqx.field(default=True, static=True)
    min_clamped: float = eqx.field(default=0.25, static=True)

    def __check_init__(self):
        check_int(self.window, "window", what="steps per window")
        check_int(self.every, "every", what="steps between re-plans")
        check_int(self.iterations, "iterations", what="iLQR iterations per window")
        if not isinstance(self.restart, bool):
            raise TypeError(f"ClosedLoop.restart must be True or False, got {self.restart!r}.")
        check_real(self.min_clamped, "min_clamped", low=0.0, high=1.0)

    def wanted(self, K) -> bool:
        """Whether a plan with feedback gains ``K (H, m, n)`` is flown closed loop: the share of its rows
        ``K[t, i]`` that are all zero (the box QP's clamped controls) is at least ``min_clamped``."""
        K = np.asarray(K)
        return float(np.mean(np.all(np.abs(K) < 1e-12, axis=-1))) >= self.min_clamped

    def controller(self, problem: ControlProblem, model, us):
        """The receding-horizon controller in ``model`` whose first window starts from ``us``."""
        window = min(self.window, problem.horizon)
        return RecedingHorizon(problem, model, window=window, every=min(self.every, window),
                               iterations=self.iterations, warm_us=us, restart=self.restart)


class Replan(eqx.Module):
    """Certainty-equivalent re-planning after identification (the free model-side work).

    When the model's learnable leaves (a [`ParameterFit`][jaxrl_approx.learning.ParameterFit])
    have moved by more than ``min_change`` (relative, in any leaf) since the last
    re-plan, the iteration first solves the fitted model itself (no bias: a bias
    fitted to a flight that crashed describes that flight only) with ``solver``,
    warm-started from the incumbent's controls, and flies that plan with its
    feedback gains: one real trial. It replaces the incumbent if its real cost is
    lower; otherwise the iteration goes on with the bias-corrected step, and the
    next re-plan waits for ``backoff`` times the change (per failed re-plan in a
    row: refits that only add a trial's worth of data move the leaves a little,
    and their re-plans repeat a known cost). With
    nothing learnable the fitted model is the crude one, whose plan is ``pi_0``,
    so there is no re-plan.

    A solve warm-started from the incumbent stays in the incumbent's basin of
    the fitted model, and on a problem with several local optima (a pendulum
    swung up one way or the other) that basin's optimum may be a poor one; on
    an unstable system the incumbent's controls flown open-loop in the model may
    even start far from any. So (``restart``) the fitted model is also solved (with
    ``solver``) from the problem's initial controls ``us0``, where ``pi_0``'s plan
    started, and that plan is
    the one flown if the fitted model rates it cheaper by more than the stop
    rule's threshold. Still one trial; the second solve is model-side work only.

    On a system that flies controllers step by step (``AbstractRealSystem.flies_controllers``: a
    [`BlackBoxSystem`][jaxrl_approx.systems.BlackBoxSystem] and the adapters built on it) a re-plan that leans on
    the box is flown closed loop (``closed_loop``; its ``min_clamped`` says when): receding-horizon iLQR in the
    fitted model from each measured state, its first window the re-plan. A plan that rides the actuator limits
    corrects nothing with its clipped gains, and a swing-up flown open loop in a model a few per cent off misses
    the top; re-planned from the measured state it is caught. On systems that fly a whole policy at once (a
    [`JaxSystem`][jaxrl_approx.systems.JaxSystem], a vector Gymnasium environment) the plan is flown with its
    gains.

    Attributes:
        solver: the DDP solver of the re-plan (default full DDP, 100 iterations).
        min_change: the relative change of a learnable leaf that makes a new re-plan worth a trial.
        backoff: the factor on ``min_change`` per failed re-plan in a row.
        screen: when the incumbent flew its whole horizon, fly the re-plan only
            if the bias-corrected fitted model (the zero-order bias of the
            incumbent's flight added) predicts it cheaper than the incumbent; a
            re-plan screened out counts as a failed one, with no trial spent.
            After a flight that ended early the bias describes that flight only
            and says nothing of a re-plan's: the re-plan is flown unscreened.
            Off by default (a bias fitted to a flight held by deck contact
            predicts nothing of a flight that leaves it).
        restart: solve the fitted model from ``us0`` too and fly the cheaper
            in the model (default on).
        closed_loop: how a re-plan is flown on a system that flies controllers
            ([`ClosedLoop`][jaxrl_approx.learning.ClosedLoop]); ``None`` flies it open loop with its gains there too.
        enabled: deprecated: ``Hooks(replan=None)`` turns re-planning off.

    The measurements behind ``screen`` and ``restart`` are in ``benchmarks/README.md``, "Measurements
    behind the learning defaults".
    """

    solver: ddp.AbstractDDPSolver = eqx.field(default_factory=lambda: ddp.DDP(max_iter=100))
    min_change: float = 0.01
    backoff: float = 4.0
    screen: bool = eqx.field(default=False, static=True)
    restart: bool = eqx.field(default=True, static=True)
    enabled: bool = eqx.field(default=True, static=True)
    closed_loop: ClosedLoop | None = eqx.field(default_factory=ClosedLoop)

    def __check_init__(self):
        if not self.enabled:
            _off("Replan", "Hooks(replan=None)")
        if self.closed_loop is not None and not isinstance(self.closed_loop, ClosedLoop):
            raise TypeError(f"Replan.closed_loop must be a ClosedLoop(...) or None (open loop), got "
                            f"{self.closed_loop!r}.")
        check_real(self.min_change, "min_change", low=0.0)
        check_real(self.backoff, "backoff", low=1.0)
        if not isinstance(self.solver, ddp.AbstractDDPSolver):
            raise TypeError(f"Replan.solver must be a ddp.DDP or ddp.ILQR solver, got {self.solver!r}.")

    def due(self, values: tuple, last: tuple, failed: int = 0) -> bool:
        """Whether the fitted leaves ``values`` (flattened floats) differ by more than ``min_change`` (times
        ``backoff ** failed``) from ``last``, those the last re-plan was solved with (the model's own values
        before any): relative to ``|last|``, and any change of a leaf that was zero."""
        if not self.enabled or not values or len(values) != len(last):
            return False
        now, then = np.asarray(values, float), np.asarray(last, float)
        moved, scale = np.abs(now - then), np.abs(then)
        change = np.divide(moved, scale, out=np.where(moved > 0, np.inf, 0.0), where=scale > 0)
        return bool(np.max(change) > self.min_change * self.backoff**failed)


@eqx.filter_jit
def _cheapest_control(running_cost, x, u, t, lower, upper):
    """The controls in the box that minimise ``running_cost(x, ., t)`` (one box QP of its second-order expansion
    at ``u``: exact for a cost quadratic in the controls), and whether that QP was solved."""
    g, h = grad_and_hessian(lambda v: running_cost(x, v, t), u)  # DDP's own l_u, l_uu
    qp = ddp.boxqp(h, g, lower - u, upper - u)
    return u + qp.x, qp.status != ddp.BoxQPStatus.indefinite


class EventProbe(eqx.Module):
    """One trial for an event the cost rewards but no trial has reached (a negative entry of ``event_costs``,
    for example a landing reward ``{"success": -10}``), before a run ends without it.

    An improvement direction does not see such an event (the model has none): the reward only changes which
    flown trials the loop keeps. A run in which no trial happens to reach the event ends as if there were no
    reward.

    So when the run is about to end without the event (one trial left, or a stop status with trials left) and
    the incumbent flew its whole horizon, the loop flies the incumbent once more with its controls held at the
    running cost's cheapest in the box (for a cost of ``u²``, zero: the engines off), open loop, from a step
    after the flight had arrived: the trial a goal reached by stopping (landed at rest, parked, holding a pose)
    is missing. It replaces the incumbent if its real cost, event terms included, is lower, and the run then
    goes on while trials are left. Once per run; never without a rewarded event. Under repeated trials
    ([`RepeatedTrials`][jaxrl_approx.learning.RepeatedTrials]) the probe is one evaluation, as many trials as the
    incumbent has.

    Where to hold is a trade: held before the flight has arrived, the craft falls short (the lander crashes);
    held late, the event has no time left to happen (a body must lie still for a while before it rests). So
    the hold starts ``wait`` of the way from the arrival (the first step at which the flight is near its
    final state) to the horizon (measured in ``benchmarks/README.md``, "Measurements behind the learning
    defaults").

    Attributes:
        arrived: the flight has arrived at the first step at which the root mean square over its moving state
            components of their distance to their final values, each relative to its range over the flight,
            is at most this (in ``(0, 1]``).
        wait: the controls are held from this fraction of the way from the arrival to the horizon (in
            ``[0, 1)``; 0 holds at the arrival).
        enabled: deprecated: ``Hooks(probe=None)`` turns the probe off.
    """

    arrived: float = 0.3
    wait: float = 0.5
    enabled: bool = eqx.field(default=True, static=True)

    def __check_init__(self):
        if not self.enabled:
            _off("EventProbe", "Hooks(probe=None)")
        check_real(self.arrived, "EventProbe.arrived", low=0.0, high=1.0, low_open=True)
        check_real(self.wait, "EventProbe.wait", low=0.0, high=1.0, high_open=True)

    def due(self, recorder: TrialRecorder, incumbent: Trial) -> bool:
        """Whether a trial is left, the incumbent flew its whole horizon, and some event that ``recorder``'s
        event costs reward has ended no recorded trial."""
        rewarded = {event for event, cost in recorder.event_costs.items() if cost < 0}
        reached = {t.event for t in recorder.trials}
        return bool(self.enabled and recorder.remaining > 0 and incumbent.done_at is None and rewarded - reached)

    def arrival(self, xs) -> int:
        """The step at which the flight ``xs (H+1, n)`` had arrived (``arrived``); ``H`` if only at the
        end."""
        xs = np.asarray(xs, float)
        span = np.ptp(xs, axis=0)
        moving = span > 0
        if not moving.any():
            return 0
        off = np.abs(xs[:, moving] - xs[-1, moving]) / span[moving]
        near = np.nonzero(np.sqrt(np.mean(off**2, axis=1)) <= self.arrived)[0]
        return int(near[0])  # the last step is always near: off is 0 there

    def held_from(self, xs) -> int:
        """The step from which the probe holds the controls of the flight ``xs (H+1, n)`` (``wait``)."""
        k, horizon = self.arrival(xs), len(xs) - 1
        return k + int(self.wait * (horizon - k))

    def policy(self, problem, incumbent: Trial):
        """The incumbent's policy held at the cheapest controls from
        [`held_from`][jaxrl_approx.learning.EventProbe.held_from] on (``None`` when that is the horizon, or the cheapest
        controls are not defined there)."""
        pol = incumbent.policy
        horizon = int(np.asarray(incumbent.us).shape[0])
        k = self.held_from(incumbent.xs)
        if k >= horizon or not isinstance(pol, Policy):
            return None
        m = pol.us.shape[-1]
        lo, hi = as_bounds(problem.lower, problem.upper, horizon, m, pol.us.dtype)  # both None, or both (H, m)
        lo, hi = (jnp.full(m, -jnp.inf), jnp.full(m, jnp.inf)) if lo is None else (lo[k], hi[k])
        u, ok = _cheapest_control(problem.running_cost, jnp.asarray(incumbent.xs[k]), jnp.asarray(incumbent.us[k]),
                                  jnp.asarray(k), lo, hi)
        if not (bool(ok) and bool(np.all(np.isfinite(u)))):
            return None
        return Policy(us=pol.us.at[k:].set(u), xs=pol.xs, K=pol.K.at[k:].set(0.0))


# ----------------------------------------------------------------------------------------------------------------
# The parts' states (pytrees of Python scalars; saved by flattening)
class SearchState(NamedTuple):
    """The line search's state: the next steps, largest first, and the failed searches in a row."""

    steps: tuple
    failures: int


class ReplanState(NamedTuple):
    """The re-plan's state: the learnable leaves the last re-plan was solved with (the model's own values before
    any), flattened into one float array (empty when nothing is learnable), and the re-plans in a row that failed.

    One array, not a tuple of floats: the state's structure (what a resume unflattens a saved state into) is then
    the same whatever the evaluation fits (``NoiseCheck`` fits nothing once it finds noise)."""

    fitted_at: np.ndarray
    failed: int

    @classmethod
    def at(cls, values, failed: int) -> "ReplanState":
        return cls(fitted_at=np.asarray(values, dtype=float).reshape(-1), failed=int(failed))


class ProbeState(NamedTuple):
    """The event probe's state: whether it has flown its trial (once per run)."""

    probed: bool


class HooksState(NamedTuple):
    replan: ReplanState | None
    probe: ProbeState | None


# ----------------------------------------------------------------------------------------------------------------
# Costs of model rollouts (no real trials; traced code)
@batchable
@eqx.filter_jit
def _objective(running_cost, terminal_cost, xs, us):
    return trajectory_cost(running_cost, terminal_cost, xs, us)


def _rolled_cost(dynamics, running_cost, terminal_cost, x0, policy, lower, upper, events=None):
    """``(smooth, charged)``: the cost of a policy's closed-loop rollout in ``dynamics``, and that of the rollout
    that stops where one of ``events``' tests holds ([`ModelEvents`][jaxrl_approx.learning.ModelEvents]), charged its
    penalty (the same as ``smooth`` without events)."""
    rolled = rollout_policy(dynamics, x0, policy, lower, upper)
    smooth = trajectory_cost(running_cost, terminal_cost, rolled.xs, rolled.us)
    if events is None:
        return smooth, smooth
    stopped = rollout_policy(events.dynamics(dynamics), x0, policy, lower, upper)
    return smooth, events.cost(stopped, trajectory_cost(running_cost, terminal_cost, stopped.xs, stopped.us))


@batchable
@eqx.filter_jit
def _policy_cost(dynamics, running_cost, terminal_cost, x0, policy, lower, upper, events=None):
    """The charged cost of ``_rolled_cost`` (what the real cost of the policy is predicted to be)."""
    return _rolled_cost(dynamics, running_cost, terminal_cost, x0, policy, lower, upper, events)[1]


@batchable
@eqx.filter_jit
def _predict(corrected, running_cost, terminal_cost, x0, direction, traj, alphas, lower, upper, events=None):
    """Corrected-model costs of each step size's policy, ``(smooth (k,), charged (k,))``."""

    def one(alpha):
        return _rolled_cost(corrected, running_cost, terminal_cost, x0, direction.policy(traj, alpha), lower, upper,
                            events)

    return jax.vmap(one)(alphas)


def finite(trial: Trial) -> bool:
    """A trial the loop can fit a bias to: finite cost and states."""
    return bool(np.isfinite(trial.cost) and np.all(np.isfinite(trial.xs)))


def group_cost(trials: Sequence[Trial]) -> float:
    """The mean real cost of the trials of one policy."""
    return float(np.mean([t.cost for t in trials]))


def trial_costs(trials: Sequence[Trial]) -> np.ndarray:
    """The real costs of ``trials``, ``(k,)``."""
    return np.array([t.cost for t in trials], float)


class Replay(NamedTuple):
    """Flights' disturbances replayed under another policy, in the iteration's model.

    A flight ``(s, a)`` (continued in the model after it ended early) gives its bias
    ``b[t] = s[t+1] - f_hat(s[t], a[t], t)``: the model's error along the flight and the flight's noise. The flight's
    own policy rolled out in ``f_hat + b`` from the flight's first state flies the flight again; another policy
    rolled out there is what it would have cost in that flight, to the extent that the model's error and the noise
    do not change between the two policies' paths (policies a line-search step apart).
    """

    model_part: Any
    problem: ControlProblem
    model: Any
    events: Any = None

    def biases(self, flights: Sequence[Trial]) -> list:
        """Each flight's bias ``b (H, n)`` in the model."""
        out = []
        for flight in flights:
            traj = self.model_part.nominal(self.problem, self.model, flight)
            out.append(_flight_bias(self.model, traj.xs, traj.us).b)
        return out

    def cost(self, policy, b, start=None) -> float:
        """The predicted real cost of ``policy`` flown in ``f_hat + b`` from ``start``, the flight's first state
        (``None``: the problem's ``x0``). A flight that started elsewhere than ``x0`` (a system that draws its start)
        is flown again only from where it started: its bias ``b[0]`` is about that state."""
        p = self.problem
        corrected = CorrectedDynamics(self.model, TimeVaryingBias(jnp.asarray(b)))
        x0 = p.x0 if start is None else jnp.asarray(start, jnp.result_type(p.x0))
        return float(_policy_cost(corrected, p.running_cost, p.terminal_cost, x0, policy, p.lower, p.upper,
                                  self.events))


@eqx.filter_jit
def _flight_bias(model, xs, us) -> TimeVaryingBias:
    return TimeVaryingBias.from_trajectory(model, Trajectory(xs=xs, us=us))


# ----------------------------------------------------------------------------------------------------------------
# plan: the model plan behind pi_0
class Restart(eqx.Module):
    """A plan fallback that solves again from the problem's initial controls ``us0`` with ``solver``, not from
    where the last solve stopped (a solve that wandered into a poor basin crawls there whatever continues it)."""

    solver: ddp.AbstractDDPSolver


#: When the model solve behind ``pi_0`` stops short of convergence, it is continued from where it stopped
#: with these in turn (Gauss–Newton first, which descends from farther away, then full DDP); when neither
#: converges, it is solved again from the initial controls with Gauss–Newton, then continued with DDP
#: ([`Restart`][jaxrl_approx.learning.Restart]). A fallback runs only when everything before it did not converge.
PLAN_FALLBACKS = (ddp.ILQR(max_iter=500), ddp.DDP(max_iter=500), Restart(ddp.ILQR(max_iter=500)),
                  ddp.DDP(max_iter=500))


def plan_in_model(problem: ControlProblem, *args, solver: ddp.AbstractDDPSolver | None = None, lower=None,
                  upper=None, fallbacks=PLAN_FALLBACKS, **solve_options) -> ddp.Solution:
    """Steps 1-2: DDP in the problem's model, the plan behind ``pi_0``.

    Called as ``plan_in_model(problem, solver=ddp.DDP(max_iter=200))`` (the
    default solver). A solve that does not end with ``RESULTS.successful`` is
    continued with each of ``fallbacks`` in turn until one converges (a solver
    continues from where the last one stopped, a
    [`Restart`][jaxrl_approx.learning.Restart] starts again from ``problem.us0``);
    the returned solution's ``result`` says how the last one ended. The older
    forms, the problem spelled out (``plan_in_model(dynamics, running_cost,
    terminal_cost, x0, us0, lower=..., upper=...)``) and the flat options of
    ``ddp.options`` (``method=``, ``max_iter=``...), still run, with a
    ``DeprecationWarning``.

    Raises:
        LearningError: if the solve produced non-finite controls (no trial is spent on them).
        TypeError: for a ``ControlProblem`` with more positional arguments or ``lower=`` / ``upper=`` (the
            problem holds them), or ``solver=`` with flat options.
    """
    if isinstance(problem, ControlProblem):
        given = [f"{len(args)} more positional argument(s)"] * bool(args) + [
            n for n, v in (("lower", lower), ("upper", upper)) if v is not None]
        if given:
            raise TypeError(f"plan_in_model(problem, solver=...) takes the costs, start and control box from the "
                            f"problem; do not pass {', '.join(given)} as well.")
    else:
        if len(args) != 4:
            raise TypeError("plan_in_model takes a ControlProblem: plan_in_model(ControlProblem(dynamics, "
                            "running_cost, terminal_cost, x0, us0, lower, upper), solver=...) (got "
                            f"{1 + len(args)} positional arguments).")
        deprecated("plan_in_model(dynamics, running_cost, terminal_cost, x0, us0, lower=, upper=)",
                   "plan_in_model(ControlProblem(dynamics, running_cost, terminal_cost, x0, us0, lower, upper), "
                   "solver=...)")
        problem = ControlProblem(problem, *args, lower=lower, upper=upper)
    if solver is not None and solve_options:
        raise TypeError(f"give either solver= or the flat options ({', '.join(sorted(solve_options))}), not both.")
    if solver is None:
        if solve_options:
            keys = sorted(solve_options)
            deprecated(f"plan_in_model(problem, {', '.join(f'{k}=' for k in keys)}...)",
                       f"plan_in_model(problem, solver=ddp.options({', '.join(f'{k}=...' for k in keys)})), or "
                       "solver=ddp.DDP(max_iter=...)")
        solver = ddp.options(**{"max_iter": 200, **solve_options})
    f, l, lf = problem.dynamics, problem.running_cost, problem.terminal_cost
    sol = ddp.solve(f, l, lf, problem.x0, problem.us0, solver, lower=problem.lower, upper=problem.upper, throw=False)
    for fallback in fallbacks:
        if bool(sol.success):
            break
        restart = isinstance(fallback, Restart)
        start = sol if bool(np.all(np.isfinite(sol.us))) and not restart else problem.us0
        fallback = fallback.solver if restart else fallback
        sol = ddp.solve(f, l, lf, problem.x0, start, fallback, lower=problem.lower, upper=problem.upper, throw=False)
    if not all(bool(np.all(np.isfinite(a))) for a in (sol.us, sol.xs, sol.cost)):
        raise LearningError(f"{RESULTS[RESULTS.plan_failed]} (the DDP status: {sol.result}).")
    return sol


def plan_policy(problem: ControlProblem, plan: ddp.Solution, feedback: ddp.AbstractDDPSolver | None = None):
    """The policy that flies a converged model plan: its controls and states, with the feedback gains of one
    backward pass of ``feedback`` around it (``ddp.ILQR()``: Gauss–Newton's); ``None``, or a pass that fails,
    keeps the plan's own gains (``plan.policy``). The feed-forward is the plan's either way.

    Examples:
        >>> # pi0 = plan_policy(problem, plan_in_model(problem), ddp.ILQR())
    """
    if feedback is None:
        return plan.policy
    if not isinstance(feedback, ddp.AbstractDDPSolver):
        raise TypeError(f"feedback must be ddp.ILQR(), ddp.DDP() or None, got {feedback!r}.")
    d = ddp.improvement(problem.dynamics, problem.running_cost, problem.terminal_cost, (plan.xs, plan.us),
                        solver=feedback, lower=problem.lower, upper=problem.upper, mu=0.0)
    if not (bool(d.success) and bool(np.all(np.isfinite(d.K)))):
        return plan.policy
    return eqx.tree_at(lambda pol: pol.K, plan.policy, d.K)


def _check_solver(value, name: str, optional: bool = False) -> None:
    if (value is None and optional) or isinstance(value, ddp.AbstractDDPSolver):
        return
    if optional:
        raise TypeError(f"{name} must be ddp.ILQR(), ddp.DDP() or None, got {value!r}.")
    raise TypeError(f"{name} must be a ddp.DDP or ddp.ILQR solver, got {value!r}.")


class Plan(eqx.Module):
    """Steps 1-3: the model plan behind ``pi_0`` and how ``pi_0`` flies it.

    Attributes:
        solver: the DDP solver of the model plan (default full DDP, 200 iterations).
        fallbacks: solvers that continue a plan that did not converge, in turn, or a
            [`Restart`][jaxrl_approx.learning.Restart] that solves again from the initial controls (default
            ``PLAN_FALLBACKS``).
        allow_unconverged: fly ``pi_0`` from a finite plan that did not converge after the fallbacks (the
            default; a ``UserWarning`` says so and ``model_solution.result`` keeps the status); ``False``: that is a
            [`LearningError`][jaxrl_approx.learning.LearningError] before any trial. A plan that is not finite is
            always refused. On dm_control's pendulum swing-up from the crude model, seed 12's plan stops at its
            iteration limits (DDP cycling against the box) and the run flown from it swings up at episode 3
            (``benchmarks/README.md``, MuJoCo section).
        pi0_feedback: whose feedback gains fly the plan as ``pi_0``
            ([`plan_policy`][jaxrl_approx.learning.plan_policy]): ``None``, the plan's own; ``ddp.ILQR()``,
            Gauss–Newton's gains of one backward pass around it.
        crash_feedback: when ``pi_0``'s trials end with the event ``"crash"``, fly the same plan once more with
            the gains of this backward pass (label ``"pi0_gains"``) and keep it if it is better; ``None``: never.
    """

    solver: ddp.AbstractDDPSolver = eqx.field(default_factory=lambda: ddp.DDP(max_iter=200))
    fallbacks: tuple = eqx.field(default=PLAN_FALLBACKS, static=True)
    allow_unconverged: bool = eqx.field(default=True, static=True)
    pi0_feedback: ddp.AbstractDDPSolver | None = None
    crash_feedback: ddp.AbstractDDPSolver | None = eqx.field(default_factory=ddp.ILQR)

    def __check_init__(self):
        _check_solver(self.solver, "Plan.solver")
        _check_solver(self.pi0_feedback, "pi0_feedback", optional=True)
        _check_solver(self.crash_feedback, "crash_feedback", optional=True)

    def solve(self, problem: ControlProblem) -> ddp.Solution:
        """The model plan (with the fallbacks); a [`LearningError`][jaxrl_approx.learning.LearningError] when it is not
        finite, or did not converge and ``allow_unconverged`` is off (a warning when it is on)."""
        plan = plan_in_model(problem, solver=self.solver, fallbacks=self.fallbacks)
        if not bool(plan.success) and self.allow_unconverged:
            warnings.warn(f"the model plan behind pi_0 did not converge ({ddp.RESULTS[plan.result]}), even after the "
                          f"{len(self.fallbacks)} plan fallbacks; pi_0 flies it as it is (its status is kept in "
                          f"model_solution.result; Plan(allow_unconverged=False) refuses it instead).", UserWarning,
                          stacklevel=caller_level())
        if not bool(plan.success) and not self.allow_unconverged:
            raise LearningError(
                f"the model plan behind pi_0 did not converge ({ddp.RESULTS[plan.result]}), even after the "
                f"{len(self.fallbacks)} plan fallbacks; no real trial was spent. Check the model, the costs and "
                f"the initial controls, or leave Plan(allow_unconverged=True), the default, to fly it anyway (its "
                f"status is kept in model_solution.result).")
        return plan


# ----------------------------------------------------------------------------------------------------------------
# model: what the iteration corrects
class Model(eqx.Module):
    """The model the iteration corrects: identified, continued after a crash, corrected to first order.

    Attributes:
        fit: refit the model's learnable leaves to every trial before each iteration
            ([`ParameterFit`][jaxrl_approx.learning.ParameterFit]; by default the problem's ``learnable`` leaves);
            ``None``: the crude model as given.
        first_order: correct the model's Jacobians from the trials around the incumbent
            ([`FirstOrderCorrection`][jaxrl_approx.learning.FirstOrderCorrection], applied to an identified model unless
            ``always``); ``None``: the zero-order bias alone.
        continuation_limit: after a trial that ended early the iteration linearises around its flight continued
            in the model, unless that continuation costs more than this multiple of the real cost; then around
            the recorded flight itself (default ``inf``: always the continuation).
    """

    fit: ParameterFit | None = eqx.field(default_factory=ParameterFit)
    first_order: FirstOrderCorrection | None = eqx.field(default_factory=FirstOrderCorrection)
    continuation_limit: float = float("inf")

    def __check_init__(self):
        check_real(self.continuation_limit, "continuation_limit", low=0.0, allow_inf=True)

    def identified(self, problem: ControlProblem, trials, learnable) -> tuple:
        """``(model, values)``: the problem's model with the leaves ``learnable`` picks (the fit's own ``where``
        first) fitted to ``trials`` (not fitted when ``trials`` is ``None``), and those leaves as a tuple of
        floats; ``(problem.dynamics, ())`` when nothing is to be fitted."""
        fit = self.fit
        if fit is None or fit.picker(learnable) is None:
            return problem.dynamics, ()
        model = problem.dynamics if trials is None else fit.fit(problem.dynamics, trials, learnable=learnable)
        leaves = fit.values(model, learnable=learnable)
        return model, tuple(float(v) for leaf in leaves for v in np.ravel(np.asarray(leaf)))

    def learned(self, problem: ControlProblem, model, learnable) -> dict:
        return {} if self.fit is None else self.fit.learned(problem.dynamics, model, learnable)

    def nominal(self, problem: ControlProblem, model, incumbent: Trial) -> Trajectory:
        """What the iteration linearises around: the incumbent's flight, continued in the model after it ended
        early, unless that continuation costs (in the model) more than ``continuation_limit`` times the real
        flight; then the recorded (frozen) flight."""
        traj = nominal_trajectory(model, incumbent, problem.x0, problem.lower, problem.upper)
        if incumbent.done_at is None or not np.isfinite(incumbent.cost):
            return traj
        model_cost = float(_objective(problem.running_cost, problem.terminal_cost, traj.xs, traj.us))
        if model_cost <= self.continuation_limit * abs(incumbent.cost):
            return traj
        return Trajectory(xs=jnp.asarray(incumbent.xs), us=jnp.asarray(incumbent.us))

    def corrects_first_order(self, values: tuple) -> bool:
        return self.first_order is not None and (self.first_order.always or bool(values))


# ----------------------------------------------------------------------------------------------------------------
# descent: the improvement direction in the corrected model
#: The most backward passes one iteration tries while raising mu (whatever the factor).
MAX_PASSES = 1024


def default_regularisation() -> ddp.Regularisation:
    return ddp.Regularisation(mu0=0.0, mu_min=1e-6, mu_max=1e8, factor=4.0, accelerate=False)


class Found(eqx.Module):
    """A direction the descent found: the backward pass, its ``mu``, the model's charged cost now, the predicted
    cost of each screened step and the steps that passed."""

    direction: ddp.Direction
    mu: float
    model_now: float
    predicted_of: dict
    candidates: list


class Descent(eqx.Module):
    """Step 5: the backward pass in the corrected model, screened there for free; its state is ``mu``.

    Attributes:
        method: the DDP solver whose backward pass gives the direction ([`DDP`][jaxrl_approx.ddp.DDP], full
            second order, or [`ILQR`][jaxrl_approx.ddp.ILQR]); by default the plan's solver.
        regularisation: the ``mu`` schedule ([`Regularisation`][jaxrl_approx.ddp.Regularisation]; default start 0,
            floor 1e-6, cap 1e8, factor 4, not accelerated). ``mu`` rises until the pass succeeds and some
            step passes the screen.
        screen: the free screen in the corrected model ([`ModelScreen`][jaxrl_approx.learning.ModelScreen]); ``None``:
            fly the steps unscreened.
    """

    method: ddp.AbstractDDPSolver = eqx.field(default_factory=lambda: ddp.DDP(max_iter=200))
    regularisation: ddp.Regularisation = eqx.field(default_factory=default_regularisation)
    screen: ModelScreen | None = eqx.field(default_factory=ModelScreen)

    def __check_init__(self):
        _check_solver(self.method, "Descent.method")

    def init_state(self) -> float:
        return float(self.regularisation.mu0)

    def accepted(self, mu: float) -> float:
        return self.regularisation.decrease(mu, 1.0)[0]

    def failed(self, mu: float) -> float:
        return self.regularisation.increase(mu, 1.0)[0]

    def find(self, model_part: Model, problem: ControlProblem, trials, incumbent: Trial, linearise, values: tuple,
             traj, zero_order: CorrectedDynamics, mu, steps, converged_below, events: ModelEvents | None = None):
        """Step 5 with its fallbacks: ``(found, traj, bias)``; ``found`` is ``None`` when no model gives one.

        ``zero_order`` is the (identified) model with the zero-order bias of ``traj``; ``linearise(model)`` makes
        that trajectory for another model. Tried in turn: the first-order correction of ``zero_order`` (when the
        model part corrects it); ``zero_order`` itself; and, when the identified model gives no usable direction
        at any ``mu``, the problem's own model with its own bias (the returned ``traj`` and ``bias`` are then
        those)."""
        found = None
        if model_part.corrects_first_order(values):
            first = model_part.first_order.correct(zero_order, traj, trials, incumbent)
            found = self.direction(problem, first, traj, mu, steps, converged_below, events)
        if found is None:
            found = self.direction(problem, zero_order, traj, mu, steps, converged_below, events)
        if found is not None or not values:
            return found, traj, zero_order.bias
        traj = linearise(problem.dynamics)
        bias = TimeVaryingBias.from_trajectory(problem.dynamics, traj)
        found = self.direction(problem, CorrectedDynamics(problem.dynamics, bias), traj, mu, steps, converged_below,
                               events)
        return found, traj, bias

    def direction(self, problem, corrected, traj, mu, steps, converged_below, events=None) -> Found | None:
        """The backward pass in ``corrected``, screened there (no real trials): ``mu`` rises until the pass
        succeeds and some step passes the screen, unless the expected reduction of a full step is already below
        ``converged_below`` (a stationary point). ``None`` when ``mu`` passes ``mu_max`` first."""
        screen = self.screen
        grid = tuple(steps) if screen is None else screen.grid(steps)
        alphas = jnp.asarray((0.0,) + grid, traj.us.dtype)
        reg = self.regularisation
        for _ in range(MAX_PASSES):
            if mu > reg.mu_max:
                break
            direction = ddp.improvement(corrected, problem.running_cost, problem.terminal_cost, traj,
                                        solver=self.method, lower=problem.lower, upper=problem.upper, mu=mu)
            if bool(direction.success):
                smooth, charged = (np.asarray(a) for a in _predict(
                    corrected, problem.running_cost, problem.terminal_cost, problem.x0, direction, traj, alphas,
                    problem.lower, problem.upper, events))
                model_now, predicted = float(charged[0]), charged[1:]
                predicted_of = dict(zip(grid, predicted.tolist()))
                if screen is None:
                    return Found(direction, mu, model_now, predicted_of, list(steps))
                expected = np.asarray(direction.expected_reduction(alphas[1:]))
                passing = screen.passing(grid, float(smooth[0]), smooth[1:], expected, len(steps),
                                         charged=(model_now, predicted))
                if passing or not float(direction.expected_reduction(1.0)) > converged_below:
                    return Found(direction, mu, model_now, predicted_of, passing)
            mu = reg.increase(mu, 1.0)[0]
        return None


# ----------------------------------------------------------------------------------------------------------------
# search: the step sizes and how they are flown
class LineSearch(eqx.Module):
    """Step 6: the step sizes flown on the real system; its state is the next steps and the failures in a row.

    Attributes:
        alphas: the step sizes, largest first (each flown is one evaluation of a policy).
        flying: how they are flown ([`AutoSearch`][jaxrl_approx.learning.AutoSearch],
            [`ParallelSearch`][jaxrl_approx.learning.ParallelSearch],
            [`SequentialSearch`][jaxrl_approx.learning.SequentialSearch]).
        safeguard: what follows a search ([`Safeguard`][jaxrl_approx.learning.Safeguard]: shrink after a failure, give
            up, skip repeats, resume).
    """

    alphas: tuple = eqx.field(default=(1.0, 0.5, 0.25), static=True, converter=check_alphas)
    flying: AbstractRealSearch = eqx.field(default_factory=AutoSearch)
    safeguard: Safeguard = eqx.field(default_factory=Safeguard)

    def __check_init__(self):
        if not isinstance(self.flying, AbstractRealSearch):
            raise TypeError(f"LineSearch.flying must be AutoSearch(), ParallelSearch() or SequentialSearch(), got "
                            f"{self.flying!r}.")
        if not self.safeguard.accept_only_improvements:
            raise ValueError("what is accepted is the acceptance part's: pass Safeguard() here and "
                             "BiasCorrectedDDP(acceptance=Improvement(only_improvements=False)).")

    def init_state(self) -> "SearchState":
        return SearchState(steps=self.alphas, failures=0)


# ----------------------------------------------------------------------------------------------------------------
# acceptance: whether a candidate replaces the incumbent
class AbstractAcceptance(eqx.Module):
    """Whether a candidate's costs beat the incumbent's (both ``(R,)``; paired: flown on the same keys)."""

    @abc.abstractmethod
    def accepts(self, candidate: np.ndarray, incumbent: np.ndarray, paired: bool) -> bool:
        """True when the candidate is to replace the incumbent."""

    def improves(self, candidate: np.ndarray, incumbent: np.ndarray, paired: bool) -> bool:
        """True when the candidate is better (a sequential search stops there; a re-plan or a probe is kept)."""
        return self.accepts(candidate, incumbent, paired)


class Improvement(AbstractAcceptance):
    """One trial per policy: a candidate replaces the incumbent when its real cost is lower.

    Attributes:
        only_improvements: ``False``: the best step of a search is taken even when it is worse.
    """

    only_improvements: bool = eqx.field(default=True, static=True)

    def improves(self, candidate, incumbent, paired: bool = False) -> bool:
        return bool(np.mean(candidate) < np.mean(incumbent))

    def accepts(self, candidate, incumbent, paired: bool = False) -> bool:
        return not self.only_improvements or self.improves(candidate, incumbent, paired)


# ----------------------------------------------------------------------------------------------------------------
# evaluation: how often a policy is flown, and what the bias is fitted to
class AbstractEvaluation(eqx.Module):
    """How each policy the loop evaluates is flown, and what the iteration linearises around."""

    @abc.abstractmethod
    def first(self, system=None) -> int:
        """Trials per policy at the start (``pi_0``'s on ``system``)."""

    def repeated(self) -> bool:
        return False

    def resolve(self, trials: Sequence[Trial], acceptance: AbstractAcceptance) -> tuple:
        """``(evaluation, acceptance)`` the loop uses once ``trials`` are recorded: these parts themselves (an
        evaluation that decides from the trials which to use returns another)."""
        return self, acceptance

    def compared(self, candidate: Sequence[Trial], incumbent: Sequence[Trial], recorder: TrialRecorder,
                 replay: Replay | None = None) -> tuple:
        """``(candidate (k,), incumbent (k,), paired)``: the costs an acceptance rule compares (paired: the two are
        flown in the same noise, entry by entry). Here the real costs, paired where the system was seeded."""
        return trial_costs(candidate), trial_costs(incumbent), self.keys(recorder) is not None

    def keys(self, recorder: TrialRecorder):
        """The common keys ``(R, 2)`` of repeated trials on a seedable system, else ``None``."""
        return None

    def fly(self, recorder: TrialRecorder, policies: Sequence, alphas: Sequence[float], iteration: int, label: str,
            count: int, offset: int = 0) -> list[list[Trial]]:
        """Fly each policy ``count`` times (on common keys ``offset..offset+count-1`` where there are keys):
        one group of trials each."""
        keys = self.keys(recorder)
        flat = [p for p in policies for _ in range(count)]
        steps = [a for a in alphas for _ in range(count)]
        all_keys = None if keys is None else [k for _ in policies for k in keys[offset:offset + count]]
        trials = recorder.run(flat, iteration=iteration, alphas=steps, label=label, keys=all_keys)
        return [trials[i * count:(i + 1) * count] for i in range(len(policies))]

    def group(self, trials: Sequence[Trial], index: int) -> list[Trial]:
        """The trials that evaluated the same policy as trial ``index``."""
        return [trials[index]]

    def learnable(self, problem: ControlProblem):
        """The leaves a [`ParameterFit`][jaxrl_approx.learning.ParameterFit] without its own ``where`` identifies."""
        return problem.learnable

    def linearise(self, model_part: Model, problem: ControlProblem, model, group: Sequence[Trial]) -> Trajectory:
        """The trajectory the iteration linearises around in ``model``."""
        return model_part.nominal(problem, model, group[0])

    def sequential(self, search: AbstractRealSearch, system) -> bool:
        return search.sequential(system)

    def regroup(self, recorder: TrialRecorder, cost: float, incumbent: list, accepted: list) -> tuple[list, bool]:
        """``(accepted, retry)`` after a search: more trials of the accepted candidate or of the incumbent where
        the evidence was thin; ``retry``: the incumbent gained trials, the search is neither a success nor a
        failure."""
        return accepted, False

    def full(self, group: Sequence[Trial]) -> bool:
        """Whether ``group`` has as many trials as an evaluation ever gets (only those count to the stop)."""
        return True

    def averaged_candidate(self):
        """The candidate planned for the incumbent's several flights
        ([`SampleAverage`][jaxrl_approx.learning.SampleAverage]) the step flies first, or ``None``."""
        return None

    def data(self, trials: Sequence[Trial]) -> Sequence[Trial]:
        """The trials the model is fitted and corrected to."""
        return trials


class SingleTrial(AbstractEvaluation):
    """One real trial per policy; the bias of the incumbent's flight (the deterministic loop).

    Attributes:
        checked: ``pi_0`` was flown twice to find out that the system is deterministic
            ([`NoiseCheck`][jaxrl_approx.learning.NoiseCheck]); the second flight, which repeats the first, is left
            out of the model's data (it would weigh ``pi_0``'s transitions twice in the fit).
    """

    checked: bool = eqx.field(default=False, static=True)

    def first(self, system=None) -> int:
        return 1

    def data(self, trials: Sequence[Trial]) -> Sequence[Trial]:
        return [trials[0], *trials[2:]] if self.checked and _pi0_flown_twice(trials) else trials


def _pi0_flown_twice(trials: Sequence[Trial]) -> bool:
    """Whether a run began with ``pi_0`` flown twice (its first two trials: the noise check's)."""
    return len(trials) > 1 and all(t.iteration == 0 and t.label == "pi0" for t in trials[:2])


# ----------------------------------------------------------------------------------------------------------------
# hooks: work between the steps
class Hooks(eqx.Module):
    """Work the loop does beside the bias-corrected step; each hook keeps its own state.

    Attributes:
        replan: after a refit that moved the learnable leaves, fly the plan of the identified model
            ([`Replan`][jaxrl_approx.learning.Replan]); ``None``: never.
        probe: before a run with a rewarded event ends without any trial reaching it, fly the incumbent held at
            the cheapest controls ([`EventProbe`][jaxrl_approx.learning.EventProbe]); ``None``: never.
    """

    replan: Replan | None = eqx.field(default_factory=Replan)
    probe: EventProbe | None = eqx.field(default_factory=EventProbe)

    def __check_init__(self):
        if self.replan is not None and not isinstance(self.replan, Replan):
            raise TypeError(f"Hooks.replan must be a Replan or None, got {self.replan!r}.")
        if self.probe is not None and not isinstance(self.probe, EventProbe):
            raise TypeError(f"Hooks.probe must be an EventProbe or None, got {self.probe!r}.")

    def init_state(self, model_part: Model, problem: ControlProblem, evaluation: AbstractEvaluation) -> HooksState:
        replan = None
        if self.replan is not None:
            replan = ReplanState.at(model_part.identified(problem, None, evaluation.learnable(problem))[1], 0)
        return HooksState(replan=replan, probe=None if self.probe is None else ProbeState(probed=False))
