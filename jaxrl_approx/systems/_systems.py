r"""Real systems: where trials happen.

A real system runs policies and returns what happened; it does not count
trials (the [`TrialRecorder`][jaxrl_approx.systems.TrialRecorder] does, in one place). Every
system has a ``horizon`` and [`AbstractRealSystem.run`][jaxrl_approx.systems.AbstractRealSystem.run], which takes a
list of [`Policy`][jaxrl_approx.core.Policy] and returns one [`Outcome`][jaxrl_approx.systems.Outcome] each.
``parallel`` says whether a batch costs one wall-clock rollout (a JAX
simulator, ``vmap``) or one after another (anything else), which decides
whether a line search tries every step size at once or stops at the first
that improves.

- [`JaxSystem`][jaxrl_approx.systems.JaxSystem]: any JAX dynamics (the true craft). A batch of policies is
  rolled out at once with ``jax.vmap`` through [`jaxrl_approx.rollout_policy`][jaxrl_approx.core.rollout_policy].
  With ``crashed(x) -> bool`` (for the craft, ``deck.collides``) the state
  freezes where the crash happened, and the outcome says when. Its dynamics may
  be random ([`AbstractRandomDynamics`][jaxrl_approx.systems.AbstractRandomDynamics], for the craft the wind): then
  every trial takes a ``jax.random`` key, given (``run(policies, keys=...)``, vmapped
  with the policies; the same key, the same flight) or drawn from the system's
  own stream (``seed``), and the outcome says which.
- [`BlackBoxSystem`][jaxrl_approx.systems.BlackBoxSystem]: plain Python ``reset() -> x0`` and
  ``step(u) -> x_next`` (or ``(x_next, done)``): a game, a robot, a NumPy
  simulator. One trial at a time. It draws its own noise afresh every trial and
  cannot be seeded (``keys`` are refused).
- [`GymnasiumSystem`][jaxrl_approx.systems.GymnasiumSystem]: a Gymnasium environment with user maps
  ``observation_to_state(obs)`` and ``control_to_action(u)``; a trial ends
  early when the environment terminates. With ``vector=n`` it flies ``n``
  trials at once on a Gymnasium vector environment (``parallel``);
  ``run(policies, keys=...)`` seeds each episode's ``env.reset`` from its key.
- [`DmControlSystem`][jaxrl_approx.systems.DmControlSystem] and [`MujocoSystem`][jaxrl_approx.systems.MujocoSystem]
  (``systems/_mujoco.py``): a dm_control task and a plain MuJoCo model, as black boxes.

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

from ..core import check_int, check_real
from ..core._checks import check_key, check_keys, check_model
from ..core._events import EVENTS, check_event
from ..core._lockstep import batchable
from ..core._rollout import Policy, clip_control, rollout_policy, simulate
from ._vector import batch, make_vector_env, sub_info, unbatch


@dataclasses.dataclass(frozen=True)
class Outcome:
    """What one trial did: ``xs (H+1, n)``, ``us (H, m)`` (NumPy), ``done_at`` and why it ended.

    ``done_at`` is the step at which the trial ended early (a crash, a
    terminated episode), or ``None`` when it ran the full horizon. From
    ``done_at`` on the state is frozen and ``us`` holds the controls the
    policy gives at the frozen state, which the real cost charges (zeros or
    the last control flown there rank wrecks and hovers wrongly:
    ``benchmarks/README.md``, "Measurements behind the defaults"); a landing
    is made cheaper than a hover by an event cost,
    ``event_costs={"success": -r}``. ``event`` says why it ended early (one
    of ``EVENTS``; ``None`` with ``done_at``: ended, reason not given).
    ``rewards`` ``(H,)`` are an environment's rewards per step (NaN after the
    end), where it gives them; ``info`` its last info dictionary; ``key`` the
    ``jax.random`` key data of the trial's noise on a system that takes keys.
    """

    xs: np.ndarray
    us: np.ndarray
    done_at: int | None = None
    event: str | None = None
    rewards: np.ndarray | None = None
    info: dict | None = None
    key: tuple[int, int] | None = None

    def __post_init__(self):
        check_event(self.event, "Outcome.event")


def stack_policies(policies: Sequence[Policy]) -> Policy:
    """Stack policies along a new leading axis (for ``vmap``)."""
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *policies)


def _control_count(lower, upper) -> int | None:
    for b in (lower, upper):
        if b is not None:
            return int(b.shape[-1])
    return None


def _check_controls(system, policy) -> None:
    """A policy's control count against the system's box (when it has one)."""
    m = _control_count(system.lower, system.upper)
    if isinstance(policy, Policy) and m is not None and policy.us.shape[-1] != m:
        raise ValueError(f"the policy has {policy.us.shape[-1]} control(s) per step but the system's box has {m}; "
                         f"build the policy with controls of shape (H, {m}).")


def _bounds(value, name):
    if value is None:
        return None
    if np.iscomplexobj(value):
        raise ValueError(f"{name} must be real numbers, got complex values.")
    arr = np.asarray(value, dtype=float)
    if arr.ndim not in (1, 2):
        raise ValueError(f"{name} must have shape (m,) or (H, m), got {arr.shape}.")
    if np.any(np.isnan(arr)):
        raise ValueError(f"{name} holds NaN at {np.argwhere(np.isnan(arr))[0].tolist()}; give a number "
                         f"({'-inf' if name == 'lower' else 'inf'} for no bound).")
    return arr


def _box_of(lower, upper) -> tuple:
    """``(lower, upper)`` checked (``_bounds``), and ``lower <= upper`` wherever both are given."""
    lo, hi = _bounds(lower, "lower"), _bounds(upper, "upper")
    if lo is not None and hi is not None:
        try:
            lo_b, hi_b = np.broadcast_arrays(lo, hi)
        except ValueError:
            raise ValueError(f"lower {lo.shape} and upper {hi.shape} do not fit together; give both (m,) or "
                             "(H, m).") from None
        wrong = np.argwhere(lo_b > hi_b)
        if wrong.size:
            at = tuple(wrong[0].tolist())
            raise ValueError(f"lower > upper at index {list(at)} ({lo_b[at]:g} > {hi_b[at]:g}): the box is empty "
                             "there; swap them.")
    return lo, hi


class AbstractRealSystem(abc.ABC):
    """The protocol of a real system (see the module docstring)."""

    horizon: int
    parallel: bool = False
    #: Whether [`run`][jaxrl_approx.systems.AbstractRealSystem.run] takes ``keys`` (one ``jax.random`` key per trial)
    #: that fix the trial's noise.
    seedable: bool = False
    #: Whether the same policy is known to fly the same way every trial (no noise; a learner then needs no trial
    #: to find out, [`NoiseCheck`][jaxrl_approx.learning.NoiseCheck]).
    deterministic: bool = False
    #: The events this system can report (a cost that penalises another event is refused).
    events: tuple[str, ...] = ()
    #: Whether the system flies an [`AbstractEpisodeController`][jaxrl_approx.systems.AbstractEpisodeController]
    #: step by step in Python (a sequential black box); a re-plan that leans on the box is then flown closed loop
    #: ([`ClosedLoop`][jaxrl_approx.learning.ClosedLoop]).
    flies_controllers: bool = False
    #: How far a trial's first state may lie from the problem's ``x0`` before the trial is flagged
    #: ([`Trial.drifted`][jaxrl_approx.systems.Trial]): ``|x - x0| <= start_tolerance * (1 + |x0|)`` in every
    #: component. Set it on the system (``system.start_tolerance = 1e-3``) or pass it to an adapter that takes it.
    start_tolerance: float = 1e-6
    #: Whether a trial that starts away from the problem's ``x0`` is an error
    #: ([`StartDriftError`][jaxrl_approx.systems.StartDriftError]) instead of a flag and a warning.
    strict: bool = False

    @abc.abstractmethod
    def run(self, policies: Sequence, keys=None) -> list[Outcome]:
        """Run each policy (or feedback controller ``u = c(x, t)``) once from the system's start state;
        ``keys`` (one ``jax.random`` key per policy) on a ``seedable`` system."""

    def check_recorded(self, xs: np.ndarray, us: np.ndarray, done_at: int | None, key=None) -> str | None:
        """Whether a trial recorded earlier (a resumed run's) could have come from this system: ``None`` when
        it could (or when the system cannot tell without flying, as a black box), else what differs."""
        return None

    def check_policy(self, policy) -> None:
        if isinstance(policy, Policy) and policy.horizon != self.horizon:
            raise ValueError(
                f"policy horizon {policy.horizon} does not match the system's horizon {self.horizon}; "
                "build the policy on the same horizon."
            )


class AbstractRandomDynamics(eqx.Module):
    """Dynamics with noise: ``realise(key)`` is the dynamics ``f(x, u, t)`` of one draw, a pure
    function of the ``jax.random`` key (vmappable over keys). [`JaxSystem`][jaxrl_approx.systems.JaxSystem] flies each
    trial in the draw of its key."""

    @abc.abstractmethod
    def realise(self, key):
        """The dynamics ``f(x, u, t)`` in the noise drawn from ``key``."""


def _key_tuple(key) -> tuple[int, int]:
    data = np.asarray(key, dtype=np.uint32)
    return int(data[0]), int(data[1])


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


def _realised(dynamics, key):
    return dynamics if key is None else dynamics.realise(key)


@batchable
@eqx.filter_jit
def _run_batch(dynamics, x0, policies, lower, upper, crashed, keys=None):
    def one(p, key):
        return rollout_policy(_with_crash(_realised(dynamics, key), crashed), x0, p, lower, upper)

    traj = jax.vmap(one)(policies, keys)
    return traj.xs, traj.us, _done(crashed, traj.xs)


#: Relative (and absolute) tolerance of [`JaxSystem.check_recorded`][jaxrl_approx.systems.JaxSystem.check_recorded]
#: between a recorded step and the dynamics.
RECORD_RTOL = 1e-6


@eqx.filter_jit
def _transitions(dynamics, xs, us, key=None):
    """``f(xs[t], us[t], t)`` for every recorded step ``t`` (the recorded states' successors), in one call."""
    f = _realised(dynamics, key)
    return jax.vmap(f)(xs[:-1], us, jnp.arange(us.shape[0]))


@eqx.filter_jit
def _fly(dynamics, x0, controller, horizon, lower, upper, crashed, key=None):
    traj = simulate(_with_crash(_realised(dynamics, key), crashed), x0, controller, horizon, lower, upper)
    return traj.xs, traj.us, _done(crashed, traj.xs)


def _outcome(xs, us, done, key=None) -> Outcome:
    hits = np.flatnonzero(done)
    at = int(hits[0]) if hits.size else None
    return Outcome(xs=xs, us=us, done_at=at, event=None if at is None else "crash",
                   key=None if key is None else _key_tuple(key))


class _KeyStream:
    """A system's own stream of ``jax.random`` keys, which the keys of the trials it is given none for come from
    (a [`JaxSystem`][jaxrl_approx.systems.JaxSystem] on random dynamics, a ``DmControlSystem(fresh=True)``).
    ``None`` until ``_start_stream(seed)``: a system without one draws nothing."""

    _stream = None
    #: Why a system of this kind has no stream (the message of setting one).
    _no_stream = "this system has no stream of keys of its own"

    def _start_stream(self, seed: int) -> None:
        self._stream = jax.random.PRNGKey(seed)

    def draw_keys(self, count: int):
        """``count`` fresh keys ``(count, 2)`` from the system's own stream. Each call advances the stream by one
        split, whatever ``count``."""
        if self._stream is None:
            raise ValueError(f"draw_keys: {self._no_stream}.")
        self._stream, sub = jax.random.split(self._stream)
        return jax.random.split(sub, count)

    @property
    def stream(self) -> tuple[int, int] | None:
        """Where the system's own stream of keys stands: its key data ``(k0, k1)`` (``None`` without a stream).
        The [`TrialRecorder`][jaxrl_approx.systems.TrialRecorder] records it with every trial whose key was drawn
        from the stream and sets it back on resume, so a resumed run flies the draws the uninterrupted run would
        have flown."""
        return None if self._stream is None else _key_tuple(self._stream)

    @stream.setter
    def stream(self, value) -> None:
        if self._stream is None:
            raise ValueError(f"stream: {self._no_stream}; there is no stream of keys to set.")
        self._stream = check_key(jnp.asarray(value, jnp.uint32) if isinstance(value, (list, tuple)) else value,
                                 "stream")


class JaxSystem(_KeyStream, AbstractRealSystem):
    """A JAX dynamics as the real system; batches run at once with ``vmap``.

    Args:
        dynamics: ``f(x, u, t) -> x_next`` (a function or an equinox Module).
        x0: start state ``(n,)``.
        horizon: number of control steps ``H``.
        lower, upper: actuator box applied to every control, ``(m,)`` or ``(H, m)``.
        crashed: optional ``crashed(x) -> bool``; the trial ends at the first
            crashed state, which is then held.
        seed: on random dynamics ([`AbstractRandomDynamics`][jaxrl_approx.systems.AbstractRandomDynamics]), the seed of
            the stream that a trial's key is drawn from when the caller gives none.
    """

    parallel = True
    _no_stream = "this JaxSystem's dynamics are deterministic (not an AbstractRandomDynamics)"

    def __init__(self, dynamics, x0, horizon: int, lower=None, upper=None, crashed: Callable | None = None,
                 seed: int = 0):
        if np.iscomplexobj(x0):
            raise ValueError("x0 must be real numbers, got complex values (the imaginary part would be dropped).")
        x0 = np.asarray(x0, dtype=float)
        if x0.ndim != 1:
            raise ValueError(f"x0 must have shape (n,), got {x0.shape}.")
        if not np.all(np.isfinite(x0)):
            raise ValueError("x0 must be finite.")
        self.dynamics = dynamics
        self.x0 = jnp.asarray(x0)
        self.horizon = check_int(horizon, "horizon", what="control steps")
        self.lower, self.upper = _box_of(lower, upper)
        self.crashed = crashed
        self.seedable = isinstance(dynamics, AbstractRandomDynamics)
        self.deterministic = not self.seedable
        self.seed = int(seed)
        if self.seedable:  # no PRNG work when deterministic
            self._start_stream(self.seed)
        self._checked_counts = set()
        m = _control_count(self.lower, self.upper)
        if m is not None:  # the box says how many controls: check the dynamics once, abstractly
            self._check_step(m)
        if crashed is not None:
            out = jax.eval_shape(crashed, jax.ShapeDtypeStruct(x0.shape, self.x0.dtype))
            if out.shape != ():
                raise ValueError(f"crashed(x) must return one boolean for a state of shape {x0.shape}, got shape "
                                 f"{out.shape}.")
            if out.dtype != jnp.bool_:  # a float is 'crashed' wherever it is not 0: every trial at step 0
                raise ValueError(f"crashed(x) must return a boolean (a comparison, e.g. x[1] < 0.0), got "
                                 f"{out.dtype}.")
        self.events = () if crashed is None else ("crash",)

    def _check_step(self, m: int) -> None:
        """The dynamics checked once per control count ``m``, abstractly: a step returns a state of ``x0``'s shape
        and dtype (a narrower one, float32 under ``jax_enable_x64``, would fail inside the rollout's scan)."""
        if m in self._checked_counts:
            return
        one = self.dynamics.realise(jax.random.PRNGKey(0)) if self.seedable else self.dynamics
        out = jnp.dtype(check_model(one, None, None, self.x0.shape[0], m, self.x0.dtype))
        if out != self.x0.dtype:
            mode = ", 64-bit as jax_enable_x64 is on" if jax.config.read("jax_enable_x64") else ""
            raise ValueError(f"JaxSystem: dynamics(x, u, t) returns {out} for a state of {self.x0.dtype} (x0 is held "
                             f"in JAX's default float{mode}); a step must keep the state's dtype: return "
                             f"jnp.asarray(x_next, x.dtype) from the dynamics, or leave jax_enable_x64 off to fly "
                             f"in {out}.")
        self._checked_counts.add(m)

    def _check_step_for(self, controller) -> None:
        """``_check_step`` for the control count of ``controller`` when the system has no box to tell it."""
        if _control_count(self.lower, self.upper) is not None:
            return
        if isinstance(controller, Policy):
            self._check_step(int(controller.us.shape[-1]))
            return
        try:
            u = jax.eval_shape(controller, self.x0, jnp.asarray(0))
        except Exception:  # the controller's own fault: the flight itself reports it
            return
        if len(getattr(u, "shape", ())) == 1:
            self._check_step(int(u.shape[0]))

    def _keys(self, keys, count: int):
        if keys is None:
            return self.draw_keys(count) if self.seedable and count else None
        if not self.seedable:
            raise ValueError("keys were given but this JaxSystem's dynamics are deterministic (not an "
                             "AbstractRandomDynamics): every trial is the same; pass keys=None.")
        return check_keys(keys, count, "keys")

    def run(self, policies: Sequence, keys=None) -> list[Outcome]:
        """Fly each item once: [`Policy`][jaxrl_approx.core.Policy] objects as one vmapped batch, any other
        feedback controller ``u = c(x, t)`` through [`fly`][jaxrl_approx.systems.JaxSystem.fly]; on random dynamics item
        ``i`` in the draw of ``keys[i]`` (default: fresh keys from the system's stream)."""
        _refuse_episode_controllers(policies, "JaxSystem")
        for p in policies:
            self.check_policy(p)
            _check_controls(self, p)
            self._check_step_for(p)
        keys = self._keys(keys, len(policies))
        if not all(isinstance(p, Policy) for p in policies):
            ks = [None] * len(policies) if keys is None else list(keys)
            return [self.run([p], None if k is None else k[None])[0] if isinstance(p, Policy) else self.fly(p, k)
                    for p, k in zip(policies, ks)]
        batch = stack_policies(policies)
        lo = None if self.lower is None else jnp.asarray(self.lower)
        hi = None if self.upper is None else jnp.asarray(self.upper)
        xs, us, done = (np.asarray(a) for a in _run_batch(self.dynamics, self.x0, batch, lo, hi, self.crashed,
                                                          keys))
        return [_outcome(xs[i], us[i], done[i], None if keys is None else keys[i]) for i in range(len(policies))]

    def check_recorded(self, xs: np.ndarray, us: np.ndarray, done_at: int | None, key=None) -> str | None:
        """A recorded trial against this system, without flying it: its start state is ``x0``, and every
        recorded step before it ended is ``f(x, u, t)`` of these dynamics (in the draw of its ``key``), within
        ``RECORD_RTOL``."""
        if xs.shape[-1] != self.x0.shape[0] or not np.allclose(xs[0], np.asarray(self.x0), rtol=RECORD_RTOL,
                                                                atol=RECORD_RTOL):
            return f"it starts at {xs[0].tolist()}, this system at {np.asarray(self.x0).tolist()} (another x0)"
        if self.seedable and key is None:
            return "it has no noise key, but this system's dynamics are random"
        key = None if not self.seedable else jnp.asarray(key, jnp.uint32)
        steps = self.horizon if done_at is None else int(done_at)
        predicted = np.asarray(_transitions(self.dynamics, jnp.asarray(xs), jnp.asarray(us), key))[:steps]
        off = np.flatnonzero(~np.all(np.isclose(predicted, xs[1:steps + 1], rtol=RECORD_RTOL, atol=RECORD_RTOL),
                                     axis=-1))
        if off.size:
            return (f"its step {int(off[0])} went to {xs[off[0] + 1].tolist()}, these dynamics give "
                    f"{predicted[off[0]].tolist()} (other real dynamics)")
        return None

    def fly(self, controller, key=None) -> Outcome:
        """Fly any feedback controller ``u = controller(x, t)`` (an equinox Module, e.g. the
        autopilot) once, with the same box, crash test and freezing as [`run`][jaxrl_approx.systems.JaxSystem.run] (and,
        on random dynamics, in the draw of ``key``; default: a fresh key)."""
        self._check_step_for(controller)
        key = None if key is None and not self.seedable else self._keys(None if key is None else [key], 1)
        key = None if key is None else key[0]
        lo = None if self.lower is None else jnp.asarray(self.lower)
        hi = None if self.upper is None else jnp.asarray(self.upper)
        xs, us, done = (np.asarray(a) for a in _fly(self.dynamics, self.x0, controller, self.horizon, lo, hi,
                                                     self.crashed, key))
        return _outcome(xs, us, done, key)


@eqx.filter_jit
def _policy_control(policy, x, t, lower, upper):
    return clip_control(policy(x, t), t, lower, upper)


@eqx.filter_jit
def _policy_controls(policies, xs, t, lower, upper):
    """``_policy_control`` of a stack of policies at their states ``xs`` ``(k, n)``: one call per step."""
    return jax.vmap(lambda p, x: clip_control(p(x, t), t, lower, upper))(policies, xs)


class AbstractEpisodeController(abc.ABC):
    """A controller with per-episode state, flown step by step in Python on a sequential system.

    [`BlackBoxSystem`][jaxrl_approx.systems.BlackBoxSystem] (and
    [`GymnasiumSystem`][jaxrl_approx.systems.GymnasiumSystem] one trial at a time,
    [`DmControlSystem`][jaxrl_approx.systems.DmControlSystem], [`MujocoSystem`][jaxrl_approx.systems.MujocoSystem])
    flies it: ``state = start(x0)`` at the trial's measured first state, then at every step ``u, state =
    control(state, x, t)`` with ``x`` the measured state; ``u`` is clipped to the system's box. At the end
    ``finish(state)`` may summarise the episode (a dict, stored as ``Outcome.info["controller"]``).
    [`JaxSystem`][jaxrl_approx.systems.JaxSystem] refuses it: it flies traced controllers only. Subclass it as an
    equinox Module whose array fields say what it flies (a run directory tells two controllers apart by those arrays).
    """

    @abc.abstractmethod
    def start(self, x0: np.ndarray) -> Any:
        """The episode's state before its first step, given the measured first state ``x0 (n,)``."""

    @abc.abstractmethod
    def control(self, state: Any, x: np.ndarray, t: int) -> tuple[np.ndarray, Any]:
        """``(u (m,), state)``: the control at step ``t`` from the measured state ``x`` and the new state."""

    def finish(self, state: Any) -> dict | None:
        """A summary of the episode (``None``: nothing to say)."""
        return None


def _clip_numpy(u: np.ndarray, t: int, lower, upper) -> np.ndarray:
    """[`clip_control`][jaxrl_approx.core.clip_control] in NumPy (bounds ``None``, ``(m,)`` or ``(H, m)``)."""
    if lower is not None:
        u = np.maximum(u, lower[t] if lower.ndim == 2 else lower)
    if upper is not None:
        u = np.minimum(u, upper[t] if upper.ndim == 2 else upper)
    return u


def _refuse_episode_controllers(policies, where: str) -> None:
    if any(isinstance(p, AbstractEpisodeController) for p in policies):
        raise TypeError(f"{where} cannot fly an AbstractEpisodeController (a Python controller with per-episode "
                        "state, such as RecedingHorizon): it flies Policy objects and traced controllers u = c(x, t) "
                        "only. Fly it on a sequential system (BlackBoxSystem, GymnasiumSystem without vector=, "
                        "DmControlSystem, MujocoSystem).")


def _is_timestep(value) -> bool:
    """Whether ``value`` is a dm_control / dm_env ``TimeStep`` (told by its fields: dm_env need not be installed)."""
    return all(hasattr(value, f) for f in ("step_type", "reward", "discount", "observation"))


#: What a dm_control ``TimeStep`` given to [`BlackBoxSystem`][jaxrl_approx.systems.BlackBoxSystem] is told to use
#: instead.
_TIMESTEP_HINT = ("That is a dm_control environment: wrap it in DmControlSystem(env, horizon), which reads the state "
                  "from env.physics (qpos, qvel), re-seeds every start and records the rewards and TimeStep.last().")


def _check_done(done, t: int):
    """``done`` as a bool; a non-boolean (a reward, a string, an integer) is refused rather than cast."""
    if isinstance(done, (bool, np.bool_)):
        return bool(done)
    if getattr(done, "shape", None) == () and np.dtype(getattr(done, "dtype", object)) == np.bool_:  # a 0-d array
        return bool(done)
    raise ValueError(f"step(u) returned done = {done!r} (of type {type(done).__name__}) at step {t}; done must be a "
                     "bool (True ends the trial), for example bool(x[0] < 0). If that item is a reward, return "
                     "(x_next, done, {'reward': r}) instead.")


def _parse_step(result, t: int) -> tuple[Any, bool, dict]:
    """``step(u)``'s answer as ``(x_next, done, info)``."""
    if _is_timestep(result):
        raise ValueError(f"step(u) returned a dm_control TimeStep at step {t}, not a state. {_TIMESTEP_HINT}")
    if not isinstance(result, tuple):
        return result, False, {}
    if len(result) == 2:
        return result[0], _check_done(result[1], t), {}
    if len(result) == 3 and (result[2] is None or isinstance(result[2], dict)):
        return result[0], _check_done(result[1], t), dict(result[2] or {})
    hint = {5: " That is a raw Gymnasium step (obs, reward, terminated, truncated, info): wrap the environment in "
               "GymnasiumSystem instead.",
            4: " That looks like the old Gym API (obs, reward, done, info): move the environment to Gymnasium (its "
               "step returns (obs, reward, terminated, truncated, info); gymnasium.make, or shimmy's compatibility "
               "wrapper for an old gym environment) and wrap it in GymnasiumSystem, or return (x_next, done, "
               "{'reward': reward})."}.get(len(result), "")
    raise ValueError(f"step(u) must return x_next, (x_next, done) or (x_next, done, info) with info a dict; at "
                     f"step {t} it returned a tuple of {len(result)}.{hint}")


class BlackBoxSystem(AbstractRealSystem):
    """A real system behind two plain Python callables; one trial at a time.

    Args:
        reset: ``reset() -> x0``, called at the start of every trial.
        step: ``step(u) -> x_next``, ``(x_next, done)`` or ``(x_next, done,
            info)``, with ``u`` a NumPy array of shape ``(m,)``; ``done`` (a
            bool; anything else is refused) ends the trial early; ``info`` may say why (``info["event"]``, one of
            ``EVENTS``, default ``"terminated"``) and give the step's
            reward (``info["reward"]``).
        horizon: number of control steps ``H``.
        lower, upper: actuator box, ``(m,)`` or ``(H, m)``.
        catch: exception types from ``step`` that end the trial (event
            ``"raised"``) instead of propagating.
        step_timeout: seconds one ``reset()`` or ``step(u)`` may take; one that has not returned by then
            raises [`StepTimeout`][jaxrl_approx.systems.StepTimeout] (the run stops with the step named; the system
            cannot be used again, as the call is still running). ``None`` (default): wait for ever. With a timeout the
            calls run in one worker thread of their own (always the same thread).
    """

    parallel = False
    events = EVENTS
    flies_controllers = True

    def __init__(self, reset: Callable[[], Any], step: Callable[[np.ndarray], Any], horizon: int,
                 lower=None, upper=None, catch: tuple = (), step_timeout: float | None = None):
        if not callable(reset) or not callable(step):
            raise TypeError("reset and step must be callables: reset() -> x0 and step(u) -> x_next.")
        self.horizon = check_int(horizon, "horizon", what="control steps")
        self.lower, self.upper = _box_of(lower, upper)
        self.catch = tuple(catch)
        self.step_timeout = None if step_timeout is None else check_real(step_timeout, "step_timeout", low=0.0,
                                                                         low_open=True)
        if self.step_timeout is None:
            self._reset, self._step = reset, step
        else:
            worker = _TimedCalls(self.step_timeout)
            self._reset = lambda: worker.call(reset, (), "reset()")
            self._step = lambda u: worker.call(step, (u,), "step(u)")

    def run(self, policies: Sequence, keys=None) -> list[Outcome]:
        for p in policies:
            if not (isinstance(p, (Policy, AbstractEpisodeController)) or callable(p)):
                raise TypeError(f"{type(self).__name__}.run takes a list of policies (jaxrl_approx.Policy, "
                                f"feedback controllers u = c(x, t), or episode controllers such as RecedingHorizon), "
                                f"got an item of type {type(p).__name__}; for controls alone use "
                                "Policy.open_loop(us, xs).")
        if keys is not None:
            raise ValueError(f"{type(self).__name__} cannot be seeded: it draws its own noise afresh every trial; "
                             "pass keys=None (compare its trials with a statistical acceptance rule instead).")
        return [self._run_one(p) for p in policies]

    def _start(self, policy) -> np.ndarray:
        self.check_policy(policy)
        _check_controls(self, policy)
        return self._start_state(self._reset(), policy)

    @staticmethod
    def _start_state(x0, policy) -> np.ndarray:
        """``reset()``'s answer checked as the start state of ``policy``'s trial."""
        if _is_timestep(x0):
            raise ValueError(f"reset() returned a dm_control TimeStep, not a state. {_TIMESTEP_HINT}")
        if isinstance(x0, tuple):
            raise ValueError("reset() returned a tuple; it must return the state alone (a raw Gymnasium reset "
                             "returns (obs, info): wrap the environment in GymnasiumSystem instead).")
        x = np.asarray(x0, dtype=float)
        n = policy.xs.shape[-1] if isinstance(policy, Policy) else x.shape[-1]
        if x.ndim != 1 or x.shape[0] != n:
            raise ValueError(f"reset() returned a state of shape {x.shape}; the policy expects ({n},).")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"reset() returned a non-finite state {x.tolist()}; a trial cannot start there.")
        return x

    def _advance(self, u: np.ndarray, t: int, shape) -> tuple[np.ndarray | None, bool, dict]:
        try:
            x_next, done, info = _parse_step(self._step(u.copy()), t)
        except self.catch as e:  # noqa: B030 - a tuple of exception types
            return None, True, {"event": "raised", "error": f"{type(e).__name__}: {e}"}
        if np.iscomplexobj(x_next):
            raise ValueError(f"step(u) returned a complex state at step {t}; it must return real numbers.")
        x_next = np.asarray(x_next, dtype=float)
        if x_next.shape != shape:
            raise ValueError(f"step(u) returned a state of shape {x_next.shape}, expected {shape}.")
        return x_next, done, info

    def _box(self):
        lo = None if self.lower is None else jnp.asarray(self.lower)
        hi = None if self.upper is None else jnp.asarray(self.upper)
        return lo, hi

    def _run_one(self, policy) -> Outcome:
        episode = _Episode(self._start(policy), self.horizon)
        lo, hi = self._box()
        stateful = isinstance(policy, AbstractEpisodeController)
        state = policy.start(episode.x.copy()) if stateful else None
        for t in range(self.horizon):
            if stateful:  # the controller is Python: only the box is applied here
                u, state = policy.control(state, episode.x.copy(), t)
                u = _clip_numpy(np.asarray(u, dtype=float), t, self.lower, self.upper)
            else:
                u = np.asarray(_policy_control(policy, episode.x, np.asarray(t), lo, hi))  # NumPy in: no copies
            if episode.done_at is None:
                episode.advance(t, *self._advance(u, t, episode.x.shape))
            episode.record(u)
        if stateful and (summary := policy.finish(state)) is not None:
            episode.info = {**episode.info, "controller": summary}
        return episode.outcome()


class StepTimeout(TimeoutError):
    """A black box's ``reset()`` or ``step(u)`` did not return within its ``step_timeout``."""


class _TimedCalls:
    """Calls run one at a time in a daemon worker thread, each waited for at most ``timeout`` seconds."""

    def __init__(self, timeout: float):
        import queue
        import threading

        self.timeout, self.stuck = timeout, None
        self._jobs: queue.Queue = queue.Queue()
        threading.Thread(target=self._serve, name="BlackBoxSystem-step", daemon=True).start()

    def _serve(self) -> None:
        while True:
            fn, args, box, done = self._jobs.get()
            try:
                box["value"] = fn(*args)
            except BaseException as e:  # handed back to the caller's thread
                box["error"] = e
            done.set()

    def call(self, fn, args: tuple, what: str):
        import threading

        if self.stuck is not None:
            raise StepTimeout(f"this BlackBoxSystem is unusable: its {self.stuck} never returned; make a new one.")
        box, done = {}, threading.Event()
        self._jobs.put((fn, args, box, done))
        if not done.wait(self.timeout):
            self.stuck = what
            raise StepTimeout(f"{what} did not return within step_timeout={self.timeout:g} s; the system seems "
                              "stuck (check it, or give a longer step_timeout).")
        if "error" in box:
            raise box["error"]
        return box["value"]


class _Episode:
    """One trial of a black box as it is flown: states, controls, rewards, and how it ended."""

    def __init__(self, x0: np.ndarray, horizon: int):
        self.x, self.xs, self.us = x0, [x0], []
        self.rewards, self.done_at, self.info = np.full(horizon, np.nan), None, {}

    def advance(self, t: int, x_next: np.ndarray | None, done: bool, info: dict) -> None:
        """Step ``t`` flown: the next state (``None``: keep the last good one), whether it ended, its info."""
        self.x = self.x if x_next is None else x_next
        if "reward" in info:
            self.rewards[t] = float(info["reward"])
        if done:
            self.done_at = t + 1
        self.info = info

    def record(self, u: np.ndarray) -> None:
        self.us.append(u)
        self.xs.append(self.x)

    def outcome(self) -> Outcome:
        event = None if self.done_at is None else check_event(self.info.get("event", "terminated"), "info['event']")
        return Outcome(xs=np.stack(self.xs), us=np.stack(self.us), done_at=self.done_at, event=event,
                       rewards=self.rewards if np.isfinite(self.rewards).any() else None, info=self.info or None)


def _gym_step(observation_to_state, obs, reward, terminated, truncated, info) -> tuple[Any, bool, dict]:
    """A Gymnasium step as ``(x_next, done, info)``: the event from ``info`` or ``terminated``/``truncated``."""
    event = info.get("event", "terminated") if terminated else "truncated"
    return observation_to_state(obs), bool(terminated or truncated), {**info, "event": event, "reward": float(reward)}


def _check_time_limit(spec, horizon: int, allow_truncation: bool, where: str = "env.spec.max_episode_steps") -> int:
    """``horizon`` checked against the time limit ``spec.max_episode_steps`` (``where`` says where it comes from)."""
    limit = getattr(spec, "max_episode_steps", None)
    horizon = check_int(horizon, "horizon", what="control steps")
    if limit is not None and horizon > limit and not allow_truncation:
        raise ValueError(f"horizon {horizon} is beyond the environment's time limit of {limit} steps "
                         f"({where}), so every trial would be cut at step {limit}; pass "
                         f"horizon <= {limit}, or allow_truncation=True to accept the cut.")
    return horizon


def _run_seeded(system: BlackBoxSystem, policies: Sequence, keys) -> list[Outcome]:
    """Fly ``policies`` one at a time, trial ``i`` reset with the seed ``keys[i]`` gives (its last 31 bits), through
    the system's ``_episode_seed``; each outcome keeps its key."""
    keys = np.asarray(check_keys(keys, len(policies), "keys"))
    out = []
    for p, k in zip(policies, keys):
        system._episode_seed = int(k[1] & 0x7FFFFFFF)
        try:
            out.append(dataclasses.replace(system._run_one(p), key=_key_tuple(k)))
        finally:
            system._episode_seed = None
    return out


class GymnasiumSystem(BlackBoxSystem):
    """A Gymnasium environment as a real system, one trial at a time or several at once.

    ``terminated`` ends a trial with the event ``info.get("event", "terminated")``
    (an environment wrapper can set ``"success"`` or ``"crash"`` there),
    ``truncated`` with ``"truncated"``; every step's reward is recorded.

    With ``vector=n``, ``env`` is ``make_env()``, a function that builds a fresh
    environment, and a batch of policies (a line search's step sizes) is flown
    ``n`` at a time on ``n`` copies in a Gymnasium vector environment
    (``AsyncVectorEnv``, or ``SyncVectorEnv`` with ``asynchronous=False``):
    ``parallel`` is then true, so the default line search flies every step
    size of an iteration at once. Each sub-environment episode is one trial,
    reset with ``seed`` like the sequential system's, and recorded in the
    order of the batch; episodes may end at different steps (the
    environment's auto-reset episodes are never recorded). The outcomes equal
    the sequential system's on the same seed. A batch smaller than ``n``
    steps the spare sub-environments with the first policy's actions and
    records nothing of them. Call [`close`][jaxrl_approx.systems.GymnasiumSystem.close] when done (or let the
    process end).

    Args:
        env: a ``gymnasium.Env`` (or, with ``vector``, ``make_env() -> gymnasium.Env``).
        observation_to_state: map from an observation to the model's state ``(n,)``.
        control_to_action: map from a model control ``(m,)`` to an action.
        horizon: number of control steps, at most the environment's time limit
            (``env.spec.max_episode_steps``): a longer horizon would cut every
            trial short, and is refused unless ``allow_truncation``.
        seed: seed passed to ``env.reset`` at every trial, so trials start alike
            (an integer with ``vector``: the sub-environments must start alike), unless
            ``run`` is given keys: then each episode's own (one at a time).
        reset_options: ``options`` passed to ``env.reset``.
        lower, upper: actuator box in model controls.
        allow_truncation: accept a horizon beyond the time limit (trials then
            end with the event ``"truncated"``).
        vector: how many trials to fly at once (``None``: one at a time, on ``env``).
        asynchronous: with ``vector``, one sub-process per copy (``AsyncVectorEnv``)
            or all in this process (``SyncVectorEnv``, no speed-up; for tests).
        context: with ``vector``, the ``multiprocessing`` start method of
            ``AsyncVectorEnv`` (``None``: the platform's default; ``"spawn"``
            when this process must not fork).
    """

    def __init__(self, env, observation_to_state: Callable, control_to_action: Callable, horizon: int,
                 seed: int | None = 0, reset_options: dict | None = None, lower=None, upper=None,
                 allow_truncation: bool = False, *, vector: int | None = None, asynchronous: bool = True,
                 context: str | None = None):
        space = getattr(env, "action_space", None)
        if type(space).__name__ in ("Discrete", "MultiDiscrete", "MultiBinary"):
            raise ValueError(f"the environment's action space is {space}: DDP needs continuous actions (a Box); "
                             "use the environment's continuous variant (for LunarLander, continuous=True).")
        self.vector = None if vector is None else check_int(vector, "vector", what="sub-environments")
        if self.vector is not None and not isinstance(seed, (int, np.integer)):
            raise ValueError(f"vector={vector} needs seed= an integer, got {seed!r}: every sub-environment is reset "
                             "with it, so that the trials flown at once start alike (and as the sequential system's).")
        self.env, self.seed, self.reset_options = env, seed, reset_options
        self.observation_to_state, self.control_to_action = observation_to_state, control_to_action
        self.vector_env = None if self.vector is None else make_vector_env(env, self.vector, asynchronous, context)
        self.parallel = self.vector is not None
        self.flies_controllers = self.vector is None
        self._x0 = None
        spec = getattr(env, "spec", None) if self.vector is None else self.vector_env.get_attr("spec")[0]
        horizon = _check_time_limit(spec, horizon, allow_truncation)

        self._episode_seed = None

        def reset():
            obs, _ = env.reset(seed=seed if self._episode_seed is None else self._episode_seed, options=reset_options)
            return observation_to_state(obs)

        def step(u):
            return _gym_step(observation_to_state, *env.step(control_to_action(u)))

        super().__init__(reset, step, horizon, lower, upper)

    seedable = True

    def run(self, policies: Sequence, keys=None) -> list[Outcome]:
        """Fly each policy once: in turn, or with ``vector=n`` ``n`` at a time. With ``keys`` (one
        ``jax.random`` key per policy) episode ``i`` is reset with the seed ``keys[i]`` gives (its last 31
        bits), so a key repeats an episode; keyed episodes are flown one at a time."""
        if keys is not None:
            return self._run_keyed(policies, keys)
        if self.vector is None:
            return super().run(policies)
        policies, n = list(policies), self.vector
        return [oc for i in range(0, len(policies), n) for oc in self._run_together(policies[i:i + n])]

    def close(self) -> None:
        """Close the environment (the vector environment and its sub-processes)."""
        (self.env if self.vector_env is None else self.vector_env).close()

    def _vector_starts(self, policies) -> list[_Episode]:
        """Reset every sub-environment with the seed; one episode per policy, all starting alike."""
        obs, _ = self.vector_env.reset(seed=[int(self.seed)] * self.vector, options=self.reset_options)
        starts = [np.asarray(self.observation_to_state(o), dtype=float)
                  for o in unbatch(self.vector_env.observation_space, obs)]
        first = starts[0] if self._x0 is None else self._x0
        if not all(x.shape == first.shape and np.array_equal(x, first) for x in starts):
            raise ValueError(f"reset(seed={self.seed}) started the sub-environments (or this batch and the first) in "
                             "different states: the environment's reset does not follow its seed (it should call "
                             "super().reset(seed=seed) and draw from self.np_random), so trials flown at once would "
                             "not start alike. Fix its reset, or use the sequential GymnasiumSystem (vector=None).")
        self._x0 = first
        return [_Episode(self._start_state(x, p), self.horizon) for x, p in zip(starts, policies)]

    def _step_together(self, t: int, episodes: list[_Episode], us: list[np.ndarray]) -> None:
        """Step ``t`` on every sub-environment; the episodes still running take their step."""
        live = [i for i, e in enumerate(episodes) if e.done_at is None]
        if not live:
            return
        actions = [self.control_to_action(us[i]) for i in range(len(episodes))]
        actions += [actions[0]] * (self.vector - len(actions))
        obs, rewards, terminated, truncated, infos = self.vector_env.step(batch(self.vector_env, actions))
        obs = unbatch(self.vector_env.observation_space, obs)
        for i in live:
            x_next, done, info = _gym_step(self.observation_to_state, obs[i], rewards[i], bool(terminated[i]),
                                           bool(truncated[i]), sub_info(infos, i))
            x_next = np.asarray(x_next, dtype=float)
            if x_next.shape != episodes[i].x.shape:
                raise ValueError(f"observation_to_state returned a state of shape {x_next.shape}, expected "
                                 f"{episodes[i].x.shape}.")
            episodes[i].advance(t, x_next, done, info)

    def _run_together(self, policies: list) -> list[Outcome]:
        _refuse_episode_controllers(policies, "GymnasiumSystem(vector=...)")
        for p in policies:
            self.check_policy(p)
            _check_controls(self, p)
        episodes = self._vector_starts(policies)
        lo, hi = self._box()
        stacked = stack_policies(policies) if all(isinstance(p, Policy) for p in policies) else None
        for t in range(self.horizon):
            if stacked is not None:
                us = list(np.asarray(_policy_controls(stacked, np.stack([e.x for e in episodes]), np.asarray(t), lo,
                                                      hi)))
            else:
                us = [np.asarray(_policy_control(p, e.x, np.asarray(t), lo, hi)) for p, e in zip(policies, episodes)]
            self._step_together(t, episodes, us)
            for e, u in zip(episodes, us):
                e.record(u)
        return [e.outcome() for e in episodes]

    def _run_keyed(self, policies: Sequence, keys) -> list[Outcome]:
        if self.vector is not None:
            raise ValueError("keys= are not supported with vector=: the sub-environments are reset with the one "
                             "seed; use the sequential GymnasiumSystem (vector=None) to seed each episode.")
        return _run_seeded(self, policies, keys)
