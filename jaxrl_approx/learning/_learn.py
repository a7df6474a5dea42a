r"""Learning with an inaccurate model (Abbeel, Quigley & Ng 2006; thesis §4.2).

1. ``f_hat^(0) = f_hat``.
2. Solve DDP in ``f_hat^(0)``: the policy ``pi_0`` (:func:`jaxrl_approx.ddp.solve`).
3. Run ``pi_i`` on the real system; record ``(s[t], a[t])`` (one real trial).
4. Bias ``b[t] = s[t+1] - f_hat(s[t], a[t], t)``; corrected model
   ``f_hat^(i+1) = f_hat + b`` (:class:`~jaxrl_approx.TimeVaryingBias`). A
   trial that ended early is continued in the model from its last state
   (:func:`nominal_trajectory`): the bias is zero where nothing was observed.
5. One DDP backward pass in ``f_hat^(i+1)`` around the real trajectory: the
   improvement direction ``(k, K)`` (:func:`jaxrl_approx.ddp.improvement`).
6. Line search over ``alpha`` on the real system: the policy
   ``u = a[t] + alpha k[t] + K[t] (x - s[t])``, one real trial per ``alpha``; all
   at once on a JAX system, one after another (stopping at the first that
   improves) on a black box.
7. Stop after ``patience`` successive accepted steps that improve the real
   cost by less than ``min_improvement`` (relative), when the corrected model
   expects less than that from a full step (no trial is spent to find out),
   or when the budget is spent.

Safeguards (thesis, documented and switchable):

- ``accept_only_improvements``: a policy replaces the incumbent only if its
  real cost is lower (otherwise the best step is taken regardless);
- ``screen_in_model``: a step size is spent as a real trial only if the
  corrected model predicts it to improve on the current policy by at least
  ``min_ratio`` of DDP's expected reduction; when none does, the
  regularisation rises in the model (free) until one does;
- when no step size improves on the real system, the step set moves below
  every step already flown (its largest becomes ``shrink`` times the smallest
  tried) and the regularisation ``mu`` rises; after ``max_failures`` such
  iterations in a row the loop gives up.

Every real trial goes through one :class:`~jaxrl_approx.TrialRecorder`, which
enforces the budget and, with ``run_dir``, writes each trial as it happens.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .. import ddp
from ._bias import CorrectedDynamics, TimeVaryingBias
from ..core._objective import trajectory_cost
from ..core._rollout import Policy, Trajectory, rollout_policy
from ..systems import AbstractRealSystem
from ..systems import Trial, TrialRecorder

STOP_REASONS = {
    "converged": "the real cost improved by less than min_improvement for `patience` accepted steps, "
    "or the corrected model predicts less than that to gain",
    "budget": "the trial budget is spent",
    "line_search_failed": "no step size improved the real cost after max_failures shrinking line searches",
    "regularisation_exhausted": "up to mu_max, the corrected model found no step that passes its test "
    "(the backward pass failed, or no step size improved in the model)",
}


@eqx.filter_jit
def _cost(running_cost, terminal_cost, xs, us):
    return trajectory_cost(running_cost, terminal_cost, xs, us)


def real_cost_function(running_cost, terminal_cost) -> Callable[[np.ndarray, np.ndarray], float]:
    """``cost(xs, us) -> float``: the objective evaluated on a recorded trial (jitted once)."""
    return lambda xs, us: float(_cost(running_cost, terminal_cost, jnp.asarray(xs), jnp.asarray(us)))


@eqx.filter_jit
def _predict(corrected, running_cost, terminal_cost, x0, direction, traj, alphas, lower, upper):
    """Corrected-model cost of each step size's policy (no real trials)."""

    def one(alpha):
        rolled = rollout_policy(corrected, x0, direction.policy(traj, alpha), lower, upper)
        return trajectory_cost(running_cost, terminal_cost, rolled.xs, rolled.us)

    return jax.vmap(one)(alphas)


class ReplayThenModel(eqx.Module):
    """Replays a recorded trajectory up to ``done_at``, then continues in ``model``.

    A trial that ended early (a crash) says nothing about the rest of the
    horizon. The learning loop linearises around the recorded states up to the
    crash and around the model's continuation after it, rather than around a
    craft frozen in the deck, whose feedback would steer the next flight back
    into the crash.
    """

    model: object
    xs: Array
    done_at: Array

    def __call__(self, x, u, t):
        return jnp.where(t + 1 <= self.done_at, self.xs[t + 1], self.model(x, u, t))


@eqx.filter_jit
def _nominal(model, x0, trial_xs, done_at, policy, lower, upper):
    return rollout_policy(ReplayThenModel(model, trial_xs, done_at), x0, policy, lower, upper)


def nominal_trajectory(model, trial: Trial, x0, lower=None, upper=None) -> Trajectory:
    """The trajectory the loop linearises around: the trial, filled in by ``model`` after a crash."""
    xs, us = jnp.asarray(trial.xs), jnp.asarray(trial.us)
    if trial.done_at is None:
        return Trajectory(xs=xs, us=us)
    return _nominal(model, xs[0], xs, jnp.asarray(trial.done_at), trial.policy, lower, upper)


def plan_in_model(approx_dynamics, running_cost, terminal_cost, x0, us0, *, method="ddp", lower=None, upper=None,
                  **solve_options) -> ddp.Solution:
    """Steps 1-2: DDP in the crude model, the plan behind ``pi_0`` (``max_iter`` 200 by default).

    Raises:
        RuntimeError: if the solve produced non-finite controls (no trial is spent on them).
    """
    opts = {"max_iter": 200, "throw": False, **solve_options}
    sol = ddp.solve(approx_dynamics, running_cost, terminal_cost, x0, us0, method=method, lower=lower, upper=upper,
                    **opts)
    if not bool(jnp.all(jnp.isfinite(sol.us))):
        raise RuntimeError(f"the model solve returned non-finite controls ({sol.result}); "
                           "check the model and costs before spending real trials.")
    return sol


def _screened_direction(corrected, running_cost, terminal_cost, x0, traj, method, lower, upper, lo, hi, mu, steps,
                        mu_factor, mu_max, min_ratio, screen, converged_below=0.0, model_halvings=8):
    """Backward pass in the corrected model, screened there for free (no real trials).

    ``mu`` rises until the backward pass succeeds. With ``screen``, the step
    sizes ``steps`` and ``model_halvings`` successive halvings below the
    smallest are tried in the corrected model at once; the candidates are the
    largest ``len(steps)`` of those that improve on step 0 and pass the ratio
    test ``(J(0) - J(alpha)) / Delta J(alpha) > min_ratio``. If none does,
    ``mu`` rises and the search repeats, unless the expected reduction of a
    full step is already below ``converged_below`` (a stationary point).

    Returns ``(direction, mu, J(0), {alpha: J(alpha)}, candidates)``, or
    ``None`` when ``mu`` passes ``mu_max`` first.
    """
    grid = tuple(steps) + tuple(min(steps) * 0.5**k for k in range(1, model_halvings + 1)) if screen else tuple(steps)
    alphas = jnp.asarray((0.0,) + grid, traj.us.dtype)
    while mu <= mu_max:
        direction = ddp.improvement(corrected, running_cost, terminal_cost, traj, method=method,
                                    lower=lower, upper=upper, mu=mu)
        if bool(direction.success):
            costs = np.asarray(_predict(corrected, running_cost, terminal_cost, x0, direction, traj, alphas, lo, hi))
            model_now, predicted = float(costs[0]), costs[1:]
            predicted_of = dict(zip(grid, predicted.tolist()))
            if not screen:
                return direction, mu, model_now, predicted_of, list(steps)
            expected = np.asarray(direction.expected_reduction(alphas[1:]))
            ratio = (model_now - predicted) / np.where(expected > 0, expected, np.inf)
            passing = [a for a, r, p in zip(grid, ratio, predicted) if p < model_now and r > min_ratio]
            if passing or not float(direction.expected_reduction(1.0)) > converged_below:
                return direction, mu, model_now, predicted_of, passing[: len(steps)]
        mu = max(mu * mu_factor, 1e-6)
    return None


@dataclasses.dataclass
class LearningResult:
    """What a learning run produced.

    Attributes:
        policy: the best policy found (real cost :attr:`cost`); a
            :class:`~jaxrl_approx.Policy` with fields ``us``, ``xs``, ``K``.
        cost: its real cost.
        trajectory: its recorded real trajectory.
        trials: every real trial, in order (``pi_0`` is trial 0).
        history: one dict per iteration: ``iteration``, ``real_cost``
            (incumbent after the iteration), ``predicted_cost`` (corrected-model
            cost of the accepted step, or of ``alpha = 1`` when none),
            ``expected_reduction`` (DDP's ``Delta J(1)``), ``alpha`` (accepted
            step, NaN if none), ``trials`` (used so far), ``bias_norm`` (RMS bias
            of the corrected model), ``mu``, ``improved``.
        stop_reason: one of :data:`STOP_REASONS`.
        model_solution: the DDP solution in the approximate model (``pi_0``).
        budget: the trial budget.
    """

    policy: Policy
    cost: float
    trajectory: Trajectory
    trials: list[Trial]
    history: list[dict]
    stop_reason: str
    model_solution: ddp.Solution
    budget: int

    @property
    def trials_used(self) -> int:
        return len(self.trials)

    @property
    def iterations(self) -> int:
        return len(self.history) - 1

    @property
    def pi0_cost(self) -> float:
        return self.trials[0].cost

    def curve(self) -> tuple[np.ndarray, np.ndarray]:
        """Best real cost so far against real trials used: ``(trials (T,), cost (T,))``."""
        costs = np.minimum.accumulate(np.array([t.cost for t in self.trials]))
        return np.arange(1, len(costs) + 1), costs

    def history_arrays(self) -> dict[str, np.ndarray]:
        return {k: np.array([h[k] for h in self.history], dtype=float) for k in self.history[0]}


def _check_alphas(alphas) -> tuple[float, ...]:
    alphas = tuple(float(a) for a in alphas)
    if not alphas or not all(np.isfinite(a) and a > 0 for a in alphas):
        raise ValueError(f"alphas must be a non-empty sequence of positive step sizes, got {alphas}.")
    return tuple(sorted(set(alphas), reverse=True))


def learn(
    approx_dynamics,
    real_system: AbstractRealSystem,
    running_cost,
    terminal_cost,
    x0,
    us0,
    *,
    budget: int = 30,
    method: str = "ddp",
    lower=None,
    upper=None,
    alphas: Sequence[float] = (1.0, 0.5, 0.25),
    line_search: str = "auto",
    min_improvement: float = 1e-4,
    patience: int = 2,
    accept_only_improvements: bool = True,
    screen_in_model: bool = True,
    shrink: float = 0.5,
    max_failures: int = 3,
    mu0: float = 0.0,
    mu_factor: float = 4.0,
    mu_max: float = 1e8,
    min_ratio: float = 0.1,
    solve_options: dict | None = None,
    run_dir=None,
    resume: bool = False,
    progress: bool | None = None,
) -> LearningResult:
    """Learn a policy for ``real_system`` from the crude ``approx_dynamics`` and few real trials.

    Args:
        approx_dynamics: the approximate model ``f_hat(x, u, t)``.
        real_system: where trials run (:class:`~jaxrl_approx.JaxSystem`,
            :class:`~jaxrl_approx.BlackBoxSystem`, :class:`~jaxrl_approx.GymnasiumSystem`).
        running_cost, terminal_cost: ``l(x, u, t)`` and ``l_f(x)``.
        x0: start state ``(n,)`` (the model's; the real system resets itself).
        us0: initial controls ``(H, m)`` for the model solve (or a warm start
            accepted by :func:`jaxrl_approx.ddp.solve`).
        budget: real trials allowed, ``pi_0``'s included; never exceeded.
        method: ``"ddp"`` (default) or ``"ilqr"``, for the model solve and the
            backward passes. Measured over 11 mismatch points around the default
            scenario (budget 30, sequential line search), full DDP reached 1.02x
            the oracle at 6 points and iLQR at 3; neither dominates point by point.
        lower, upper: control box ``(m,)`` or ``(H, m)``.
        alphas: line-search step sizes (each tried is one real trial).
        line_search: ``"parallel"`` (all step sizes at once, keep the best),
            ``"sequential"`` (largest first, stop at the first that improves) or
            ``"auto"`` (parallel on a JAX system, sequential otherwise).
        min_improvement, patience: the stop rule of step 7 (relative improvement).
        accept_only_improvements, screen_in_model, shrink, max_failures: the
            safeguards described in the module docstring.
        mu0, mu_factor, mu_max: regularisation of the corrected-model backward pass.
        min_ratio: with ``screen_in_model``, a step size is tried on the real
            system only if the corrected model's actual reduction is at least
            this fraction of the quadratic prediction; otherwise ``mu`` rises
            (in the model, for free) until some step passes.
        solve_options: extra keyword arguments for the model solve of step 2.
        run_dir: folder where every trial is written as it happens.
        resume: continue the run in ``run_dir`` without repeating its trials.
        progress: progress bar over trials (default: when interactive).

    Returns:
        A :class:`LearningResult`.
    """
    if line_search not in ("auto", "parallel", "sequential"):
        raise ValueError(f"line_search must be 'auto', 'parallel' or 'sequential', got {line_search!r}.")
    if not isinstance(patience, int) or patience < 1:
        raise ValueError(f"patience must be an integer >= 1, got {patience!r}.")
    if not (0 < shrink < 1):
        raise ValueError(f"shrink must be in (0, 1), got {shrink}.")
    if not (min_improvement >= 0):
        raise ValueError(f"min_improvement must be >= 0, got {min_improvement}.")
    alphas = _check_alphas(alphas)
    x0 = jnp.asarray(x0)
    parallel = real_system.parallel if line_search == "auto" else line_search == "parallel"
    lo = None if lower is None else jnp.asarray(lower)
    hi = None if upper is None else jnp.asarray(upper)

    recorder = TrialRecorder(real_system, real_cost_function(running_cost, terminal_cost), budget,
                             run_dir=run_dir, resume=resume, name="learn", progress=progress)
    try:
        # Steps 1-3: plan in the crude model, fly it once.
        model_sol = plan_in_model(approx_dynamics, running_cost, terminal_cost, x0, us0, method=method,
                                  lower=lower, upper=upper, **(solve_options or {}))
        (incumbent,) = recorder.run([model_sol.policy], iteration=0, label="pi0")
        recorder.mark_accepted(incumbent)
        history = [dict(iteration=0, real_cost=incumbent.cost, predicted_cost=float(model_sol.cost),
                        expected_reduction=float("nan"), alpha=float("nan"), trials=recorder.used,
                        bias_norm=float("nan"), mu=float(mu0), improved=True)]
        mu, steps, failures, stalled, iteration = float(mu0), alphas, 0, 0, 0
        stop_reason = "budget"
        while True:
            if recorder.remaining <= 0:
                stop_reason = "budget"
                break
            iteration += 1
            traj = nominal_trajectory(approx_dynamics, incumbent, x0, lo, hi)
            bias = TimeVaryingBias.from_trajectory(approx_dynamics, traj)
            corrected = CorrectedDynamics(approx_dynamics, bias)
            # Step 5: the improvement direction, screened in the corrected model (no real trials).
            found = _screened_direction(corrected, running_cost, terminal_cost, x0, traj, method, lower, upper,
                                        lo, hi, mu, steps, mu_factor, mu_max, min_ratio, screen_in_model,
                                        converged_below=min_improvement * abs(incumbent.cost))
            if found is None:
                stop_reason = "regularisation_exhausted"
                break
            direction, mu, model_now, predicted_of, candidates = found
            if float(direction.expected_reduction(1.0)) <= min_improvement * abs(incumbent.cost):
                # The corrected model predicts less than epsilon to gain: a stationary point.
                stop_reason = "converged"
                break
            # Step 6: line search on the real system.
            candidates = candidates[: recorder.remaining]
            trials: list[Trial] = []
            if candidates:
                policies = [direction.policy(traj, a) for a in candidates]
                stop = None if parallel else (lambda tr, inc=incumbent.cost: tr.cost < inc)
                trials = recorder.run(policies, iteration=iteration, alphas=candidates, label="line_search",
                                      stop_when=stop)
            best = min(trials, key=lambda tr: tr.cost) if trials else None
            improved = best is not None and best.cost < incumbent.cost
            if best is not None and (improved or not accept_only_improvements):
                gain = incumbent.cost - best.cost
                incumbent = best
                recorder.mark_accepted(best)
                mu = mu / mu_factor if mu / mu_factor >= 1e-6 else 0.0
                steps, failures = alphas, 0
                stalled = stalled + 1 if gain < min_improvement * abs(best.cost) else 0
                taken = best.alpha
            else:
                failures += 1
                # Below every step already flown: the next largest is shrink x the smallest.
                steps = tuple(a * shrink * min(steps) / max(steps) for a in steps)
                mu = max(mu * mu_factor, 1e-6)
                taken = float("nan")
            history.append(dict(
                iteration=iteration, real_cost=incumbent.cost,
                predicted_cost=predicted_of.get(taken, predicted_of[max(predicted_of)]),
                expected_reduction=float(direction.expected_reduction(1.0)),
                alpha=taken, trials=recorder.used, bias_norm=float(bias.norm()), mu=mu, improved=bool(improved)))
            if stalled >= patience:
                stop_reason = "converged"
                break
            if failures > max_failures:
                stop_reason = "line_search_failed"
                break
    finally:
        recorder.close()
    best_trial = incumbent
    return LearningResult(policy=best_trial.policy, cost=best_trial.cost, trajectory=best_trial.trajectory,
                          trials=recorder.trials, history=history, stop_reason=stop_reason,
                          model_solution=model_sol, budget=budget)
