"""The event terms on the model's side: a model rollout ends where the problem's event test holds, and is
charged the event's penalty, as a real trial and its real cost are.

A real system ends a trial at its first state that crashes (or succeeds, or comes to rest) and holds that
state; the [`TrialRecorder`][jaxrl_approx.systems.TrialRecorder] adds ``event_costs[event]`` to the trial's cost.
Without the model's own tests the corrected model flies on through the deck, and its cost of a step size that
would crash is the cost of a flight that never happens.
[`ModelEvents`][jaxrl_approx.learning.ModelEvents] gives the learning loop's model-side costs (the
[`ModelScreen`][jaxrl_approx.learning.ModelScreen] of the step sizes, the re-plan's screen) the same stop and the same
term.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..core import ControlProblem, Trajectory
from ..systems import AbstractRealSystem, StopOnCrash


class ModelEvents(eqx.Module):
    """The problem's event tests with the penalties of ``event_costs`` (0 for an event not priced).

    Attributes:
        tests: ``((event, test), ...)``, the problem's ``events``.
        penalties: ``(k,)``, ``event_costs[event]`` of each test (a traced array: other penalties reuse
            the compiled code).
    """

    tests: tuple
    penalties: jax.Array

    @classmethod
    def of(cls, problem: ControlProblem, event_costs: dict) -> ModelEvents | None:
        """The events of ``problem`` priced by ``event_costs``; ``None`` when the problem has no tests."""
        if not problem.events:
            return None
        return cls(problem.events, jnp.asarray([float(event_costs.get(e, 0.0)) for e, _ in problem.events],
                                               problem.x0.dtype))

    def ended(self, x) -> jax.Array:
        """Whether some test holds at state ``x``."""
        return jnp.any(jnp.stack([test(x) for _, test in self.tests]))

    def dynamics(self, f):
        """``f`` until a test holds; from then on the state stays put (as [`JaxSystem`][jaxrl_approx.systems.JaxSystem]
        holds a crashed state)."""
        return StopOnCrash(f, self.ended)

    def term(self, xs) -> jax.Array:
        """The penalty of the event a rollout ``xs (H+1, n)`` ended with: that of the first test (in the
        problem's order) holding at the first state where any holds; 0 when none does."""
        hits = jnp.stack([jnp.vectorize(test, signature="(n)->()")(xs) for _, test in self.tests], axis=-1)
        first = jnp.argmax(jnp.any(hits, axis=-1))
        which = jnp.argmax(hits[first])
        return jnp.where(jnp.any(hits), self.penalties[which], 0.0)

    def cost(self, traj: Trajectory, smooth) -> jax.Array:
        """The rollout's cost ``smooth`` plus its event term."""
        return smooth + self.term(traj.xs)


def check_model_events(problem: ControlProblem, system: AbstractRealSystem) -> None:
    """A test for an event the real system never reports would end model rollouts where real trials go on."""
    missing = [event for event, _ in problem.events if event not in getattr(system, "events", ())]
    if missing:
        raise ValueError(
            f"problem.events tests {', '.join(missing)}, which {type(system).__name__} never reports (it reports: "
            f"{', '.join(system.events) or 'no events'}): the model would end rollouts where real trials go on. "
            "Give the real system the same test (JaxSystem(..., crashed=...)) or drop it from events.")
