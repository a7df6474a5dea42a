r"""The problem every pilot solves: a model, an objective, a start and a control box.

A [`ControlProblem`][jaxrl_approx.core.ControlProblem] is what the learning loop, the baselines and the
pilots share: the (approximate) dynamics ``f(x, u, t)``, the running cost
``l(x, u, t)`` and terminal cost ``l_f(x)``, the start state ``x0 (n,)``, the
initial guess ``us0`` for the model solve (controls ``(H, m)``, or a warm start
accepted by [`jaxrl_approx.ddp.solve`][jaxrl_approx.ddp.solve]), and the control box
``lower``/``upper`` (``(m,)`` or ``(H, m)``, ``None`` for unbounded), and
optionally ``learnable``: ``where(dynamics) -> leaf or tuple of leaves``, the
model's uncertain physical parameters (float arrays; a zero one is a term the
model leaves out, fitted from zero), which the
learning loop identifies from the trials by default, and optionally ``events``:
the model's tests ``{event: test(x) -> bool}`` for the events the real system
reports (``{"crash": deck.collides}``). The learning loop's model-side costs
(its free screen of step sizes and of a re-plan) stop a model rollout at the
first state where a test holds, as a real system ends the trial there, and
charge the event's term of ``learn(..., event_costs=...)``, as the real cost
does. For the craft it is built by [`jaxrl_approx.Scenario.problem`][jaxrl_approx.craft.Scenario.problem]
(gravity, mass, inertia, drag and misalignment learnable; ``events=True`` adds
the deck's crash test).

Construction checks the problem once, before anything is solved: the box has
``m`` controls like ``us0``, ``f`` returns a state ``(n,)`` and the costs scalars
(abstractly, ``jax.eval_shape``), and the DDP arrays of its horizon fit in
memory; the messages name the argument and the expected shape.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ._checks import check_control_count, check_controls, check_learnable, check_x0, compute_dtype, float_dtype
from ._events import check_event_tests
from ._objective import trajectory_cost
from ._resources import check_ddp_memory
from ._rollout import Policy, Trajectory


def _horizon_of(us0) -> int:
    if isinstance(us0, (Policy, Trajectory)):
        return int(us0.us.shape[-2])
    us = getattr(us0, "us", us0)  # a ddp.Solution has .us
    return int(check_controls(us).shape[0])


class ControlProblem(eqx.Module):
    """A finite-horizon optimal control problem (see the module docstring).

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxrl_approx import ControlProblem
        >>> p = ControlProblem(lambda x, u, t: x + 0.1 * u, lambda x, u, t: u @ u, lambda x: x @ x,
        ...                    jnp.ones(1), jnp.zeros((10, 1)), lower=-jnp.ones(1), upper=jnp.ones(1))
        >>> p.horizon, p.state_size, p.control_size
        (10, 1, 1)
    """

    dynamics: Callable
    running_cost: Callable
    terminal_cost: Callable
    x0: Array
    us0: Any
    lower: Array | None
    upper: Array | None
    learnable: Callable | None = eqx.field(static=True)
    events: tuple  # ((event, test), ...): a pytree (a test may be a Module's bound method, with arrays)

    def __init__(self, dynamics, running_cost, terminal_cost, x0, us0, lower=None, upper=None, learnable=None,
                 events=None):
        for name, fn in (("dynamics", dynamics), ("running_cost", running_cost), ("terminal_cost", terminal_cost)):
            if not callable(fn):
                raise TypeError(f"{name} must be callable, got {type(fn).__name__}.")
        self.dynamics, self.running_cost, self.terminal_cost = dynamics, running_cost, terminal_cost
        self.x0 = check_x0(x0)
        horizon = _horizon_of(us0)
        self.us0 = us0 if hasattr(us0, "us") else jnp.asarray(us0)
        self.lower = None if lower is None else jnp.asarray(lower)
        self.upper = None if upper is None else jnp.asarray(upper)
        n, m = self.state_size, self.control_size
        check_control_count(m, self.lower, self.upper, "us0")
        dtype = compute_dtype(dynamics, running_cost, terminal_cost, n, m,
                              float_dtype(self.x0, getattr(self.us0, "us", self.us0)))
        # one dtype for the start, the guess and the box: that of the model's step (a float32 observation as
        # x0 and a float64 model solve in float64); a warm start's integer leaves (a Solution's iteration
        # count and status) are not floats to cast
        floats = lambda a: a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a  # noqa: E731
        self.x0 = self.x0.astype(dtype)
        guess = self.us0
        self.us0 = guess.astype(dtype) if isinstance(guess, jax.Array) else jax.tree_util.tree_map(floats, guess)
        self.lower, self.upper = (None if b is None else b.astype(dtype) for b in (self.lower, self.upper))
        check_ddp_memory(horizon, n, m)
        if learnable is not None:
            check_learnable(learnable, dynamics)
        self.learnable = learnable
        self.events = check_event_tests(events, self.x0)

    @property
    def horizon(self) -> int:
        """Number of control steps ``H``."""
        return _horizon_of(self.us0)

    @property
    def state_size(self) -> int:
        return int(self.x0.shape[0])

    @property
    def control_size(self) -> int:
        return int(np.shape(getattr(self.us0, "us", self.us0))[-1])

    def cost(self, xs, us) -> Array:
        """``J`` of a trajectory under this problem's objective."""
        return trajectory_cost(self.running_cost, self.terminal_cost, jnp.asarray(xs), jnp.asarray(us))

    def with_dynamics(self, dynamics, learnable=None) -> "ControlProblem":
        """The same problem in other dynamics (for example the true simulator, for the oracle); the
        learnable leaves are the other dynamics' own (``learnable``, none by default)."""
        return ControlProblem(dynamics, self.running_cost, self.terminal_cost, self.x0, self.us0, self.lower,
                              self.upper, learnable, self.events)

    def with_initial_guess(self, us0) -> "ControlProblem":
        """The same problem with another initial guess (controls or a warm start)."""
        return ControlProblem(self.dynamics, self.running_cost, self.terminal_cost, self.x0, us0, self.lower,
                              self.upper, self.learnable, self.events)

    def with_events(self, events) -> "ControlProblem":
        """The same problem with the model's event tests ``events`` (``{event: test(x) -> bool}``; ``None``:
        none)."""
        return ControlProblem(self.dynamics, self.running_cost, self.terminal_cost, self.x0, self.us0, self.lower,
                              self.upper, self.learnable, events)
