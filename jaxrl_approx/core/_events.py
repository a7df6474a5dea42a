"""Why a trial ends early, and the model's own tests for it.

``EVENTS`` names the reasons a real trial can end before its horizon (a
real system reports one with each trial that ended early); a
[`ControlProblem`][jaxrl_approx.core.ControlProblem] may carry the model's tests for some of
them (``events={"crash": deck.collides}``), so that the learning loop's
model-side costs end a model rollout where the real system would end the
trial, and charge the same event term.
"""

from __future__ import annotations

from collections.abc import Mapping

import jax

#: Why a trial can end early: a crash, a task success (an environment's own criterion), the system
#: coming to rest, an environment's termination, its time limit, or an exception the system was told to catch.
EVENTS = ("crash", "success", "at_rest", "terminated", "truncated", "raised")


def check_event(event, name: str = "event"):
    if event is not None and event not in EVENTS:
        raise ValueError(f"{name} must be one of {', '.join(EVENTS)} (or None), got {event!r}.")
    return event


def check_event_tests(events, x0) -> tuple:
    """``{event: test(x) -> bool}`` checked (known event names, callables returning one boolean for a state
    like ``x0``, checked abstractly) and frozen as a tuple of ``(event, test)`` pairs in the given order."""
    if events is None:
        return ()
    if isinstance(events, tuple) and all(isinstance(e, tuple) and len(e) == 2 for e in events):
        events = dict(events)  # a problem's own checked pairs, copied
    if not isinstance(events, Mapping):
        raise TypeError(f"events must be a dict {{event: test(x) -> bool}}, for example {{'crash': collides}}, got "
                        f"{type(events).__name__}.")
    out = []
    for event, test in events.items():
        check_event(event, "an events key")
        if not callable(test):
            raise TypeError(f"events[{event!r}] must be a function test(x) -> bool of the state, got "
                            f"{type(test).__name__}.")
        shape = jax.eval_shape(test, jax.ShapeDtypeStruct(x0.shape, x0.dtype)).shape
        if shape != ():
            raise ValueError(f"events[{event!r}](x) must return one boolean for a state of shape {x0.shape}, got "
                             f"shape {shape}.")
        out.append((event, test))
    return tuple(out)
