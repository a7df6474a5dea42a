"""The learning issue's acceptance on the default scenario (float64, about a minute on 2 cores)."""

import pytest

import jaxrl_approx as ja


@pytest.fixture(scope="module")
def default_run():
    sc = ja.Scenario.default()
    real = sc.real_system()
    model = ja.ControlProblem(sc.approx, sc.running_cost, sc.terminal_cost, sc.x0, sc.initial_controls(), sc.lower,
                              sc.upper)  # the crude model, nothing marked learnable
    res = ja.learn(model, real, budget=30, progress=False)
    orc = ja.pilots.oracle(model.with_dynamics(sc.true), real, warm_starts=[res.policy, ja.fly_autopilot(sc).us])
    return sc, real, res, orc


def test_pi0_visibly_fails_on_the_true_craft(default_run):
    sc, _, res, _ = default_run
    m = ja.evaluate(res.trials[0].trajectory, sc)
    assert m["collision"] or m["landing_error_m"] > 5.0
    assert m["collision"] and m["landing_error_m"] > 5.0  # measured: both (crash at step ~504, 21.7 m)


def test_learned_policy_lands_within_30_trials_at_most_1_02_of_the_oracle(default_run):
    sc, _, res, orc = default_run
    m = ja.evaluate(res.trajectory, sc)
    assert res.trials_used <= 30
    assert not m["collision"] and not m["stop_error"]
    assert m["landing_error_m"] < 1.0
    assert res.cost <= 1.02 * orc.cost  # measured 1.0013 (parallel line search, 30 trials)
    assert res.cost >= orc.cost * (1 - 1e-6)


def test_model_free_with_the_same_trials_ends_far_worse(default_run):
    sc, real, res, _ = default_run
    model = ja.ControlProblem(sc.approx, sc.running_cost, sc.terminal_cost, sc.x0, sc.initial_controls(), sc.lower,
                              sc.upper)
    mf = ja.pilots.model_free(model, real, res.trials[0].policy, budget=30)
    assert mf.trials_used <= 30
    assert mf.cost > 10 * res.cost  # measured: still crashing, ~5e2 x the learned cost
