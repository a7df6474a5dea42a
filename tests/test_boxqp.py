"""Projected-Newton box QP against brute-force enumeration of active sets."""

import itertools

import hypothesis.extra.numpy as hnp
import hypothesis.strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings

from jaxrl_approx.ddp import BoxQPStatus, boxqp
from jaxrl_approx.ddp.linalg import cho_solve, cholesky, mm, mv

boxqp_jit = jax.jit(boxqp)


def brute_force(hess, g, lower, upper):
    """Minimiser of ½xᵀHx + gᵀx on the box by trying every active set (H ≻ 0)."""
    n = len(g)
    best, best_value = None, np.inf
    for assignment in itertools.product((0, 1, 2), repeat=n):  # free, at lower, at upper
        x = np.where(np.array(assignment) == 1, lower, np.where(np.array(assignment) == 2, upper, 0.0))
        free = np.array(assignment) == 0
        if not np.all(np.isfinite(x[~free])):
            continue
        if free.any():
            rhs = g[free] + hess[np.ix_(free, ~free)] @ x[~free]
            x[free] = -np.linalg.solve(hess[np.ix_(free, free)], rhs)
        if np.any(x < lower - 1e-12) or np.any(x > upper + 1e-12):
            continue
        value = g @ x + 0.5 * x @ hess @ x
        if value < best_value:
            best, best_value = x, value
    return best, best_value


@st.composite
def box_qps(draw):
    n = draw(st.integers(1, 4))
    floats = st.floats(-3, 3, allow_nan=False, allow_infinity=False)
    m = draw(hnp.arrays(np.float64, (n, n), elements=floats))
    hess = m @ m.T + 0.1 * np.eye(n)
    g = draw(hnp.arrays(np.float64, (n,), elements=st.floats(-10, 10)))
    width = st.floats(0.0, 2.0)
    lower = -draw(hnp.arrays(np.float64, (n,), elements=width))
    upper = draw(hnp.arrays(np.float64, (n,), elements=width))
    unbounded = draw(hnp.arrays(np.bool_, (n,)))
    lower = np.where(unbounded, -np.inf, lower)
    x0 = draw(hnp.arrays(np.float64, (n,), elements=floats))
    return hess, g, lower, upper, x0


@settings(max_examples=40, deadline=None)
@given(box_qps())
def test_boxqp_matches_active_set_enumeration(qp):
    hess, g, lower, upper, x0 = qp
    x_ref, value_ref = brute_force(hess, g, lower, upper)
    for start in (None, x0):
        r = boxqp_jit(hess, g, lower, upper, start)
        x = np.asarray(r.x)
        assert r.status != BoxQPStatus.indefinite
        assert np.all(x >= lower) and np.all(x <= upper)  # exactly feasible
        value = g @ x + 0.5 * x @ hess @ x
        assert value <= value_ref + 1e-10 * (1 + abs(value_ref))
        # The solver stops once an iteration improves the value by less than rel_improve_tol (1e-12) of it, so
        # x is as close as that value gap allows: |x - x*| <= sqrt(2 * 1e-12 * (1 + |J*|) / lambda_min), with
        # lambda_min >= 0.1 here (a failing draw: 2.7e-8 off, its value 4e-17 off).
        np.testing.assert_allclose(x, x_ref, rtol=1e-7, atol=1e-8 + np.sqrt(2e-12 * (1 + abs(value_ref)) / 0.1))
        # The factor is the Cholesky factor of H on the free set, identity elsewhere.
        free = np.asarray(r.free)
        chol = np.asarray(r.chol)
        expected = np.where(free[:, None] & free[None, :], hess, np.eye(len(g)))
        np.testing.assert_allclose(chol @ chol.T, expected, rtol=1e-10, atol=1e-10)


def test_boxqp_clamped_coordinates_and_free_set():
    hess = jnp.eye(2)
    r = boxqp(hess, jnp.array([-2.0, 0.5]), -jnp.ones(2), jnp.ones(2))
    np.testing.assert_array_equal(np.asarray(r.x), [1.0, -0.5])
    np.testing.assert_array_equal(np.asarray(r.free), [False, True])
    assert r.status == BoxQPStatus.converged


def test_boxqp_reports_indefinite_hessian():
    r = boxqp(jnp.diag(jnp.array([1.0, -1.0])), jnp.array([0.1, 0.1]), -jnp.ones(2), jnp.ones(2))
    assert r.status == BoxQPStatus.indefinite


def test_boxqp_vmaps():
    key = jax.random.PRNGKey(1)
    m = jax.random.normal(key, (5, 3, 3))
    hess = jnp.einsum("bij,bkj->bik", m, m) + 0.1 * jnp.eye(3)[None]
    g = jax.random.normal(jax.random.PRNGKey(2), (5, 3)) * 3
    lo, hi = -jnp.ones((5, 3)), jnp.ones((5, 3))
    batched = jax.jit(jax.vmap(boxqp))(hess, g, lo, hi)
    for i in range(5):
        single = boxqp_jit(hess[i], g[i], lo[i], hi[i])
        np.testing.assert_allclose(batched.x[i], single.x, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("m", [1, 2, 3, 6, 8])
def test_small_cholesky_and_solve(m):
    rng = np.random.default_rng(m)
    a = rng.normal(size=(m, m))
    spd = a @ a.T + 0.5 * np.eye(m)
    factor, ok = cholesky(jnp.asarray(spd))
    assert bool(ok)
    np.testing.assert_allclose(np.asarray(factor), np.linalg.cholesky(spd), rtol=1e-10, atol=1e-12)
    b = rng.normal(size=(m, 3))
    np.testing.assert_allclose(cho_solve(factor, jnp.asarray(b)), np.linalg.solve(spd, b), rtol=1e-9)
    np.testing.assert_allclose(mm(jnp.asarray(a), jnp.asarray(b)), a @ b, rtol=1e-12)
    np.testing.assert_allclose(mv(jnp.asarray(a), jnp.asarray(b[:, 0])), a @ b[:, 0], rtol=1e-12)
    _, ok = cholesky(jnp.asarray(spd - 10 * np.abs(np.linalg.eigvalsh(spd)).max() * np.eye(m)))
    assert not bool(ok)
