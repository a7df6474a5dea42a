r"""Real systems: where trials happen.

A real system runs policies and returns what happened; it does not count
trials (the :class:`~jaxrl_approx.TrialRecorder` does, in one place). Every
system has a ``horizon`` and :meth:`AbstractRealSystem.run`, which takes a
list of :class:`~jaxrl_approx.Policy` and returns one :class:`Outcome` each.
``parallel`` says whether a batch costs one wall-clock rollout (a JAX
simulator, ``vmap``) or one after another (anything else), which decides
whether a line search tries every step size at once or stops at the first
that improves.

- :class:`JaxSystem`: any JAX dynamics (the true craft). A batch of policies is
  rolled out at once with ``jax.vmap`` through :func:`jaxrl_approx.rollout_policy`.
  With ``crashed(x) -> bool`` (for the craft, ``deck.collides``) the state
  freezes where the crash happened, and the outcome says when.
- :class:`BlackBoxSystem`: plain Python ``reset() -> x0`` and
  ``step(u) -> x_next`` (or ``(x_next, done)``): a game, a robot, a NumPy
  simulator. One trial at a time.
- :class:`GymnasiumSystem`: a Gymnasium environment with user maps
  ``observation_to_state(obs)`` and ``control_to_action(u)``; a trial ends
  early when the environment terminates.

A trial that ends early keeps its last state for the remaining steps (the
craft lies where it crashed), so its cost counts the rest of the horizon.
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..core import check_int
from ..core._rollout import Policy, clip_control, rollout_policy, simulate


@dataclasses.dataclass(frozen=True)
class Outcome:
    """What one trial did: ``xs (H+1, n)``, ``us (H, m)`` (NumPy) and ``done_at``.

    ``done_at`` is the step at which the trial ended early (a crash, a
    terminated episode), or ``None`` when it ran the full horizon. From
    ``done_at`` on the state is frozen.
    """

    xs: np.ndarray
    us: np.ndarray
    done_at: int | None = None


def stack_policies(policies: Sequence[Policy]) -> Policy:
    """Stack policies along a new leading axis (for ``vmap``)."""
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *policies)


def _bounds(value, name):
    if value is None:
        return None
    arr = np.asarray(value, dtype=float)
    if arr.ndim not in (1, 2):
        raise ValueError(f"{name} must have shape (m,) or (H, m), got {arr.shape}.")
    return arr


class AbstractRealSystem(abc.ABC):
    """The protocol of a real system (see the module docstring)."""

    horizon: int
    parallel: bool = False

    @abc.abstractmethod
    def run(self, policies: Sequence) -> list[Outcome]:
        """Run each policy (or feedback controller ``u = c(x, t)``) once from the system's start state."""

    def check_policy(self, policy) -> None:
        if isinstance(policy, Policy) and policy.horizon != self.horizon:
            raise ValueError(
                f"policy horizon {policy.horizon} does not match the system's horizon {self.horizon}; "
                "build the policy on the same horizon."
            )


class StopOnCrash(eqx.Module):
    """``f(x, u, t)`` until ``crashed(x)``; from then on the state stays put."""

    dynamics: Any
    crashed: Any

    def __call__(self, x, u, t):
        return jnp.where(self.crashed(x), x, self.dynamics(x, u, t))


def _with_crash(dynamics, crashed):
    return dynamics if crashed is None else StopOnCrash(dynamics, crashed)


def _done(crashed, xs):
    return jnp.zeros(xs.shape[:-1], bool) if crashed is None else jnp.vectorize(crashed, signature="(n)->()")(xs)


@eqx.filter_jit
def _run_batch(dynamics, x0, policies, lower, upper, crashed):
    traj = jax.vmap(lambda p: rollout_policy(_with_crash(dynamics, crashed), x0, p, lower, upper))(policies)
    return traj.xs, traj.us, _done(crashed, traj.xs)


@eqx.filter_jit
def _fly(dynamics, x0, controller, horizon, lower, upper, crashed):
    traj = simulate(_with_crash(dynamics, crashed), x0, controller, horizon, lower, upper)
    return traj.xs, traj.us, _done(crashed, traj.xs)


def _outcome(xs, us, done) -> Outcome:
    hits = np.flatnonzero(done)
    return Outcome(xs=xs, us=us, done_at=int(hits[0]) if hits.size else None)


class JaxSystem(AbstractRealSystem):
    """A JAX dynamics as the real system; batches run at once with ``vmap``.

    Args:
        dynamics: ``f(x, u, t) -> x_next`` (a function or an equinox Module).
        x0: start state ``(n,)``.
        horizon: number of control steps ``H``.
        lower, upper: actuator box applied to every control, ``(m,)`` or ``(H, m)``.
        crashed: optional ``crashed(x) -> bool``; the trial ends at the first
            crashed state, which is then held.
    """

    parallel = True

    def __init__(self, dynamics, x0, horizon: int, lower=None, upper=None, crashed: Callable | None = None):
        x0 = np.asarray(x0, dtype=float)
        if x0.ndim != 1:
            raise ValueError(f"x0 must have shape (n,), got {x0.shape}.")
        if not np.all(np.isfinite(x0)):
            raise ValueError("x0 must be finite.")
        self.dynamics = dynamics
        self.x0 = jnp.asarray(x0)
        self.horizon = check_int(horizon, "horizon", what="control steps")
        self.lower, self.upper = _bounds(lower, "lower"), _bounds(upper, "upper")
        self.crashed = crashed

    def run(self, policies: Sequence) -> list[Outcome]:
        """Fly each item once: :class:`~jaxrl_approx.Policy` objects as one vmapped batch, any other
        feedback controller ``u = c(x, t)`` through :meth:`fly`."""
        for p in policies:
            self.check_policy(p)
        if not all(isinstance(p, Policy) for p in policies):
            return [self.run([p])[0] if isinstance(p, Policy) else self.fly(p) for p in policies]
        batch = stack_policies(policies)
        lo = None if self.lower is None else jnp.asarray(self.lower)
        hi = None if self.upper is None else jnp.asarray(self.upper)
        xs, us, done = (np.asarray(a) for a in _run_batch(self.dynamics, self.x0, batch, lo, hi, self.crashed))
        return [_outcome(xs[i], us[i], done[i]) for i in range(len(policies))]

    def fly(self, controller) -> Outcome:
        """Fly any feedback controller ``u = controller(x, t)`` (an equinox Module, e.g. the
        autopilot) once, with the same box, crash test and freezing as :meth:`run`."""
        lo = None if self.lower is None else jnp.asarray(self.lower)
        hi = None if self.upper is None else jnp.asarray(self.upper)
        xs, us, done = (np.asarray(a) for a in _fly(self.dynamics, self.x0, controller, self.horizon, lo, hi,
                                                     self.crashed))
        return _outcome(xs, us, done)


@eqx.filter_jit
def _policy_control(policy, x, t, lower, upper):
    return clip_control(policy(x, t), t, lower, upper)


class BlackBoxSystem(AbstractRealSystem):
    """A real system behind two plain Python callables; one trial at a time.

    Args:
        reset: ``reset() -> x0``, called at the start of every trial.
        step: ``step(u) -> x_next`` or ``(x_next, done)``, with ``u`` a NumPy
            array of shape ``(m,)``; ``done`` ends the trial early.
        horizon: number of control steps ``H``.
        lower, upper: actuator box, ``(m,)`` or ``(H, m)``.
    """

    parallel = False

    def __init__(self, reset: Callable[[], Any], step: Callable[[np.ndarray], Any], horizon: int,
                 lower=None, upper=None):
        if not callable(reset) or not callable(step):
            raise TypeError("reset and step must be callables: reset() -> x0 and step(u) -> x_next.")
        self._reset, self._step = reset, step
        self.horizon = check_int(horizon, "horizon", what="control steps")
        self.lower, self.upper = _bounds(lower, "lower"), _bounds(upper, "upper")

    def run(self, policies: Sequence) -> list[Outcome]:
        return [self._run_one(p) for p in policies]

    def _run_one(self, policy: Policy) -> Outcome:
        self.check_policy(policy)
        x = np.asarray(self._reset(), dtype=float)
        n = policy.xs.shape[-1] if isinstance(policy, Policy) else x.shape[-1]
        if x.ndim != 1 or x.shape[0] != n:
            raise ValueError(f"reset() returned a state of shape {x.shape}; the policy expects ({n},).")
        lo = None if self.lower is None else jnp.asarray(self.lower)
        hi = None if self.upper is None else jnp.asarray(self.upper)
        xs, us, done_at = [x], [], None
        for t in range(self.horizon):
            u = np.asarray(_policy_control(policy, jnp.asarray(x), jnp.asarray(t), lo, hi))
            us.append(u)
            if done_at is None:
                result = self._step(u.copy())
                if isinstance(result, tuple):
                    x_next, done = result
                else:
                    x_next, done = result, False
                x_next = np.asarray(x_next, dtype=float)
                if x_next.shape != x.shape:
                    raise ValueError(f"step(u) returned a state of shape {x_next.shape}, expected {x.shape}.")
                x = x_next
                if done:
                    done_at = t + 1
            xs.append(x)
        return Outcome(xs=np.stack(xs), us=np.stack(us), done_at=done_at)


class GymnasiumSystem(BlackBoxSystem):
    """A Gymnasium environment as a real system.

    Args:
        env: a ``gymnasium.Env``.
        observation_to_state: map from an observation to the model's state ``(n,)``.
        control_to_action: map from a model control ``(m,)`` to an action.
        horizon: number of control steps (at most the environment's time limit).
        seed: seed passed to ``env.reset`` at every trial, so trials start alike.
        reset_options: ``options`` passed to ``env.reset``.
        lower, upper: actuator box in model controls.
    """

    def __init__(self, env, observation_to_state: Callable, control_to_action: Callable, horizon: int,
                 seed: int | None = 0, reset_options: dict | None = None, lower=None, upper=None):
        self.env = env

        def reset():
            obs, _ = env.reset(seed=seed, options=reset_options)
            return observation_to_state(obs)

        def step(u):
            obs, _reward, terminated, truncated, _info = env.step(control_to_action(u))
            return observation_to_state(obs), bool(terminated or truncated)

        super().__init__(reset, step, horizon, lower, upper)
