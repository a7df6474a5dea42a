r"""One feedback policy's controls optimised on the sample average over several draws of the dynamics.

A feedback policy ``pi: u[t] = u_bar[t] + K[t] (x[t] - x_bar[t])`` flown on a noisy system has an expected cost
``E J(pi)``. Given ``N`` draws of the dynamics ``f_1..f_N`` (the true simulator on ``N`` keys, or the model plus
each of ``N`` recorded flights' biases), the draws under the policy are one system in the stacked state
``X = (x_1..x_N)``::

    x_k[t+1] = f_k(x_k[t], clip(u_bar[t] + K[t] (x_k[t] - x_bar[t])), t)
    J(u_bar) = (1/N) sum_k [ sum_t l(x_k[t], u_k[t], t) + l_f(x_k[H]) ]

and iLQR on it optimises the one control sequence ``u_bar`` with the gains in the loop (an open-loop average
would drift apart). The sample-average oracle ([`sample_average_oracle`][jaxrl_approx.pilots.sample_average_oracle])
does this on the true simulator; noise-aware learning ([`SampleAverage`][jaxrl_approx.learning.SampleAverage]) in
the model corrected by each of the incumbent's flights.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import ddp
from ..core import ControlProblem, Policy, check_int, clip_control, rollout, trajectory_cost
from ._bias import CorrectedDynamics, TimeVaryingBias


class StackedDraws(eqx.Module):
    """The ``N`` draws under ``u_bar + K (x_k - x_bar)`` in one stacked state ``(N n,)``."""

    realisations: Any  # the dynamics of each draw, stacked along a leading axis
    K: jax.Array
    xs: jax.Array
    lower: Any
    upper: Any
    count: int = eqx.field(static=True)

    def controls(self, X, u, t):
        xs = X.reshape(self.count, -1)
        return jax.vmap(lambda x: clip_control(u + self.K[t] @ (x - self.xs[t]), t, self.lower, self.upper))(xs)

    def __call__(self, X, u, t):
        xs, us = X.reshape(self.count, -1), self.controls(X, u, t)
        step = eqx.filter_vmap(lambda f, x, v: f(x, v, t))
        return step(self.realisations, xs, us).reshape(-1)


class MeanRunning(eqx.Module):
    draws: StackedDraws
    running_cost: Any

    def __call__(self, X, u, t):
        us = self.draws.controls(X, u, t)
        xs = X.reshape(self.draws.count, -1)
        return jnp.mean(jax.vmap(lambda x, v: self.running_cost(x, v, t))(xs, us))


class MeanTerminal(eqx.Module):
    count: int = eqx.field(static=True)
    terminal_cost: Any

    def __call__(self, X):
        return jnp.mean(jax.vmap(self.terminal_cost)(X.reshape(self.count, -1)))


def _box(problem: ControlProblem) -> tuple:
    return tuple(None if b is None else jnp.asarray(b) for b in (problem.lower, problem.upper))


def stacked(problem: ControlProblem, realisations, policy: Policy, starts=None) -> tuple:
    """``(draws, running, terminal, X0)``: the stacked system of ``realisations`` (stacked dynamics, ``N`` along
    the leading axis) under ``policy``'s gains, its mean costs and its start: ``starts (N, n)``, each draw's first
    state (``None``: ``problem.x0`` in every draw)."""
    count = int(jax.tree.leaves(eqx.filter(realisations, eqx.is_array))[0].shape[0])
    draws = StackedDraws(realisations, policy.K, policy.xs, *_box(problem), count)
    X0 = jnp.tile(problem.x0, count) if starts is None else jnp.asarray(starts, problem.x0.dtype).reshape(-1)
    return draws, MeanRunning(draws, problem.running_cost), MeanTerminal(count, problem.terminal_cost), X0


def sample_average_cost(problem: ControlProblem, realisations, policy: Policy, starts=None) -> float:
    """The mean cost of ``policy`` over the draws ``realisations`` (no events: a crash is not stopped)."""
    draws, running, terminal, X0 = stacked(problem, realisations, policy, starts)
    traj = rollout(draws, X0, policy.us)
    return float(trajectory_cost(running, terminal, traj.xs, traj.us))


def sample_average_controls(problem: ControlProblem, realisations, policy: Policy, iterations: int,
                            starts=None) -> tuple:
    """``policy``'s controls optimised by iLQR on the sample average over ``realisations``, its gains and
    reference kept: ``(policy, first, last, solution)``, ``first`` and ``last`` the sample-average costs before and
    after, ``solution`` the iLQR's (``last`` NaN when it returned non-finite controls; the policy is then
    ``policy``). ``starts``: each draw's first state (``stacked``)."""
    draws, running, terminal, X0 = stacked(problem, realisations, policy, starts)
    sol = ddp.solve(draws, running, terminal, X0, policy.us, method="ilqr", lower=problem.lower,
                    upper=problem.upper, max_iter=iterations, throw=False, feasibility_phase=False)
    first = float(sol.history.initial_cost)  # the solve's own first rollout, not a second one
    if not (np.all(np.isfinite(np.asarray(sol.us))) and np.isfinite(float(sol.cost))):
        return policy, first, float("nan"), sol
    return Policy(us=sol.us, xs=policy.xs, K=policy.K), first, float(sol.cost), sol


def replayed_draws(model, biases) -> CorrectedDynamics:
    """The model plus each flight's bias, stacked: ``biases (N, H, n)`` give ``N`` draws of ``model + b_k``."""
    return eqx.filter_vmap(lambda b: CorrectedDynamics(model, TimeVaryingBias(b)))(jnp.asarray(biases))


class SampleAverage(eqx.Module):
    """The noise-aware step's first candidate: a plan for the incumbent's flights' noise, not for their mean.

    The bias-corrected step corrects the model by the bias of the incumbent's *mean* flight, so the loop descends
    toward the policy that is best in the mean disturbance: certainty equivalence. Where the noise is strong that
    policy is a poor one (on the craft in strong wind DDP in the true mean wind costs 2.9 times the sample-average
    oracle: it flies close to the deck that gusts push it into). Each of the incumbent's flights ``(s_k, a_k)``
    gives its own bias ``b_k`` (its model error and its noise, [`Replay`][jaxrl_approx.learning.Replay]); the
    model plus each ``b_k`` is one draw of the real system, and the candidate is planned for all of them:

    1. the feedback: DDP (``replan_iterations``) in the model corrected by the mean flight's bias, from the mean
       flight's controls, gives the reference ``x_bar``, the gains ``K`` and first controls;
    2. the controls: iLQR (``iterations``) on the sample average over the ``N`` draws, the gains in the loop
       (module docstring), as the sample-average oracle does on the true simulator.

    The draws are the incumbent's flights and, to make ``draws``, the most recent other flights (a line search's
    candidates fly a step away from the incumbent; their biases carry noise of the same system): a plan for few
    draws threads between their particular gusts: on the craft in strong wind, planning for eight draws left one
    run of ten with a policy that crashed on 1 % of held-out gusts, at 5.7 times the oracle's cost; planning for
    sixteen, that run ends at 1.06 times (``benchmarks/README.md``, "sample average"). Their number is a power of
    two (each number compiles its own stacked solve).

    The candidate is flown as one evaluation (as many fresh flights as the incumbent has, label
    ``"sample_average"``) and replaces the incumbent when the acceptance rule says it is better; else the
    iteration goes on with the line search. It is tried once per incumbent and size of its evaluation: again
    after the incumbent changed or gained flights. It waits for an incumbent of ``min_flights`` flights, which the
    noise-aware evaluation reaches once a step gained little or a search failed: the first steps from ``pi_0``
    gain far more than the noise, and a plan for ``pi_0``'s crashed flights (their bias is zero after the crash)
    led two runs of four to a policy the later steps could not repair (10.9 and 2.7 times the oracle).
    Deterministic systems never use it (one flight per policy).

    Attributes:
        iterations: iLQR iterations on the sample average.
        replan_iterations: DDP iterations of the feedback plan in the mean-corrected model.
        min_flights: the fewest flights of the incumbent it plans for.
        draws: the most flights it plans for.
    """

    iterations: int = eqx.field(default=60, static=True)
    replan_iterations: int = eqx.field(default=100, static=True)
    min_flights: int = eqx.field(default=4, static=True)
    draws: int = eqx.field(default=16, static=True)

    def __check_init__(self):
        check_int(self.iterations, "iterations", what="iLQR iterations on the sample average")
        check_int(self.replan_iterations, "replan_iterations", what="DDP iterations of the feedback plan")
        check_int(self.min_flights, "min_flights", minimum=2, what="flights")
        check_int(self.draws, "draws", minimum=2, what="flights")

    def count(self, available: int) -> int:
        """How many flights of ``available`` the candidate plans for: the largest power of two up to ``draws``
        (each count compiles its own stacked solve, so there are few)."""
        return min(self.draws, 2 ** int(np.floor(np.log2(max(available, 1)))))

    def candidate(self, problem: ControlProblem, model, corrected, traj, biases, starts=None) -> tuple:
        """``(policy, predicted)``: the candidate for the flights whose biases in ``model`` are ``biases``
        (``(N, H, n)``) and first states ``starts`` (``(N, n)``; ``None``: the problem's ``x0``), ``corrected`` the
        model with the bias of their mean flight ``traj``; ``predicted`` its sample-average cost over those draws.
        ``(None, nan)`` when neither solve gives finite controls. A flight's first bias is about the state it
        started in, so each draw starts there (a system that draws its start)."""
        plan = ddp.solve(corrected, problem.running_cost, problem.terminal_cost, problem.x0, traj.us,
                         ddp.DDP(max_iter=self.replan_iterations), lower=problem.lower, upper=problem.upper,
                         throw=False)
        if not all(bool(np.all(np.isfinite(a))) for a in (plan.us, plan.xs, plan.K)):
            return None, float("nan")
        policy, first, last, _ = sample_average_controls(problem, replayed_draws(model, biases), plan.policy,
                                                   self.iterations, starts)
        if not np.isfinite(last) or not last < first:
            return (plan.policy, first) if np.isfinite(first) else (None, float("nan"))
        return policy, last
