import jax.numpy as jnp
import numpy as np
import pytest

from jaxrl_approx import ddp
from jaxrl_approx.pilots import approximate_model, knot_basis, model_free, oracle
from jaxrl_approx import learn
from jaxrl_approx.systems import JaxSystem

from test_learn import PEND_MODEL, PEND_REAL, X0, pend_running, pend_terminal

H = 30
LO, HI = jnp.array([-4.0]), jnp.array([4.0])


@pytest.fixture(scope="module")
def system():
    return JaxSystem(PEND_REAL, X0, H, lower=LO, upper=HI)


def test_approximate_model_is_pi0_of_the_learning_loop(system):
    base = approximate_model(PEND_MODEL, system, pend_running, pend_terminal, X0, jnp.zeros((H, 1)), lower=LO, upper=HI)
    res = learn(PEND_MODEL, system, pend_running, pend_terminal, X0, jnp.zeros((H, 1)), budget=3, lower=LO, upper=HI,
                progress=False)
    assert base.trials_used == 1
    np.testing.assert_allclose(base.cost, res.pi0_cost, rtol=1e-12)


def test_oracle_is_a_lower_bound_for_learning(system):
    res = learn(PEND_MODEL, system, pend_running, pend_terminal, X0, jnp.zeros((H, 1)), budget=15, lower=LO, upper=HI,
                progress=False)
    orc = oracle(PEND_REAL, system, pend_running, pend_terminal, X0, res.policy, lower=LO, upper=HI)
    assert orc.trials_used == 1
    assert orc.cost <= res.cost * (1 + 1e-9)
    # learning gets close to it (measured: 1.038x after 15 trials with a 29% gravity error)
    assert res.cost <= 1.05 * orc.cost
    assert res.pi0_cost > 1.2 * orc.cost
    # its recorded real cost is the true-simulator cost of its solution
    np.testing.assert_allclose(orc.cost, float(orc.solution.cost), rtol=1e-9)


def test_model_free_with_the_same_budget_ends_worse(system):
    res = learn(PEND_MODEL, system, pend_running, pend_terminal, X0, jnp.zeros((H, 1)), budget=15, lower=LO, upper=HI,
                progress=False)
    mf = model_free(system, pend_running, pend_terminal, res.trials[0].policy, budget=15, n_knots=6,
                    perturbation=0.3, learning_rate=0.1)
    assert mf.trials_used == 15
    curve_t, curve_c = mf.curve()
    assert np.all(np.diff(curve_c) <= 0) and curve_t[-1] == 15
    assert mf.cost <= mf.trials[0].cost  # never worse than where it started
    assert mf.cost > res.cost * 1.1


def test_model_free_improves_given_many_trials(system):
    sol = ddp.solve(PEND_MODEL, pend_running, pend_terminal, X0, jnp.zeros((H, 1)), lower=LO, upper=HI)
    mf = model_free(system, pend_running, pend_terminal, sol.policy, budget=201, n_knots=6, perturbation=0.3,
                    learning_rate=0.1, seed=1)
    assert mf.cost < 0.9 * mf.trials[0].cost


def test_knot_basis_interpolates():
    W = knot_basis(11, 3)
    np.testing.assert_allclose(W.sum(axis=1), 1.0)
    np.testing.assert_allclose(W[0], [1, 0, 0])
    np.testing.assert_allclose(W[5], [0, 1, 0])
    np.testing.assert_allclose(W[-1], [0, 0, 1])
    with pytest.raises(ValueError, match="n_knots"):
        knot_basis(10, 1)


def test_oracle_keeps_the_best_of_several_warm_starts(system):
    sol = ddp.solve(PEND_MODEL, pend_running, pend_terminal, X0, jnp.zeros((H, 1)), lower=LO, upper=HI)
    one = oracle(PEND_REAL, system, pend_running, pend_terminal, X0, jnp.full((H, 1), 4.0), lower=LO, upper=HI,
                 max_iter=3)
    two = oracle(PEND_REAL, system, pend_running, pend_terminal, X0, jnp.full((H, 1), 4.0), lower=LO, upper=HI,
                 max_iter=3, extra_inits=(sol.policy,))
    assert two.trials_used == 1
    assert two.cost <= one.cost
    np.testing.assert_allclose(two.cost, float(two.solution.cost), rtol=1e-9)
