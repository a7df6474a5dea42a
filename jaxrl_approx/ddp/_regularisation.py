r"""The regularisation schedule shared by DDP and the learning loop (Tassa, Erez & Todorov 2012).

``μ`` is added to ``V_xx`` in the backward pass. With factor ``Δ₀``:

- increase: ``Δ ← max(Δ·Δ₀, Δ₀)``, ``μ ← max(μ·Δ, μ_min)``;
- decrease: ``Δ ← min(Δ/Δ₀, 1/Δ₀)``, ``μ ← μ·Δ``, and ``0`` below ``μ_min``;
- ``μ > μ_max`` means the regularisation is exhausted.

With ``accelerate=False`` the memory ``Δ`` is reset before every change, so
each increase multiplies ``μ`` by ``Δ₀`` and each decrease divides by it (the
learning loop's schedule: a rejected real step is a costly signal, and
compounding the factor over a few failures would overshoot).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from ..core import check_real


class Regularisation(eqx.Module):
    """The ``μ`` schedule: start ``mu0``, floor ``mu_min``, cap ``mu_max``, factor ``factor`` (``Δ₀``).

    Works on Python floats and on JAX arrays (inside ``jit``), so DDP's traced
    loop and the learning loop's host-side loop use the same rule.

    Examples:
        >>> from jaxrl_approx.ddp import Regularisation
        >>> reg = Regularisation(mu0=0.0, mu_min=1e-6, mu_max=1e8, factor=4.0, accelerate=False)
        >>> mu, delta = reg.increase(0.0, 1.0)
        >>> mu, reg.increase(mu, delta)[0], reg.decrease(4e-6, delta)[0]
        (1e-06, 4e-06, 1e-06)
    """

    mu0: float = 0.0
    mu_min: float = 1e-6
    mu_max: float = 1e10
    factor: float = 2.0
    accelerate: bool = eqx.field(default=True, static=True)

    def __check_init__(self):
        mu0 = check_real(self.mu0, "mu0", low=0.0)
        mu_min = check_real(self.mu_min, "mu_min", low=0.0, low_open=True)
        mu_max = check_real(self.mu_max, "mu_max", low=0.0, low_open=True)  # finite: the loops stop at it
        check_real(self.factor, "mu_factor", low=1.0, low_open=True)
        if not mu_min <= mu_max:
            raise ValueError(f"mu_min must be <= mu_max, got mu_min={mu_min!r} and mu_max={mu_max!r}.")
        if not mu0 <= mu_max:
            raise ValueError(f"mu0 must be <= mu_max, got mu0={mu0!r} and mu_max={mu_max!r}.")

    def increase(self, mu, delta):
        """``(μ, Δ)`` after a failure (a failed backward pass or a rejected step)."""
        if not self.accelerate:
            delta = jnp.ones_like(delta) if not isinstance(delta, float) else 1.0
        if isinstance(mu, float) and isinstance(delta, float):
            delta = max(delta * self.factor, self.factor)
            return max(mu * delta, self.mu_min), delta
        delta = jnp.maximum(delta * self.factor, self.factor)
        return jnp.maximum(mu * delta, self.mu_min), delta

    def decrease(self, mu, delta):
        """``(μ, Δ)`` after a success (an accepted step)."""
        if not self.accelerate:
            delta = jnp.ones_like(delta) if not isinstance(delta, float) else 1.0
        if isinstance(mu, float) and isinstance(delta, float):
            delta = min(delta / self.factor, 1 / self.factor)
            mu = mu * delta
            return (mu if mu >= self.mu_min else 0.0), delta
        delta = jnp.minimum(delta / self.factor, 1 / self.factor)
        mu = mu * delta
        return jnp.where(mu >= self.mu_min, mu, 0), delta

    def exhausted(self, mu):
        """Whether ``μ`` has passed ``μ_max`` (or is not a number)."""
        if isinstance(mu, (int, float)):
            return not mu <= self.mu_max
        return ~(mu <= self.mu_max)
