r"""Physics engines as real systems: a dm_control task, or a plain MuJoCo model.

Both are [`BlackBoxSystem`][jaxrl_approx.systems.BlackBoxSystem] s (one trial at a time, the same
episode loop, rewards and events), so the [`TrialRecorder`][jaxrl_approx.systems.TrialRecorder]
counts and stores their trials like any other.

- [`DmControlSystem`][jaxrl_approx.systems.DmControlSystem]: a ``dm_control.rl.control.Environment`` (a suite task,
  ``suite.load("cartpole", "swingup")``, or ``"cartpole/swingup"``). The state is
  read from ``env.physics`` (``qpos`` then ``qvel``, or a ``state(physics)``
  function); every trial re-seeds the task's ``RandomState`` (``env.task.random``)
  before ``env.reset()``, so every trial starts alike (``fresh=True``: each trial
  is re-seeded from a key of the system's own stream, so each draws another start,
  reproducibly); the action is clipped to the
  action spec; each step's reward is recorded and ``TimeStep.last()`` ends the
  trial (``"truncated"`` at the time limit, ``"terminated"`` when the task ends it).
- [`MujocoSystem`][jaxrl_approx.systems.MujocoSystem]: a ``mujoco.MjModel`` (or an MJCF file or string): every
  trial sets ``qpos, qvel`` to ``x0``, each control is written to ``data.ctrl`` and
  held for ``frame_skip`` calls of ``mj_step``; an optional ``crashed(x)`` ends a
  trial (event ``"crash"``) and a simulation MuJoCo finds unstable ends it with
  ``"raised"``.

MuJoCo and dm_control are imported when an adapter is built (the optional extra
``pip install 'jaxrl_approx[mujoco]'``); no rendering is needed: ``MUJOCO_GL`` is
set to ``"disable"`` when unset before dm_control is imported here (set it
yourself before you import dm_control first).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ..core import check_int, check_real
from ._systems import BlackBoxSystem, Outcome, _check_time_limit, _KeyStream, _run_seeded

_EXTRA = "pip install 'jaxrl_approx[mujoco]'"


def _import_mujoco():
    try:
        import mujoco
    except ImportError as e:
        raise ImportError(f"this adapter needs MuJoCo, which is not installed ({e}); {_EXTRA}") from None
    return mujoco


def _import_control():
    """dm_control's ``control`` module, with rendering turned off first when ``MUJOCO_GL`` is unset."""
    os.environ.setdefault("MUJOCO_GL", "disable")
    try:
        from dm_control.rl import control
    except ImportError as e:
        raise ImportError(f"DmControlSystem needs dm_control, which is not installed ({e}); {_EXTRA}") from None
    return control


def _load_suite(name: str, task_kwargs, environment_kwargs):
    _import_control()
    from dm_control import suite

    domain, _, task = name.partition("/")
    if (domain, task) not in suite.ALL_TASKS:
        raise ValueError(f"env={name!r} is not a dm_control suite task; name one as 'domain/task', for example "
                         f"'cartpole/swingup' or 'pendulum/swingup' (dm_control.suite.ALL_TASKS lists them).")
    return suite.load(domain, task, task_kwargs=task_kwargs, environment_kwargs=environment_kwargs)


def qpos_qvel(physics) -> np.ndarray:
    """A dm_control physics' state ``(nq + nv,)``: ``qpos`` then ``qvel`` (a copy)."""
    return np.concatenate([np.asarray(physics.data.qpos, dtype=float), np.asarray(physics.data.qvel, dtype=float)])


def _spec_box(spec) -> tuple[np.ndarray | None, np.ndarray | None]:
    if len(spec.shape) != 1:
        raise ValueError(f"the environment's action spec has shape {spec.shape}; DmControlSystem flies flat actions "
                         "(m,): flatten the action in a wrapper environment.")
    if not hasattr(spec, "minimum"):
        return None, None
    return (np.broadcast_to(np.asarray(spec.minimum, dtype=float), spec.shape).copy(),
            np.broadcast_to(np.asarray(spec.maximum, dtype=float), spec.shape).copy())


def _inside(bounds, name: str, limit, lowest: bool, what: str):
    """User ``bounds`` checked against the engine's own ``limit`` (the engine clips there), or ``limit`` itself."""
    if bounds is None:
        return limit
    b = np.asarray(bounds, dtype=float)
    m = limit.shape[-1] if limit is not None else None
    if b.ndim not in (1, 2) or (m is not None and b.shape[-1] != m):
        raise ValueError(f"{name} has shape {b.shape}, but {what} has {m} control(s): give {name} of shape ({m},) "
                         f"or (H, {m}), one bound per control in the order of {what}.")
    if limit is not None:
        beyond = np.any(b < limit) if lowest else np.any(b > limit)
        if beyond:
            raise ValueError(f"{name} = {b.tolist()} reaches beyond {what}'s limits {limit.tolist()}, where the "
                             f"engine clips the control, so the recorded controls would not be the applied ones; give "
                             f"{name} inside those limits (or leave it out to use them).")
    return b


class DmControlSystem(_KeyStream, BlackBoxSystem):
    """A dm_control environment as the real system (see the module docstring).

    Args:
        env: a ``dm_control.rl.control.Environment`` (for example ``suite.load("cartpole", "swingup")``), or a
            suite task's name ``"domain/task"``, loaded here with ``task_kwargs`` and ``environment_kwargs``.
        horizon: number of control steps ``H``, at most the environment's time limit in steps (a longer one is
            refused unless ``allow_truncation``).
        seed: the seed the task's ``RandomState`` (``env.task.random``) is re-seeded with before every trial's
            reset, so every trial starts alike (default 0); ``run(policies, keys=...)`` seeds each trial from its
            key instead (``seedable``). With ``fresh``, the seed of the system's stream of keys.
        fresh: let every trial start afresh: each reset re-seeds the task's ``RandomState`` from a key drawn from
            the system's own stream (seeded by ``seed``), so every trial draws another start (and any per-step
            noise the task draws), a run repeats with the same ``seed``, and a resumed run draws what the run it
            continues would have drawn (the trial records its key). Trials that start away from the problem's
            ``x0`` are flagged.
        state: ``state(physics) -> x`` ``(n,)``, the model's state read from ``env.physics`` (default: ``qpos``
            then ``qvel``, [`qpos_qvel`][jaxrl_approx.systems.qpos_qvel]).
        lower, upper: the actuator box in actions, ``(m,)`` or ``(H, m)``, inside the action spec (default: the
            action spec's ``minimum`` and ``maximum``). Every action is clipped to the spec before it is applied.
        allow_truncation: accept a horizon beyond the time limit (trials then end with ``"truncated"``).
        start_tolerance, strict: how far a trial's first state may lie from the problem's ``x0`` before the
            trial is flagged, and whether that is an error ([`TrialRecorder`][jaxrl_approx.systems.TrialRecorder]).
        deterministic: whether the same policy flies the same way every trial, so that a learner needs no trial to
            find out (``NoiseCheck`` flies ``pi_0`` once). Default: true unless ``fresh``. MuJoCo's physics is
            deterministic, and the task's ``RandomState``, re-seeded before every reset, is what the suite's tasks
            draw their starts and any per-step noise from (dm_control's own action-noise wrapper too). Pass
            ``False`` for an environment that draws randomness elsewhere (its own generator, ``np.random``).
        task_kwargs, environment_kwargs: with a task's name, what ``suite.load`` passes to the task (for
            example ``{"time_limit": 5}``) and to the environment.
    """

    def __init__(self, env, horizon: int, *, seed: int | None = None, fresh: bool = False,
                 state: Callable | None = None, lower=None, upper=None, allow_truncation: bool = False,
                 start_tolerance: float = 1e-6, strict: bool = False, deterministic: bool | None = None,
                 task_kwargs: dict | None = None, environment_kwargs: dict | None = None):
        control = _import_control()
        if isinstance(env, str):
            env = _load_suite(env, task_kwargs, environment_kwargs)
        elif task_kwargs is not None or environment_kwargs is not None:
            raise TypeError("task_kwargs and environment_kwargs are for a suite task given by name (env="
                            "'cartpole/swingup'); pass them to suite.load yourself for an environment you built.")
        if not isinstance(env, control.Environment):
            raise TypeError(f"env must be a dm_control.rl.control.Environment (for example dm_control.suite.load("
                            f"'cartpole', 'swingup')) or a suite task's name 'domain/task', got {type(env).__name__}; "
                            "a Gymnasium environment goes to GymnasiumSystem, two plain callables to BlackBoxSystem.")
        self.env, self.fresh = env, bool(fresh)
        self.seed = self._check_seed(env, seed, self.fresh)
        self.state = qpos_qvel if state is None else state
        self._spec = env.action_spec()
        self._action_box = _spec_box(self._spec)
        lower = _inside(lower, "lower", self._action_box[0], True, "the action spec")
        upper = _inside(upper, "upper", self._action_box[1], False, "the action spec")
        self.time_limit = None if math.isinf(env._step_limit) else math.ceil(env._step_limit)
        horizon = _check_time_limit(SimpleNamespace(max_episode_steps=self.time_limit), horizon, allow_truncation,
                                    "the task's time_limit over env.control_timestep()")
        self._episode_seed = None
        self.seedable = True  # keys seed the trials; a fresh system draws them from its own stream
        if self.fresh:
            self._start_stream(self.seed)
        if deterministic is not None and not isinstance(deterministic, (bool, np.bool_)):
            raise TypeError(f"deterministic must be True, False or None (true unless fresh), got {deterministic!r}.")
        if deterministic and self.fresh:
            raise ValueError("deterministic=True with fresh=True: a fresh system draws every trial's start afresh, so "
                             "the same policy does not fly the same way twice; pass one of them.")
        self.deterministic = not self.fresh if deterministic is None else bool(deterministic)
        self.events = ("terminated", "truncated")
        self.start_tolerance = check_real(start_tolerance, "start_tolerance", low=0.0)
        self.strict = bool(strict)
        super().__init__(self._reset_env, self._step_env, horizon, lower, upper)

    @staticmethod
    def _check_seed(env, seed, fresh: bool) -> int:
        if not isinstance(getattr(env.task, "random", None), np.random.RandomState):
            raise TypeError(f"the task {type(env.task).__name__} has no numpy RandomState at env.task.random to "
                            f"re-seed before each trial{' from its key' if fresh else ''}; build the task with "
                            "random=<seed> (dm_control's Task(random=...)) so that it draws from one.")
        return 0 if seed is None else check_int(seed, "seed", minimum=0, maximum=2**32 - 1)

    def _reset_env(self) -> np.ndarray:
        self.env.task.random.seed(self.seed if self._episode_seed is None else self._episode_seed)
        self.env.reset()
        return np.array(self.state(self.env.physics), dtype=float)

    def _step_env(self, u: np.ndarray):
        lo, hi = self._action_box
        action = np.asarray(u if lo is None else np.clip(u, lo, hi), dtype=self._spec.dtype)
        ts = self.env.step(action)
        info = {"reward": float(ts.reward), "discount": None if ts.discount is None else float(ts.discount)}
        if ts.last():
            limited = self.env._step_count >= self.env._step_limit
            info["event"] = "truncated" if limited else "terminated"
        return np.array(self.state(self.env.physics), dtype=float), bool(ts.last()), info

    def start_state(self, seed: int | None = None) -> np.ndarray:
        """The state a trial starts from (re-seeded with ``seed``, default the system's): the ``x0`` to plan
        from. A reset of the environment, not a trial."""
        if self.fresh:
            raise ValueError("a fresh system (fresh=True) draws every start afresh: it has no one start state. "
                             "Build it with seed= instead.")
        self._episode_seed = None if seed is None else check_int(seed, "seed", minimum=0, maximum=2**32 - 1)
        try:
            return self._reset_env()
        finally:
            self._episode_seed = None

    def run(self, policies: Sequence, keys=None) -> list[Outcome]:
        """Fly each policy once, every trial re-seeded with ``seed`` (a ``fresh`` system: with a key of its own
        stream); with ``keys`` (one ``jax.random`` key per policy) trial ``i`` with the seed ``keys[i]`` gives
        (its last 31 bits), so a key repeats it. Each outcome keeps the key it was seeded from (``None`` when
        none was: a trial re-seeded with ``seed``)."""
        if keys is None and self.fresh:
            keys = self.draw_keys(len(policies))
        if keys is None:
            return super().run(policies)
        return _run_seeded(self, policies, keys)


class _Unstable(RuntimeError):
    """MuJoCo found the simulation unstable (it reset the data, or zeroed a bad control)."""


#: MuJoCo's warnings that mean the step did not happen as asked (a non-finite or huge control, position,
#: velocity or acceleration; MuJoCo then zeroes the control or resets the data).
_BAD = ("mjWARN_BADCTRL", "mjWARN_BADQPOS", "mjWARN_BADQVEL", "mjWARN_BADQACC")


def _load_model(mujoco, model):
    if isinstance(model, mujoco.MjModel):
        return model
    if isinstance(model, mujoco.MjData):
        return model.model
    if isinstance(model, os.PathLike) or (isinstance(model, str) and not model.lstrip().startswith("<")):
        path = Path(model)
        if not path.is_file():
            raise FileNotFoundError(f"model={str(model)!r} is neither an MJCF file nor an XML string (an XML string "
                                    "starts with '<'); give a path to an existing .xml file, the XML, or an MjModel.")
        return mujoco.MjModel.from_xml_path(str(path))
    if isinstance(model, str):
        return mujoco.MjModel.from_xml_string(model)
    raise TypeError(f"model must be a mujoco.MjModel, an MjData, an MJCF path or an XML string, got "
                    f"{type(model).__name__}.")


def _ctrl_box(model) -> np.ndarray | None:
    """``ctrlrange`` of the control-limited actuators (``(nu, 2)``; ±inf where not limited), or ``None``."""
    limited = np.asarray(model.actuator_ctrllimited, dtype=bool)
    if not limited.any():
        return None
    box = np.asarray(model.actuator_ctrlrange, dtype=float).copy()
    box[~limited] = (-np.inf, np.inf)
    return box


def _check_crashed(crashed, x0):
    if crashed is None:
        return None
    if not callable(crashed):
        raise TypeError(f"crashed must be a function crashed(x) -> bool, got {type(crashed).__name__}.")
    first = np.asarray(crashed(x0))
    if first.shape != () or first.dtype != bool:
        raise ValueError(f"crashed(x) must return one boolean for a state of shape {x0.shape}, got shape "
                         f"{first.shape} and dtype {first.dtype}.")
    return crashed


class MujocoSystem(BlackBoxSystem):
    """A MuJoCo model as the real system: the state ``x = (qpos, qvel)`` ``(nq + nv,)``.

    Every trial resets the data (``mj_resetData``: time, activations and warnings back to zero), sets
    ``qpos, qvel`` to ``x0`` and calls ``mj_forward``; each control ``u`` ``(nu,)`` is written to
    ``data.ctrl`` and held for ``frame_skip`` calls of ``mj_step``. The system is deterministic: every trial
    from ``x0`` with the same controls is the same, and ``keys`` are refused.

    Args:
        model: a ``mujoco.MjModel``, an ``MjData`` (its model), the path of an MJCF file, or the XML itself.
        horizon: number of control steps ``H``.
        x0: the start state ``(nq + nv,)`` (default: the model's ``qpos0`` at rest).
        frame_skip: physics steps per control step (the control period is ``frame_skip * opt.timestep``).
        lower, upper: the actuator box, ``(nu,)`` or ``(H, nu)``, inside the ``ctrlrange`` of control-limited
            actuators (default: those ranges, unbounded where an actuator is not limited; ``None`` when none is).
        crashed: optional ``crashed(x) -> bool``: the trial ends (event ``"crash"``) at the first crashed state,
            which is then held.
        start_tolerance, strict: how far a trial's first state may lie from the problem's ``x0`` before the
            trial is flagged, and whether that is an error ([`TrialRecorder`][jaxrl_approx.systems.TrialRecorder]).
    """

    seedable = False
    deterministic = True

    def __init__(self, model, horizon: int, x0=None, *, frame_skip: int = 1, lower=None, upper=None,
                 crashed: Callable | None = None, start_tolerance: float = 1e-6, strict: bool = False):
        mujoco = _import_mujoco()
        self._mujoco = mujoco
        self.model = _load_model(mujoco, model)
        self.data = mujoco.MjData(self.model)
        nq, nv, nu = self.model.nq, self.model.nv, self.model.nu
        if nu == 0:
            raise ValueError("the model has no actuators (model.nu = 0), so no control reaches it; add an "
                             "<actuator> (for example <motor joint=... gear=...>) to the MJCF.")
        self.frame_skip = check_int(frame_skip, "frame_skip", what="physics steps per control")
        self.x0 = self._check_x0(x0, nq, nv)
        box = _ctrl_box(self.model)
        lower = _inside(lower, "lower", None if box is None else box[:, 0], True, f"the model's {nu} actuator(s)")
        upper = _inside(upper, "upper", None if box is None else box[:, 1], False, f"the model's {nu} actuator(s)")
        for name, b in (("lower", lower), ("upper", upper)):
            if b is not None and np.shape(b)[-1] != nu:
                raise ValueError(f"{name} has {np.shape(b)[-1]} control(s) per step, but the model has {nu} "
                                 f"actuator(s) (model.nu = {nu}): give one bound per actuator, in the order of the "
                                 f"MJCF's <actuator> block, shape ({nu},) or (H, {nu}).")
        self.crashed = _check_crashed(crashed, self.x0)
        self.events = ("crash", "raised") if crashed is not None else ("raised",)
        self.start_tolerance = check_real(start_tolerance, "start_tolerance", low=0.0)
        self.strict = bool(strict)
        super().__init__(self._reset_data, self._step_data, horizon, lower, upper, catch=(_Unstable,))

    def _check_x0(self, x0, nq: int, nv: int) -> np.ndarray:
        if x0 is None:
            return np.concatenate([np.asarray(self.model.qpos0, dtype=float), np.zeros(nv)])
        x0 = np.array(x0, dtype=float)
        if x0.shape != (nq + nv,):
            raise ValueError(f"x0 has shape {x0.shape}, but the model's state (qpos, qvel) has nq + nv = {nq} + {nv} "
                             f"= {nq + nv} entries: give x0 of shape ({nq + nv},).")
        if not np.all(np.isfinite(x0)):
            raise ValueError("x0 must be finite.")
        return x0

    @property
    def dt(self) -> float:
        """The control period in seconds: ``frame_skip * model.opt.timestep``."""
        return self.frame_skip * float(self.model.opt.timestep)

    def state(self) -> np.ndarray:
        """The data's state now: ``qpos`` then ``qvel`` (a copy)."""
        return np.concatenate([self.data.qpos, self.data.qvel]).astype(float)

    def _reset_data(self) -> np.ndarray:
        mj, nq = self._mujoco, self.model.nq
        mj.mj_resetData(self.model, self.data)
        self.data.qpos[:], self.data.qvel[:] = self.x0[:nq], self.x0[nq:]
        mj.mj_forward(self.model, self.data)
        return self.state()

    def _step_data(self, u: np.ndarray):
        mj = self._mujoco
        self.data.ctrl[:] = u
        mj.mj_step(self.model, self.data, nstep=self.frame_skip)
        for name in _BAD:
            warning = self.data.warning[int(getattr(mj.mjtWarning, name))]
            if warning.number > 0:
                raise _Unstable(f"MuJoCo found the simulation unstable ({name}, index {warning.lastinfo}) within "
                                f"{self.frame_skip} physics step(s) and reset its data or the control; the last good "
                                "state is held")
        x = self.state()
        if self.crashed is not None and bool(np.asarray(self.crashed(x))):
            return x, True, {"event": "crash"}
        return x

    def run(self, policies: Sequence, keys=None) -> list[Outcome]:
        """Fly each policy once from ``x0`` (``keys`` are refused: the system is deterministic)."""
        if keys is not None:
            raise ValueError("keys were given, but a MujocoSystem is deterministic: every trial from x0 with the same "
                             "controls is the same; pass keys=None.")
        return super().run(policies)
