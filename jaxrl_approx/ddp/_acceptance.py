r"""Step acceptance and the ``μ`` update, shared by the solve's line search and the feasibility phase.

A trial step ``α`` with cost ``J(α)`` has the actual reduction ``J - J(α)`` and the predicted one
``ΔJ(α)``. It is acceptable when its rollout is finite and

- a reduction is predicted (``ΔJ(α) > 0``): ``(J - J(α)) / ΔJ(α) > min_ratio``;
- none is predicted: the cost falls (``sign(J - J(α)) > min_ratio``), or, with ``rise=r``, the cost
  rises by at most ``r`` times the predicted rise (Crocoddyl's rule for a step that closes gaps).

``μ`` then follows the solver's [`Regularisation`][jaxrl_approx.ddp.Regularisation]: down after an accepted
step, up after a rejected one, and a rejection that takes it past ``μ_max`` ends the search.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from ._regularisation import Regularisation


class Trials(NamedTuple):
    """The verdict on a row of trial steps (one entry per step size)."""

    actual: Array  # J - J(α)
    finite: Array  # the rollout and its cost are finite (and the entry is a real step size)
    acceptable: Array


def judge_steps(cost, trial_costs, trial_xs, expected, min_ratio, *, valid=True, rise=None) -> Trials:
    """The verdict on trial steps (the module docstring's rule).

    Args:
        cost: ``J`` of the current trajectory.
        trial_costs: ``(A,)`` ``J(α)`` of each trial.
        trial_xs: ``(A, H+1, n)`` the trials' states (all finite, or the trial is not).
        expected: ``(A,)`` the predicted reduction ``ΔJ(α)``.
        min_ratio: the least accepted ratio of actual to predicted reduction.
        valid: ``(A,)`` mask of the entries that are step sizes (padding of a round is not).
        rise: ``None`` (a step must reduce the cost when no reduction is predicted) or the factor by which
            the cost may then rise over the predicted rise.
    """
    actual = cost - trial_costs
    finite = valid & jnp.isfinite(trial_costs) & jnp.all(jnp.isfinite(trial_xs), axis=(1, 2))
    safe = jnp.where(expected > 0, expected, 1)
    ratio = jnp.where(expected > 0, actual / safe, jnp.sign(actual))
    gains = ratio > min_ratio
    if rise is not None:
        gains = jnp.where(expected > 0, gains, actual >= rise * expected)
    return Trials(actual=actual, finite=finite, acceptable=finite & gains)


def update_mu(reg: Regularisation, mu: Array, delta: Array, accepted: Array, rejected: Array):
    """``(μ, Δ, exhausted)`` after a search: decreased after an accepted step, increased after a rejected
    one, kept when there was no search; ``exhausted`` when a rejection takes ``μ`` past ``μ_max``."""
    mu_up, delta_up = reg.increase(mu, delta)
    mu_down, delta_down = reg.decrease(mu, delta)
    new_mu = jnp.where(accepted, mu_down, jnp.where(rejected, mu_up, mu))
    new_delta = jnp.where(accepted, delta_down, jnp.where(rejected, delta_up, delta))
    return new_mu, new_delta, rejected & reg.exhausted(mu_up)
