import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrl_approx import Policy, rollout, rollout_policy
from jaxrl_approx.craft import ApproxCraft, TrueCraft


def linear(x, u, t):
    A = jnp.array([[1.0, 0.1], [0.0, 1.0]])
    B = jnp.array([[0.0], [0.1]])
    return A @ x + B @ u + 0.01 * t


def test_rollout_equals_a_python_loop():
    key = jax.random.PRNGKey(1)
    us = jax.random.normal(key, (15, 1))
    x0 = jnp.array([1.0, -1.0])
    traj = rollout(linear, x0, us)
    x = x0
    for t in range(15):
        np.testing.assert_allclose(traj.xs[t], x, atol=1e-13)
        x = linear(x, us[t], t)
    np.testing.assert_allclose(traj.xs[-1], x, atol=1e-13)
    np.testing.assert_allclose(traj.us, us)


def test_policy_rollout_applies_feedback_and_clips():
    H = 10
    nominal = rollout(linear, jnp.zeros(2), jnp.zeros((H, 1)))
    K = jnp.tile(jnp.array([[-2.0, -3.0]]), (H, 1, 1))
    policy = Policy(us=jnp.zeros((H, 1)), xs=nominal.xs, K=K)
    x0 = jnp.array([1.0, 0.0])
    traj = rollout_policy(linear, x0, policy)
    x = x0
    for t in range(H):
        u = -2.0 * (x[0] - nominal.xs[t, 0]) - 3.0 * (x[1] - nominal.xs[t, 1])
        np.testing.assert_allclose(traj.us[t, 0], u, atol=1e-13)
        x = linear(x, jnp.array([u]), t)
    clipped = rollout_policy(linear, x0, policy, lower=jnp.array([-0.5]), upper=jnp.array([0.5]))
    assert float(jnp.max(jnp.abs(clipped.us))) <= 0.5
    assert float(clipped.us[0, 0]) == -0.5
    # time-varying bounds (H, m)
    lo = jnp.full((H, 1), -0.1).at[0].set(-2.0)
    tv = rollout_policy(linear, x0, policy, lower=lo, upper=jnp.full((H, 1), 0.1))
    assert float(tv.us[0, 0]) == pytest.approx(-2.0) and float(jnp.min(tv.us[1:])) >= -0.1


def test_open_loop_policy_replays_controls():
    us = jnp.linspace(0, 1, 8)[:, None]
    ref = rollout(linear, jnp.zeros(2), us)
    again = rollout_policy(linear, jnp.array([5.0, 5.0]), Policy.open_loop(us, ref.xs))
    np.testing.assert_allclose(again.us, us)


def test_jit_vmap_grad_of_rollout():
    craft = TrueCraft()
    us = jnp.tile(jnp.array([10.0, 0.0]), (20, 1))
    x0 = jnp.array([0.0, 10.0, 0.0, 0.0, 0.0, 0.0])
    plain = rollout(craft, x0, us).xs
    jitted = eqx.filter_jit(rollout)(craft, x0, us).xs
    np.testing.assert_allclose(jitted, plain, atol=1e-12)
    x0s = jnp.stack([x0, x0 + 1.0])
    batched = jax.vmap(lambda x: rollout(craft, x, us).xs)(x0s)
    np.testing.assert_allclose(batched[1], rollout(craft, x0 + 1.0, us).xs, atol=1e-12)
    g = jax.grad(lambda u: rollout(ApproxCraft(), x0, u).xs[-1, 1])(us)
    eps = 1e-6
    fd = (rollout(ApproxCraft(), x0, us.at[3, 0].add(eps)).xs[-1, 1]
          - rollout(ApproxCraft(), x0, us.at[3, 0].add(-eps)).xs[-1, 1]) / (2 * eps)
    np.testing.assert_allclose(g[3, 0], fd, rtol=1e-6)


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match="x0 must have shape"):
        rollout(linear, jnp.zeros((2, 1)), jnp.zeros((3, 1)))
    with pytest.raises(ValueError, match="us must have shape"):
        rollout(linear, jnp.zeros(2), jnp.zeros(3))
    with pytest.raises(ValueError, match="at least one step"):
        rollout(linear, jnp.zeros(2), jnp.zeros((0, 1)))
    p = Policy.open_loop(jnp.zeros((3, 1)), jnp.zeros((4, 3)))
    with pytest.raises(ValueError, match="another system"):
        rollout_policy(linear, jnp.zeros(2), p)
