"""The sample average over several flights' disturbances: its controls equal certainty equivalence where that is
exact (linear dynamics, quadratic cost), beat it on held-out draws where the cost is asymmetric, and noise-aware
learning flies it as a candidate once the incumbent has several flights (never on a deterministic system)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _problems import killed_then_resumed

import jaxrl_approx as ja
from jaxrl_approx import ddp
from jaxrl_approx.core import Policy
from jaxrl_approx.learning import (
    BiasCorrectedDDP,
    CorrectedDynamics,
    NoiseCheck,
    PairedComparison,
    RepeatedTrials,
    SampleAverage,
    TimeVaryingBias,
    replayed_draws,
    sample_average_controls,
    sample_average_cost,
)
from jaxrl_approx.pilots import held_out, sample_average_oracle
from jaxrl_approx.systems import AbstractRandomDynamics, JaxSystem

H, DT, WALL = 30, 0.1, 1.2


def model(x, u, t):
    return x + DT * jnp.stack([x[1], u[0]])


def quadratic(x, u, t):
    return (x[0] - 1.0) ** 2 + 0.01 * u[0] ** 2


def walled(x, u, t):  # overshooting the wall at 1.2 costs 400 times the square: noise makes backing off pay
    return quadratic(x, u, t) + 400.0 * jnp.maximum(x[0] - WALL, 0.0) ** 2


def terminal(x):
    return 10.0 * ((x[0] - 1.0) ** 2 + x[1] ** 2)


X0 = jnp.zeros(2)
BOX = (-jnp.full(1, 20.0), jnp.full(1, 20.0))


def _problem(running):
    return ja.ControlProblem(model, running, terminal, X0, jnp.zeros((H, 1)), *BOX)


def _biases(seed, n, scale=0.08):
    """``n`` draws of a velocity disturbance, as flights' biases ``(n, H, 2)``."""
    w = scale * jax.random.normal(jax.random.PRNGKey(seed), (n, H))
    return jnp.stack([jnp.zeros_like(w), w], axis=-1)


def _plan(problem, dynamics):
    return ddp.solve(dynamics, problem.running_cost, problem.terminal_cost, problem.x0, problem.us0, method="ddp",
                     lower=problem.lower, upper=problem.upper, max_iter=100)


def test_on_a_linear_quadratic_problem_the_sample_average_is_the_plan_for_the_mean_draw():
    # E J = J(mean draw) + a constant when the dynamics are linear and the cost quadratic (and, open loop, the
    # controls do not see the draws): the sample-average controls are certainty equivalence's, to solver precision.
    problem, B = _problem(quadratic), _biases(0, 6, scale=0.3)
    mean = _plan(problem, CorrectedDynamics(model, TimeVaryingBias(jnp.mean(B, axis=0))))
    start = Policy(us=jnp.zeros((H, 1)), xs=mean.xs, K=jnp.zeros((H, 1, 2)))
    policy, first, last, _ = sample_average_controls(problem, replayed_draws(model, B), start, iterations=20)
    np.testing.assert_allclose(policy.us, mean.us, atol=1e-6)
    assert last < first and policy.xs is start.xs and policy.K is start.K  # only the controls move
    # draws that start elsewhere (a system that draws its start): the plan for the mean draw from the mean start
    starts = X0[None, :] + jax.random.normal(jax.random.PRNGKey(4), (6, 2)) * jnp.array([[0.2, 0.1]])
    moved = ja.ControlProblem(model, quadratic, terminal, jnp.mean(starts, axis=0), jnp.zeros((H, 1)), *BOX)
    mean = _plan(moved, CorrectedDynamics(model, TimeVaryingBias(jnp.mean(B, axis=0))))
    policy, *_ = sample_average_controls(problem, replayed_draws(model, B), start, iterations=20, starts=starts)
    np.testing.assert_allclose(policy.us, mean.us, atol=1e-6)


def test_the_sample_average_backs_off_a_wall_that_certainty_equivalence_grazes():
    problem = _problem(walled)
    train, test = _biases(1, 16, scale=0.4), _biases(2, 400, scale=0.4)
    plan = _plan(problem, model)  # the plan for the mean (zero) disturbance: heads straight for 1.0
    policy, first, last, _ = sample_average_controls(problem, replayed_draws(model, train), plan.policy, iterations=60)
    assert last < 0.9 * first  # on its own draws
    ce, saa = (sample_average_cost(problem, replayed_draws(model, test), p) for p in (plan.policy, policy))
    assert saa < 0.9 * ce  # on 400 draws it never saw (measured 0.82)
    final = np.asarray(ja.core.rollout_policy(model, X0, policy).xs)[-1, 0]
    assert final < float(np.asarray(plan.xs)[-1, 0]) - 0.01  # it aims short of the target, away from the wall


def test_the_candidate_is_planned_from_the_mean_flight_and_predicts_its_own_average():
    problem, B = _problem(walled), _biases(3, 8, scale=0.4)
    traj = ja.core.rollout(model, X0, jnp.zeros((H, 1)))  # a "mean flight" of zero controls
    corrected = CorrectedDynamics(model, TimeVaryingBias(jnp.mean(B, axis=0)))
    policy, predicted = SampleAverage().candidate(problem, model, corrected, traj, B)
    assert predicted == pytest.approx(sample_average_cost(problem, replayed_draws(model, B), policy), rel=1e-9)
    reference = _plan(problem, corrected).policy  # its feedback is the mean-corrected plan's
    np.testing.assert_allclose(policy.K, reference.K, atol=1e-8)
    assert predicted <= sample_average_cost(problem, replayed_draws(model, B), reference) + 1e-9


def test_the_number_of_draws_is_a_power_of_two_up_to_draws():
    counts = [SampleAverage(draws=16).count(n) for n in (1, 2, 3, 4, 7, 8, 15, 16, 17, 60)]
    assert counts == [1, 2, 2, 4, 4, 8, 8, 16, 16, 16]
    assert SampleAverage(draws=12).count(60) == 12


def test_a_resumed_run_makes_the_same_sample_average_decisions(tmp_path, monkeypatch):
    problem = _problem(walled)
    first = ja.learn(problem, JaxSystem(GustyCart(), X0, H, *BOX, seed=3), budget=24, progress=False,
                     solver=_learner(), run_dir=tmp_path / "whole")
    again = ja.learn(problem, JaxSystem(GustyCart(), X0, H, *BOX, seed=3), budget=24, progress=False,
                     solver=_learner(), run_dir=tmp_path / "whole", resume=True)
    flights = [(t.label, t.iteration, t.cost, t.key) for t in first.trials]
    assert [(t.label, t.iteration, t.cost, t.key) for t in again.trials] == flights
    assert again.cost == first.cost and any(t.label == "sample_average" for t in first.trials)
    # killed within the sample-average candidate's flights and resumed: the same fresh draws, the same run
    killed_at = next(t.index for t in first.trials if t.label == "sample_average") + 1
    resumed = killed_then_resumed(monkeypatch, lambda: JaxSystem(GustyCart(), X0, H, *BOX, seed=3),
                                  tmp_path / "killed", killed_at, problem=problem, budget=24, solver=_learner())
    assert [(t.label, t.iteration, t.cost, t.key) for t in resumed.trials] == flights


def test_bad_sample_average_options_are_named():
    with pytest.raises(ValueError, match="min_flights"):
        SampleAverage(min_flights=1)
    with pytest.raises(ValueError, match="draws"):
        SampleAverage(draws=1)
    with pytest.raises(ValueError, match="iterations"):
        SampleAverage(iterations=0)
    with pytest.raises(TypeError, match="sample_average"):
        RepeatedTrials(sample_average="yes")


class _Cart(eqx.Module):
    mass: float
    gust: jax.Array  # (H,) velocity kicks

    def __call__(self, x, u, t):
        return x + jnp.stack([DT * x[1], DT * ((u[0] - 2.0) / self.mass - 0.5 * x[1]) + self.gust[t]])


class GustyCart(AbstractRandomDynamics):
    """The cart 20 % heavier than the model, pushed back, damped, and kicked by gusts on its velocity."""

    def realise(self, key):
        return _Cart(1.2, 0.15 * jax.random.normal(key, (H,)))


def _groups(trials):
    out = {}
    for t in trials:
        out.setdefault((t.iteration, t.label, None if np.isnan(t.alpha) else t.alpha), []).append(t)
    return out


def _learner(sample_average="default"):
    sample_average = SampleAverage() if sample_average == "default" else sample_average
    ev = RepeatedTrials(repeats=4, start=2, common_keys=False, sample_average=sample_average)
    return BiasCorrectedDDP(evaluation=ev, acceptance=PairedComparison())


def test_noise_aware_learning_flies_the_sample_average_once_the_incumbent_has_its_flights():
    problem = _problem(walled)
    real = JaxSystem(GustyCart(), X0, H, *BOX, seed=7)
    res = ja.learn(problem, real, budget=40, progress=False, solver=_learner())
    groups = _groups(res.trials)
    saa = [g for (_, label, _), g in groups.items() if label == "sample_average"]
    assert saa, "an incumbent with four flights gets a sample-average candidate"
    assert all(len(g) >= 4 for g in saa)  # flown as often as an incumbent of at least min_flights flights
    first = min(g[0].index for g in saa)
    assert max(len(g) for (_, label, _), g in groups.items() if g[0].index < first and any(t.accepted for t in g)
               ) >= 4  # not before some incumbent had four flights
    assert all(np.isfinite(h["bias_norm"]) for h in res.history)
    # once per incumbent and size of its evaluation: after a rejected one, the incumbent changed or grew first
    starts = sorted((g[0].index, g[-1].index, g[0].accepted) for g in saa)
    for (_, end, kept), (begin, _, _) in zip(starts, starts[1:]):
        assert kept or any(t.accepted for t in res.trials[end + 1:begin])
    test = jax.random.split(jax.random.PRNGKey(11), 200)
    mean = ja.ControlProblem(_Cart(1.2, jnp.zeros(H)), walled, terminal, X0, jnp.zeros((H, 1)), *BOX)
    keys = jax.random.split(jax.random.PRNGKey(1), 48)
    oracle, _ = sample_average_oracle(mean, GustyCart(), keys[:16], validation_keys=keys[16:])
    learned = held_out(res.policy, problem, real, test).expected_cost
    # measured on seeds 0-3 of the system: pi_0 10.40, the oracle 8.09, the learned policy 8.13-8.20
    assert learned < 0.85 * held_out(res.trials[0].policy, problem, real, test).expected_cost
    assert learned < 1.03 * held_out(oracle, problem, real, test).expected_cost
    off = ja.learn(problem, JaxSystem(GustyCart(), X0, H, *BOX, seed=7), budget=40, progress=False,
                   solver=_learner(None))
    assert not [t for t in off.trials if t.label == "sample_average"]


def test_a_deterministic_system_never_flies_the_sample_average():
    problem = _problem(walled)
    res = ja.learn(problem, JaxSystem(_Cart(1.2, jnp.zeros(H)), X0, H, *BOX), budget=12, progress=False,
                   solver=BiasCorrectedDDP(evaluation=NoiseCheck()))
    assert not NoiseCheck().noisy_in(res.trials)
    assert {t.label for t in res.trials} <= {"pi0", "line_search", "replan", "probe"}
