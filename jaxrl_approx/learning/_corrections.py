r"""Model corrections beyond the zero-order bias, fitted to the trials already flown.

- :class:`ParameterFit` (parameter identification): leaves of the approximate
  model marked learnable (``where(model) -> leaf or tuple of leaves``) are
  fitted to every recorded transition ``(s[t], a[t]) -> s[t+1]`` of every
  trial, by Gauss–Newton with Levenberg–Marquardt damping on the relative
  change ``theta = theta_0 exp(phi)`` of a nonzero nominal value (so it keeps
  its sign: a positive mass stays positive) and on the value itself,
  ``theta = phi``, of a zero one (a term the crude model leaves out, such as
  drag, fitted from nothing), regularised toward the nominal values: minimise
  ``mean_t sum_j rho(W_j (s[t+1] - f_theta(s[t], a[t], t))_j) + prior |phi|^2``
  with Huber's loss ``rho`` (quadratic within three robust spreads, linear
  beyond, so contacts and touchdowns cannot pull the fit far) and ``W_j`` the
  inverse robust spread (median absolute residual) of component ``j`` at the
  nominal values. It is
  refitted before every iteration; the time-varying bias then absorbs what is left.

A transition is used only while the trial was flying: up to one step before
it ended early (a crash, a touchdown), never in the frozen remainder, and
never a held step, one that ends with a state component exactly zero where the
model moves it (the velocities a contact zeroes: a craft resting on a pad, a
body asleep). On craft 3 of ``benchmarks/unseen_crafts.py``, whose first flight
sat on the deck under too little thrust, those steps put gravity at 23.7 m/s²
(true 10.1) and learning never lifted off; without them the fit put it at 15.1
(with a mass that gives the true hover thrust) and at 10.06 after one more
trial.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..core import check_int, check_real
from ..core._checks import learnable_leaves
from ..core._lockstep import batchable
from ..ddp import linalg
from ..systems import Trial

HUBER_K = 3.0


def _leaves(where, model, check: bool = True) -> tuple:
    return learnable_leaves(where, model, check)


def _with(where, model, leaves):
    return eqx.tree_at(lambda m: _leaves(where, m, check=False), model, tuple(leaves))


def _flying(trial: Trial, horizon: int) -> int:
    """Steps of ``trial`` that were flown freely: up to one before it ended early."""
    return horizon if trial.done_at is None else max(int(trial.done_at) - 1, 0)


def stacked_trials(trials: Sequence[Trial], stop: int | None = None):
    """``xs (K, H+1, n)``, ``us (K, H, m)`` and ``mask (K, H)`` of the flying, finite steps of ``trials``
    (before ``stop`` if given), padded to a power of two of trials so that a growing run compiles a few
    times only; non-finite entries are zeroed so a masked step cannot reach a sum as NaN."""
    H = trials[0].us.shape[0]
    capacity = 1 << max(0, (len(trials) - 1).bit_length())
    xs = np.zeros((capacity, H + 1, trials[0].xs.shape[1]))
    us = np.zeros((capacity, H, trials[0].us.shape[1]))
    mask = np.zeros((capacity, H), bool)
    for i, tr in enumerate(trials):
        xs[i], us[i] = np.nan_to_num(tr.xs, nan=0.0, posinf=0.0, neginf=0.0), tr.us
        n = min(_flying(tr, H), H if stop is None else stop)
        mask[i, :n] = np.all(np.isfinite(tr.xs[: n + 1]), axis=-1)[1:] & np.all(np.isfinite(tr.xs[:n]), axis=-1)
    return xs, us, mask


def transitions(trials: Sequence[Trial]):
    """``(x (N, n), u (N, m), t (N,), x_next (N, n), mask (N,))`` of every flying step of ``trials``
    (see :func:`stacked_trials`)."""
    xs, us, mask = stacked_trials(trials)
    ts = np.broadcast_to(np.arange(us.shape[1]), mask.shape)
    flat = lambda a: jnp.asarray(a.reshape((-1,) + a.shape[2:]))  # noqa: E731
    return flat(xs[:, :-1]), flat(us), flat(ts), flat(xs[:, 1:]), flat(mask)


def _positions(where, model) -> tuple:
    """Where the leaves ``where`` picks sit among ``jax.tree_util.tree_leaves(model)``, in ``where``'s order:
    the fit is compiled for these positions, not for the function ``where`` (a new ``lambda`` per problem
    would compile it again for every problem, and keep problems of one model class from batching together).
    Found by path, as ``eqx.tree_at`` replaces them, so an array stored in two fields is told apart."""
    marks = tuple(object() for _ in _leaves(where, model))
    marked = eqx.tree_at(lambda m: _leaves(where, m, check=False), model, marks)
    at = {id(mark): k for k, mark in enumerate(marks)}
    positions = [0] * len(marks)
    for i, leaf in enumerate(jax.tree_util.tree_leaves(marked)):
        if id(leaf) in at:
            positions[at[id(leaf)]] = i
    return tuple(positions)


def _label(path) -> str:
    """A leaf's path as a dotted name: ``params.mass_kg``, ``values.body_mass[pole]``."""
    parts = []
    for key in path:
        if isinstance(key, jax.tree_util.GetAttrKey):
            parts.append(("." if parts else "") + key.name)
        elif isinstance(key, jax.tree_util.DictKey):
            parts.append(("." if parts else "") + str(key.key))
        else:
            parts.append(f"[{getattr(key, 'idx', key)}]")
    return "".join(parts) or "leaf"


def leaf_labels(where, model) -> tuple:
    """A name per leaf ``where(model)`` picks: its path in ``model`` (``params.gravity_m_s2``), in ``where``'s
    order."""
    paths = [path for path, _ in jax.tree_util.tree_flatten_with_path(model)[0]]
    return tuple(_label(paths[i]) for i in _positions(where, model))


def _picker(positions: tuple):
    """``where`` and ``replace`` for the leaves at ``positions`` (see :func:`_positions`)."""

    def where(model):
        leaves = jax.tree_util.tree_leaves(model)
        return tuple(leaves[i] for i in positions)

    def replace(model, values):
        leaves, treedef = jax.tree_util.tree_flatten(model)
        for i, v in zip(positions, values):
            leaves[i] = v
        return jax.tree_util.tree_unflatten(treedef, leaves)

    return where, replace


@batchable
@eqx.filter_jit
def _fit(model, positions, x, u, t, x_next, mask, prior, iterations):
    pick, put = _picker(positions)  # the learnable leaves, by their positions (:func:`_positions`)
    theta0 = pick(model)
    flat0, unravel = jax.flatten_util.ravel_pytree(theta0)
    # a step that ends with a component exactly zero where the model moves it (velocities zeroed by a contact:
    # resting on a pad, a body asleep) was decided by the contact, not by the physics the leaves describe
    held = jnp.any((x_next == 0.0) & (jax.vmap(model)(x, u, t) != 0.0), axis=-1)
    mask = mask & ~held
    w = mask.astype(flat0.dtype)
    n_used = jnp.maximum(jnp.sum(w), 1.0)

    def theta(phi):  # relative change of a nonzero nominal value (it keeps its sign), the value of a zero one
        return jnp.where(flat0 != 0, flat0 * jnp.exp(phi), phi)

    def residuals(phi):
        fitted = put(model, unravel(theta(phi)))
        return (x_next - jax.vmap(fitted)(x, u, t)) * w[:, None]

    r0 = residuals(jnp.zeros_like(flat0))
    # A robust spread per component (median absolute residual of the flying steps): contacts, touchdowns
    # and other steps the model does not describe are outliers for the Huber loss, not the scale.
    mad = jnp.nanmedian(jnp.where(mask[:, None], jnp.abs(r0), jnp.nan), axis=0)
    typical = jnp.nanmax(jnp.where(mask[:, None], jnp.abs(x_next), jnp.nan), axis=0)
    scale = 1.4826 * mad + 1e-9 * (1.0 + typical)

    def huber(e):  # per component; quadratic within HUBER_K robust spreads, linear beyond
        a = jnp.abs(e)
        return jnp.where(a <= HUBER_K, 0.5 * e**2, HUBER_K * (a - 0.5 * HUBER_K))

    def objective(phi):
        return jnp.sum(huber(residuals(phi) / scale[None]) * w[:, None]) / n_used + prior * phi @ phi

    def lm_step(carry, _):
        phi, lam = carry
        e = residuals(phi) / scale[None]
        irls = w[:, None] * jnp.minimum(1.0, HUBER_K / jnp.maximum(jnp.abs(e), 1e-300))  # Huber's IRLS weights
        jac = jax.jacfwd(lambda p: residuals(p) / scale[None])(phi)  # (N, n, p)
        jw = jac * irls[:, :, None]
        g = jnp.einsum("nij,ni->j", jw, e) / n_used + prior * phi
        hess = jnp.einsum("nij,nik->jk", jw, jac) / n_used + prior * jnp.eye(phi.size)
        step = -linalg.solve(hess + lam * jnp.diag(jnp.diag(hess)), g)
        better = objective(phi + step) < objective(phi)
        return (jnp.where(better, phi + step, phi), jnp.where(better, lam / 3.0, lam * 4.0)), None

    (phi, _), _ = jax.lax.scan(lm_step, (jnp.zeros_like(flat0), jnp.asarray(1e-3, flat0.dtype)), None,
                               length=iterations)
    return unravel(theta(phi))


class ParameterFit(eqx.Module):
    """Parameter identification of the approximate model (see the module docstring).

    Attributes:
        where: ``where(model)`` picks the learnable leaves (finite float arrays; a zero entry is
            fitted as an absolute value, a nonzero one as a relative change that keeps its sign),
            e.g. ``lambda m: (m.params.gravity_m_s2, m.params.mass_kg)``; ``None``
            (default): the problem's :attr:`~jaxrl_approx.ControlProblem.learnable`
            leaves (nothing is fitted when it has none).
        prior: weight of the pull toward the nominal values, on the squared
            relative change ``phi = log(theta / theta_0)`` (on ``theta`` itself for a zero nominal value).
        iterations: Levenberg–Marquardt iterations per fit.

    Examples:
        >>> import jax.numpy as jnp, equinox as eqx
        >>> from jaxrl_approx.learning import ParameterFit
        >>> class Model(eqx.Module):
        ...     gain: jnp.ndarray
        ...     def __call__(self, x, u, t):
        ...         return x + self.gain * u
        >>> fit = ParameterFit(where=lambda m: m.gain)
        >>> x = jnp.zeros((50, 1)); u = jnp.linspace(-1, 1, 50)[:, None]
        >>> fitted = fit.fit_transitions(Model(jnp.asarray(1.0)), x, u, jnp.zeros(50, int), 2.0 * u,
        ...                              jnp.ones(50, bool))
        >>> round(float(fitted.gain), 3)
        2.0
    """

    where: Callable | None = eqx.field(default=None, static=True)
    prior: float = 1e-4
    iterations: int = eqx.field(default=20, static=True)

    def __check_init__(self):
        if self.where is not None and not callable(self.where):
            raise TypeError(f"where must be a function model -> learnable leaves (or None: the problem's "
                            f"learnable leaves), got {self.where!r}.")
        check_real(self.prior, "prior", low=0.0)
        check_int(self.iterations, "iterations")

    def picker(self, learnable: Callable | None = None) -> Callable | None:
        """The leaves this fit identifies: its own ``where``, else the problem's ``learnable`` (or ``None``)."""
        return self.where if self.where is not None else learnable

    def fit_transitions(self, model, x, u, t, x_next, mask, learnable: Callable | None = None):
        """The model with its learnable leaves fitted to the given transitions."""
        where = self.picker(learnable)
        if where is None:
            raise ValueError("ParameterFit has no leaves to fit: give where=, or a problem with learnable=.")
        theta = _fit(model, _positions(where, model), x, u, t, x_next, mask, jnp.asarray(self.prior),
                     self.iterations)
        return _with(where, model, theta)

    def fit(self, model, trials: Sequence[Trial], learnable: Callable | None = None):
        """The model with its learnable leaves fitted to every flying transition of ``trials``."""
        return self.fit_transitions(model, *transitions(trials), learnable=learnable)

    def values(self, model, learnable: Callable | None = None) -> tuple:
        """The learnable leaves of ``model`` (for reports and tests)."""
        return _leaves(self.picker(learnable), model)

    def learned(self, nominal, fitted, learnable: Callable | None = None) -> dict:
        """``{name: {"nominal": array, "fitted": array}}`` of the learnable leaves of the ``nominal`` model and
        the ``fitted`` one (names from :func:`leaf_labels`); ``{}`` when nothing is fitted."""
        where = self.picker(learnable)
        if where is None:
            return {}
        pairs = zip(leaf_labels(where, nominal), _leaves(where, nominal), _leaves(where, fitted))
        return {name: {"nominal": np.asarray(a), "fitted": np.asarray(b)} for name, a, b in pairs}


class FirstOrderCorrected(eqx.Module):
    """``f_hat(x, u, t) + b[t] + dA[t] (x - x_bar[t]) + dB[t] (u - u_bar[t])``.

    Reproduces the nominal ``(x_bar, u_bar)`` exactly (like the zero-order
    bias) and has Jacobians ``f_hat_x + dA``, ``f_hat_u + dB`` there.
    """

    model: object
    bias: Array
    xs: Array
    us: Array
    dA: Array
    dB: Array

    def __call__(self, x, u, t):
        return self.model(x, u, t) + self.bias[t] + self.dA[t] @ (x - self.xs[t]) + self.dB[t] @ (u - self.us[t])


@batchable
@eqx.filter_jit
def _jacobian_corrections(model, bias, xs_bar, us_bar, x, u, x_next, mask, window, ridge):
    """Ridge estimates of ``[dA dB]`` per step from trials ``(K, H+1, n)``, ``(K, H, m)`` pooled over ``±window``."""
    K, H, m = u.shape
    n = xs_bar.shape[1]
    ts = jnp.arange(H)
    pred = jax.vmap(lambda xk, uk: jax.vmap(model)(xk, uk, ts))(x[:, :-1], u) + bias[None]
    r = x_next - pred  # what the crude model plus the bias does not explain, (K, H, n)
    z = jnp.concatenate([x[:, :-1] - xs_bar[None, :-1], u - us_bar[None]], axis=-1)  # (K, H, n+m)
    w = mask.astype(z.dtype)
    offsets = jnp.arange(-window, window + 1)

    def at(t):
        idx = jnp.clip(t + offsets, 0, H - 1)
        valid = (t + offsets >= 0) & (t + offsets < H)
        zz = z[:, idx].reshape(-1, n + m)
        rr = r[:, idx].reshape(-1, n)
        ww = (w[:, idx] * valid[None]).reshape(-1)
        gram = (zz * ww[:, None]).T @ zz
        lam = ridge * (jnp.trace(gram) / (n + m) + 1e-12)
        return linalg.solve(gram + lam * jnp.eye(n + m), (zz * ww[:, None]).T @ rr).T  # (n, n+m)

    dM = jax.vmap(at)(ts)
    return dM[:, :, :n], dM[:, :, n:]


class FirstOrderCorrection(eqx.Module):
    r"""Time-varying corrections of the model's Jacobians, from the trials flown around the incumbent.

    Around the nominal ``(x_bar, u_bar)`` the residual of another trial ``i``,
    ``r = s_i[t+1] - f_hat(s_i[t], a_i[t], t) - b[t]`` (what the crude model
    and the zero-order bias do not explain), is regressed on
    ``z = (s_i[t] - x_bar[t], a_i[t] - u_bar[t])`` by ridge regression with the
    crude model's Jacobians as the prior (``[dA dB] = 0``), pooling the steps
    within ``±window`` of ``t``. The corrected model
    (:class:`FirstOrderCorrected`) then has the Jacobians the trials show, so
    the fixed point of the loop moves from a point where the *model's*
    gradient vanishes toward the true optimum. Line-search trials are the
    perturbations; trials of the last ``iterations`` iterations are used.

    By default the correction is applied only to an identified model (a
    problem with learnable leaves, fitted by the solver's ``parameter_fit``):
    there the remaining Jacobian errors are small and the few trials around
    the incumbent estimate them well. Corrections of a crude model's Jacobians
    from those few trials are large and noisy; on the 22-point mismatch sweep
    they reached 1.02x the oracle at 8 points against 10 for the bias alone
    (``benchmarks/learning_variants.py``),
    while with identification they raised it from 20 to 21 and moved the
    default scenario's fixed point from 1.005x to 1.0004x (both measured
    when the default ridge was ``1e-3``, before the re-plan and the other
    defaults of today). ``always=True`` applies it to any model.

    The ridge is a prior, not only a guard against a singular Gram matrix: a
    correction fitted to a few trials of a system whose outcome jumps with
    small changes (contact, touchdown) is mostly noise, and shrinking it
    toward the crude model's Jacobians keeps the direction sane. The default
    ``ridge=0.1`` was chosen on the benchmarks against the earlier ``1e-3``
    (``benchmarks/README.md``). On the Gymnasium lunar lander
    (``benchmarks/third_party.py``, reset seeds 0-259, before the event
    probe) it landed on 232 seeds against 201 with ``pad_reward`` (4 without the correction) and on
    251 against 247 in wind, and on all 260 either way in calm air. The
    craft's 38 mismatch points stayed within 1.02x of the oracle, with 194
    trials in all instead of 254. On a linear-quadratic problem with a 40 %
    wrong input gain, the learned cost ends 2.8e-6 above the optimum
    instead of 3.6e-10: the shrinkage biases the fixed point slightly (the
    zero-order bias alone stops 1e-4 away). A smaller ridge suits a smooth,
    repeatable system.

    Attributes:
        window: steps pooled on each side of ``t``.
        ridge: ridge weight relative to the mean eigenvalue of the data's Gram matrix: the pull toward
            the crude model's Jacobians (see above; ``1e-3`` was the default before).
        iterations: how many of the latest iterations' trials to use.
        always: correct a model that was not identified too.
    """

    window: int = eqx.field(default=5, static=True)
    ridge: float = 0.1
    iterations: int = eqx.field(default=2, static=True)
    always: bool = eqx.field(default=False, static=True)

    def __check_init__(self):
        check_int(self.window, "window", minimum=0)
        check_real(self.ridge, "ridge", low=0.0, low_open=True)
        check_int(self.iterations, "iterations")

    def correct(self, corrected, nominal, trials: Sequence[Trial], incumbent: Trial):
        """A :class:`FirstOrderCorrected` of ``corrected`` (a ``CorrectedDynamics``) around ``nominal``, or
        ``corrected`` itself when no trial besides the incumbent is recent enough."""
        latest = max(t.iteration for t in trials)
        near = [t for t in trials if t.index != incumbent.index and t.iteration > latest - self.iterations]
        if not near:
            return corrected
        xs, us, mask = stacked_trials(near, stop=_flying(incumbent, nominal.us.shape[0]))
        x, xs_bar, us_bar = jnp.asarray(xs), jnp.asarray(nominal.xs), jnp.asarray(nominal.us)
        dA, dB = _jacobian_corrections(corrected.model, corrected.bias.b, xs_bar, us_bar, x, jnp.asarray(us),
                                       x[:, 1:], jnp.asarray(mask), self.window, jnp.asarray(self.ridge))
        return FirstOrderCorrected(corrected.model, corrected.bias.b, xs_bar, us_bar, dA, dB)
