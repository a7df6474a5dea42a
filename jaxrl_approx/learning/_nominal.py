"""The trajectory the learning loop linearises around, and its bias-corrected model."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jax import Array

from ..core import Policy, Trajectory, rollout_policy
from ..core._lockstep import batchable
from ..systems import Trial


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


@batchable
@eqx.filter_jit
def _nominal(model, x0, trial_xs, done_at, policy, lower, upper):
    return rollout_policy(ReplayThenModel(model, trial_xs, done_at), x0, policy, lower, upper)


def nominal_trajectory(model, trial: Trial, x0, lower=None, upper=None) -> Trajectory:
    """The trajectory the loop linearises around: the trial, filled in by ``model`` after a crash.

    After the crash the trial's policy flies on in the model; a trial flown by a controller that is not a
    ``Policy`` (a [`RecedingHorizon`][jaxrl_approx.learning.RecedingHorizon], which re-plans in Python) continues
    with the controls it gave at the frozen state, open loop."""
    xs, us = jnp.asarray(trial.xs), jnp.asarray(trial.us)
    if trial.done_at is None:
        return Trajectory(xs=xs, us=us)
    policy = trial.policy if isinstance(trial.policy, Policy) else Policy.open_loop(us, xs)
    return _nominal(model, xs[0], xs, jnp.asarray(trial.done_at), policy, lower, upper)
