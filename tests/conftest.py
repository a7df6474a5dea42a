"""Test configuration: float64 and rank-promotion errors (implicit broadcasting across ranks raises)."""

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402


def tree_allclose(a, b, rtol=1e-5, atol=1e-8):
    """True when two pytrees have the same structure and allclose leaves."""
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    if ta != tb:
        return False
    return all(np.allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol) for x, y in zip(la, lb))


@pytest.fixture
def allclose():
    return tree_allclose


@pytest.fixture
def key():
    return jax.random.PRNGKey(0)


__all__ = ["tree_allclose", "jnp"]

# The command keeps a persistent compilation cache in the user's cache folder; the tests leave it alone.
import os  # noqa: E402

os.environ.setdefault("JAXRL_APPROX_CACHE_DIR", "off")
