r"""Reference points, with the same trial accounting as the learning loop.

Each takes the [`ControlProblem`][jaxrl_approx.core.ControlProblem] (for the craft,
[`problem`][jaxrl_approx.craft.Scenario.problem]) and a real system, and returns a
[`PilotResult`][jaxrl_approx.pilots.PilotResult]:

- [`approximate_model`][jaxrl_approx.pilots.approximate_model]: ``pi_0``, DDP solved in the problem's (crude)
  dynamics and run once on the real system (what plain model-based control
  gets). One trial.
- [`oracle`][jaxrl_approx.pilots.oracle]: DDP solved in the problem's dynamics when they are the true
  simulator, warm-started from the best real flights available (single
  shooting from hover can spin out), then run once on the real system. Not a
  learning method (it uses the true dynamics); a lower bound for what local
  optimisation can reach. One trial.
- [`model_free`][jaxrl_approx.pilots.model_free]: simultaneous-perturbation (SPSA) gradient descent on the
  real system, with an optax optimiser. The policy is the initial policy plus
  feed-forward offsets ``delta_u = W theta``, piecewise linear in time over
  ``n_knots`` knots (``W (H, n_knots)``); each iteration runs the two policies
  ``theta +- c Delta`` (``Delta`` random signs), two real trials, and steps along
  ``g = (J+ - J-) / (2 c) Delta``. It starts from the same policy as the
  learning loop, which is generous to it.

They are the baselines of the package: on a problem of your own, call them; on
a craft scenario, [`compare_pilots`][jaxrl_approx.pilots.compare_pilots] flies them through their
pilot objects ([`ApproxModelPilot`][jaxrl_approx.pilots.ApproxModelPilot],
[`OraclePilot`][jaxrl_approx.pilots.OraclePilot], [`ModelFreePilot`][jaxrl_approx.pilots.ModelFreePilot]), which call
these functions. The older positional forms (dynamics, costs, start and initial guess spelled out) still run, with a
``DeprecationWarning`` naming the ``ControlProblem`` form.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from .. import ddp
from ..core import ControlProblem, Policy, simulate
from ..core._deprecation import deprecated
from ..learning import plan_in_model, plan_policy
from ..systems import AbstractRealSystem, TrialRecorder
from ._result import PilotResult, from_trial


@eqx.filter_jit
def _problem_cost(problem: ControlProblem, xs, us):
    return problem.cost(xs, us)


def trial_cost(problem: ControlProblem) -> Callable[[np.ndarray, np.ndarray], float]:
    """``cost(xs, us) -> float``: ``problem.cost`` of a recorded trial (jitted once per problem structure)."""
    return lambda xs, us: float(_problem_cost(problem, jnp.asarray(xs), jnp.asarray(us)))


def fly_once(name: str, flown, problem: ControlProblem, real_system: AbstractRealSystem, *, run_dir=None,
             resume: bool = False, label: str | None = None, **fields) -> PilotResult:
    """Fly ``flown`` (a policy or a controller) as the one real trial of a pilot called ``name``."""
    rec = TrialRecorder(real_system, trial_cost(problem), 1, run_dir=run_dir, resume=resume, name=name,
                        progress=False)
    try:
        (trial,) = rec.run([flown], label=label or name)
        rec.mark_accepted(trial)
    finally:
        rec.close()
    return from_trial(name, trial, rec.trials, **fields)


def _legacy_problem(name: str, dynamics, args, lower, upper, new: str) -> ControlProblem:
    if len(args) != 4:
        raise TypeError(f"{name} takes a ControlProblem and a real system: {new} (got {2 + len(args)} positional "
                        "arguments).")
    deprecated(f"{name}(dynamics, real_system, running_cost, terminal_cost, x0, us0, lower=, upper=)", new,
               stacklevel=4)
    running_cost, terminal_cost, x0, us0 = args
    return ControlProblem(dynamics, running_cost, terminal_cost, x0, us0, lower, upper)


def _problem_only(name: str, lower, upper) -> None:
    if lower is not None or upper is not None:
        raise TypeError(f"{name}(problem, real_system, ...) takes the control box from the problem "
                        "(ControlProblem(..., lower=, upper=)); do not pass lower= or upper= as well.")


def approximate_model(problem, real_system: AbstractRealSystem, *legacy, method="ddp", max_iter=200, run_dir=None,
                      resume=False, lower=None, upper=None, feedback=None) -> PilotResult:
    """``pi_0``: DDP in the problem's (crude) dynamics (the learning loop's own step 2), flown once.

    Args:
        problem: the [`ControlProblem`][jaxrl_approx.core.ControlProblem] in the approximate model.
        real_system: where the trial runs.
        method, max_iter: of the model solve.
        feedback: whose gains fly the plan ([`plan_policy`][jaxrl_approx.learning.plan_policy]): ``None`` (default)
            the plan's own, as the learning loop's ``pi_0``; ``ddp.ILQR()`` Gauss–Newton's, as with
            ``BiasCorrectedDDP(plan=Plan(pi0_feedback=ddp.ILQR()))``.
        run_dir, resume: where the trial is recorded, and whether to reuse it.
        *legacy, lower, upper: the deprecated form ``approximate_model(approx_dynamics,
            real_system, running_cost, terminal_cost, x0, us0, lower=, upper=)``.

    Examples:
        >>> # pi0 = approximate_model(scenario.problem(), scenario.real_system())
    """
    new = "approximate_model(ControlProblem(dynamics, running_cost, terminal_cost, x0, us0, lower, upper), real_system)"
    if not isinstance(problem, ControlProblem):
        problem = _legacy_problem("approximate_model", problem, legacy, lower, upper, new)
    else:
        _problem_only("approximate_model", lower, upper)
    sol = plan_in_model(problem, solver=ddp.options(method=method, max_iter=max_iter))
    return fly_once("approx_model", plan_policy(problem, sol, feedback), problem, real_system, run_dir=run_dir,
                    resume=resume, solution=sol)


def warm_start(start, problem: ControlProblem):
    """A warm start for DDP in ``problem``: a policy, solution or controls as they are; a feedback
    controller ``u = c(x, t)`` (the autopilot) flown in the problem's dynamics, its controls."""
    if isinstance(start, Policy) or hasattr(start, "us") or not callable(start):
        return start
    return simulate(problem.dynamics, problem.x0, start, problem.horizon, problem.lower, problem.upper).us


#: The oracle's methods: ``"auto"`` is iLQR, then full DDP where no iLQR solve converged.
ORACLE_METHODS = ("auto", "ilqr", "ddp")


def _best_solve(problem: ControlProblem, starts, method: str, max_iter: int):
    """The cheapest finite solve of ``problem`` from ``starts`` (``None`` if none is finite); with ``"auto"``,
    iLQR's, or the cheaper of iLQR's and full DDP's where iLQR's best did not converge."""
    best, inits = None, [warm_start(start, problem) for start in starts]  # a controller flown once, not per method
    for m in ("ilqr", "ddp") if method == "auto" else (method,):
        for init in inits:
            sol = ddp.solve(problem.dynamics, problem.running_cost, problem.terminal_cost, problem.x0, init,
                            method=m, lower=problem.lower, upper=problem.upper, max_iter=max_iter, throw=False)
            if np.isfinite(float(sol.cost)) and (best is None or float(sol.cost) < float(best.cost)):
                best = sol
        if best is not None and bool(best.success):
            break
    return best


def oracle(problem, real_system: AbstractRealSystem, *legacy, warm_starts: Sequence | None = None, method="auto",
           max_iter=300, run_dir=None, resume=False, extra_inits=(), lower=None, upper=None) -> PilotResult:
    """iLQR in the problem's dynamics (the true simulator) from each warm start, then full DDP where no iLQR
    solve converged (by default); the best solve is flown once.

    A warm start from a flight that crashed can leave DDP in a poor local
    minimum, so several can be given (for example the learned policy and the
    autopilot); the solve with the lowest true-simulator cost is the one flown
    (one real trial). Its status is ``result.solution.result``.

    Args:
        problem: the [`ControlProblem`][jaxrl_approx.core.ControlProblem] in the true dynamics
            (``scenario.problem(scenario.true)``).
        real_system: where the trial runs.
        warm_starts: policies, solutions, controls ``(H, m)`` or feedback
            controllers (see [`warm_start`][jaxrl_approx.pilots.warm_start]); default ``(problem.us0,)``.
        method, max_iter: of each solve. ``"auto"`` (default): iLQR from every warm start and, where the
            cheapest of those did not converge, full DDP from every warm start too, the cheapest of all flown.
            From a good warm start iLQR reaches full DDP's optimum (the default scenario's oracle cost agrees to
            1.4e-11 relative, the 24 unseen crafts' to 3.3e-9) and compiles in a fraction of its time through a
            high-fidelity simulator, whose second derivatives DDP's backward pass needs; from a poor one (the
            default scenario's ``us0``, which tumbles the true craft) iLQR can stall where DDP converges
            (1.6e11 after 300 iterations against 261.76 in 7). ``"ilqr"`` or ``"ddp"``: that method only. The
            gains flown are the solve's: on a deterministic system they do not act (the flight is the plan), on
            a noisy one they do, and iLQR's differ from DDP's.
        run_dir, resume: where the trial is recorded, and whether to reuse it.
        *legacy, extra_inits, lower, upper: the deprecated form ``oracle(true_dynamics,
            real_system, running_cost, terminal_cost, x0, init, extra_inits=(...),
            lower=, upper=)``.

    Raises:
        RuntimeError: when every solve returns a non-finite cost.
    """
    new = ("oracle(ControlProblem(true_dynamics, running_cost, terminal_cost, x0, init, lower, upper), real_system, "
           "warm_starts=[init, *extra_inits])")
    if not isinstance(problem, ControlProblem):
        problem = _legacy_problem("oracle", problem, legacy, lower, upper, new)
        warm_starts = (problem.us0, *extra_inits)
    else:
        _problem_only("oracle", lower, upper)
        if extra_inits:
            raise TypeError("oracle(problem, real_system, ...) takes its warm starts as warm_starts=[...]; "
                            "extra_inits belongs to the deprecated positional form.")
    if method not in ORACLE_METHODS:
        raise ValueError(f"method must be one of {ORACLE_METHODS} (\"auto\": iLQR, then full DDP where iLQR did "
                         f"not converge), got {method!r}.")
    best = _best_solve(problem, warm_starts if warm_starts is not None else (problem.us0,), method, max_iter)
    if best is None:
        raise RuntimeError("every oracle solve on the true simulator returned a non-finite cost.")
    return fly_once("oracle", best.policy, problem, real_system, run_dir=run_dir, resume=resume, solution=best)


def knot_basis(horizon: int, n_knots: int) -> np.ndarray:
    """``W (H, n_knots)``: piecewise-linear interpolation from knots spread over the horizon.

    Examples:
        >>> knot_basis(3, 2).tolist()
        [[1.0, 0.0], [0.5, 0.5], [0.0, 1.0]]
    """
    if not isinstance(n_knots, (int, np.integer)) or not 2 <= n_knots <= horizon:
        raise ValueError(f"n_knots must be an integer in [2, H = {horizon}], got {n_knots!r}.")
    t = np.linspace(0.0, n_knots - 1.0, horizon)
    return np.maximum(0.0, 1.0 - np.abs(t[:, None] - np.arange(n_knots)[None, :]))


def model_free(problem, real_system: AbstractRealSystem, init: Policy | None = None, *legacy, budget=30, n_knots=20,
               perturbation=(0.3, 0.03), learning_rate=0.05, optimizer=None, seed=0, run_dir=None, resume=False,
               progress=False, keep="accepted") -> PilotResult:
    """SPSA policy search on the real system (see the module docstring).

    Args:
        problem: the [`ControlProblem`][jaxrl_approx.core.ControlProblem] (its objective is the
            real cost; its dynamics plan ``init`` when none is given).
        real_system: where trials run.
        init: the starting policy (its ``xs`` and ``K`` are kept); default
            ``pi_0``, the plan in the problem's dynamics.
        budget: real trials, the first evaluation of ``init`` included.
        n_knots: knots of the feed-forward offset.
        perturbation: SPSA perturbation per control, in control units ``(m,)``.
        learning_rate: step size of the default optimiser (``optax.adam``), in
            units of ``perturbation``.
        optimizer: any optax ``GradientTransformation`` instead of the default.
        seed: random seed for the perturbation signs.
        run_dir, resume, progress: trial recording and the progress meter.
        keep: what ``run_dir`` keeps of each trial ([`TrialRecorder`][jaxrl_approx.systems.TrialRecorder]):
            ``"accepted"`` (default), the arrays of the improving trials only and a record of every other (its cost,
            event and the digest of its policy; a resume replays it); ``"all"``, every trial's arrays.
        *legacy: the deprecated form ``model_free(real_system, running_cost,
            terminal_cost, init, ...)``, whose first argument is the real system.
    """
    if isinstance(problem, AbstractRealSystem):  # the older form: (real_system, running_cost, terminal_cost, init)
        deprecated("model_free(real_system, running_cost, terminal_cost, init, ...)",
                   "model_free(ControlProblem(dynamics, running_cost, terminal_cost, x0, init.us), real_system, init)",
                   stacklevel=3)
        real_system, (cost, init) = problem, _legacy_cost(real_system, init, *legacy)
    else:
        if legacy:
            raise TypeError(f"model_free(problem, real_system, init) takes at most three positional arguments (got "
                            f"{3 + len(legacy)}); give the others by name (budget=, n_knots=, ...).")
        cost = trial_cost(problem)
        if init is None:
            init = plan_in_model(problem).policy
    rec = TrialRecorder(real_system, cost, budget, run_dir=run_dir, resume=resume, name="model_free",
                        progress=progress, keep=keep)
    try:
        best = _spsa(rec, init, n_knots, perturbation, optimizer or optax.adam(learning_rate), seed)
        rec.settle()
    finally:
        rec.close()
    return from_trial("model_free", best, rec.trials, searches=True)


def _no_dynamics(x, u, t):
    return x


def _legacy_cost(running_cost, terminal_cost, init: Policy | None = None):
    if init is None:
        raise TypeError("model_free(real_system, running_cost, terminal_cost, init) needs init.")
    problem = ControlProblem(_no_dynamics, running_cost, terminal_cost, jnp.asarray(init.xs)[0], init.us)
    return trial_cost(problem), init


def _spsa(rec: TrialRecorder, init: Policy, n_knots, perturbation, opt, seed):
    H, m = init.us.shape
    W = jnp.asarray(knot_basis(H, n_knots), init.us.dtype)
    scale = jnp.broadcast_to(jnp.asarray(perturbation, init.us.dtype), (m,))
    if not bool(jnp.all(scale > 0)):
        raise ValueError(f"perturbation must be positive, got {perturbation}.")

    def policy(theta):
        return Policy(us=init.us + W @ (theta * scale[None, :]), xs=init.xs, K=init.K)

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
        plus, minus = rec.run([policy(theta + delta), policy(theta - delta)], iteration=iteration, label="spsa")
        for tr in (plus, minus):
            if tr.cost < best.cost:
                best = tr
                rec.mark_accepted(tr)
        diff = plus.cost - minus.cost
        if not np.isfinite(diff):
            continue
        updates, state = opt.update((diff / 2.0) * delta, state, theta)
        theta = optax.apply_updates(theta, updates)
    return best
