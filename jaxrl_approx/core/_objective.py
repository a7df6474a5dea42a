r"""The objective of every solve and every real trial.

``J = Σ_{t<H} l(x[t], u[t], t) + l_f(x[H])`` for states ``xs (H+1, n)`` and
controls ``us (H, m)``. DDP minimises it in a model; the trial recorder
evaluates it on recorded real flights; both call [`trajectory_cost`][jaxrl_approx.core.trajectory_cost].
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array


def trajectory_cost(running_cost, terminal_cost, xs: Array, us: Array) -> Array:
    """``J = sum_t l(xs[t], us[t], t) + l_f(xs[H])`` for ``xs (H+1, n)``, ``us (H, m)``.

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxrl_approx import trajectory_cost
        >>> l = lambda x, u, t: u @ u
        >>> float(trajectory_cost(l, lambda x: x @ x, jnp.ones((3, 1)), jnp.ones((2, 1))))
        3.0
    """
    ts = jnp.arange(us.shape[0])
    return jnp.sum(jax.vmap(running_cost)(xs[:-1], us, ts)) + terminal_cost(xs[-1])
