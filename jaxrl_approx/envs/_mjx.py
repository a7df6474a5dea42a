r"""Approximate models from the user's own MJCF XML, stepped by MuJoCo's JAX port (MJX).

[`MjxModel`][jaxrl_approx.envs.MjxModel] is a model ``f(x, u, t)`` (the project's dynamics signature) whose state is
``x = (qpos, qvel)`` and control ``u = ctrl``; one call is ``frame_skip`` MJX physics steps
(``mjx.step``), so it is differentiable with ``jax.jacfwd`` for DDP and for the parameter fit.
The model fields named by ``learnable=`` (body masses and inertias, joint damping and friction loss,
actuator gears, geom sizes, optionally one row each) are the model's pytree leaves; with
``ControlProblem(..., learnable=mjx_parameters)`` (or [`MjxModel.problem`][jaxrl_approx.envs.MjxModel.problem]) the
learning loop's [`ParameterFit`][jaxrl_approx.learning.ParameterFit] fits them to the trials, as it fits the craft's
gravity and mass. Everything else of the XML is a constant of the model.

Notes (``benchmarks/README.md`` has the measurements):

- MJX refuses a model with the energy flag on (``NotImplementedError: mjtEnableBit.mjENBL_ENERGY``),
  which dm_control's suite turns on; [`MjxModel.from_mjmodel`][jaxrl_approx.envs.MjxModel.from_mjmodel] clears it on its
  own copy. The flag only makes MuJoCo compute ``data.energy`` (a diagnostic): the dynamics are the same.
- Reverse-mode differentiation fails through ``mjx.step`` when the model has constraints (joint
  limits, friction loss, contacts): MJX's constraint solver is a ``lax.while_loop``. DDP's second
  derivatives of the dynamics are then taken forward over forward
  ([`jaxrl_approx.ddp.dynamics_curvature`][jaxrl_approx.ddp.dynamics_curvature] chooses it when reverse mode fails);
  iLQR needs first derivatives only.
- Constants MuJoCo derives from the fields when it compiles the XML (``body_subtreemass``,
  ``dof_invweight0``, the constraint softness they scale, and the masses and inertias it computes from
  geom sizes) keep the XML's values when a field is changed here: a changed ``geom_size`` changes the
  collision shape, not the body's mass. Learn ``body_mass`` and ``body_inertia`` for the inertia.
  A model meant to *differ* in its lengths is edited in the XML and compiled again
  ([`edited_mjmodel`][jaxrl_approx.envs.edited_mjmodel]), so that MuJoCo derives the inertia and the centre of mass
  (``body_ipos``) of the new shape; a fit of ``body_mass`` and ``body_inertia`` then reaches every combination
  of mass and length a rigid link's dynamics depend on (its mass times its centre's distance, its inertia about
  the joint), with ``body_ipos`` a constant. The derived constants above do not move the dynamics of a
  model without constraints: ``body_subtreemass`` only places the frame the spatial inertias are summed in
  (any point gives the same accelerations), ``dof_invweight0`` only scales the softness of a joint limit.

mujoco and mujoco-mjx are an optional extra: ``pip install 'jaxrl_approx[mujoco]'``; they are imported
when a model is built, not when [`jaxrl_approx.envs`][jaxrl_approx.envs] is.
"""

from __future__ import annotations

import copy
import difflib
import os
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..core import ControlProblem

#: The install hint of every MuJoCo import error.
INSTALL = "pip install 'jaxrl_approx[mujoco]'"

#: Which kind of MuJoCo object names index a field, by the field's prefix (``("dof_damping", "hinge")``
#: names a joint; a hinge or slide joint has one degree of freedom).
_NAMED_BY = {"body_": "body", "jnt_": "joint", "dof_": "joint", "geom_": "geom", "actuator_": "actuator",
             "site_": "site", "tendon_": "tendon"}


def import_mujoco():
    """``(mujoco, mjx)``, or an ImportError that says how to install them."""
    try:
        import mujoco
        from mujoco import mjx
    except ImportError as e:
        raise ImportError(f"the MJX model needs MuJoCo and its JAX port (mujoco, mujoco-mjx): {INSTALL} "
                          f"({type(e).__name__}: {e}).") from e
    return mujoco, mjx


class _Engine:
    """MuJoCo's compiled model, its MJX copy and an MJX data template: constants of a
    [`MjxModel`][jaxrl_approx.envs.MjxModel] (a static field, compared by identity, so every model built from one XML
    shares one compiled program)."""

    def __init__(self, mj_model, mjx_model, data):
        self.mj_model, self.mjx_model, self.data = mj_model, mjx_model, data

    def __repr__(self) -> str:
        m = self.mj_model
        return f"MuJoCo(nq={m.nq}, nv={m.nv}, nu={m.nu})"


def _load(xml, assets):
    """An ``MjModel`` from a file path or an XML string (``assets``: ``{file name: bytes}`` for includes)."""
    mujoco, _ = import_mujoco()
    if isinstance(xml, bytes):
        xml = xml.decode()
    if isinstance(xml, os.PathLike) or (isinstance(xml, str) and "<" not in xml):
        if not os.path.isfile(xml):
            raise FileNotFoundError(f"xml: no MJCF file at {os.fspath(xml)!r}; give the path of an .xml file or "
                                    "the XML itself as a string.")
        return mujoco.MjModel.from_xml_path(os.fspath(xml), assets or {})
    if not isinstance(xml, str):
        raise TypeError(f"xml must be a path or an MJCF string, got {type(xml).__name__}.")
    return mujoco.MjModel.from_xml_string(xml, assets or {})


def _index_of(mj_model, field: str, index, which: int):
    """The rows of ``field`` that ``index`` (``None``, an int, a name, or a sequence of them) selects."""
    if index is None:
        return None
    items = list(index) if isinstance(index, (list, tuple)) else [index]
    rows = []
    for item in items:
        if isinstance(item, str):
            rows.append(_row_of_name(mj_model, field, item, which))
        elif isinstance(item, (int, np.integer)) and not isinstance(item, bool):
            rows.append(int(item))
        else:
            raise TypeError(f"learnable[{which}]: an index must be an int or a name, got {item!r}.")
    size = np.shape(getattr(mj_model, field))[0]
    bad = [r for r in rows if not -size <= r < size]
    if bad:
        raise IndexError(f"learnable[{which}]: {field} has {size} row(s), index {bad[0]} is out of range.")
    return rows[0] if not isinstance(index, (list, tuple)) else tuple(rows)


def _row_of_name(mj_model, field: str, name: str, which: int) -> int:
    mujoco, _ = import_mujoco()
    kind = next((k for prefix, k in _NAMED_BY.items() if field.startswith(prefix)), None)
    if kind is None:
        raise TypeError(f"learnable[{which}]: {field} is not indexed by names; give an int index.")
    obj = getattr(mujoco.mjtObj, f"mjOBJ_{kind.upper()}")
    i = mujoco.mj_name2id(mj_model, obj, name)
    if i < 0:
        names = [mujoco.mj_id2name(mj_model, obj, k) for k in range(_count(mj_model, kind))]
        raise ValueError(f"learnable[{which}]: the XML has no {kind} named {name!r}; its {kind}s: "
                         f"{', '.join(repr(n) for n in names if n)}.")
    return int(mj_model.jnt_dofadr[i]) if field.startswith("dof_") else i


def _count(mj_model, kind: str) -> int:
    return int(getattr(mj_model, {"body": "nbody", "joint": "njnt", "geom": "ngeom", "actuator": "nu",
                                  "site": "nsite", "tendon": "ntendon"}[kind]))


def _spec(mj_model, mjx_model, entry, which: int) -> tuple:
    """``(label, field, index, nominal value)`` of one ``learnable`` entry (a field name, or
    ``(field, index)``)."""
    field, index = (entry, None) if isinstance(entry, str) else (tuple(entry) + (None,))[:2] if isinstance(
        entry, (tuple, list)) and len(entry) in (1, 2) else (None, None)
    if not isinstance(field, str):
        raise TypeError(f"learnable[{which}] must be a field name such as 'body_mass', or (field, index) such as "
                        f"('body_mass', 'pole'), got {entry!r}.")
    value = getattr(mjx_model, field, None) if not field.startswith("_") else None
    if value is None or not hasattr(value, "dtype"):
        known = [f for f in dir(mjx_model) if not f.startswith("_") and hasattr(getattr(mjx_model, f), "dtype")]
        near = difflib.get_close_matches(field, known, n=3)
        raise ValueError(f"learnable[{which}]: the model has no array field {field!r}"
                         + (f"; did you mean {', '.join(repr(n) for n in near)}?" if near else "")
                         + " Fields are those of mujoco.MjModel, e.g. 'body_mass', 'body_inertia', 'dof_damping', "
                           "'dof_frictionloss', 'actuator_gear', 'geom_size'.")
    if not (isinstance(value, jax.Array) and jnp.issubdtype(value.dtype, jnp.floating)):
        raise TypeError(f"learnable[{which}]: {field} holds {np.asarray(value).dtype} values (an integer or "
                        "structural field); only floating-point fields (masses, inertias, damping, friction loss, "
                        "gears, sizes) can be learned.")
    rows = _index_of(mj_model, field, index, which)
    shown = ",".join(str(i) for i in index) if isinstance(index, (list, tuple)) else index
    label = field if index is None else f"{field}[{shown}]"
    nominal = value if rows is None else value[jnp.asarray(rows)]
    # through NumPy: an array MJX put on a device is "committed", and jit compiles again for a committed
    # argument where it had an uncommitted one (a fitted value, a replaced one)
    return label, field, rows, jnp.asarray(np.asarray(nominal))


class MjxModel(eqx.Module):
    """An approximate model from an MJCF XML: ``f(x, u, t)`` is ``frame_skip`` MJX steps (module docstring).

    Build it with [`from_xml`][jaxrl_approx.envs.MjxModel.from_xml] (a file or a string) or
    [`from_mjmodel`][jaxrl_approx.envs.MjxModel.from_mjmodel]. The state is ``x = concat(qpos, qvel)`` (``nq + nv``
    entries), the control ``u = ctrl`` (``nu``, one per actuator); ``t`` is unused (the XML's physics do not depend on
    the step index).

    Attributes:
        values: the learnable fields' current values, ``{label: array}``, one per ``learnable`` entry
            (the leaves [`ParameterFit`][jaxrl_approx.learning.ParameterFit] fits;
            [`mjx_parameters`][jaxrl_approx.envs.mjx_parameters] picks them).
        labels: the labels, in ``learnable``'s order: the field's name, with the index as given
            (``"body_mass[pole]"``, ``"dof_damping[0]"``).
        frame_skip: MJX physics steps per control step.

    Examples:
        >>> # model = MjxModel.from_xml("pendulum.xml", learnable=[("body_mass", "pole"), "dof_damping"])
        >>> # problem = model.problem(running_cost, terminal_cost, x0, jnp.zeros((100, model.nu)))
    """

    values: dict
    labels: tuple = eqx.field(static=True)
    fields: tuple = eqx.field(static=True)  # (field, rows) per label
    frame_skip: int = eqx.field(static=True)
    engine: _Engine = eqx.field(static=True)

    # -- construction ----------------------------------------------------------
    @classmethod
    def from_xml(cls, xml, frame_skip: int = 1, learnable: Sequence = (), assets: dict | None = None) -> "MjxModel":
        """The model of an MJCF file path or XML string.

        Args:
            xml: a path to an ``.xml`` file, or the XML text (``bytes`` too).
            frame_skip: physics steps per control (a control step lasts ``frame_skip * timestep``).
            learnable: the fields to learn, each a name (``"body_mass"``: the whole field) or
                ``(name, index)`` where ``index`` is a row number, the name of a body, joint, geom or
                actuator (as the field's prefix says: ``("dof_damping", "hinge")``), or a list of them.
            assets: ``{file name: bytes}`` for the XML's includes and meshes (as
                ``dm_control.suite.cartpole.get_model_and_assets()`` returns them).
        """
        return cls.from_mjmodel(_load(xml, assets), frame_skip=frame_skip, learnable=learnable)

    @classmethod
    def from_mjmodel(cls, mj_model, frame_skip: int = 1, learnable: Sequence = ()) -> "MjxModel":
        """The model of a compiled ``mujoco.MjModel`` (copied; see [`from_xml`][jaxrl_approx.envs.MjxModel.from_xml] for
        the arguments)."""
        mujoco, mjx = import_mujoco()
        if not isinstance(mj_model, mujoco.MjModel):
            raise TypeError(f"mj_model must be a mujoco.MjModel, got {type(mj_model).__name__}; build one from an "
                            "XML with MjxModel.from_xml.")
        if isinstance(frame_skip, bool) or not isinstance(frame_skip, (int, np.integer)) or frame_skip < 1:
            raise ValueError(f"frame_skip must be a positive int (physics steps per control), got {frame_skip!r}.")
        if mj_model.na:
            raise ValueError(f"the XML has {mj_model.na} actuator activation state(s) (a filter or integrator "
                             "actuator dyntype); the model's state is (qpos, qvel) only: use dyntype 'none'.")
        mj_model = copy.copy(mj_model)
        # MJX does not implement the energy flag (dm_control's suite sets it); it only fills data.energy
        mj_model.opt.enableflags &= ~int(mujoco.mjtEnableBit.mjENBL_ENERGY)
        # MJX clamps a limited actuator's ctrl with jnp.clip, whose derivative is 1/2 at the bound itself, where
        # DDP's box puts the controls that saturate: f_u would be halved there and the line search fails. The
        # MJX copy has no ctrl limits; __call__ clamps with a derivative of 1 on the bound (the same values).
        free = copy.copy(mj_model)
        free.actuator_ctrllimited[:] = 0
        # MJX factorises a dense mass matrix with LAPACK (jax.scipy.linalg.cho_factor / cho_solve). Under vmap (the
        # fit's transitions, the derivatives' knots) that is a batched LAPACK call, which jaxlib 0.10 splits over
        # XLA:CPU's thread pool and waits for; with every thread of the pool in such a wait the process hangs (seen
        # on 2 cores: the cart-pole's parameter fit, benchmarks/README.md). MJX's sparse factorisation is plain JAX.
        free.opt.jacobian = int(mujoco.mjtJacobian.mjJAC_SPARSE)
        mjx_model = mjx.put_model(free)
        if isinstance(learnable, (str, bytes)) or not isinstance(learnable, (list, tuple)):
            raise TypeError(f"learnable must be a list of field names or (field, index) pairs, got {learnable!r}.")
        specs = [_spec(mj_model, mjx_model, entry, i) for i, entry in enumerate(learnable)]
        if len({s[0] for s in specs}) != len(specs):
            raise ValueError(f"learnable names a field twice: {[s[0] for s in specs]}.")
        engine = _Engine(mj_model, mjx_model, mjx.make_data(mjx_model))
        return cls(values={s[0]: s[3] for s in specs}, labels=tuple(s[0] for s in specs),
                   fields=tuple((s[1], s[2]) for s in specs),
                   frame_skip=int(frame_skip), engine=engine)

    # -- sizes -----------------------------------------------------------------
    @property
    def nq(self) -> int:
        return int(self.engine.mj_model.nq)

    @property
    def nv(self) -> int:
        return int(self.engine.mj_model.nv)

    @property
    def nu(self) -> int:
        """Controls (actuators)."""
        return int(self.engine.mj_model.nu)

    @property
    def state_size(self) -> int:
        return self.nq + self.nv

    @property
    def dt(self) -> float:
        """Seconds per control step: ``frame_skip * timestep``."""
        return float(self.frame_skip * self.engine.mj_model.opt.timestep)

    @property
    def mj_model(self):
        """MuJoCo's compiled model (a copy, the energy flag cleared) with the XML's values."""
        return self.engine.mj_model

    # -- the dynamics ----------------------------------------------------------
    def mjx_model(self):
        """The MJX model with the learnable fields at ``values`` (traceable)."""
        mx = self.engine.mjx_model
        changed = {}
        for (field, rows), label in zip(self.fields, self.labels):
            value = self.values[label]
            base = changed.get(field, getattr(mx, field))
            changed[field] = value if rows is None else base.at[jnp.asarray(rows)].set(value)
        return mx.replace(**changed) if changed else mx

    def __call__(self, x: Array, u: Array, t=None) -> Array:
        """The state after ``frame_skip`` MJX steps from ``x = (qpos, qvel)`` with ``ctrl = u``."""
        n, m = self.state_size, self.nu
        if jnp.shape(x) != (n,):
            raise ValueError(f"x must be (qpos, qvel) of shape ({n},) for this XML (nq={self.nq}, nv={self.nv}), got "
                             f"shape {jnp.shape(x)}; give x0 of shape ({n},).")
        if jnp.shape(u) != (m,):
            raise ValueError(f"u must have shape ({m},): the XML has {m} actuator(s), got shape {jnp.shape(u)}; give "
                             f"us0 of shape (H, {m}) and lower/upper of shape ({m},) (MjxModel.bounds()).")
        return self._steps(x, u)

    def _steps(self, x, u):
        _, mjx = import_mujoco()
        mx = self.mjx_model()
        lower, upper = self.bounds()
        u = jnp.where(u > upper, upper, jnp.where(u < lower, lower, u))  # MuJoCo's ctrlrange clamp (see from_mjmodel)
        d = self.engine.data.replace(qpos=x[: self.nq], qvel=x[self.nq :], ctrl=u)
        with jax.numpy_rank_promotion("allow"):  # MJX broadcasts across ranks (a user's "raise" would stop it)
            d = jax.lax.fori_loop(0, self.frame_skip, lambda _, d_: mjx.step(mx, d_), d)
        return jnp.concatenate([d.qpos, d.qvel]).astype(jnp.result_type(x))

    # -- helpers ---------------------------------------------------------------
    def bounds(self) -> tuple[Array, Array]:
        """``(lower, upper)`` of the controls from the XML's ``ctrlrange`` (``±inf`` for an actuator
        without ``ctrllimited``)."""
        m = self.engine.mj_model
        limited = np.asarray(m.actuator_ctrllimited, bool)
        rng = np.asarray(m.actuator_ctrlrange, float).reshape(-1, 2)
        lower = np.where(limited, rng[:, 0], -np.inf)
        upper = np.where(limited, rng[:, 1], np.inf)
        return jnp.asarray(lower), jnp.asarray(upper)

    def nominal(self) -> dict:
        """The learnable fields' values in the XML, ``{label: array}``."""
        return {label: np.asarray(v) for label, v in zip(self.labels, self._nominal_values())}

    def _nominal_values(self):
        mx = self.engine.mjx_model
        return [getattr(mx, f) if rows is None else getattr(mx, f)[jnp.asarray(rows)] for f, rows in self.fields]

    def parameters(self) -> dict:
        """The learnable fields' current values, ``{label: array}``."""
        return {label: np.asarray(self.values[label]) for label in self.labels}

    def replace(self, **values) -> "MjxModel":
        """The model with some learnable fields set: ``model.replace(**{"body_mass[pole]": 0.12})``."""
        unknown = sorted(set(values) - set(self.labels))
        if unknown:
            raise ValueError(f"{unknown[0]!r} is not a learnable field of this model; its fields: "
                             f"{', '.join(self.labels) or 'none (give learnable= when building it)'}.")
        new = {k: jnp.asarray(values[k], v.dtype).reshape(v.shape) if k in values else v
               for k, v in self.values.items()}
        return eqx.tree_at(lambda mm: mm.values, self, new)

    def problem(self, running_cost: Callable, terminal_cost: Callable, x0, us0, lower=None, upper=None,
                events=None) -> ControlProblem:
        """The [`ControlProblem`][jaxrl_approx.core.ControlProblem] in this model, its box the XML's ``ctrlrange``
        (unless ``lower``/``upper`` are given) and its learnable leaves this model's fields."""
        default_lower, default_upper = self.bounds()
        lower = default_lower if lower is None else lower
        upper = default_upper if upper is None else upper
        for side, b in (("lower", lower), ("upper", upper)):
            if np.shape(b)[-1:] != (self.nu,):
                raise ValueError(f"{side} has shape {np.shape(b)}, but the XML has {self.nu} actuator(s): give "
                                 f"{side} of shape ({self.nu},), or leave it out for the XML's ctrlrange.")
        return ControlProblem(self, running_cost, terminal_cost, x0, us0, lower=lower, upper=upper,
                              learnable=mjx_parameters if self.values else None, events=events)


#: The integrators ``edited_mjmodel(..., integrator=...)`` takes, by their MJCF names.
INTEGRATORS = ("Euler", "RK4", "implicit", "implicitfast")


def edited_mjmodel(xml, assets: dict | None = None, *, masses: dict | None = None, stretch: dict | None = None,
                   damping: float | None = None, integrator: str | None = None, constraints: bool = True):
    """A ``mujoco.MjModel`` of an MJCF XML edited through ``mujoco.MjSpec`` and compiled again, so that MuJoCo
    derives the masses' inertias and centres from the edited shapes (a changed ``geom_size`` in a compiled model
    would not; module docstring).

    Args:
        xml, assets: the XML text (or ``bytes``) and its includes, as
            ``dm_control.suite.cartpole.get_model_and_assets()`` returns them.
        masses: ``{geom name: factor}``: each geom's ``mass`` attribute times ``factor``.
        stretch: ``{geom name: (factor, moved)}``: the geom's ``fromto`` (a capsule from its body's origin)
            times ``factor``, and the ``pos`` of each element of ``moved`` times the same factor: the names of
            child bodies (the next link, its joint at the end of this one), sites or geoms of the same link (a
            ball at its end), a body of that name first, then a site, then a geom.
        damping: every joint's damping set to this value (``0.0``: removed); ``None`` leaves it.
        integrator: the XML's ``<option integrator=...>`` replaced (``"Euler"``, ``"RK4"``, ``"implicit"``,
            ``"implicitfast"``); ``None`` leaves it. Through MJX an ``"Euler"`` step (MuJoCo's, semi-implicit)
            compiles in about a third of the time of an ``"RK4"`` one (one evaluation of the dynamics, not four).
        constraints: ``False`` turns MuJoCo's constraint solver off (``<flag constraint="disable"/>``: joint
            limits, contacts, equality constraints no longer act), which MJX otherwise runs at every step (a
            loop that reverse mode cannot differentiate, and that takes most of an MJX step's compile).

    Raises:
        ValueError: for a name the XML lacks, a geom without ``fromto`` to stretch, or an unknown integrator.
    """
    if integrator is not None and integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {', '.join(map(repr, INTEGRATORS))} or None, got "
                         f"{integrator!r}.")
    mujoco, _ = import_mujoco()
    if isinstance(xml, bytes):
        xml = xml.decode()
    spec = mujoco.MjSpec.from_string(xml, assets or {})

    def find(name, kinds, what):
        for kind in kinds:
            element = getattr(spec, kind)(name)
            if element is not None:
                return element
        raise ValueError(f"{what}: the XML has no {' or '.join(kinds)} named {name!r}.")

    for name, factor in (masses or {}).items():
        geom = find(name, ("geom",), "masses")
        geom.mass = float(geom.mass) * float(factor)
    for name, (factor, moved) in (stretch or {}).items():
        geom = find(name, ("geom",), "stretch")
        if not np.any(np.isfinite(geom.fromto)) or np.all(np.asarray(geom.fromto) == 0):
            raise ValueError(f"stretch: geom {name!r} has no fromto to stretch; give a capsule set by fromto.")
        geom.fromto = np.asarray(geom.fromto, float) * float(factor)
        for other in moved:
            element = find(other, ("body", "site", "geom"), f"stretch[{name!r}]")
            element.pos = np.asarray(element.pos, float) * float(factor)
    if damping is not None:
        for joint in spec.joints:  # MuJoCo 4's joint damping is (linear, polynomial terms): all but the first 0
            joint.damping = np.concatenate([[float(damping)], np.zeros(np.size(joint.damping) - 1)])
    if integrator is not None:  # the MJCF name's enum: mjINT_EULER, mjINT_RK4, mjINT_IMPLICIT, mjINT_IMPLICITFAST
        spec.option.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator.upper()}")
    if not constraints:
        spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    return spec.compile()


def mjx_parameters(model: MjxModel) -> tuple:
    """The learnable leaves of an [`MjxModel`][jaxrl_approx.envs.MjxModel], for
    ``ControlProblem(..., learnable=mjx_parameters)``."""
    return tuple(model.values[label] for label in model.labels)
