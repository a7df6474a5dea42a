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
import shutil  # noqa: E402
import tempfile  # noqa: E402

os.environ.setdefault("JAXRL_APPROX_CACHE_DIR", "off")

# One persistent compilation cache for the whole test run, in a fresh temporary folder, so that a program two
# test files compile is compiled once: the controller of ``-n auto`` reads this file before it starts its
# workers, which inherit the folder through the environment, as do the notebook's kernel and the command's
# subprocesses. Every program is cached (not only those that compile for 1 s or more). A folder the
# environment already names is used as it is and kept.
_OURS = "JAXRL_APPROX_TEST_XLA_CACHE"
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = os.environ[_OURS] = tempfile.mkdtemp(prefix="jaxrl-approx-tests-xla-")
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ.get("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", 1.0)))


def pytest_unconfigure(config):
    if not hasattr(config, "workerinput") and os.environ.get(_OURS):  # the run's own folder, once it is over
        shutil.rmtree(os.environ.pop(_OURS), ignore_errors=True)
