"""Wind on the true craft: the gust process's statistics, the same key giving the same flight, zero
wind giving exactly the deterministic craft, and bad input named."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrl_approx as ja
from jaxrl_approx.craft import DeckContact, Scenario, ScenarioError, WindParams, WindyCraft
from jaxrl_approx.systems import BlackBoxSystem, JaxSystem, TrialRecorder

KEYS = 4000
H = 300
DT = 0.1
TAU = 2.0
SIGMA = 1.5
MEAN = (3.0, -1.0)


@pytest.fixture(scope="module")
def samples():
    wind = WindParams(mean_m_s=MEAN, gust_std_m_s=SIGMA, correlation_time_s=TAU, thrust_noise_N=0.2,
                      torque_noise_N_m=0.01)
    keys = jax.random.split(jax.random.PRNGKey(7), KEYS)
    s = jax.vmap(lambda k: wind.sample(k, H, DT))(keys)
    return np.asarray(s.wind_m_s), np.asarray(s.actuator)


def test_gust_mean_and_variance_match_the_definition(samples):
    w, _ = samples
    # Mean: all steps of all keys; the standard error of a key's time average is about
    # sigma sqrt(2 tau / (H dt)) = 0.55, over 4000 keys 0.009: a tolerance of 0.04 is over 4 errors.
    assert np.allclose(w.mean(axis=(0, 1)), MEAN, atol=0.04)
    # Variance across keys at the first, a middle and the last step (stationary from t = 0): the
    # relative standard error of a sample variance of 4000 normals is sqrt(2 / 4000) = 2.2 %; 9 % allowed.
    for t in (0, H // 2, H - 1):
        assert np.allclose(w[:, t].var(axis=0), SIGMA**2, rtol=0.09), t


@pytest.mark.parametrize("lag", [1, 5, 20, 40])
def test_gust_correlation_time_matches_the_definition(samples, lag):
    w, _ = samples
    g = w - np.asarray(MEAN)
    a, b = g[:, 100], g[:, 100 + lag]
    rho = (a * b).mean(axis=0) / np.sqrt((a * a).mean(axis=0) * (b * b).mean(axis=0))
    # exp(-lag dt / tau); the standard error of a correlation over 4000 keys is below (1 - rho^2) / 63 = 0.016.
    assert np.allclose(rho, np.exp(-lag * DT / TAU), atol=0.06), (lag, rho)


def test_actuator_noise_is_white_with_the_stated_spread(samples):
    _, act = samples
    assert np.allclose(act.std(axis=(0, 1)), [0.2, 0.01], rtol=0.03)
    a, b = act[:, 10], act[:, 11]
    assert np.all(np.abs((a * b).mean(axis=0) / (a.std(axis=0) * b.std(axis=0))) < 0.06)


def test_wind_level_values_and_a_calm_level():
    assert WindParams.level("none").is_calm() and not WindParams.level("moderate").is_calm()
    sc = Scenario.default()
    assert not sc.windy and sc.wind_level == "none" and sc.summary()["wind"] == "none"
    windy = sc.variant(wind={"level": "moderate", "gust_std_m_s": 1.0})
    assert windy.windy and windy.wind_level == "moderate" and float(windy.wind.gust_std_m_s) == 1.0
    assert float(windy.wind.mean_m_s[0]) == ja.craft.WIND_LEVELS["moderate"]["mean_m_s"][0]


@pytest.fixture(scope="module")
def short():
    return Scenario.default().variant(horizon=80, wind={"level": "strong"})


def _policy(sc):
    us = sc.hover_controls() * jnp.asarray([[1.05, 0.0]])
    return ja.Policy.open_loop(us, jnp.zeros((sc.horizon + 1, 6)))


def test_identical_keys_give_identical_flights_and_others_differ(short):
    system = short.real_system()
    keys = jnp.stack([jax.random.PRNGKey(3), jax.random.PRNGKey(3), jax.random.PRNGKey(4)])
    a, b, c = system.run([_policy(short)] * 3, keys=keys)
    assert np.array_equal(a.xs, b.xs) and a.key == b.key == tuple(int(k) for k in jax.random.PRNGKey(3))
    assert not np.allclose(a.xs, c.xs)
    # Any system of the scenario, the same key: the same flight, wherever it sits in the batch.
    again = short.real_system(seed=99).run([_policy(short)] * 3, keys=keys[::-1])
    assert np.array_equal(again[0].xs, c.xs) and np.array_equal(again[2].xs, a.xs)
    # Without keys the system draws fresh ones, and records them.
    fresh = system.run([_policy(short)] * 3)
    assert len({o.key for o in fresh}) == 3 and not np.allclose(fresh[0].xs, fresh[1].xs)


def test_the_recorder_records_each_trials_key_and_a_run_directory_keeps_it(short, tmp_path):
    system = short.real_system()
    cost = lambda xs, us: float(np.sum(np.asarray(xs)[:, 1] ** 2))  # noqa: E731
    rec = TrialRecorder(system, cost, 3, run_dir=tmp_path / "r", progress=False)
    key = jax.random.PRNGKey(11)
    (t1,) = rec.run([_policy(short)], keys=key[None])
    (t2,) = rec.run([_policy(short)])
    rec.close()
    assert t1.key == tuple(int(k) for k in key) and t2.key is not None and t2.key != t1.key
    again = TrialRecorder(system, cost, 3, run_dir=tmp_path / "r", resume=True, progress=False)
    assert [t.key for t in again.restore(2)] == [t1.key, t2.key]
    again.close()
    replay = system.run([_policy(short)], keys=jnp.asarray(t2.key, jnp.uint32)[None])[0]
    assert np.array_equal(replay.xs, t2.xs)


def test_zero_wind_is_exactly_the_deterministic_craft(short):
    sc = short.variant(wind={"level": "none"})
    policy = _policy(sc)
    det = sc.real_system()
    assert isinstance(det.dynamics, DeckContact) and not det.seedable  # today's system, untouched
    calm = JaxSystem(WindyCraft(sc.true, WindParams(), sc.horizon, DeckContact(sc.true, sc.deck)), sc.x0,
                     sc.horizon, sc.lower, sc.upper, crashed=sc.deck.collides)
    (a,), (b,) = det.run([policy]), calm.run([policy], keys=jax.random.PRNGKey(5)[None])
    assert np.array_equal(a.xs, b.xs) and a.done_at == b.done_at  # bitwise: 0.0 relative difference
    x, u = sc.x0 + 1.0, jnp.asarray([11.0, 0.1])
    assert np.array_equal(sc.true(x, u, 0), sc.true.advance(x, u, air_m_s=lambda s: jnp.zeros(2),
                                                              actuator_noise=jnp.zeros(2)))


def test_bad_wind_input_is_named():
    with pytest.raises(ScenarioError, match=r"wind\.gust_std_m_s.*\[0"):
        Scenario.default().variant(wind={"gust_std_m_s": -1.0})
    with pytest.raises(ScenarioError, match=r"wind\.level.*none, light, moderate, strong.*'gale'"):
        Scenario.from_config({"wind": {"level": "gale"}})
    with pytest.raises(ScenarioError, match=r"wind\.mean_m_s.*2 numbers"):
        Scenario.default().variant(wind={"mean_m_s": [1.0]})
    with pytest.raises(ValueError, match="gust_std_m_s"):
        WindParams(gust_std_m_s=-0.5)
    with pytest.raises(ValueError, match=r"key must be one jax.random key.*shape \(3,\)"):
        WindParams().sample(jnp.zeros(3, jnp.uint32), 10, 0.1)


def test_bad_keys_are_named(short):
    system = short.real_system()
    with pytest.raises(ValueError, match=r"keys must hold one jax.random key per trial.*\(2, 2\).*\(1, 2\)"):
        system.run([_policy(short)] * 2, keys=jax.random.PRNGKey(0)[None])
    with pytest.raises(ValueError, match="deterministic"):
        Scenario.default().real_system().run([_policy(Scenario.default())], keys=jax.random.PRNGKey(0)[None])
    box = BlackBoxSystem(lambda: np.zeros(1), lambda u: np.zeros(1), 3)
    assert not box.seedable
    with pytest.raises(ValueError, match="cannot be seeded"):
        box.run([ja.Policy.open_loop(jnp.zeros((3, 1)), jnp.zeros((4, 1)))], keys=jax.random.PRNGKey(0)[None])


def test_typed_keys_are_accepted(short):
    system = short.real_system()
    typed = jax.random.split(jax.random.key(3), 1)
    raw = jax.random.key_data(typed)
    assert np.array_equal(system.run([_policy(short)], keys=typed)[0].xs, system.run([_policy(short)], keys=raw)[0].xs)


def test_a_scenario_file_names_its_wind(tmp_path):
    path = tmp_path / "windy.toml"
    path.write_text('horizon = 50\n[wind]\nlevel = "light"\ncorrelation_time_s = 3.0\n')
    sc = Scenario.from_file(path)
    assert sc.wind_level == "light" and float(sc.wind.correlation_time_s) == 3.0 and sc.windy
    dumped = ja.report.scenario_toml(sc.to_config())
    assert 'level = "light"' in dumped
    (tmp_path / "again.toml").write_text(dumped)
    assert Scenario.from_file(tmp_path / "again.toml").to_config() == sc.to_config()


def test_gymnasium_seeds_each_episode_from_its_key_and_a_black_box_is_measured_on_fresh_noise():
    from jaxrl_approx.systems import GymnasiumSystem

    class Env:  # a stand-in for a Gymnasium environment: its noise comes from the reset seed
        spec = None

        def reset(self, seed=None, options=None):
            self.rng, self.x = np.random.default_rng(seed), 0.0
            return np.array([self.x]), {}

        def step(self, action):
            self.x += float(action[0]) + self.rng.normal()
            return np.array([self.x]), 0.0, False, False, {}

    env = Env()
    system = GymnasiumSystem(env, lambda o: o, lambda u: u, 4, seed=0)
    policy = ja.Policy.open_loop(jnp.zeros((4, 1)), jnp.zeros((5, 1)))
    keys = jnp.stack([jax.random.PRNGKey(1), jax.random.PRNGKey(1), jax.random.PRNGKey(2)])
    a, b, c = system.run([policy] * 3, keys=keys)
    assert system.seedable and a.key == b.key and np.array_equal(a.xs, b.xs) and not np.allclose(a.xs, c.xs)
    plain = system.run([policy] * 2)  # no keys: the configured seed, every episode alike
    assert np.array_equal(plain[0].xs, plain[1].xs) and plain[0].key is None
    rng = np.random.default_rng(0)
    box = BlackBoxSystem(lambda: np.zeros(1), lambda u: np.asarray(u) + rng.normal(size=1), 4)
    problem = ja.ControlProblem(lambda x, u, t: x + u, lambda x, u, t: x @ x, lambda x: x @ x, jnp.zeros(1),
                                jnp.zeros((4, 1)))
    measured = ja.pilots.held_out(policy, problem, box, jax.random.split(jax.random.PRNGKey(0), 6))
    assert len(set(np.round(measured.costs, 12))) == 6 and measured.summary()["held_out_keys"] == 6
