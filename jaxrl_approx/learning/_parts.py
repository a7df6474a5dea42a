r"""The parts of the learning solver that vary: the real line search, the screen in the corrected
model, the safeguard after a failed search, the stop rule (thesis §4.2, steps 6-7), and the re-plan
in an identified model.

Each is a small equinox Module whose fields are its options, validated when it is built.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .. import ddp
from ..core import Policy, check_int, check_real
from ..core._checks import as_bounds
from ..ddp._derivatives import grad_and_hessian
from ..systems import Trial, TrialRecorder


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
    ``(J(0) - J(alpha)) / Delta J(alpha) > min_ratio``. ``enabled=False`` flies
    the candidate steps unscreened.

    With the problem's event tests (``ControlProblem(events=...)``) each step is
    also rolled out as the real system would fly it, stopped where a test holds
    and charged that event's cost, and must improve on the incumbent's rollout
    stopped and charged alike. The ratio test stays on the rollouts that fly on:
    ``Delta J`` is the backward pass's prediction of those, which knows nothing
    of the events (on a crashed incumbent of the lunar lander, ``Delta J`` of a
    full step was 1853 where the charged costs differed by 1).
    """

    min_ratio: float = 0.1
    halvings: int = eqx.field(default=8, static=True)
    enabled: bool = eqx.field(default=True, static=True)

    def __check_init__(self):
        check_real(self.min_ratio, "min_ratio")
        check_int(self.halvings, "model_halvings", minimum=0)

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
    """What happens after a line search (thesis safeguards, switchable).

    Attributes:
        accept_only_improvements: a policy replaces the incumbent only if its
            real cost is lower (otherwise the best step is taken regardless).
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
            again. It saved a few trials on the craft but kept the loop
            hovering on the lunar lander's pad cost, where the real cost is not
            smooth in the step (measured in ``benchmarks/README.md``, "Learning
            options measured"). The noise-aware loop
            (:class:`~jaxrl_approx.learning.NoiseAware`) always starts at
            ``alphas``.
    """

    accept_only_improvements: bool = eqx.field(default=True, static=True)
    shrink: float = 0.5
    max_failures: int = eqx.field(default=3, static=True)
    repeat_tol: float = 1e-9
    resume: bool = eqx.field(default=False, static=True)

    def __check_init__(self):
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
            if not (hasattr(q, "us") and hasattr(q, "K")) or np.shape(p.us) != np.shape(q.us):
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


class Replan(eqx.Module):
    """Certainty-equivalent re-planning after identification (the free model-side work).

    When the model's learnable leaves (a :class:`~jaxrl_approx.learning.ParameterFit`)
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
            Off by default: on the lunar lander's pad cost
            (``benchmarks/third_party.py``) it kept the re-plans that crash
            from being flown, but on the craft's mismatch sweep and grid it
            screens out the re-plans that lift a craft too heavy for the model
            off the deck, because a bias fitted to a flight held by deck
            contact predicts nothing of a flight that leaves it (one point of
            the 38 misses 1.02x screened; ``benchmarks/README.md``, "Learning
            options measured").
        restart: solve the fitted model from ``us0`` too and fly the cheaper
            in the model (default on). Measured on and off on Gymnasium's
            pendulum (``benchmarks/results/pendulum.md``: 21 of 30 cases
            within 1.02x of the reference against 19). Against the code
            before it: on the craft it brought unseen craft 23 from 11.67x to
            1.0000x and saved 23 of 277 trials on the sweep and grid; on the
            lunar lander's held-out seeds the calm cost without a landing
            reward kept 5 more flights near rest that it rates below the
            landings flown (33 of 40 land, against 38).
        enabled: ``False`` turns re-planning off.
    """

    solver: ddp.AbstractDDPSolver = eqx.field(default_factory=lambda: ddp.DDP(max_iter=100))
    min_change: float = 0.01
    backoff: float = 4.0
    screen: bool = eqx.field(default=False, static=True)
    restart: bool = eqx.field(default=True, static=True)
    enabled: bool = eqx.field(default=True, static=True)

    def __check_init__(self):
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
    reward: on the lunar lander of ``benchmarks/third_party.py`` every miss with the landing reward is a run in
    which no episode came to rest, the lander sliding on the pad or holding itself there with an engine firing
    (an engine that fires keeps the body awake).

    So when the run is about to end without the event (one trial left, or a stop status with trials left) and
    the incumbent flew its whole horizon, the loop flies the incumbent once more with its controls held at the
    running cost's cheapest in the box (for a cost of ``u²``, zero: the engines off), open loop, from a step
    after the flight had arrived: the trial a goal reached by stopping (landed at rest, parked, holding a pose)
    is missing. It replaces the incumbent if its real cost, event terms included, is lower, and the run then
    goes on while trials are left. Once per run; never without a rewarded event (the craft's runs are
    unchanged), and not in :class:`~jaxrl_approx.learning.NoiseAware`.

    Where to hold is a trade: held before the flight has arrived, the craft falls short (the lander crashes);
    held late, the event has no time left to happen (a body must lie still for a while before it rests). So
    the hold starts :attr:`wait` of the way from the arrival (the first step at which the flight is near its
    final state) to the horizon. On the lander (``benchmarks/README.md``, "The event probe"), holding the
    engines off lands from any step between touchdown and 10 to 110 steps before the horizon. Of 48 seeds
    where the probe was due, 45 have such a window; the first rule (hold where every component stays within
    20 % of its range of its final value) held too late on 8 of them (a late wobble of one component) and too
    early on 1, this one inside the window on all 45 (the arrival comes in the descent, at steps 54-159 of
    400, the hold at 227-279). Over reset seeds 0-319 with the landing reward at the pad's height it flew on
    40 and its episode landed on all 40: 320 of 320 land, 286 without it. In wind with the reward it flew on
    8 and landed 5: 314 of 320, 308 without it.

    Attributes:
        arrived: the flight has arrived at the first step at which the root mean square over its moving state
            components of their distance to their final values, each relative to its range over the flight,
            is at most this (in ``(0, 1]``).
        wait: the controls are held from this fraction of the way from the arrival to the horizon (in
            ``[0, 1)``; 0 holds at the arrival).
        enabled: ``False`` turns the probe off.
    """

    arrived: float = 0.3
    wait: float = 0.5
    enabled: bool = eqx.field(default=True, static=True)

    def __check_init__(self):
        check_real(self.arrived, "EventProbe.arrived", low=0.0, high=1.0, low_open=True)
        check_real(self.wait, "EventProbe.wait", low=0.0, high=1.0, high_open=True)

    def due(self, recorder: TrialRecorder, incumbent: Trial) -> bool:
        """Whether a trial is left, the incumbent flew its whole horizon, and some event that ``recorder``'s
        event costs reward has ended no recorded trial."""
        rewarded = {event for event, cost in recorder.event_costs.items() if cost < 0}
        reached = {t.event for t in recorder.trials}
        return bool(self.enabled and recorder.remaining > 0 and incumbent.done_at is None and rewarded - reached)

    def arrival(self, xs) -> int:
        """The step at which the flight ``xs (H+1, n)`` had arrived (:attr:`arrived`); ``H`` if only at the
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
        """The step from which the probe holds the controls of the flight ``xs (H+1, n)`` (:attr:`wait`)."""
        k, horizon = self.arrival(xs), len(xs) - 1
        return k + int(self.wait * (horizon - k))

    def policy(self, problem, incumbent: Trial):
        """The incumbent's policy held at the cheapest controls from :meth:`held_from` on (``None`` when that is
        the horizon, or the cheapest controls are not defined there)."""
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
        if not (bool(ok) and bool(jnp.all(jnp.isfinite(u)))):
            return None
        return Policy(us=pol.us.at[k:].set(u), xs=pol.xs, K=pol.K.at[k:].set(0.0))
