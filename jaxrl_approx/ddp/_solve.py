r"""DDP / iLQR: the solve loop (backward pass, line search, regularisation).

One iteration around the current ``(x_bar, u_bar)`` (the backward pass is stated in
``jaxrl_approx.ddp._backward``):

1. derivatives along the trajectory (one ``vmap`` over time) and the
   backward pass with regularisation ``μ`` (``_backward``); a failed pass
   (``Q̃_uu`` not positive definite) raises ``μ`` and repeats;
2. stop if converged: the last accepted step changed ``J`` by less than
   ``rtol·|J|``, or the gradient measure ``mean_t max_i |k| / (|u| + 1)``
   is below ``gtol`` or the expected reduction ``ΔJ(1)`` is below
   ``rtol·|J|`` — one of them with ``μ ≤ 10 μ_min``, or both at any ``μ``;
3. forward pass, in rounds of ``alpha_batch`` step sizes ``α`` evaluated
   at once, largest first: the policy ``u = u_bar + α k + K (x - x_bar)``,
   clipped to the box, rolled through the model by the one simulation loop
   ([`jaxrl_approx.core.simulate`][jaxrl_approx.core.simulate]; ``jax.vmap`` of
   [`jaxrl_approx.rollout_policy`][jaxrl_approx.core.rollout_policy], or on CPU one kernel that carries
   the round's lanes side by side, ``core._rollout.rollout_policies`` under
   ``_kernel``);
4. accept, in the first round that has one, the lowest-cost ``α`` whose
   ratio of actual to expected reduction ``(J - J(α)) / ΔJ(α)``, with
   ``ΔJ(α) = -(α Σ kᵀQ_u + ½ α² Σ kᵀQ_uu k)``, exceeds ``min_ratio``
   (``alpha_batch = len(alphas)``: the best of all of them).

``μ`` follows the solver's [`Regularisation`][jaxrl_approx.ddp.Regularisation] (Tassa,
Erez & Todorov 2012): it increases after a failed pass or a rejected step and
decreases after an accepted one; ``μ > μ_max`` ends the solve.

The options are a solver object, [`DDP`][jaxrl_approx.ddp.DDP] or
[`ILQR`][jaxrl_approx.ddp.ILQR] (``_options``); inside the loop its
numbers (tolerances, ``min_ratio``, the schedule) are arrays of the problem's
dtype, so changing them does not recompile.

The whole solve is one ``lax.while_loop`` under ``eqx.filter_jit``: callables
are pytree arguments, so the array fields of an equinox Module (parameters,
biases) are traced and changing them does not recompile; ``jax.vmap(solve)``
solves a batch (use ``throw=False``), and [`solve_batch`][jaxrl_approx.ddp.solve_batch]
refills the lanes of a batch as they finish. The loop is split into
``init / step / final`` (``init_state``, ``step``, ``final``)
around a ``Problem``, so that both share one iteration.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from ..core._checks import check_control_count, compute_dtype
from ..core._lockstep import batchable
from ..core._objective import trajectory_cost
from ..core._resources import check_ddp_memory
from ..core._rollout import Policy, Trajectory, rollout_policies, rollout_policy
from . import _kernel
from ._acceptance import judge_steps, update_mu
from ._backward import backward_pass
from ._derivatives import linearise
from ._feasibility import run_phase
from ._jit import filter_jit
from ._options import AbstractDDPSolver, as_solver
from ._problem import Problem, as_initial_guess, prepare
from ._solution import _FIELDS, RESULTS, History, Solution

#: Failed backward passes in a row after which the regularisation counts as exhausted, whatever ``μ``
#: (with ``factor`` barely above 1, ``μ`` would take forever to pass ``μ_max``).
MAX_FAILED_PASSES = 1024


def total_cost(running_cost: Callable, terminal_cost: Callable, trajectory: Trajectory) -> Array:
    """``J = Σ_t l(x[t], u[t], t) + l_f(x[H])`` of a trajectory
    ([`jaxrl_approx.trajectory_cost`][jaxrl_approx.core.trajectory_cost])."""
    return trajectory_cost(running_cost, terminal_cost, trajectory.xs, trajectory.us)


class State(NamedTuple):
    """The solve loop's state for one problem (one lane of a batch)."""

    x0: Array  # (n,) start state
    xs: Array  # (H+1, n) current trajectory (the initial guess's until the first rollout)
    us: Array  # (H, m)
    cost: Array  # J of (xs, us)
    k: Array  # (H, m) last successful backward pass (box-QP warm start)
    K: Array  # (H, m, n)
    kQu: Array  # the pending direction's Σ kᵀQ_u and Σ kᵀQ_uu k
    kQuuk: Array
    grad_norm: Array
    mu: Array
    delta: Array
    it: Array  # iterations taken (line searches along a backward-pass direction)
    fails: Array  # failed backward passes in a row (bounded by MAX_FAILED_PASSES)
    small_change: Array
    pending: Array  # a direction waits for its line search
    first: Array  # the pending "direction" is the initial guess's own rollout
    done: Array
    result: RESULTS
    cost0: Array
    history: Array  # (max_iter, 6), columns in History's field order


class _Search(NamedTuple):
    found: Array
    j: Array
    xs: Array
    us: Array
    cost: Array
    alpha: Array
    expected: Array
    actual: Array
    shown_cost: Array  # best finite trial (reported when none is acceptable)
    shown_expected: Array
    shown_actual: Array


def _round_size(solver: AbstractDDPSolver) -> int:
    """Step sizes per round of the line search (``alpha_batch``; ``None``: all of them)."""
    n = len(solver.alphas)
    return n if solver.alpha_batch is None else min(int(solver.alpha_batch), n)


def _alpha_table(alphas: tuple[float, ...], batch: int, dtype) -> tuple[Array, Array]:
    """Step sizes as ``(rounds, batch)``, padded (and masked) to full rounds."""
    rounds = -(-len(alphas) // batch)
    padded = alphas + (alphas[-1],) * (rounds * batch - len(alphas))
    valid = np.arange(rounds * batch) < len(alphas)
    return jnp.asarray(padded, dtype).reshape(rounds, batch), jnp.asarray(valid).reshape(rounds, batch)


def init_state(problem: Problem, x0: Array, init: Policy, k0: Array) -> State:
    """The loop state before the first iteration (no rollout yet: the first
    ``step`` rolls out ``init``); ``μ`` starts at the schedule's ``mu0``."""
    dtype = x0.dtype
    zero = jnp.zeros((), dtype)
    return State(
        x0=x0,
        xs=init.xs,
        us=init.us,
        cost=jnp.array(jnp.inf, dtype),
        k=k0,
        K=init.K,
        kQu=zero,
        kQuuk=zero,
        grad_norm=jnp.array(jnp.nan, dtype),
        mu=problem.solver.regularisation.mu0,
        delta=jnp.ones((), dtype),
        it=jnp.array(0),
        fails=jnp.array(0),
        small_change=jnp.array(False),
        pending=jnp.array(True),
        first=jnp.array(True),
        done=jnp.array(False),
        result=RESULTS.successful,
        cost0=jnp.array(jnp.nan, dtype),
        history=jnp.full((problem.solver.max_iter, len(_FIELDS)), jnp.nan, dtype),
    )


def _line_search(problem: Problem, c: State) -> _Search:
    """Rounds of ``alpha_batch`` step sizes (vmapped) until one is acceptable."""
    p = problem.solver
    dtype = c.cost.dtype
    batch = _round_size(p)
    table, valid = _alpha_table(p.alphas, batch, dtype)
    direction = jnp.where(c.first, 0, c.k)

    def trial(alpha):
        return Policy(us=c.us + alpha * direction, xs=c.xs, K=c.K)

    def vmapped(alpha_row):
        def one(alpha):
            traj = rollout_policy(problem.dynamics, c.x0, trial(alpha), problem.lower, problem.upper)
            return traj.xs, traj.us

        if batch == 1:
            return jax.tree_util.tree_map(lambda a: a[None], one(alpha_row[0]))
        return jax.vmap(one)(alpha_row)

    def side_by_side(alpha_row):
        # The round's lanes carried side by side in one loop: a vmapped body cannot be one XLA:CPU kernel
        # (``_kernel``); this one can.
        traj = rollout_policies(problem.dynamics, c.x0, [trial(a) for a in alpha_row], problem.lower, problem.upper)
        return traj.xs, traj.us

    rollouts = _kernel.single_kernel(side_by_side, otherwise=vmapped)

    def cost_of(xs, us):
        return total_cost(problem.running_cost, problem.terminal_cost, Trajectory(xs=xs, us=us))

    def cond(s: _Search):
        return c.pending & ~s.found & (s.j < table.shape[0])

    def body(s: _Search) -> _Search:
        alpha_row, valid_row = table[s.j], valid[s.j]
        xs_a, us_a = rollouts(alpha_row)
        cost_a = jax.vmap(cost_of)(xs_a, us_a)
        expected = -(alpha_row * c.kQu + 0.5 * alpha_row**2 * c.kQuuk)
        trials = judge_steps(c.cost, cost_a, xs_a, expected, p.min_ratio, valid=valid_row)
        actual, finite = trials.actual, trials.finite
        acceptable = trials.acceptable | (finite & c.first)
        best = jnp.argmin(jnp.where(acceptable, cost_a, jnp.inf))
        best_any = jnp.argmin(jnp.where(finite, cost_a, jnp.inf))
        found = jnp.any(acceptable)
        take = found | c.first  # the first rollout is kept even when it is not finite
        shown = jnp.where(found, best, best_any)
        better = found | (finite[best_any] & (cost_a[best_any] < s.shown_cost))
        return _Search(
            found=found,
            j=s.j + 1,
            xs=jnp.where(take, xs_a[best], s.xs),
            us=jnp.where(take, us_a[best], s.us),
            cost=jnp.where(take, cost_a[best], s.cost),
            alpha=jnp.where(found, alpha_row[best], 0),
            expected=expected[best],
            actual=actual[best],
            shown_cost=jnp.where(better, cost_a[shown], s.shown_cost),
            shown_expected=jnp.where(better, expected[shown], s.shown_expected),
            shown_actual=jnp.where(better, actual[shown], s.shown_actual),
        )

    nan = jnp.array(jnp.nan, dtype)
    start = _Search(jnp.array(False), jnp.array(0), c.xs, c.us, c.cost, jnp.zeros((), dtype), nan, nan,
                    jnp.array(jnp.inf, dtype), nan, nan)  # fmt: skip
    return jax.lax.while_loop(cond, body, start)


def step(problem: Problem, c: State) -> State:
    """One iteration: the line search of the pending direction, then the
    backward pass at the accepted trajectory.

    The loop is rotated (line search first) so that the rollout-and-cost graph
    appears once in the program: the very first "line search" is the initial
    guess's own rollout. Compile time grows with the size of the program.
    """
    p = problem.solver
    reg = p.regularisation
    dtype = c.cost.dtype
    # 1. Line search along the pending direction (none after a failed pass).
    s = _line_search(problem, c)
    searched = c.pending & ~c.first
    accepted = searched & s.found
    rejected = searched & ~s.found
    start_bad = c.first & ~s.found
    mu, delta, search_failed = update_mu(reg, c.mu, c.delta, accepted, rejected)
    moved = accepted | c.first
    cost = jnp.where(moved, s.cost, c.cost)
    xs = jnp.where(moved, s.xs, c.xs)
    us = jnp.where(moved, s.us, c.us)
    small_change = jnp.where(accepted, s.actual <= p.rtol * jnp.abs(c.cost), c.small_change)
    record = jnp.stack([
        cost, c.grad_norm, s.alpha, c.mu,
        jnp.where(s.found, s.expected, s.shown_expected), jnp.where(s.found, s.actual, s.shown_actual),
    ]).astype(dtype)  # fmt: skip
    row = jnp.where(searched, record, c.history[jnp.minimum(c.it, problem.max_iter - 1)])
    history = c.history.at[c.it].set(row, mode="drop")
    it = c.it + searched.astype(c.it.dtype)
    live = ~(search_failed | start_bad)

    # 2. Backward pass at the (new) trajectory.
    lower, upper = problem.lower, problem.upper
    derivs = linearise(problem.dynamics, problem.running_cost, problem.terminal_cost, xs, us)
    finite = derivs.all_finite()
    du_lower = None if lower is None else lower - us
    du_upper = None if upper is None else upper - us
    d = backward_pass(problem.dynamics, derivs, xs, us, mu, du_lower, du_upper, c.k, p.second_order)
    ok = live & d.success
    exp1 = d.expected_reduction(1.0)
    small_grad = d.grad_norm < p.gtol
    small_gain = (exp1 >= 0) & (exp1 <= p.rtol * jnp.abs(cost))
    # A small step means convergence only when μ is not what made it small,
    # or when it also promises nothing (e.g. every control clamped: k = 0).
    small_mu = mu <= 10 * reg.mu_min
    converged = ok & (small_change | ((small_grad | small_gain) & small_mu) | (small_grad & small_gain))
    cap = it >= problem.max_iter
    failed_pass = live & finite & ~d.success
    mu_up2, delta_up2 = reg.increase(mu, delta)
    fails = jnp.where(failed_pass, c.fails + 1, jnp.where(ok, 0, c.fails))
    exhausted = failed_pass & (reg.exhausted(mu_up2) | (fails >= MAX_FAILED_PASSES))
    nonfinite = start_bad | (live & ~finite)

    result = RESULTS.where(converged, RESULTS.successful, c.result)
    result = RESULTS.where(ok & cap & ~converged, RESULTS.max_iterations, result)
    result = RESULTS.where(exhausted, RESULTS.regularisation_exhausted, result)
    result = RESULTS.where(search_failed, RESULTS.line_search_failed, result)
    result = RESULTS.where(nonfinite, RESULTS.nonfinite, result)
    return State(
        x0=c.x0,
        xs=xs,
        us=us,
        cost=cost,
        k=jnp.where(ok, d.k, c.k),
        K=jnp.where(ok, d.K, c.K),
        kQu=jnp.where(ok, d.kQu, c.kQu),
        kQuuk=jnp.where(ok, d.kQuuk, c.kQuuk),
        grad_norm=jnp.where(ok, d.grad_norm, c.grad_norm),
        mu=jnp.where(failed_pass, mu_up2, mu),
        delta=jnp.where(failed_pass, delta_up2, delta),
        it=it,
        fails=fails,
        small_change=small_change,
        pending=ok & ~converged & ~cap,
        first=jnp.zeros_like(c.first),
        done=nonfinite | search_failed | exhausted | converged | (ok & cap),
        result=result,
        cost0=jnp.where(c.first, s.cost, c.cost0),
        history=history,
    )


def final(c: State) -> Solution:
    """The [`Solution`][jaxrl_approx.ddp.Solution] held by a (finished) loop state."""
    history = History(*(c.history[..., i] for i in range(len(_FIELDS))), initial_cost=c.cost0, length=c.it)
    return Solution(
        xs=c.xs,
        us=c.us,
        k=c.k,
        K=c.K,
        cost=c.cost,
        iterations=c.it,
        result=c.result,
        mu=c.mu,
        grad_norm=c.grad_norm,
        history=history,
    )


@eqx.filter_jit
def _cut(history: History, rows: int) -> History:
    return eqx.tree_at(lambda h: [getattr(h, f) for f in _FIELDS], history,
                       [getattr(history, f)[..., :rows] for f in _FIELDS])


def cut_history(sol: Solution, max_iter: int) -> Solution:
    """``sol`` with its history cut from the compiled program's ``history_rows`` to ``max_iter`` rows (one small
    program per pair of sizes; also under a caller's ``jit`` or ``vmap``)."""
    return eqx.tree_at(lambda s: s.history, sol, _cut(sol.history, int(max_iter)))


@batchable
@filter_jit
def _solve(problem: Problem, x0, init, k0) -> Solution:
    c = init_state(problem, x0, init, k0)
    c = jax.lax.while_loop(lambda c: ~c.done, lambda c: step(problem, c), c)
    return final(c)


def _stuck_at_start(sol: Solution) -> bool:
    """Whether a (concrete) solve failed without taking a single step."""
    if any(isinstance(a, jax.core.Tracer) for a in (sol.iterations, sol.cost)):
        return False
    return int(sol.iterations) == 0 and bool(sol.result != RESULTS.successful)


def _restart(problem: Problem, x0: Array, init: Policy, failed: Solution) -> Solution:
    """The solve from the feasibility phase's trajectory (``failed`` when the phase cannot make one)."""
    start = run_phase(problem, x0, init.us)
    if not bool(start.feasible):
        return failed
    sol = _solve(problem, x0, start.policy, jnp.zeros_like(init.us))
    return sol if bool(jnp.isfinite(sol.cost)) else failed


def solve(
    dynamics: Callable,
    running_cost: Callable,
    terminal_cost: Callable,
    x0: ArrayLike,
    us0: ArrayLike | Solution | Policy | Trajectory,
    solver: AbstractDDPSolver | None = None,
    *,
    lower: ArrayLike | None = None,
    upper: ArrayLike | None = None,
    throw: bool = True,
    feasibility_phase: bool = True,
    **options,
) -> Solution:
    """Minimise ``J = Σ_t l(x[t], u[t], t) + l_f(x[H])`` by DDP or iLQR.

    Args:
        dynamics: ``f(x, u, t) -> x_next``; ``t`` is the integer step index.
            A plain function or an equinox Module (its array fields are traced:
            changing their values does not recompile).
        running_cost: ``l(x, u, t) -> scalar``.
        terminal_cost: ``l_f(x) -> scalar``.
        x0: ``(n,)`` initial state.
        us0: the initial guess: controls ``(H, m)`` (clipped to the box), or a
            warm start: a previous [`Solution`][jaxrl_approx.ddp.Solution] or a
            [`Policy`][jaxrl_approx.core.Policy], whose closed-loop rollout from ``x0``
            gives the initial trajectory (a ``Solution`` also warm-starts the
            box QP with its ``k``), or a [`Trajectory`][jaxrl_approx.core.Trajectory]
            (its controls).
        solver: the method and its options, [`DDP`][jaxrl_approx.ddp.DDP]
            (full second order) or [`ILQR`][jaxrl_approx.ddp.ILQR]
            (Gauss–Newton); default ``DDP()``. Its numbers are traced:
            changing ``rtol``, ``gtol``, ``min_ratio``, the regularisation or
            ``max_iter`` does not recompile (up to 256 iterations share one
            program; beyond, one per power of two); ``alphas`` and
            ``alpha_batch`` are static.
        lower, upper: control box, ``(m,)`` or ``(H, m)``; ``None`` / ``±inf``
            for unbounded.
        throw: raise on any status other than ``RESULTS.successful`` (works
            under ``jit``); with ``False`` read ``Solution.result`` instead
            (per lane under ``vmap``).
        feasibility_phase: when the start cannot be improved at all (the
            solve stops at iteration 0: its rollout spins out, no backward
            pass succeeds), make it feasible by multiple shooting
            ([`feasible_start`][jaxrl_approx.ddp.feasible_start]) and solve again from
            there; the history is then that of the second solve. Outside
            ``jit`` / ``vmap`` only (there the first result is returned). A
            start that can be improved is never touched.
        **options: instead of ``solver``, the flat keywords of
            [`options`][jaxrl_approx.ddp.options]: ``method`` (``"ddp"`` or
            ``"ilqr"``), ``max_iter`` (100), ``rtol`` (1e-10), ``gtol``
            (1e-7), ``mu0`` (0), ``mu_min`` (1e-6), ``mu_max`` (1e10),
            ``mu_factor`` (2), ``min_ratio`` (0), ``alphas`` (1, ½, …,
            2⁻⁹) and ``alpha_batch`` (3: ``α = 1, ½, ¼`` first; on CPU a
            rollout costs about half a backward pass, and near a solution
            ``α = 1`` is accepted, so later rounds rarely run).

    Returns:
        A [`Solution`][jaxrl_approx.ddp.Solution].

    Raises:
        ValueError: for malformed arguments (the message names the fix), or
            both ``solver`` and ``**options``.
        TypeError: for an unknown keyword.
        EquinoxRuntimeError: with ``throw=True``, when the solve fails.

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxrl_approx import ddp
        >>> f = lambda x, u, t: x + 0.1 * u
        >>> l = lambda x, u, t: 0.5 * (x @ x + u @ u)
        >>> sol = ddp.solve(f, l, lambda x: 0.5 * x @ x, jnp.ones(1), jnp.zeros((10, 1)))
        >>> int(sol.iterations), bool(sol.result == ddp.RESULTS.successful)
        (1, True)
        >>> same = ddp.solve(f, l, lambda x: 0.5 * x @ x, jnp.ones(1), jnp.zeros((10, 1)), ddp.ILQR(max_iter=20))
        >>> round(float(same.cost), 4) == round(float(sol.cost), 4)
        True
    """
    x0, init, k0 = as_initial_guess(x0, us0)
    solver = as_solver(solver, options)
    horizon, m = init.us.shape
    check_control_count(m, lower, upper, "us0")
    dtype = compute_dtype(dynamics, running_cost, terminal_cost, x0.shape[0], m, x0.dtype)
    if dtype != x0.dtype:  # a float32 start and a float64 model: solve in float64
        x0, init = x0.astype(dtype), jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), init)
        k0 = None if k0 is None else k0.astype(dtype)
    check_ddp_memory(horizon, x0.shape[0], m, _round_size(solver))
    problem = prepare(dynamics, running_cost, terminal_cost, solver, horizon, m, x0.dtype, lower, upper)
    k0 = np.zeros((horizon, m), x0.dtype) if k0 is None else k0
    sol = _solve(problem, x0, init, k0)
    if feasibility_phase and _stuck_at_start(sol):
        sol = _restart(problem, x0, init, sol)
    sol = cut_history(sol, solver.max_iter)
    if throw:
        sol = sol.result.error_if(sol, sol.result != RESULTS.successful)
    return sol
