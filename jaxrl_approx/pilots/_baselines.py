r"""Reference points, with the same trial accounting as the learning loop.

- :func:`approximate_model`: ``pi_0``, DDP solved in the crude model and run
  once on the real system (what plain model-based control gets). One trial.
- :func:`oracle`: DDP solved directly on the true simulator, warm-started from
  the best real flight available (single shooting from hover can spin out),
  then run once on the real system. Not a learning method (it uses the true
  dynamics); a lower bound for what local optimisation can reach. One trial.
- :func:`model_free`: simultaneous-perturbation (SPSA) gradient descent on the
  real system, with an optax optimiser. The policy is the initial policy plus
  feed-forward offsets ``delta_u = W theta``, piecewise linear in time over
  ``n_knots`` knots (``W (H, n_knots)``); each iteration runs the two policies
  ``theta +- c Delta`` (``Delta`` random signs), two real trials, and steps along
  ``g = (J+ - J-) / (2 c) Delta``. It starts from the same policy as the
  learning loop, which is generous to it.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .. import ddp
from ..learning._learn import plan_in_model, real_cost_function
from ..core._rollout import Policy, Trajectory
from ..systems import AbstractRealSystem
from ..systems import Trial, TrialRecorder


@dataclasses.dataclass
class BaselineResult:
    """A reference pilot: its policy, real cost and every trial it used.

    Attributes:
        name: ``"approx_model"``, ``"oracle"``, ``"model_free"``...
        policy: the best policy found.
        cost: its real cost.
        trajectory: its recorded real trajectory.
        trials: every real trial it used.
        solution: the DDP solution behind it, where there is one.
    """

    name: str
    policy: Policy
    cost: float
    trajectory: Trajectory
    trials: list[Trial]
    solution: ddp.Solution | None = None

    @property
    def trials_used(self) -> int:
        return len(self.trials)

    def curve(self) -> tuple[np.ndarray, np.ndarray]:
        """Best real cost so far against real trials used."""
        costs = np.minimum.accumulate(np.array([t.cost for t in self.trials]))
        return np.arange(1, len(costs) + 1), costs


def _single_trial(name, solution, real_system, running_cost, terminal_cost, run_dir, resume, progress):
    rec = TrialRecorder(real_system, real_cost_function(running_cost, terminal_cost), 1, run_dir=run_dir,
                        resume=resume, name=name, progress=progress)
    (trial,) = rec.run([solution.policy], label=name)
    rec.mark_accepted(trial)
    rec.close()
    return BaselineResult(name, trial.policy, trial.cost, trial.trajectory, rec.trials, solution)


def approximate_model(approx_dynamics, real_system: AbstractRealSystem, running_cost, terminal_cost, x0, us0, *,
                      method="ddp", lower=None, upper=None, max_iter=200, run_dir=None, resume=False,
                      progress=False) -> BaselineResult:
    """``pi_0``: DDP in the crude model (the learning loop's own step 2), flown once on the real system."""
    sol = plan_in_model(approx_dynamics, running_cost, terminal_cost, x0, us0, method=method, lower=lower,
                        upper=upper, max_iter=max_iter)
    return _single_trial("approx_model", sol, real_system, running_cost, terminal_cost, run_dir, resume, progress)


def oracle(true_dynamics, real_system: AbstractRealSystem, running_cost, terminal_cost, x0, init, *,
           extra_inits=(), method="ddp", lower=None, upper=None, max_iter=300, run_dir=None, resume=False,
           progress=False) -> BaselineResult:
    """DDP on the true simulator, warm-started from ``init`` (a policy, solution or controls).

    A warm start from a flight that crashed can leave DDP in a poor local
    minimum; ``extra_inits`` are further warm starts (for example the
    autopilot's controls), and the solve with the lowest true-simulator cost
    is the one flown (one real trial). Its status is ``result.solution.result``.
    """
    best = None
    for start in (init, *extra_inits):
        sol = ddp.solve(true_dynamics, running_cost, terminal_cost, x0, start, method=method, lower=lower,
                        upper=upper, max_iter=max_iter, throw=False)
        if np.isfinite(float(sol.cost)) and (best is None or float(sol.cost) < float(best.cost)):
            best = sol
    if best is None:
        raise RuntimeError("every oracle solve on the true simulator returned a non-finite cost.")
    return _single_trial("oracle", best, real_system, running_cost, terminal_cost, run_dir, resume, progress)


def knot_basis(horizon: int, n_knots: int) -> np.ndarray:
    """``W (H, n_knots)``: piecewise-linear interpolation from knots spread over the horizon."""
    if not isinstance(n_knots, (int, np.integer)) or not 2 <= n_knots <= horizon:
        raise ValueError(f"n_knots must be an integer in [2, H = {horizon}], got {n_knots!r}.")
    t = np.linspace(0.0, n_knots - 1.0, horizon)
    return np.maximum(0.0, 1.0 - np.abs(t[:, None] - np.arange(n_knots)[None, :]))


def model_free(real_system: AbstractRealSystem, running_cost, terminal_cost, init: Policy, *, budget=30,
               n_knots=20, perturbation=(0.3, 0.03), learning_rate=0.05, optimizer=None, seed=0,
               run_dir=None, resume=False, progress=False) -> BaselineResult:
    """SPSA policy search on the real system (see the module docstring).

    Args:
        real_system: where trials run.
        running_cost, terminal_cost: the objective.
        init: the starting policy (its ``xs`` and ``K`` are kept).
        budget: real trials, the first evaluation of ``init`` included.
        n_knots: knots of the feed-forward offset.
        perturbation: SPSA perturbation per control, in control units ``(m,)``.
        learning_rate: step size of the default optimiser (``optax.adam``), in
            units of ``perturbation``.
        optimizer: any optax ``GradientTransformation`` instead of the default.
        seed: random seed for the perturbation signs.
    """
    H, m = init.us.shape
    W = jnp.asarray(knot_basis(H, n_knots), init.us.dtype)
    scale = jnp.broadcast_to(jnp.asarray(perturbation, init.us.dtype), (m,))
    if not bool(jnp.all(scale > 0)):
        raise ValueError(f"perturbation must be positive, got {perturbation}.")
    opt = optimizer if optimizer is not None else optax.adam(learning_rate)

    def policy(theta):
        return Policy(us=init.us + W @ (theta * scale[None, :]), xs=init.xs, K=init.K)

    rec = TrialRecorder(real_system, real_cost_function(running_cost, terminal_cost), budget, run_dir=run_dir,
                        resume=resume, name="model_free", progress=progress)
    try:
        theta = jnp.zeros((n_knots, m), init.us.dtype)
        state = opt.init(theta)
        (best,) = rec.run([policy(theta)], label="init")
        rec.mark_accepted(best)
        key = jax.random.PRNGKey(seed)
        iteration = 0
        while rec.remaining >= 2:
            iteration += 1
            key, sub = jax.random.split(key)
            delta = jax.random.rademacher(sub, theta.shape, dtype=theta.dtype)
            plus, minus = rec.run([policy(theta + delta), policy(theta - delta)], iteration=iteration,
                                  label="spsa")
            for tr in (plus, minus):
                if tr.cost < best.cost:
                    best = tr
                    rec.mark_accepted(tr)
            diff = plus.cost - minus.cost
            if not np.isfinite(diff):
                continue
            grad = (diff / 2.0) * delta
            updates, state = opt.update(grad, state, theta)
            theta = optax.apply_updates(theta, updates)
    finally:
        rec.close()
    return BaselineResult("model_free", best.policy, best.cost, best.trajectory, rec.trials)
