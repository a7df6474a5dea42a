"""Argument checks shared by the public entry points (the message names the argument and the fix).

Shapes are checked always; values (finiteness, ``lower ≤ upper``) only when
they are concrete, i.e. not inside ``jit`` / ``vmap``: there a non-finite start
shows up as the ``nonfinite`` status instead.
"""

from __future__ import annotations

import collections
import threading

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ._trajectory import Policy, Trajectory

METHODS = ("ddp", "ilqr")


def is_concrete(a) -> bool:
    return not isinstance(a, jax.core.Tracer)


def check_method(method) -> None:
    if method not in METHODS:
        raise ValueError(f"method must be 'ddp' or 'ilqr', got {method!r}.")


def float_dtype(*arrays) -> np.dtype:
    dtype = jnp.result_type(*arrays)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    return dtype


def check_x0(x0) -> Array:
    x0 = jnp.asarray(x0)
    if x0.ndim != 1 or x0.shape[0] == 0:
        raise ValueError(
            f"x0 must have shape (n,) with n >= 1, got {x0.shape}; pass one state vector."
        )
    if is_concrete(x0) and not np.all(np.isfinite(np.asarray(x0))):
        raise ValueError(f"x0 must be finite, got {np.asarray(x0)}; fix the initial state.")
    return x0


def check_controls(us, name: str = "us0") -> Array:
    us = jnp.asarray(us)
    if us.ndim != 2 or us.shape[0] == 0 or us.shape[1] == 0:
        raise ValueError(
            f"{name} must have shape (H, m) with H >= 1 and m >= 1, got {us.shape}; "
            "stack one control row per step (use us[:, None] for a single control)."
        )
    return us


def check_trajectory(trajectory) -> tuple[Array, Array]:
    if isinstance(trajectory, (Trajectory, Policy)):
        xs, us = trajectory.xs, trajectory.us
    else:
        try:
            xs, us = trajectory
        except (TypeError, ValueError):
            raise ValueError(
                "trajectory must be a Trajectory, a Policy or a tuple (xs, us)."
            ) from None
    us = check_controls(us, "trajectory us")
    xs = jnp.asarray(xs)
    if xs.ndim != 2 or xs.shape[0] != us.shape[0] + 1:
        raise ValueError(
            f"trajectory xs must have shape (H+1, n) = ({us.shape[0] + 1}, n), got {xs.shape}."
        )
    dtype = float_dtype(xs, us)
    return xs.astype(dtype), us.astype(dtype)


def _bound(b, fill: float, name: str, horizon: int, m: int, dtype) -> Array:
    if b is None:
        return jnp.full((horizon, m), fill, dtype)
    b = jnp.asarray(b).astype(dtype)
    if b.shape not in ((m,), (horizon, m)):
        raise ValueError(
            f"{name} must have shape (m,) = ({m},) or (H, m) = ({horizon}, {m}), got {b.shape}; "
            "use ±inf for an unbounded control."
        )
    if is_concrete(b) and np.any(np.isnan(np.asarray(b))):
        raise ValueError(f"{name} contains NaN; use ±inf for an unbounded control.")
    return jnp.broadcast_to(b, (horizon, m))


def as_bounds(lower, upper, horizon: int, m: int, dtype) -> tuple[Array | None, Array | None]:
    """Both ``None``, or both ``(H, m)`` arrays (missing side filled with ``∓inf``)."""
    if lower is None and upper is None:
        return None, None
    lo = _bound(lower, -np.inf, "lower", horizon, m, dtype)
    hi = _bound(upper, np.inf, "upper", horizon, m, dtype)
    if is_concrete(lo) and is_concrete(hi):
        lo_np, hi_np = np.asarray(lo), np.asarray(hi)
        if np.any(lo_np > hi_np):
            t, i = np.argwhere(lo_np > hi_np)[0]
            raise ValueError(
                f"lower > upper at step {t}, control {i} ({lo_np[t, i]} > {hi_np[t, i]}); "
                "swap or fix the bounds."
            )
    return lo, hi


def check_int(value, name: str, minimum: int = 1, maximum: int | None = None, what: str = "") -> int:
    """``int(value)`` when it is an integer (not a bool) in ``[minimum, maximum]``; else a ``ValueError``
    that names ``name``. ``what`` says what the number counts (``"real trials"``)."""
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    if ok and value >= minimum and (maximum is None or value <= maximum):
        return int(value)
    rng = f"in [{minimum}, {maximum}]" if maximum is not None else f">= {minimum}"
    unit = f" number of {what}" if what else ""
    raise ValueError(f"{name} must be an integer{unit} {rng}, got {value!r}.")


def check_real(value, name: str, *, low: float | None = None, high: float | None = None,
               low_open: bool = False, high_open: bool = False, allow_inf: bool = False) -> float:
    """``float(value)`` when it is a real number (finite unless ``allow_inf``) in the interval; else a
    ``ValueError`` that names ``name`` and the interval."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}.") from None
    bad = np.isnan(v) or (not allow_inf and not np.isfinite(v))
    if low is not None:
        bad = bad or (v <= low if low_open else v < low)
    if high is not None:
        bad = bad or (v >= high if high_open else v > high)
    if bad:
        lo = "(-inf" if low is None else ("(" if low_open else "[") + f"{low:g}"
        hi = "inf)" if high is None else f"{high:g}" + (")" if high_open else "]")
        kind = "a number" if allow_inf else "a finite number"
        raise ValueError(f"{name} must be {kind} in {lo}, {hi}, got {value!r}.")
    return v


def _abstract(fun, name: str, signature: str, *args):
    """``jax.eval_shape`` of ``fun(*args)``; a failure becomes a ``ValueError`` that names ``name``."""
    if not callable(fun):
        raise TypeError(f"{name} must be callable {signature}, got {type(fun).__name__}.")
    try:
        out = jax.eval_shape(fun, *args)
    except Exception as e:  # noqa: BLE001 - any failure of the user's function is reported with its name
        shapes = ", ".join(f"{a.shape}" for a in args)
        raise ValueError(f"{name}{signature} fails for arguments of shapes {shapes} ({type(e).__name__}: {e}); "
                         "do x0 and the controls have the sizes the model expects?") from e
    if not hasattr(out, "shape"):
        raise ValueError(f"{name}{signature} must return one array, got {type(out).__name__}.")
    return out


#: Models already checked, by their static structure and array shapes (as ``jit`` caches them): a
#: learning run calls the solver many times with the same model, and each abstract trace costs
#: milliseconds. Bounded, oldest out first.
_CHECKED: collections.OrderedDict = collections.OrderedDict()
_CHECKED_MAX = 512
_CHECKED_LOCK = threading.Lock()


def _check_key(funs, n, m, dtype):
    dynamic, static = eqx.partition(funs, eqx.is_array)
    key = (jax.tree_util.tree_structure(static), tuple(jax.tree_util.tree_leaves(static)),
           tuple((np.shape(a), jnp.result_type(a)) for a in jax.tree_util.tree_leaves(dynamic)), n, m,
           jnp.dtype(dtype))
    try:
        hash(key)
    except TypeError:
        return None
    return key


def check_model(dynamics, running_cost, terminal_cost, n: int, m: int, dtype) -> np.dtype:
    """Check once, abstractly (``jax.eval_shape``), that ``f(x, u, t)`` returns a state ``(n,)`` and the
    costs return scalars, for a state ``(n,)`` and a control ``(m,)``; messages name the function. A model
    with the static structure and array shapes of one already checked is not traced again. Returns the
    dtype ``f`` returns for a state of ``dtype``."""
    key = _check_key((dynamics, running_cost, terminal_cost), n, m, dtype)
    if key is not None:
        with _CHECKED_LOCK:
            if key in _CHECKED:
                _CHECKED.move_to_end(key)
                return _CHECKED[key]
    out = _check_model(dynamics, running_cost, terminal_cost, n, m, dtype)
    if key is not None:
        with _CHECKED_LOCK:
            _CHECKED[key] = out
            while len(_CHECKED) > _CHECKED_MAX:
                _CHECKED.popitem(last=False)
    return out


def compute_dtype(dynamics, running_cost, terminal_cost, n: int, m: int, dtype) -> np.dtype:
    """The float dtype a problem computes in, after ``check_model``: ``dtype`` (that of ``x0`` and the
    controls), promoted to the dynamics' output where that is a wider float. A float32 observation as
    ``x0`` and a model with float64 parameters then solve in float64, instead of failing inside a ``scan``
    whose carry changes dtype.

    Raises:
        ValueError: when the dynamics return a narrower or non-float dtype, naming both and the fix.
    """
    dtype = jnp.dtype(dtype)
    out = jnp.dtype(check_model(dynamics, running_cost, terminal_cost, n, m, dtype))
    if out == dtype:
        return dtype
    if jnp.issubdtype(out, jnp.floating) and jnp.promote_types(dtype, out) == out:
        if jnp.dtype(check_model(dynamics, running_cost, terminal_cost, n, m, out)) == out:
            return out
    raise ValueError(f"dynamics(x, u, t) returns {out} for a state of {dtype} (the dtype of x0 and the controls); "
                     f"a step must keep the state's dtype: return jnp.asarray(x_next, x.dtype) from the model, or "
                     f"give x0 and the controls as {out}.")


def _check_model(dynamics, running_cost, terminal_cost, n: int, m: int, dtype) -> np.dtype:
    x = jax.ShapeDtypeStruct((n,), dtype)
    u = jax.ShapeDtypeStruct((m,), dtype)
    t = jax.ShapeDtypeStruct((), jnp.arange(1).dtype)
    out = _abstract(dynamics, "dynamics", "(x, u, t)", x, u, t)
    if out.shape != (n,):
        raise ValueError(f"dynamics(x, u, t) returned shape {out.shape} for a state of shape ({n},) and a control "
                         f"of shape ({m},); it must return the next state, shape ({n},): is x0 the model's state?")
    step_dtype = out.dtype
    _real_float(out.dtype, "dynamics(x, u, t)", "the next state")
    if running_cost is not None:
        out = _abstract(running_cost, "running_cost", "(x, u, t)", x, u, t)
        if out.shape != ():
            raise ValueError(f"running_cost(x, u, t) must return a scalar, got shape {out.shape}.")
        _real_float(out.dtype, "running_cost(x, u, t)", "a real cost")
    if terminal_cost is not None:
        out = _abstract(terminal_cost, "terminal_cost", "(x)", x)
        if out.shape != ():
            raise ValueError(f"terminal_cost(x) must return a scalar, got shape {out.shape}.")
        _real_float(out.dtype, "terminal_cost(x)", "a real cost")
    return step_dtype


def _real_float(dtype, call: str, what: str) -> None:
    """A model's output must be real floating point: a complex one has no order (and no cost), an integer one
    no gradient."""
    if jnp.issubdtype(dtype, jnp.complexfloating):
        raise ValueError(f"{call} returns {dtype}; it must return {what} in real numbers (take the real part, "
                         "or the squared magnitude, e.g. jnp.abs(z) ** 2).")
    if not jnp.issubdtype(dtype, jnp.floating):
        raise ValueError(f"{call} returns {dtype}; it must return {what} as floating point (DDP differentiates "
                         "it): write its numbers as floats (1.0, not 1) or cast with jnp.asarray(v, x.dtype).")


def check_control_count(m: int, lower, upper, name: str = "us0") -> None:
    """The box's control count must be ``m`` (the controls' last axis): a message that names ``name``."""
    for side, b in (("lower", lower), ("upper", upper)):
        if b is None:
            continue
        shape = np.shape(b)
        if len(shape) in (1, 2) and shape[-1] != m:
            raise ValueError(f"{side} must have shape (m,) = ({m},) or (H, {m}) to match {name}, got {shape}: {name} "
                             f"has {m} control(s) per step but {side} has {shape[-1]}; if the system has {shape[-1]} "
                             f"controls, give {name} of shape (H, {shape[-1]}).")


def learnable_leaves(where, model, check: bool = True) -> tuple:
    """The leaves ``where(model)`` picks, as a tuple; with ``check``, each must be a finite float array."""
    if not callable(where):
        raise TypeError(f"learnable must be a function model -> leaf or tuple of leaves, got {where!r}.")
    picked = where(model)
    leaves = picked if isinstance(picked, tuple) else (picked,)
    for i, leaf in enumerate(leaves if check else ()):
        if not (eqx.is_array(leaf) and jnp.issubdtype(jnp.result_type(leaf), jnp.floating)):
            raise TypeError(f"learnable leaf {i} picked by `where` must be a floating-point JAX array, got "
                            f"{type(leaf).__name__} {leaf!r}; store the parameter as jnp.asarray(value, float).")
        if is_concrete(leaf) and not bool(np.all(np.isfinite(np.asarray(leaf)))):
            raise ValueError(f"learnable leaf {i} must be finite (it is the fit's starting value and prior), got "
                             f"{leaf}.")
    return leaves


def check_learnable(where, model) -> None:
    """Raise a clear error unless ``where(model)`` picks finite float arrays of ``model``."""
    try:
        leaves = learnable_leaves(where, model)
    except (AttributeError, IndexError, KeyError) as e:
        raise TypeError(f"learnable could not pick leaves of the dynamics ({type(e).__name__}: {e}); give a "
                        "function of the dynamics, e.g. lambda f: (f.params.mass_kg, f.params.gravity_m_s2).") from None
    stored = {id(leaf) for leaf in jax.tree_util.tree_leaves(model)}
    for i, leaf in enumerate(leaves):
        if id(leaf) not in stored:  # a property or an expression: eqx.tree_at failed on it deep in the fit
            raise TypeError(f"learnable leaf {i} (shape {jnp.shape(leaf)}) is not stored in the dynamics but computed "
                            "from them (a property or an expression); `where` must return the model's own fields, "
                            "e.g. lambda f: (f.params.mass_kg, f.params.gravity_m_s2).")


def check_key(key, name: str = "key") -> Array:
    """A ``jax.random`` key as raw ``uint32`` data of shape ``(2,)``: ``jax.random.PRNGKey(seed)``, or a
    typed key (``jax.random.key(seed)``, turned into its data); anything else is a ``ValueError`` naming
    ``name`` and the fix. Shapes only are checked, so it works on traced keys (inside ``jit`` / ``vmap``)."""
    if hasattr(key, "dtype") and jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    try:
        arr = jnp.asarray(key)
    except TypeError:
        raise ValueError(f"{name} must be a jax.random key (jax.random.PRNGKey(seed)), got {key!r}.") from None
    if arr.shape != (2,) or arr.dtype != jnp.uint32:
        raise ValueError(f"{name} must be one jax.random key: jax.random.PRNGKey(seed), uint32 of shape (2,); got "
                         f"{arr.dtype} of shape {arr.shape}. For a batch pass one key per trial "
                         "(jax.random.split(key, count) has shape (count, 2)).")
    return arr


def check_keys(keys, count: int, name: str = "keys") -> Array:
    """``count`` keys stacked, ``uint32`` of shape ``(count, 2)`` (see ``check_key``)."""
    if hasattr(keys, "dtype") and jnp.issubdtype(keys.dtype, jax.dtypes.prng_key):
        keys = jax.random.key_data(keys)
    arr = jnp.asarray(keys) if not isinstance(keys, (list, tuple)) else jnp.stack(
        [check_key(k, f"{name}[{i}]") for i, k in enumerate(keys)]) if keys else jnp.zeros((0, 2), jnp.uint32)
    if arr.shape != (count, 2) or arr.dtype != jnp.uint32:
        raise ValueError(f"{name} must hold one jax.random key per trial: uint32 of shape ({count}, 2) "
                         f"(jax.random.split(key, {count})); got {arr.dtype} of shape {arr.shape}.")
    return arr
