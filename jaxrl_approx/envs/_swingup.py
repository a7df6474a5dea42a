"""dm_control's swing-ups as problems: crude textbook models, the task's cost and its success test.

The real systems are dm_control suite tasks (MuJoCo), flown through
[`DmControlSystem`][jaxrl_approx.systems.DmControlSystem]: ``cartpole``/``swingup`` (RK4 at 0.01 s, force ``10 u``, the
pole a 0.1 kg capsule of length 1 on a 1 kg cart, hanging at the start), ``pendulum``/``swingup`` (MuJoCo's
semi-implicit Euler at 0.02 s, torque ``u`` against a gravity moment of up to 4.9 N m, a 1 kg ball at 0.5 m, a
random start angle; 500 steps, 10 s: from rest at the bottom the torque limit allows a swing-up only after several
pumping swings, and a swing that arrives with a little too much or too little energy is not caught and must come
round again) and ``acrobot``/``swingup`` (RK4 at 0.01 s, torque ``2 u`` at the elbow, two 1 kg capsules of
length 1, random start angles); ``|u| <= 1`` everywhere, angle 0 upright, the state ``(qpos, qvel)``.

The crude models are what a user writes from a textbook (cart-pole: Barto, Sutton & Anderson 1983; pendulum: a
point mass; acrobot: two uniform rods, the manipulator equations), explicit Euler at the control step, no
damping, their masses and lengths 20-30 % off (``SWINGUPS``), every parameter a leaf marked ``learnable`` (the
acrobot's ``textbook_off_substeps``: the same equations and values by 5 Euler steps per control step, with a
damping leaf from zero; the pendulum's ``textbook_off_semi_implicit``: semi-implicit Euler; every task's
``textbook_off_2nd``: ``textbook_off`` with a learnable second-order correction of its Euler step,
``SecondOrderCorrection``, the acrobot's with a damping leaf from zero). The second kind,
``mjx_off``, is the task's own XML through MJX with the same kind of errors and no damping; the cart-pole's and
the acrobot's ``mjx_off_euler`` is that XML stepped by MuJoCo's (semi-implicit) Euler instead of RK4 and, for the
cart-pole, without the constraint solver (its slider's end stops), which compiles in a fraction of the time (the
cart-pole's ``mjx_off_euler_2nd``: that model with the second-order correction).
The cost is ``1 - cos`` of the angles with small speed and effort terms (cart-pole: also the cart's position),
100 times at the end; a flight succeeds when the task's upright test holds at every step of its last second.

dm_control is imported only when a system is made or a start state read.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..core import ControlProblem
from ..learning import SecondOrderCorrection
from ._mjx import mjx_parameters

G = 9.81


def _leaf():
    return eqx.field(converter=jnp.asarray)


class TextbookCartPole(eqx.Module):
    """The textbook cart-pole (Barto, Sutton & Anderson 1983; Florian 2007, frictionless), state
    ``(x, theta, x_dot, theta_dot)`` (theta 0 upright, positive towards +x as MuJoCo's hinge about +y), control
    ``u`` (force ``gain * u``), explicit Euler at ``dt``; the four parameters are leaves.

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxrl_approx.envs import TextbookCartPole
        >>> x = TextbookCartPole(1.0, 0.1, 0.5, 10.0)(jnp.array([0.0, 0.1, 0.0, 0.0]), jnp.zeros(1), 0)
        >>> bool(x[3] > 0)   # tilted, the pole starts to fall further
        True
    """

    mc: jax.Array = _leaf()
    mp: jax.Array = _leaf()
    l: jax.Array = _leaf()  # noqa: E741 - the textbook's half-length
    gain: jax.Array = _leaf()
    dt: float = eqx.field(static=True, default=0.01)

    def __call__(self, x, u, t):
        _, th, xd, thd = x
        total = self.mc + self.mp
        s, c = jnp.sin(th), jnp.cos(th)
        tmp = (self.gain * u[0] + self.mp * self.l * thd ** 2 * s) / total
        thdd = (G * s - c * tmp) / (self.l * (4.0 / 3.0 - self.mp * c ** 2 / total))
        xdd = tmp - self.mp * self.l * thdd * c / total
        return x + self.dt * jnp.stack([xd, thd, xdd, thdd])


class TextbookPendulum(eqx.Module):
    """The textbook pendulum, a point mass ``m`` on a massless rod ``l``, state ``(theta, theta_dot)`` (0
    upright), torque ``gain * u``, explicit Euler at ``dt``; ``damping`` (N m s/rad) is 0 in the crude model
    (a term it leaves out, which a fit of that leaf finds from zero); the parameters are leaves.

    Only ``g / l``, ``gain / (m l^2)`` and ``damping / (m l^2)`` shape a flight: of ``m``, ``l``, ``gain`` and
    ``damping`` a fit identifies three combinations (its regulariser holds the fourth near its start).
    """

    m: jax.Array = _leaf()
    l: jax.Array = _leaf()  # noqa: E741
    gain: jax.Array = _leaf()
    damping: jax.Array = eqx.field(converter=jnp.asarray, default=0.0)
    dt: float = eqx.field(static=True, default=0.02)
    #: ``False``: explicit Euler (the angle steps with the old speed); ``True``: semi-implicit (symplectic) Euler,
    #: the angle steps with the new speed, as MuJoCo's ``Euler`` integrator does. Explicit Euler adds energy to a
    #: swing, about ``(omega dt)^2`` of it per step (0.8 % at 0.02 s for this pendulum, 1.5 times in a second).
    semi_implicit: bool = eqx.field(static=True, default=False)

    def __call__(self, x, u, t):
        torque = self.gain * u[0] - self.damping * x[1]
        thdd = G / self.l * jnp.sin(x[0]) + torque / (self.m * self.l ** 2)
        w = x[1] + self.dt * thdd
        return jnp.stack([x[0] + self.dt * (w if self.semi_implicit else x[1]), w])


class TextbookAcrobot(eqx.Module):
    """The textbook acrobot: two uniform rods (masses ``m1, m2``, lengths ``l1, l2``), the shoulder free and the
    torque ``gain * u`` at the elbow, state ``(q1, q2, q1_dot, q2_dot)`` (q1 the upper link from upright, q2 the
    elbow's relative angle), the manipulator equations ``M(q) q'' + C(q, q') + dV/dq = (0, gain u)``, Euler at
    ``dt``, no damping; the five parameters are leaves.

    ``damping`` (N m s/rad, on both joints): ``None`` (default), no damping term; a number, a damping term and a
    leaf (``0.0``: the term the crude model leaves out, for a fit to find from zero, as the pendulum's).
    ``substeps`` Euler steps of ``dt / substeps`` make one control step (the control held), each explicit, or with
    ``semi_implicit`` symplectic: the angles step with the new speeds, as MuJoCo's ``Euler`` integrator does.
    """

    m1: jax.Array = _leaf()
    m2: jax.Array = _leaf()
    l1: jax.Array = _leaf()
    l2: jax.Array = _leaf()
    gain: jax.Array = _leaf()
    damping: jax.Array | None = eqx.field(converter=lambda v: None if v is None else jnp.asarray(v), default=None)
    dt: float = eqx.field(static=True, default=0.01)
    semi_implicit: bool = eqx.field(static=True, default=False)
    substeps: int = eqx.field(static=True, default=1)

    def __check_init__(self):
        if not isinstance(self.substeps, int) or isinstance(self.substeps, bool) or self.substeps < 1:
            raise ValueError(f"substeps must be a positive int (Euler steps per control step), got {self.substeps!r}.")

    def accelerations(self, x, u):
        """``q''`` of the manipulator equations at state ``x`` under control ``u``."""
        q1, q2, w1, w2 = x
        c1, c2 = 0.5 * self.l1, 0.5 * self.l2
        i1, i2 = self.m1 * self.l1 ** 2 / 12, self.m2 * self.l2 ** 2 / 12
        cos2, h = jnp.cos(q2), self.m2 * self.l1 * c2 * jnp.sin(q2)
        m11 = i1 + i2 + self.m1 * c1 ** 2 + self.m2 * (self.l1 ** 2 + c2 ** 2 + 2 * self.l1 * c2 * cos2)
        m12 = i2 + self.m2 * (c2 ** 2 + self.l1 * c2 * cos2)
        m22 = i2 + self.m2 * c2 ** 2
        g2 = -G * self.m2 * c2 * jnp.sin(q1 + q2)  # dV/dq (V the potential, z up)
        g1 = -G * (self.m1 * c1 + self.m2 * self.l1) * jnp.sin(q1) + g2
        r1 = h * (2 * w1 * w2 + w2 ** 2) - g1
        r2 = self.gain * u[0] - h * w1 ** 2 - g2
        if self.damping is not None:
            r1, r2 = r1 - self.damping * w1, r2 - self.damping * w2
        det = m11 * m22 - m12 ** 2
        return jnp.stack([(m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det])

    def __call__(self, x, u, t):
        h = self.dt / self.substeps

        def step(_, x):
            w = x[2:] + h * self.accelerations(x, u)
            return jnp.concatenate([x[:2] + h * (w if self.semi_implicit else x[2:]), w])

        return step(0, x) if self.substeps == 1 else jax.lax.fori_loop(0, self.substeps, step, x)


def _upright_cost(angles, speeds, u, extra=0.0):
    return jnp.sum(1.0 - jnp.cos(angles)) + 1e-3 * jnp.sum(speeds ** 2) + 1e-2 * jnp.sum(u ** 2) + extra


def cartpole_running(x, u, t):
    """The cart-pole's running cost: ``1 - cos theta``, ``0.1 x^2``, ``1e-3`` speeds squared, ``1e-2 u^2``."""
    return _upright_cost(x[1:2], x[2:], u, 0.1 * x[0] ** 2)


def cartpole_terminal(x):
    return 100.0 * ((1.0 - jnp.cos(x[1])) + 0.1 * x[0] ** 2 + 0.01 * (x[2] ** 2 + x[3] ** 2))


def balance_running(x, u, t):
    """A cart-pole balance's running cost: ``theta^2`` (not ``1 - cos``: a plan that lets the pole spin round
    pays for every turn), ``0.1 x^2``, ``1e-3`` speeds squared, ``1e-2 u^2``."""
    return x[1] ** 2 + 0.1 * x[0] ** 2 + 1e-3 * jnp.sum(x[2:] ** 2) + 1e-2 * jnp.sum(u ** 2)


def balance_terminal(x):
    return 100.0 * (x[1] ** 2 + 0.1 * x[0] ** 2 + 0.01 * (x[2] ** 2 + x[3] ** 2))


def pendulum_running(x, u, t):
    """The pendulum's running cost: ``1 - cos theta``, ``1e-3 theta_dot^2``, ``1e-2 u^2``."""
    return _upright_cost(x[:1], x[1:], u)


def pendulum_terminal(x):
    return 100.0 * ((1.0 - jnp.cos(x[0])) + 0.01 * x[1] ** 2)


def _acrobot_leaves(m):
    """The acrobot's learnable leaves: ``m1, m2, l1, l2, gain``, and ``damping`` where the model has the term."""
    return (m.m1, m.m2, m.l1, m.l2, m.gain) + (() if m.damping is None else (m.damping,))


def acrobot_running(x, u, t):
    """The acrobot's running cost: ``1 - cos`` of both links' angles from upright, speeds and effort."""
    return _upright_cost(jnp.stack([x[0], x[0] + x[1]]), x[2:], u)


def acrobot_terminal(x):
    return 100.0 * ((1.0 - jnp.cos(x[0])) + (1.0 - jnp.cos(x[0] + x[1])) + 0.01 * (x[2] ** 2 + x[3] ** 2))


class LazyModel:
    """A crude model built on first use and kept: its builder may import MuJoCo, which the package does not need
    until a model of that kind is flown. ``learnable`` picks its leaves (``None``: the task's own ``learnable``).

    Examples:
        >>> from jaxrl_approx.envs import SWINGUPS
        >>> SWINGUPS["pendulum"].models["mjx_off"]   # not built: no MuJoCo import yet
        LazyModel('the task XML through MJX: ball mass +25 %, length -20 %, no damping')
    """

    def __init__(self, build: Callable[[], object], learnable: Callable | None = None, description: str = ""):
        self.build, self.learnable, self.description = build, learnable, description
        self._model = None

    def __call__(self):
        """The model, built at the first call."""
        if self._model is None:
            self._model = self.build()
        return self._model

    @property
    def built(self) -> bool:
        """Whether the model has been built."""
        return self._model is not None

    def __repr__(self) -> str:
        return f"LazyModel({self.description!r})"


def _task_xml(domain: str, stretch=None, masses=None, damping=None, learnable=(), integrator=None,
              constraints=True):
    """A builder of the MJX model of dm_control's ``domain`` XML (its step: the task's control step, one physics
    step here), edited (``edited_mjmodel``'s arguments) or as it is."""

    def build():
        from ._mjx import MjxModel, edited_mjmodel, import_mujoco

        import_mujoco()  # the install hint, before dm_control's own import of MuJoCo fails
        from dm_control import suite

        task = SWINGUPS[domain]
        xml, assets = getattr(suite, domain).get_model_and_assets()
        mj_model = edited_mjmodel(xml, assets, masses=masses, stretch=stretch, damping=damping,
                                  integrator=integrator, constraints=constraints)
        frame_skip = int(round(task.dt / mj_model.opt.timestep))
        if abs(frame_skip * mj_model.opt.timestep - task.dt) > 1e-12:
            raise ValueError(f"{domain}: the control step {task.dt} s is not a whole number of the XML's "
                             f"{mj_model.opt.timestep} s physics steps.")
        return MjxModel.from_mjmodel(mj_model, frame_skip=frame_skip, learnable=list(learnable))

    return build


def _mjx_off(domain: str, description: str, **edits) -> LazyModel:
    """Kind (b) of crude model: the task's own XML, masses and lengths 20-30 % off (the XML edited and compiled
    again, so MuJoCo derives the inertia and the centre of mass of the new shape), every joint's damping removed,
    its learnable leaves the XML fields ``learnable`` names (``mjx_parameters``): the link's mass, its inertia
    and its centre of mass (``body_ipos``, where a length error shows: the pendulum's inertia about the hinge is
    mostly ``m l^2``), the damping and the actuator's gear."""
    return LazyModel(_task_xml(domain, damping=0.0, **edits), mjx_parameters, description)


def _second_order(build: Callable[[], object], n: int, learnable: Callable, what: str) -> LazyModel:
    """``build()``'s textbook model with a learnable second-order correction of its Euler step
    ([`SecondOrderCorrection`][jaxrl_approx.learning.SecondOrderCorrection] of its ``n`` state components, from
    zero: the model as written until a fit moves it); its leaves the model's own (``learnable``) and the
    correction's. Built at first use, so the correction's dtype is the one in force then (float64 under x64)."""

    def corrected():
        return SecondOrderCorrection(build(), jnp.zeros(n, jnp.result_type(float)))

    return LazyModel(corrected, SecondOrderCorrection.leaves(learnable),
                     f"{what}, with a learnable second-order correction of its Euler step (from zero)")


def _mjx_true(domain: str) -> LazyModel:
    """The task's own XML through MJX, unchanged: the exact model (an oracle's), no leaves to fit."""
    return LazyModel(_task_xml(domain), mjx_parameters, "the task XML through MJX, unchanged (the exact model)")


class SwingUp(NamedTuple):
    """One dm_control swing-up as a problem: its crude models, cost, success test, horizon and real system.

    Examples:
        >>> from jaxrl_approx.envs import SWINGUPS
        >>> task = SWINGUPS["pendulum"]
        >>> task.horizon, task.last, task.test
        (500, 50, 'cos theta > 0.95')
    """

    domain: str
    task: str
    dt: float  #: seconds per control step
    horizon: int  #: control steps flown
    models: dict  #: name -> a crude model (``"textbook_off"``: parameters 20-30 % off), or a ``LazyModel``
    learnable: Callable
    truth: str  #: the real system's values of the leaves, in words
    running: Callable
    terminal: Callable
    upright: Callable  #: states ``(k, n)`` -> ``(k,)`` bool: the success test of one step
    test: str  #: the success test, in words
    bound: float = 1.0  #: the box ``|u| <= bound``
    engine: str = "dm_control"  #: ``"dm_control"`` (``domain/task`` a suite task) or ``"gymnasium"`` (``task`` an id)

    @property
    def name(self) -> str:
        return f"{self.domain}/{self.task}" if self.engine == "dm_control" else self.task

    @property
    def last(self) -> int:
        """The steps of the last second (the success window)."""
        return int(round(1.0 / self.dt))

    def system(self, seed: int, horizon: int | None = None, **kwargs):
        """The task's real system, every trial reset with ``seed``: a
        [`DmControlSystem`][jaxrl_approx.systems.DmControlSystem], or for a Gymnasium task a
        [`GymnasiumSystem`][jaxrl_approx.systems.GymnasiumSystem] whose state is the simulator's ``(qpos, qvel)``."""
        horizon = self.horizon if horizon is None else horizon
        if self.engine == "gymnasium":
            from ..systems import GymnasiumSystem

            env = _gym_env(self.task)
            data = env.unwrapped.data
            return GymnasiumSystem(env, lambda obs: np.concatenate([data.qpos, data.qvel]).astype(float),
                                   lambda u: np.asarray(u, np.float32), horizon, seed=seed,
                                   lower=np.array([-self.bound]), upper=np.array([self.bound]), **kwargs)
        from ..systems import DmControlSystem

        return DmControlSystem(self.name, horizon, seed=seed, **kwargs)

    def start_state(self, seed: int) -> np.ndarray:
        """``(qpos, qvel)`` after the reset seeded with ``seed`` (a reset, not a trial)."""
        if self.engine == "gymnasium":
            env = _gym_env(self.task)
            env.reset(seed=seed)
            data = env.unwrapped.data
            return np.concatenate([data.qpos, data.qvel]).astype(float)
        return self.system(seed).start_state()

    def model(self, name: str = "textbook_off"):
        """The crude model ``name`` (a ``LazyModel`` built here, once) and the picker of its learnable leaves:
        ``(model, learnable)``."""
        if name not in self.models:
            raise ValueError(f"model={name!r} is not one of {self.name}'s crude models; pick one of "
                             f"{sorted(self.models)}.")
        entry = self.models[name]
        if isinstance(entry, LazyModel):
            return entry(), entry.learnable or self.learnable
        return entry, self.learnable

    def problem(self, seed: int, model: str = "textbook_off") -> ControlProblem:
        """The [`ControlProblem`][jaxrl_approx.core.ControlProblem] in the crude model ``model`` from seed ``seed``'s
        start, zero initial controls, the box ``|u| <= bound`` and the model's parameters learnable (a textbook
        model's: all of them; an MJX model's: the XML fields it names, ``mjx_parameters``)."""
        dynamics, learnable = self.model(model)
        return ControlProblem(dynamics, self.running, self.terminal, jnp.asarray(self.start_state(seed)),
                              jnp.zeros((self.horizon, 1)), jnp.array([-self.bound]), jnp.array([self.bound]),
                              learnable=learnable)

    def success(self, trial) -> bool:
        """The upright test at every step of the last second of a flight that flew its whole horizon."""
        if trial.done_at is not None and trial.done_at < self.horizon:
            return False
        xs = np.asarray(trial.xs)
        return len(xs) > self.horizon and bool(np.all(self.upright(xs[-self.last:])))


#: The edits of the cart-pole's and the acrobot's XML in their ``mjx_off`` models (``edited_mjmodel``'s
#: arguments), and the XML fields their fits learn.
_CARTPOLE_OFF = dict(masses={"cart": 1.25, "pole_1": 0.7}, stretch={"pole_1": (1.2, ())},
                     learnable=[("body_mass", ["cart", "pole_1"]), ("body_inertia", "pole_1"), ("body_ipos", "pole_1"),
                                ("dof_damping", ["slider", "hinge_1"]), ("actuator_gear", "slide")])
_ACROBOT_OFF = dict(masses={"upper_arm": 1.25, "lower_arm": 0.75},
                    stretch={"upper_arm": (1.2, ("lower_arm",)), "lower_arm": (0.8, ("tip",))},
                    learnable=[("body_mass", ["upper_arm", "lower_arm"]), ("body_inertia", ["upper_arm", "lower_arm"]),
                               ("body_ipos", ["upper_arm", "lower_arm"]), ("dof_damping", ["shoulder", "elbow"]),
                               ("actuator_gear", "elbow")])

#: The three swing-ups by domain name.
SWINGUPS = {
    "cartpole": SwingUp(
        "cartpole", "swingup", 0.01, 400, {"textbook_off": TextbookCartPole(1.25, 0.07, 0.6, 10.0),
                                           "textbook_off_other_way": TextbookCartPole(0.75, 0.13, 0.4, 10.0),
                                           "textbook_off_2nd": _second_order(
                                               lambda: TextbookCartPole(1.25, 0.07, 0.6, 10.0), 4,
                                               lambda m: (m.mc, m.mp, m.l, m.gain), "textbook_off"),
                                           "mjx_off": _mjx_off(
                                               "cartpole", "the task XML through MJX: cart mass +25 %, pole mass "
                                               "-30 %, pole length +20 %, no damping", **_CARTPOLE_OFF),
                                           "mjx_off_euler": _mjx_off(
                                               "cartpole", "as mjx_off, stepped by MuJoCo's Euler and "
                                               "without the constraint solver (no slider end stops)",
                                               integrator="Euler", constraints=False, **_CARTPOLE_OFF),
                                           "mjx_off_euler_2nd": _second_order(
                                               _task_xml("cartpole", damping=0.0, integrator="Euler",
                                                         constraints=False, **_CARTPOLE_OFF), 4, mjx_parameters,
                                               "mjx_off_euler"),
                                           "mjx_true": _mjx_true("cartpole")},
        lambda m: (m.mc, m.mp, m.l, m.gain),
        "cart 1 kg, pole 0.1 kg with its centre of mass at 0.5 m (a capsule 1.09 m long with its caps), gain 10",
        cartpole_running, cartpole_terminal,
        lambda xs: (np.cos(xs[:, 1]) > 0.95) & (np.abs(xs[:, 0]) < 0.25),
        "cos theta > 0.95 and |x| < 0.25 m"),
    "pendulum": SwingUp(
        "pendulum", "swingup", 0.02, 500,
        {"textbook_off": TextbookPendulum(1.25, 0.4, 1.0, dt=0.02),
         "textbook_off_semi_implicit": TextbookPendulum(1.25, 0.4, 1.0, dt=0.02, semi_implicit=True),
         "textbook_off_2nd": _second_order(lambda: TextbookPendulum(1.25, 0.4, 1.0, dt=0.02), 2,
                                           lambda m: (m.m, m.l, m.gain, m.damping), "textbook_off"),
         "mjx_off": _mjx_off("pendulum", "the task XML through MJX: ball mass +25 %, length -20 %, no damping",
                             masses={"mass": 1.25}, stretch={"pole": (0.8, ("mass",))},
                             learnable=[("body_mass", "pole"), ("body_inertia", "pole"), ("body_ipos", "pole"),
                                        ("dof_damping", "hinge"), ("actuator_gear", "torque")]),
         "mjx_true": _mjx_true("pendulum")},
        lambda m: (m.m, m.l, m.gain, m.damping), "a 1 kg ball at 0.5 m, gain 1, hinge damping 0.1",
        pendulum_running, pendulum_terminal, lambda xs: np.cos(xs[:, 0]) > 0.95, "cos theta > 0.95"),
    "acrobot": SwingUp(
        "acrobot", "swingup", 0.01, 500,
        {"textbook_off": TextbookAcrobot(1.25, 0.75, 1.2, 0.8, 2.0),
         # the same equations and values by 5 explicit Euler steps of 2 ms, and a damping leaf from zero
         "textbook_off_substeps": TextbookAcrobot(1.25, 0.75, 1.2, 0.8, 2.0, 0.0, substeps=5),
         # textbook_off with a damping leaf from zero (as the pendulum's) and the second-order correction
         "textbook_off_2nd": _second_order(lambda: TextbookAcrobot(1.25, 0.75, 1.2, 0.8, 2.0, 0.0), 4,
                                           _acrobot_leaves, "textbook_off with a damping leaf from zero"),
         # the textbook model's errors: upper link +25 % in mass and +20 % in length, lower link -25 % and -20 %
         "mjx_off": _mjx_off("acrobot", "the task XML through MJX: upper link mass +25 %, length +20 %; lower link "
                             "mass -25 %, length -20 %; no damping", **_ACROBOT_OFF),
         "mjx_off_euler": _mjx_off("acrobot", "as mjx_off, stepped by MuJoCo's Euler", integrator="Euler",
                                   **_ACROBOT_OFF),
         "mjx_true": _mjx_true("acrobot")},
        _acrobot_leaves,
        "two 1 kg capsules 1 m long (radius 0.05), gain 2, joint damping 0.05",
        acrobot_running, acrobot_terminal,
        lambda xs: (np.cos(xs[:, 0]) > 0.95) & (np.cos(xs[:, 0] + xs[:, 1]) > 0.95),
        "cos q1 > 0.95 and cos(q1 + q2) > 0.95 (both links upright)"),
}


def _gym_env(name: str):
    try:
        import gymnasium
    except ImportError as e:
        raise ImportError(f"this task needs Gymnasium's MuJoCo environments, which are not installed ({e}); "
                          "pip install 'jaxrl_approx[mujoco]'") from None
    return gymnasium.make(name)


#: Gymnasium's ``InvertedPendulum-v5`` (RK4 at 0.02 s, 2 physics steps per action, force ``100 u`` with
#: ``|u| <= 3``, a 10.5 kg cart and a 5 kg capsule pole with its centre of mass at 0.3 m, damping 1 on both
#: joints; it starts within 0.01 of upright and the episode terminates past 0.2 rad): a balance, not a swing-up,
#: so its cost is quadratic in the angle (with ``1 - cos`` the model plan from zero controls lets the pole fall and
#: spin round, a local minimum no flight recovers from).
INVERTED_PENDULUM = SwingUp(
    "inverted_pendulum", "InvertedPendulum-v5", 0.04, 250,
    {"textbook_off": TextbookCartPole(13.0, 3.8, 0.38, 100.0, dt=0.04)},
    lambda m: (m.mc, m.mp, m.l, m.gain),
    "cart 10.5 kg, pole 5.0 kg with its centre of mass at 0.3 m, gain 100, joint damping 1",
    balance_running, balance_terminal,
    lambda xs: (np.abs(xs[:, 1]) < 0.05) & (np.abs(xs[:, 0]) < 0.25),
    "|theta| < 0.05 rad and |x| < 0.25 m, and never terminated", bound=3.0, engine="gymnasium")

#: Every MuJoCo task here: the swing-ups and Gymnasium's inverted pendulum.
MUJOCO_TASKS = {**SWINGUPS, "inverted_pendulum": INVERTED_PENDULUM}
