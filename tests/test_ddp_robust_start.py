"""A DDP solve that starts from anywhere: the feasibility phase (multiple shooting) behind ``ddp.solve``.

The 60-start experiment is ``benchmarks/robust_start.py``; here a few of its starts (one in the default
suite, nine marked slow) and small problems whose rollout blows up.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrl_approx as ja
from jaxrl_approx import ddp


def unstable(x, u, t):
    return 2.0 * x + 0.1 * u  # open loop, any error doubles every step


def quad(x, u, t):
    return 0.5 * (x @ x + 0.1 * u @ u)


def quad_terminal(x):
    return 5.0 * x @ x


def deadbeat(horizon=600):
    """A start that rolls out fine: the feedback u = -20 x puts the state at 0 in one step."""
    gains = -20.0 * jnp.tile(jnp.eye(2), (horizon, 1, 1))
    return ja.Policy(us=jnp.zeros((horizon, 2)), xs=jnp.zeros((horizon + 1, 2)), K=gains)


def test_a_start_whose_rollout_overflows_is_made_feasible_and_solved():
    x0, us0 = jnp.array([1.0, -0.5]), 50.0 * jax.random.normal(jax.random.PRNGKey(0), (600, 2))
    clean = ddp.solve(unstable, quad, quad_terminal, x0, deadbeat(), feasibility_phase=False)  # convex: one optimum
    plain = ddp.solve(unstable, quad, quad_terminal, x0, us0, throw=False, feasibility_phase=False)
    assert int(plain.iterations) == 0 and plain.result == ddp.RESULTS.nonfinite  # 2^600 squared: inf
    sol = ddp.solve(unstable, quad, quad_terminal, x0, us0)
    assert sol.result == ddp.RESULTS.successful
    np.testing.assert_allclose(float(sol.cost), float(clean.cost), rtol=1e-9)


def test_feasible_start_gives_a_rollout_of_the_dynamics():
    x0, us0 = jnp.array([1.0, -0.5]), 50.0 * jax.random.normal(jax.random.PRNGKey(1), (600, 2))
    start = ddp.feasible_start(unstable, quad, quad_terminal, x0, us0)
    assert bool(start.feasible) and int(start.iterations) >= 1
    again = ja.rollout_policy(unstable, x0, start.policy)  # its gains keep the replay on it
    np.testing.assert_allclose(again.xs, start.policy.xs, rtol=1e-12, atol=1e-12)
    # a state guess of one's own, and its shape checked
    guided = ddp.feasible_start(unstable, quad, quad_terminal, x0, us0, xs=jnp.zeros((601, 2)))
    assert bool(guided.feasible)
    with pytest.raises(ValueError, match=r"xs must have shape \(H\+1, n\) = \(601, 2\)"):
        ddp.feasible_start(unstable, quad, quad_terminal, x0, us0, xs=jnp.zeros((600, 2)))


def test_preferred_states_are_what_the_cost_prefers():
    ref = jnp.linspace(0.0, 3.0, 11)

    def tracking(x, u, t):
        return (x[0] - ref[t]) ** 2 + 0.0 * x[1] ** 2  # x[1] is not shaped: it keeps x0's value

    xs = ddp.preferred_states(tracking, lambda x: (x[0] - 7.0) ** 2, jnp.array([0.0, 2.0]), jnp.zeros((10, 1)))
    np.testing.assert_allclose(xs[1:-1, 0], ref[1:10], atol=1e-6)
    assert float(xs[-1, 0]) == pytest.approx(7.0) and np.all(np.asarray(xs[:, 1]) == 2.0)


def test_a_start_that_can_be_improved_is_untouched():
    x0, us0 = jnp.array([1.0, -0.5]), deadbeat()
    on = ddp.solve(unstable, quad, quad_terminal, x0, us0)
    off = ddp.solve(unstable, quad, quad_terminal, x0, us0, feasibility_phase=False)
    for a, b in zip(jax.tree_util.tree_leaves(on), jax.tree_util.tree_leaves(off)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_under_vmap_the_first_result_is_returned():
    x0s = jnp.array([[1.0, -0.5], [0.2, 0.1]])
    us0 = 50.0 * jax.random.normal(jax.random.PRNGKey(0), (600, 2))
    batch = jax.vmap(lambda x0: ddp.solve(unstable, quad, quad_terminal, x0, us0, throw=False))(x0s)
    assert np.all(np.asarray(batch.iterations) == 0)  # traced: no second phase, the status says what failed


def _noisy(scenario, s, seed):
    us0 = scenario.initial_controls()
    hover = float(scenario.approx.params.hover_thrust_N)
    sigma = jnp.array([s * hover, s * hover / 25])
    return us0 + jax.random.normal(jax.random.PRNGKey(seed), us0.shape) * sigma[None]


def _solve(scenario, us0, **kw):
    return ddp.solve(scenario.approx, scenario.running_cost, scenario.terminal_cost, scenario.x0, us0,
                     lower=scenario.lower, upper=scenario.upper, throw=False, **kw)


@pytest.fixture(scope="module")
def craft():
    scenario = ja.Scenario.default()
    return scenario, float(_solve(scenario, scenario.initial_controls()).cost)


def test_the_noisy_craft_start_converges_to_the_clean_optimum(craft):
    scenario, clean = craft
    us0 = _noisy(scenario, 1.0, 0)
    plain = _solve(scenario, us0, feasibility_phase=False)
    assert int(plain.iterations) == 0 and plain.result == ddp.RESULTS.regularisation_exhausted  # the old failure
    sol = _solve(scenario, us0)
    assert sol.result == ddp.RESULTS.successful
    assert abs(float(sol.cost) - clean) <= 1e-6 * clean


@pytest.mark.slow
@pytest.mark.parametrize("s", [0.5, 1.0, 2.0])
def test_noisy_craft_starts_converge_slow(craft, s):
    scenario, clean = craft
    for seed in range(1, 4):
        sol = _solve(scenario, _noisy(scenario, s, seed))
        assert sol.result == ddp.RESULTS.successful, (s, seed)
        assert abs(float(sol.cost) - clean) <= 1e-6 * clean, (s, seed)
