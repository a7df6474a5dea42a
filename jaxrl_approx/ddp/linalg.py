r"""Small dense Cholesky factorisation and solves for the control dimension.

DDP factorises the ``m × m`` matrix ``Q_uu`` once per time step inside the
backward ``lax.scan``. For the small ``m`` of control problems (``m ≤ 6``)
the factorisation ``A = L Lᵀ`` and the solves ``L y = b``, ``Lᵀ x = y`` are
unrolled into scalar operations, which XLA fuses into the scan body instead
of calling LAPACK once per step. Larger ``m`` uses ``jnp.linalg``.

A failed factorisation (a pivot ``≤ 0`` or not finite, i.e. ``A`` is not
positive definite) is reported by the ``ok`` flag; the factor is then
garbage but finite.

:func:`solve` and :func:`eigh` (and the LAPACK branch of the Cholesky
functions) are ``jnp.linalg``'s, one matrix per LAPACK call under ``vmap``
(:func:`jax.custom_batching.sequential_vmap`). A batched LAPACK call on CPU
splits its batch over XLA's intra-op thread pool and blocks until the parts
are done; when a program runs on several host devices at once
(``learn_batch(..., devices="all")``), every thread of that pool can be such a
blocked call, and the process waits forever (``benchmarks/README.md``,
"Measurements behind the defaults"). One matrix per call never waits for the
pool; the results are the batched call's, bit for bit.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

_UNROLL_MAX = 6


def cholesky(a: Array) -> tuple[Array, Array]:
    """Lower Cholesky factor of a symmetric ``(m, m)`` matrix.

    Args:
        a: symmetric matrix, shape ``(m, m)``.

    Returns:
        ``(L, ok)``: ``L`` lower triangular with ``L @ L.T == a`` when ``ok``;
        ``ok`` is a boolean scalar, false when ``a`` is not positive definite.
    """
    m = a.shape[-1]
    if m > _UNROLL_MAX:
        factor = _lapack_cholesky(a)
        ok = jnp.all(jnp.isfinite(factor))
        return jnp.where(ok, factor, jnp.eye(m, dtype=a.dtype)), ok
    zero = jnp.zeros((), a.dtype)
    el = [[zero] * m for _ in range(m)]
    ok = jnp.array(True)
    for j in range(m):
        pivot = a[j, j]
        for p in range(j):
            pivot = pivot - el[j][p] * el[j][p]
        good = pivot > 0  # false for NaN too
        ok = ok & good
        d = jnp.sqrt(jnp.where(good, pivot, jnp.ones_like(pivot)))
        el[j][j] = d
        for i in range(j + 1, m):
            s = a[i, j]
            for p in range(j):
                s = s - el[i][p] * el[j][p]
            el[i][j] = s / d
    return jnp.stack([jnp.stack(row) for row in el]), ok


def cho_solve(factor: Array, b: Array) -> Array:
    """Solve ``(L Lᵀ) x = b`` for ``b`` of shape ``(m,)`` or ``(m, r)``."""
    m = factor.shape[-1]
    if m > _UNROLL_MAX:
        return _lapack_cho_solve(factor, b)
    y = []
    for i in range(m):
        s = b[i]
        for p in range(i):
            s = s - factor[i, p] * y[p]
        y.append(s / factor[i, i])
    x = [None] * m
    for i in reversed(range(m)):
        s = y[i]
        for p in range(i + 1, m):
            s = s - factor[p, i] * x[p]
        x[i] = s / factor[i, i]
    return jnp.stack(x)


def mm(a: Array, b: Array) -> Array:
    """``a @ b`` for small 2-D matrices as a fused multiply-and-sum.

    On CPU, XLA runs each ``dot`` in a scan body as its own kernel; the
    broadcast product fuses with its neighbours, which is faster at the
    ``n, m ≤ 12`` sizes of a DDP step.
    """
    return jnp.sum(a[:, :, None] * b[None, :, :], axis=1)


def mv(a: Array, v: Array) -> Array:
    """``a @ v`` for a small matrix and a vector (see :func:`mm`)."""
    return jnp.sum(a * v[None, :], axis=1)


def vv(a: Array, b: Array) -> Array:
    """``a @ b`` for two vectors."""
    return jnp.sum(a * b)


@jax.custom_batching.sequential_vmap
def solve(a: Array, b: Array) -> Array:
    """``jnp.linalg.solve(a, b)``, one system per LAPACK call under ``vmap`` (see the module docstring)."""
    return jnp.linalg.solve(a, b)


@jax.custom_batching.sequential_vmap
def eigh(a: Array) -> tuple[Array, Array]:
    """``jnp.linalg.eigh(a)``, one matrix per LAPACK call under ``vmap`` (see the module docstring)."""
    return jnp.linalg.eigh(a)


@jax.custom_batching.sequential_vmap
def _lapack_cholesky(a: Array) -> Array:
    return jnp.linalg.cholesky(a)


@jax.custom_batching.sequential_vmap
def _lapack_cho_solve(factor: Array, b: Array) -> Array:
    return jax.scipy.linalg.cho_solve((factor, True), b)
