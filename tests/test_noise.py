"""Learning on a noisy real system: the acceptance rules' error rates on a known noisy toy problem,
the bias from several trials, noise-aware learning on common keys and on a black box, and the
sample-average oracle."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrl_approx as ja
from jaxrl_approx.learning import (
    BiasCorrectedDDP,
    LineSearch,
    NoiseAware,
    PairedComparison,
    RepeatedTrials,
    SequentialSearch,
    TrialAverage,
    WelchTest,
)
from jaxrl_approx.pilots import held_out, sample_average_oracle
from jaxrl_approx.systems import AbstractRandomDynamics, BlackBoxSystem, JaxSystem

REPS = 4000


def _rate(rule, candidate, incumbent, paired):
    return np.mean([rule.accepts(c, i, paired) for c, i in zip(candidate, incumbent)])


@pytest.mark.parametrize("n", [3, 4, 8])
def test_welch_false_accept_rate_is_within_its_stated_bound(n):
    # Toy problem: both policies cost N(100, 5^2) per trial, independent trials (a black box); the
    # candidate is no better, so every acceptance is a false accept. Bound: error_rate plus three
    # binomial standard errors over REPS repetitions.
    rng = np.random.default_rng(n)
    rule = WelchTest(error_rate=0.05)
    rate = _rate(rule, rng.normal(100, 5, (REPS, n)), rng.normal(100, 5, (REPS, n)), False)
    assert rate <= 0.05 + 3 * np.sqrt(0.05 * 0.95 / REPS), rate
    # ... and it is a test, not a refusal: a candidate two spreads better is accepted most of the time.
    power = _rate(rule, rng.normal(90, 5, (REPS, n)), rng.normal(100, 5, (REPS, n)), False)
    assert power > 0.5, power
    # Comparing single sample means instead (what a noise-unaware search does) false-accepts half the time.
    naive = np.mean(rng.normal(100, 5, (REPS, n)).mean(1) < rng.normal(100, 5, (REPS, n)).mean(1))
    assert naive > 0.4


def test_paired_test_false_accept_rate_on_common_random_numbers():
    # Common random numbers: a shared noise per key (spread 20) and a small own noise (spread 1).
    rng = np.random.default_rng(1)
    shared = rng.normal(0, 20, (REPS, 4))
    inc = 100 + shared + rng.normal(0, 1, (REPS, 4))
    same = 100 + shared + rng.normal(0, 1, (REPS, 4))
    better = 97.5 + shared + rng.normal(0, 1, (REPS, 4))
    tested = PairedComparison(error_rate=0.05)
    assert _rate(tested, same, inc, True) <= 0.05 + 3 * np.sqrt(0.05 * 0.95 / REPS)
    assert _rate(tested, better, inc, True) > 0.5  # pairing removes the shared noise ...
    assert _rate(WelchTest(0.05), better, inc, False) < 0.1  # ... which an unpaired test cannot
    assert 0.4 < _rate(PairedComparison(), same, inc, True) < 0.6  # the plain sample-average rule
    assert _rate(PairedComparison(), better, inc, True) > 0.95


def test_bad_noise_options_are_named():
    with pytest.raises(ValueError, match="error_rate"):
        WelchTest(error_rate=0.7)
    with pytest.raises(ValueError, match="estimate must be one of mean, median"):
        TrialAverage("mode")
    with pytest.raises(ValueError, match="repeats"):
        NoiseAware(repeats=0)


def test_the_median_average_ignores_a_stray_flight():
    flights = [ja.Trajectory(xs=jnp.full((3, 2), v), us=jnp.full((2, 1), v)) for v in (1.0, 1.2, 50.0)]
    assert np.allclose(TrialAverage("median").trajectory(flights).xs, 1.2)
    assert np.allclose(TrialAverage("mean").trajectory(flights).us, 52.2 / 3)


# -- a noisy toy system: a cart pushed to x = 1 under a random force ---------------------------------
H, DT = 25, 0.1


class _Cart(eqx.Module):
    mass: float
    force: jax.Array

    def __call__(self, x, u, t):
        return x + DT * jnp.stack([x[1], (u[0] - 2.0 + self.force[t]) / self.mass - 0.5 * x[1]])


class NoisyCart(AbstractRandomDynamics):
    def realise(self, key):
        return _Cart(1.2, 0.6 * jax.random.normal(key, (H,)))


def model(x, u, t):
    return x + DT * jnp.stack([x[1], u[0]])


def running(x, u, t):
    return (x[0] - 1.0) ** 2 + 0.01 * u[0] ** 2


def terminal(x):
    return 100.0 * ((x[0] - 1.0) ** 2 + x[1] ** 2)


X0 = jnp.zeros(2)
PROBLEM = ja.ControlProblem(model, running, terminal, X0, jnp.zeros((H, 1)), -jnp.full(1, 5.0), jnp.full(1, 5.0))


def _solver(repeats=3):
    sequential = BiasCorrectedDDP(search=LineSearch(flying=SequentialSearch()))
    return NoiseAware(repeats=repeats, seed=5, start=None).apply(sequential)


def test_noise_aware_learning_flies_every_policy_on_the_common_keys():
    real = JaxSystem(NoisyCart(), X0, H, -jnp.full(1, 5.0), jnp.full(1, 5.0))
    res = ja.learn(PROBLEM, real, budget=24, progress=False, solver=_solver())
    keys = {tuple(int(k) for k in key) for key in jax.random.split(jax.random.PRNGKey(5), 3)}
    assert res.trials_used == len(res.trials) <= 24 and res.trials_used % 3 == 0  # every rollout a trial
    assert {t.key for t in res.trials} == keys  # paired: nothing else was flown
    pi0 = [t for t in res.trials if t.label == "pi0"]
    assert len(pi0) == 3 and res.history[0]["real_cost"] == pytest.approx(np.mean([t.cost for t in pi0]))
    assert res.history[-1]["real_cost"] < 0.75 * res.history[0]["real_cost"]
    test = jax.random.split(jax.random.PRNGKey(99), 64)  # held-out keys
    learned, first = held_out(res.policy, PROBLEM, real, test), held_out(pi0[0].policy, PROBLEM, real, test)
    assert learned.expected_cost < 0.8 * first.expected_cost and learned.summary()["held_out_keys"] == 64
    low, high = learned.ci95
    assert low < learned.expected_cost < high
    # Starting from one trial per policy: the count doubles (1, 2, 4) on the same common keys, each group
    # of an evaluation flown on the first keys of the list, and the incumbent's extra flights join its group.
    adaptive = BiasCorrectedDDP(search=LineSearch(flying=SequentialSearch()),
                                evaluation=RepeatedTrials(repeats=4, seed=5, start=1), acceptance=PairedComparison())
    res = ja.learn(PROBLEM, real, budget=30, progress=False, solver=adaptive)
    order = [tuple(int(k) for k in key) for key in jax.random.split(jax.random.PRNGKey(5), 4)]
    groups = {}
    for t in res.trials:
        step = None if np.isnan(t.alpha) else t.alpha
        groups.setdefault((t.iteration, t.label, step), []).append(order.index(t.key))
    sizes = sorted({len(g) for g in groups.values()})
    assert sizes[0] == 1 and max(sizes) > 1 and all(sorted(g) == list(range(len(g))) for g in groups.values())
    assert res.history[-1]["real_cost"] < 0.85 * res.history[0]["real_cost"]


@pytest.mark.slow
def test_noise_aware_learning_on_a_black_box_uses_the_statistical_rule():
    rng = np.random.default_rng(0)
    state = {}
    cart = _Cart(1.2, jnp.zeros(H))

    def reset():
        state["t"], state["x"] = 0, np.zeros(2)
        return state["x"]

    def step(u):
        force = np.zeros(H)
        force[state["t"]] = 0.6 * rng.normal()
        state["x"] = np.asarray(_Cart(1.2, jnp.asarray(force))(jnp.asarray(state["x"]), jnp.asarray(u), state["t"]))
        state["t"] += 1
        return state["x"]

    del cart
    box = BlackBoxSystem(reset, step, H, -np.full(1, 5.0), np.full(1, 5.0))
    solver = _solver(repeats=6)
    res = ja.learn(PROBLEM, box, budget=30, progress=False, solver=solver)
    assert isinstance(solver.acceptance, PairedComparison) and solver.evaluation.keys(
        type("R", (), {"system": box})()) is None  # unpaired: PairedComparison applies the Welch test
    assert all(t.key is None for t in res.trials) and res.trials_used <= 30
    accepted = [h for h in res.history[1:] if h["improved"]]
    assert accepted, "the first steps from pi0 gain far more than the noise and must be accepted"


@pytest.mark.slow
def test_sample_average_oracle_is_validated_against_its_mean_dynamics_plan():
    real = JaxSystem(NoisyCart(), X0, H, -jnp.full(1, 5.0), jnp.full(1, 5.0))
    mean = ja.ControlProblem(lambda x, u, t: _Cart(1.2, jnp.zeros(H))(x, u, t), running, terminal, X0,
                             jnp.zeros((H, 1)), -jnp.full(1, 5.0), jnp.full(1, 5.0))
    keys = jax.random.split(jax.random.PRNGKey(1), 48)
    policy, info = sample_average_oracle(mean, NoisyCart(), keys[:16], validation_keys=keys[16:])
    first, last = info["train_cost"]
    assert last <= first  # iLQR on the sample average does not make its own objective worse
    plan, saa = info["validation_cost"]
    assert info["sample_average_kept"] == (saa < plan)  # kept only when it wins on unseen draws
    test = jax.random.split(jax.random.PRNGKey(2), 200)
    chosen = held_out(policy, mean, real, test)
    plain = held_out(info["mean_solution"].policy, mean, real, test)
    # On this nearly linear toy certainty equivalence holds: the mean plan is close to optimal, so the
    # validated choice is within half a percent of it on held-out draws either way.
    assert chosen.expected_cost <= plain.expected_cost * 1.005


@pytest.mark.slow
def test_run_with_wind_reports_held_out_costs_and_draws_the_fan(tmp_path):
    from pathlib import Path

    from jaxrl_approx import cli

    hop = str(Path(__file__).parent / "data" / "hop.toml")
    out = tmp_path / "windy"
    assert cli.main(["run", "--scenario", hop, "--budget", "8", "--repeats", "3", "--wind", "moderate",
                     "--held-out-keys", "12",
                     "--out", str(out), "--quiet"]) == 0
    import json

    report = json.loads((out / "report.json").read_text())
    assert report["scenario"]["wind"] == "moderate"
    for name, m in report["methods"].items():
        assert {"expected_cost", "expected_cost_ci95", "crash_rate", "held_out_keys"} <= set(m), name
        low, high = m["expected_cost_ci95"]
        assert low <= m["expected_cost"] <= high and 0.0 <= m["crash_rate"] <= 1.0 and m["held_out_keys"] == 12
    assert report["methods"]["learned"]["trials"] <= 8
    assert (out / "figures" / "fan.png").is_file() and "## In wind" in (out / "report.md").read_text()


@pytest.mark.slow
def test_run_with_wind_none_reports_exactly_the_deterministic_costs(tmp_path):
    import json
    from pathlib import Path

    from jaxrl_approx import cli

    hop = str(Path(__file__).parent / "data" / "hop.toml")
    reports = []
    for extra in ([], ["--wind", "none"]):
        out = tmp_path / f"run{len(reports)}"
        assert cli.main(["run", "--scenario", hop, "--budget", "4", "--out", str(out), "--quiet", *extra]) == 0
        reports.append(json.loads((out / "report.json").read_text()))
    plain, calm = reports
    assert plain == calm  # every cost and criterion: 0.0 relative difference, and no wind fields
    assert "wind" not in plain["scenario"] and "expected_cost" not in plain["methods"]["learned"]


def test_noise_aware_hands_its_schedule_to_the_evaluation():
    # the command's wind runs use NoiseAware(start=2, common_keys=False): the schedule learn's NoiseCheck goes on with
    ev = NoiseAware(repeats=6, start=2, common_keys=False).evaluation()
    assert (ev.repeats, ev.start, ev.common_keys, ev.replay) == (6, 2, False, True)
    assert ev.sample_average == ja.learning.NoiseCheck().noisy.sample_average
    assert NoiseAware().evaluation().common_keys  # the explicit solver's default: common keys
