r"""The 2D thrust+torque craft: parameters, the approximate model and the true simulator.

State ``x = (x_m, y_m, theta_rad, vx_m_s, vy_m_s, omega_rad_s)``, control
``u = (thrust_N, torque_N_m)``. Thrust acts along the body axis; ``theta = 0``
points up and ``theta`` grows counter-clockwise, so the body axis is
``b(theta) = (-sin theta, cos theta)``.

Continuous-time rigid body (the approximate model's physics)::

    d(x, y)/dt   = (vx, vy)
    d theta/dt   = omega
    d(vx, vy)/dt = thrust / m * b(theta) - (0, g)
    d omega/dt   = torque / I

- :class:`ApproxCraft` is ``f_hat``: one explicit Euler step of length ``dt_s``
  with the nominal mass and inertia and a deliberately wrong gravity; no drag
  and no thrust misalignment (those terms are zero, so the learning loop can
  identify them), no actuator saturation.
- :class:`TrueCraft` is ``f``: classical RK4 with ``substeps`` sub-steps per
  control step and the true physics, which differs from the model by
  named parameters (:class:`TrueCraftParams`): gravity, mass, inertia,
  translational drag, rotational drag, thrust misalignment (a torque equal to
  ``misalignment_m * thrust``) and actuator saturation (the real actuators
  give out before the nominal limits). ``mismatch`` scales every difference at
  once: ``0`` gives the approximate model's physics (still integrated by RK4),
  ``1`` the documented defaults, values in between interpolate linearly.

Both are pure, jittable, vmappable and differentiable equinox Modules called as
``f(x, u, t) -> x_next``; their numeric fields are arrays, so changing a value
never recompiles.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from ..core import check_int

N_STATE = 6
N_CONTROL = 2
STATE_NAMES = ("x_m", "y_m", "theta_rad", "vx_m_s", "vy_m_s", "omega_rad_s")
CONTROL_NAMES = ("thrust_N", "torque_N_m")
#: The most RK4 sub-steps per control step of the true craft (the default is 4; the loop is unrolled when traced,
#: and 10**7 of them never finished tracing).
MAX_SUBSTEPS = 256


def _as_float(value, name: str) -> Array:
    arr = jnp.asarray(value, dtype=jnp.result_type(float))
    if arr.ndim != 0:
        raise ValueError(f"{name} must be a scalar, got shape {arr.shape}.")
    return arr


def _check_value(value, name: str, ok, what: str) -> None:
    # Only concrete values can be checked; traced values (inside jit) pass through.
    try:
        v = float(value)
    except jax.errors.ConcretizationTypeError:  # a traced value: checked where it is concrete
        return
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}.") from None
    if not (ok(v) and jnp.isfinite(v)):
        raise ValueError(f"{name} must be {what}, got {v}.")


def _check_positive(value, name: str) -> None:
    _check_value(value, name, lambda v: v > 0, "a finite positive number")


def _check_nonnegative(value, name: str) -> None:
    _check_value(value, name, lambda v: v >= 0, "finite and >= 0")


def _check_at_most_one(value, name: str) -> None:
    _check_value(value, name, lambda v: v <= 1.0, "in (0, 1] (a fraction of the nominal limits)")


def _readable_repr(module: eqx.Module) -> str:
    """``Name(field=value, ...)`` with the numbers themselves (equinox prints ``mass_kg=f64[]``); arrays that are
    not concrete scalars (traced, batched) keep equinox's form."""
    parts = []
    for f in dataclasses.fields(module):
        v = getattr(module, f.name)
        if isinstance(v, jax.core.Tracer) or (hasattr(v, "shape") and v.shape != ()):
            return eqx.tree_pformat(module)
        parts.append(f"{f.name}={float(v) if hasattr(v, 'shape') else v!r}")
    return f"{type(module).__name__}({', '.join(parts)})"


class CraftParams(eqx.Module):
    """Nominal craft: what the approximate model believes.

    Attributes:
        mass_kg: nominal mass.
        inertia_kg_m2: nominal moment of inertia about the centre of mass.
        gravity_m_s2: the model's gravity (deliberately not the true 9.81).
        thrust_max_N: upper actuator limit on thrust (lower limit is 0 N).
        torque_max_N_m: symmetric actuator limit on torque.
        dt_s: control step.
        drag_N_s_m: the model's linear translational drag (default 0: the crude model has none; it is
            a learnable leaf, fitted from zero, see :func:`physical_parameters`).
        rot_drag_N_m_s: the model's linear rotational drag (default 0; not learnable by default).
        misalignment_m: the model's thrust-line offset from the centre of mass, a torque
            ``misalignment_m * thrust`` (default 0: the crude model has none; a learnable leaf, fitted
            from zero, see :func:`physical_parameters`).
    """

    mass_kg: Array
    inertia_kg_m2: Array
    gravity_m_s2: Array
    thrust_max_N: Array
    torque_max_N_m: Array
    dt_s: Array
    drag_N_s_m: Array
    rot_drag_N_m_s: Array
    misalignment_m: Array

    def __init__(
        self,
        mass_kg=1.0,
        inertia_kg_m2=0.1,
        gravity_m_s2=9.0,
        thrust_max_N=25.0,
        torque_max_N_m=1.0,
        dt_s=0.1,
        drag_N_s_m=0.0,
        rot_drag_N_m_s=0.0,
        misalignment_m=0.0,
    ):
        for name, v in (
            ("mass_kg", mass_kg),
            ("inertia_kg_m2", inertia_kg_m2),
            ("gravity_m_s2", gravity_m_s2),
            ("thrust_max_N", thrust_max_N),
            ("torque_max_N_m", torque_max_N_m),
            ("dt_s", dt_s),
        ):
            _check_positive(v, name)
        for name, v in (("drag_N_s_m", drag_N_s_m), ("rot_drag_N_m_s", rot_drag_N_m_s)):
            _check_nonnegative(v, name)
        self.mass_kg = _as_float(mass_kg, "mass_kg")
        self.inertia_kg_m2 = _as_float(inertia_kg_m2, "inertia_kg_m2")
        self.gravity_m_s2 = _as_float(gravity_m_s2, "gravity_m_s2")
        self.thrust_max_N = _as_float(thrust_max_N, "thrust_max_N")
        self.torque_max_N_m = _as_float(torque_max_N_m, "torque_max_N_m")
        self.dt_s = _as_float(dt_s, "dt_s")
        self.drag_N_s_m = _as_float(drag_N_s_m, "drag_N_s_m")
        self.rot_drag_N_m_s = _as_float(rot_drag_N_m_s, "rot_drag_N_m_s")
        _check_value(misalignment_m, "misalignment_m", lambda v: True, "a finite number")
        self.misalignment_m = _as_float(misalignment_m, "misalignment_m")

    @property
    def lower(self) -> Array:
        """Lower actuator limits ``(m,)``: zero thrust, ``-torque_max_N_m``."""
        return jnp.stack([jnp.zeros_like(self.thrust_max_N), -self.torque_max_N_m])

    @property
    def upper(self) -> Array:
        """Upper actuator limits ``(m,)``."""
        return jnp.stack([self.thrust_max_N, self.torque_max_N_m])

    @property
    def hover_thrust_N(self) -> Array:
        """Thrust that holds altitude in the model: ``m g``."""
        return self.mass_kg * self.gravity_m_s2

    @property
    def hover_control(self) -> Array:
        return jnp.stack([self.hover_thrust_N, jnp.zeros_like(self.hover_thrust_N)])

    def __repr__(self) -> str:
        return _readable_repr(self)


class TrueCraftParams(eqx.Module):
    """What the real craft is. Defaults are the "true" values at ``mismatch = 1``.

    Attributes:
        gravity_m_s2: true gravity.
        mass_kg: true mass (heavier than nominal).
        inertia_kg_m2: true moment of inertia.
        drag_N_s_m: linear translational drag, force ``-drag * v``.
        rot_drag_N_m_s: linear rotational drag, torque ``-rot_drag * omega``.
        misalignment_m: thrust line offset from the centre of mass; adds a
            torque ``misalignment_m * thrust``.
        saturation: fraction of the nominal actuator limits the real actuators
            can deliver; commands beyond it are clipped.
        mismatch: scale of every difference from the nominal model (0 = the
            model's physics, 1 = the values above).
        substeps: RK4 sub-steps per control step (static: it sets the loop).
    """

    gravity_m_s2: Array
    mass_kg: Array
    inertia_kg_m2: Array
    drag_N_s_m: Array
    rot_drag_N_m_s: Array
    misalignment_m: Array
    saturation: Array
    mismatch: Array
    substeps: int = eqx.field(static=True)

    def __init__(
        self,
        gravity_m_s2=9.81,
        mass_kg=1.1,
        inertia_kg_m2=0.12,
        drag_N_s_m=0.08,
        rot_drag_N_m_s=0.02,
        misalignment_m=0.004,
        saturation=0.9,
        mismatch=1.0,
        substeps=4,
    ):
        for name, v in (("gravity_m_s2", gravity_m_s2), ("mass_kg", mass_kg), ("inertia_kg_m2", inertia_kg_m2)):
            _check_positive(v, name)
        for name, v in (("drag_N_s_m", drag_N_s_m), ("rot_drag_N_m_s", rot_drag_N_m_s), ("mismatch", mismatch)):
            _check_nonnegative(v, name)
        _check_positive(saturation, "saturation")
        _check_at_most_one(saturation, "saturation")
        check_int(substeps, "substeps", maximum=MAX_SUBSTEPS, what="RK4 sub-steps per control step (each is "
                  "unrolled into the traced step, so compile time grows with it; shorten dt_s instead)")
        self.gravity_m_s2 = _as_float(gravity_m_s2, "gravity_m_s2")
        self.mass_kg = _as_float(mass_kg, "mass_kg")
        self.inertia_kg_m2 = _as_float(inertia_kg_m2, "inertia_kg_m2")
        self.drag_N_s_m = _as_float(drag_N_s_m, "drag_N_s_m")
        self.rot_drag_N_m_s = _as_float(rot_drag_N_m_s, "rot_drag_N_m_s")
        self.misalignment_m = _as_float(misalignment_m, "misalignment_m")
        self.saturation = _as_float(saturation, "saturation")
        self.mismatch = _as_float(mismatch, "mismatch")
        self.substeps = substeps

    def __repr__(self) -> str:
        return _readable_repr(self)


def rigid_body_rates(state: Array, force_N: Array, torque_N_m: Array, mass_kg, inertia_kg_m2, gravity_m_s2,
                     drag_N_s_m=0.0, rot_drag_N_m_s=0.0) -> Array:
    """Time derivative of the state for body-axis thrust ``force_N`` and ``torque_N_m``."""
    _, _, theta, vx, vy, omega = (state[i] for i in range(N_STATE))
    ax = (-force_N * jnp.sin(theta) - drag_N_s_m * vx) / mass_kg
    ay = (force_N * jnp.cos(theta) - drag_N_s_m * vy) / mass_kg - gravity_m_s2
    alpha = (torque_N_m - rot_drag_N_m_s * omega) / inertia_kg_m2
    return jnp.stack([vx, vy, omega, ax, ay, alpha])


class ApproxCraft(eqx.Module):
    """The approximate model ``f_hat(x, u, t)``: explicit Euler, nominal parameters."""

    params: CraftParams

    def __init__(self, params: CraftParams | None = None):
        self.params = CraftParams() if params is None else params

    @property
    def dt_s(self) -> Array:
        return self.params.dt_s

    def __call__(self, x: Array, u: Array, t=None) -> Array:
        p = self.params
        torque = u[1] + p.misalignment_m * u[0]
        return x + p.dt_s * rigid_body_rates(x, u[0], torque, p.mass_kg, p.inertia_kg_m2, p.gravity_m_s2, p.drag_N_s_m,
                                             p.rot_drag_N_m_s)


def physical_parameters(model: ApproxCraft) -> tuple[Array, Array, Array, Array, Array]:
    """The approximate model's uncertain physics, learnable by the learning loop: gravity, mass, inertia,
    the translational drag and the thrust misalignment (both zero in the crude model, so they are fitted as
    absolute values).

    The misalignment's torque grows with the thrust, which a time-varying bias learned along one flight
    does not follow when the next flight changes the thrust.

    The rotational drag is not among them: the fit trades it against the inertia (``benchmarks/README.md``,
    "Measurements behind the defaults"). Mark it learnable yourself with
    ``lambda m: (*physical_parameters(m), m.params.rot_drag_N_m_s)``."""
    p = model.params
    return p.gravity_m_s2, p.mass_kg, p.inertia_kg_m2, p.drag_N_s_m, p.misalignment_m


class TrueCraft(eqx.Module):
    """The true simulator ``f(x, u, t)``: RK4 with sub-steps and the true physics."""

    nominal: CraftParams
    true: TrueCraftParams

    def __init__(self, nominal: CraftParams | None = None, true: TrueCraftParams | None = None):
        self.nominal = CraftParams() if nominal is None else nominal
        self.true = TrueCraftParams() if true is None else true

    @property
    def dt_s(self) -> Array:
        return self.nominal.dt_s

    def effective(self) -> dict[str, Array]:
        """The physical values in force after applying ``mismatch``."""
        n, p, s = self.nominal, self.true, self.true.mismatch
        lerp = lambda a, b: a + s * (b - a)  # noqa: E731
        return dict(
            gravity_m_s2=lerp(n.gravity_m_s2, p.gravity_m_s2),
            mass_kg=lerp(n.mass_kg, p.mass_kg),
            inertia_kg_m2=lerp(n.inertia_kg_m2, p.inertia_kg_m2),
            drag_N_s_m=lerp(n.drag_N_s_m, p.drag_N_s_m),
            rot_drag_N_m_s=lerp(n.rot_drag_N_m_s, p.rot_drag_N_m_s),
            misalignment_m=lerp(n.misalignment_m, p.misalignment_m),
            thrust_max_N=n.thrust_max_N * lerp(1.0, p.saturation),
            torque_max_N_m=n.torque_max_N_m * lerp(1.0, p.saturation),
        )

    def __call__(self, x: Array, u: Array, t=None) -> Array:
        return self.advance(x, u)

    def advance(self, x: Array, u: Array, air_m_s=None, actuator_noise=None) -> Array:
        """One control step from ``x`` under the command ``u``.

        Args:
            air_m_s: ``air_m_s(s) -> (2,)``, the air's velocity at state ``s`` (wind; drag acts on the
                velocity relative to the air, ``-drag (v - w)``); ``None``: still air, exactly ``__call__``.
            actuator_noise: ``(2,)`` added to the command before the actuators clip it; ``None``: none.
        """
        e = self.effective()
        if actuator_noise is not None:
            u = u + actuator_noise
        thrust = jnp.clip(u[0], 0.0, e["thrust_max_N"])
        torque = jnp.clip(u[1], -e["torque_max_N_m"], e["torque_max_N_m"]) + e["misalignment_m"] * thrust

        def rates(s):
            r = rigid_body_rates(s, thrust, torque, e["mass_kg"], e["inertia_kg_m2"], e["gravity_m_s2"],
                                 e["drag_N_s_m"], e["rot_drag_N_m_s"])
            if air_m_s is None:
                return r
            push = e["drag_N_s_m"] * air_m_s(s) / e["mass_kg"]  # the wind's share of -drag (v - w) / m
            return r + jnp.concatenate([jnp.zeros(3, r.dtype), push, jnp.zeros(1, r.dtype)])

        h = self.nominal.dt_s / self.true.substeps

        def rk4(s, _):
            k1 = rates(s)
            k2 = rates(s + 0.5 * h * k1)
            k3 = rates(s + 0.5 * h * k2)
            k4 = rates(s + h * k3)
            return s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4), None

        # A Python loop over a small static count unrolls; it keeps jacfwd/hessian cheap.
        s = x
        for _ in range(self.true.substeps):
            s, _ = rk4(s, None)
        return s
