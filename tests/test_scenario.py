import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrl_approx import rollout, trajectory_cost
from jaxrl_approx.craft import Scenario, ScenarioError, default_config


@pytest.fixture(scope="module")
def scenario():
    return Scenario.default()


def test_default_scenario_shape(scenario):
    assert scenario.horizon == 600 and scenario.dt_s == pytest.approx(0.1)
    assert scenario.reference.xy.shape == (601, 2)
    np.testing.assert_allclose(scenario.x0, [5.0, 0.7, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(scenario.reference.xy[-1], scenario.deck.landing_xy, atol=1e-12)
    assert scenario.summary()["mismatch"] == 1.0


def test_costs_are_zero_on_a_perfect_hover_and_positive_off_it(scenario):
    x = jnp.concatenate([scenario.reference.xy[0], jnp.zeros(4)])
    u = scenario.approx.params.hover_control
    terms = scenario.running_cost.breakdown(x, u, 0)
    assert float(terms["TrackingCost"]) == 0.0 and float(terms["EffortCost"]) == 0.0
    assert float(terms["SmoothnessCost"]) == 0.0
    off = x.at[1].add(1.0).at[5].set(0.5)
    terms_off = scenario.running_cost.breakdown(off, u.at[1].set(0.3), 0)
    w = scenario.config["costs"]
    assert float(terms_off["TrackingCost"]) == pytest.approx(w["tracking"]["w_pos"] * 1.0)
    assert float(terms_off["EffortCost"]) == pytest.approx(w["effort"]["weights"][1] * 0.09)
    assert float(terms_off["SmoothnessCost"]) == pytest.approx(0.01 * (u[0] * 0.5) ** 2 + 0.25)
    assert float(scenario.terminal_cost(jnp.concatenate([scenario.deck.landing_xy, jnp.zeros(4)]))) == 0.0


def test_clearance_margin_fades_over_pads(scenario):
    c = scenario.running_cost.terms[3]
    assert float(c.margin(jnp.array(5.0))) < 1e-3          # over the start pad
    assert float(c.margin(jnp.array(60.0))) == pytest.approx(2.0, rel=1e-6)
    low = jnp.array([60.0, 8.8, 0.0, 0.0, 0.0, 0.0])       # 0.1 m above the shelf
    assert float(c(low, jnp.zeros(2), 0)) > 100.0


def test_cost_gradients_match_finite_differences(scenario):
    x = jnp.array([60.0, 10.0, 0.1, 3.0, 0.5, 0.2])
    u = jnp.array([10.0, 0.1])
    g = jax.grad(scenario.running_cost, argnums=(0, 1))(x, u, 100)
    eps = 1e-6
    for i in range(6):
        e = jnp.zeros(6).at[i].set(eps)
        fd = (scenario.running_cost(x + e, u, 100) - scenario.running_cost(x - e, u, 100)) / (2 * eps)
        np.testing.assert_allclose(g[0][i], fd, rtol=1e-5, atol=1e-6)


def test_trajectory_cost_and_no_retrace_on_weight_change(scenario):
    us = scenario.hover_controls()

    @eqx.filter_jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def cost(sc_costs, us):
        run, term = sc_costs
        traj = rollout(scenario.approx, scenario.x0, us)
        return trajectory_cost(run, term, traj.xs, traj.us)

    c1 = cost((scenario.running_cost, scenario.terminal_cost), us)
    heavier = scenario.variant(costs={"tracking": {"w_pos": 2.0}})
    c2 = cost((heavier.running_cost, heavier.terminal_cost), us)
    assert float(c2) > float(c1) > 0


def test_variant_changes_only_what_is_named(scenario):
    mild = scenario.variant(true_craft={"mismatch": 0.0}, name="mild")
    assert mild.name == "mild"
    assert float(mild.true.effective()["gravity_m_s2"]) == pytest.approx(9.0)
    np.testing.assert_allclose(mild.reference.xy, scenario.reference.xy)
    short = scenario.variant(waypoints={"t_s": [0.0, 5.0], "xy_m": [[5.0, 0.7], [20.0, 10.0]]},
                             deck={"vertices": [[-20.0, 0.0], [40.0, 0.0]], "landing_pad": {"x_m": 30.0, "half_width_m": 3.0}})
    assert short.horizon == 50
    np.testing.assert_allclose(short.deck.landing_xy, [30.0, 0.7])


def test_from_toml_and_json_files(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text('name = "light"\nhorizon = 100\n[true_craft]\nmismatch = 0.5\n[costs.tracking]\nw_pos = 3.0\n')
    s = Scenario.from_file(toml)
    assert s.name == "light" and s.horizon == 100
    assert float(s.true.true.mismatch) == 0.5
    assert float(s.running_cost.terms[0].w_pos) == 3.0
    js = tmp_path / "s.json"
    js.write_text(json.dumps(s.to_config()))
    s2 = Scenario.from_file(js)
    assert s2.horizon == 100 and s2.to_config() == s.to_config()


@pytest.mark.parametrize(
    "override, match",
    [
        ({"craft": {"dt_s": 0.0}}, "dt_s"),
        ({"horizon": 0}, "horizon"),
        ({"horizon": -5}, "horizon"),
        ({"start": [0.0, float("nan"), 0, 0, 0, 0]}, "start state must be finite"),
        ({"start": [0.0, 1.0]}, "6 numbers"),
        ({"start": [60.0, 5.0, 0, 0, 0, 0]}, "inside the deck"),
        ({"waypoints": {"t_s": [0.0, 3.0, 2.0], "xy_m": [[5, 1], [6, 2], [7, 3]]}}, "time order"),
        ({"waypoints": {"t_s": [0.0, 3.0], "xy_m": [[60, 2], [70, 20]]}, "start": [5, 0.7, 0, 0, 0, 0]}, "reference starts inside the deck"),
        ({"deck": {"landing_pad": {"x_m": 299.0, "half_width_m": 5.0}}}, "landing_pad .* off the terrain"),
        ({"deck": {"start_pad": {"x_m": 25.0, "half_width_m": 2.0}}}, "not on flat terrain"),
        ({"craft": {"mas_kg": 1.0}}, "unknown scenario key 'craft.mas_kg'"),
        ({"craft": {"drag_N_s_m": -0.1}}, "craft.drag_N_s_m"),
        ({"craft": 3}, "must be a table"),
    ],
)
def test_bad_configurations_are_named(override, match):
    with pytest.raises(ScenarioError, match=match):
        Scenario.from_config(override)


def test_bad_files(tmp_path):
    with pytest.raises(ScenarioError, match="does not exist"):
        Scenario.from_file(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        Scenario.from_file(bad)
    badj = tmp_path / "bad.json"
    badj.write_text('{"name": "x",\n "horizon": }')
    with pytest.raises(ScenarioError, match="line 2"):
        Scenario.from_file(badj)
    other = tmp_path / "s.yaml"
    other.write_text("name: x")
    with pytest.raises(ScenarioError, match=".toml or .json"):
        Scenario.from_file(other)


def test_default_config_round_trips():
    cfg = default_config()
    assert Scenario.from_config(cfg).to_config() == Scenario.default().to_config()
