import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrl_approx import Policy, Scenario, rollout, rollout_policy
from jaxrl_approx.learning import CorrectedDynamics, TimeVaryingBias, corrected_model


@pytest.fixture(scope="module")
def real_flight():
    sc = Scenario.default().variant(horizon=120)
    us = sc.hover_controls() * 1.2
    return sc, rollout(sc.true, sc.x0, us)


def test_corrected_model_reproduces_the_real_trajectory(real_flight):
    sc, traj = real_flight
    corrected = corrected_model(sc.approx, traj)
    replay = rollout(corrected, sc.x0, traj.us)
    np.testing.assert_allclose(replay.xs, traj.xs, rtol=0, atol=1e-10)
    # and the uncorrected model does not
    assert float(jnp.max(jnp.abs(rollout(sc.approx, sc.x0, traj.us).xs - traj.xs))) > 1.0


def test_corrected_jacobians_are_the_crude_models(real_flight):
    sc, traj = real_flight
    corrected = corrected_model(sc.approx, traj)
    for t in (0, 50, 119):
        x, u = traj.xs[t], traj.us[t]
        for argnum in (0, 1):
            jc = jax.jacfwd(corrected, argnums=argnum)(x, u, t)
            ja = jax.jacfwd(sc.approx, argnums=argnum)(x, u, t)
            np.testing.assert_allclose(jc, ja, rtol=0, atol=1e-14)


def test_bias_is_a_pytree_and_jit_vmap_friendly(real_flight):
    sc, traj = real_flight
    bias = TimeVaryingBias.from_trajectory(sc.approx, traj)
    leaves = jax.tree_util.tree_leaves(bias)
    assert len(leaves) == 1 and leaves[0].shape == (120, 6)
    scaled = jax.tree_util.tree_map(lambda b: 0.5 * b, bias)
    np.testing.assert_allclose(scaled.b, 0.5 * bias.b)
    f = CorrectedDynamics(sc.approx, bias)
    pol = Policy.open_loop(traj.us, traj.xs)
    a = jax.jit(lambda d: rollout_policy(d, sc.x0, pol).xs)(f)
    np.testing.assert_allclose(a, traj.xs, atol=1e-10)
    assert float(bias.norm()) > 0
    np.testing.assert_allclose(TimeVaryingBias.zeros(4, 6).b, 0.0)


def test_bad_shapes():
    with pytest.raises(ValueError, match=r"\(H, n\)"):
        TimeVaryingBias(jnp.zeros(3))
