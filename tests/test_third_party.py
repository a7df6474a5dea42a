"""The crude lunar-lander model (``jaxrl_approx.envs.Lander``) and the costs and runs of
``benchmarks/third_party.py``: what they claim to be (default suite, no Box2D), and against Gymnasium's
LunarLanderContinuous-v3 itself (slow, needs Box2D)."""

import importlib.util
import sys
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrl_approx as ja
from jaxrl_approx import Policy
from jaxrl_approx.envs import Lander, hull_touches, make_lander_env

_BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.append(str(_BENCH))  # the script imports _common; appended, so benchmarks/mujoco.py never shadows mujoco
_SPEC = importlib.util.spec_from_file_location("third_party", _BENCH / "third_party.py")
tp = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(tp)

REST = jnp.array([0.05, 0.3, 0.0, 0.0, 0.0, 0.0])
lander = Lander()


def test_model_constants_come_from_the_source_polygon():
    # LANDER_POLY's area is 867 px^2 at 30 px/m, density 5; the engine gives 13 * 4/30 N s per step
    assert Lander.MASS_KG == pytest.approx(5.0 * 867 / 900, rel=1e-12)
    assert Lander.HOVER_POWER == pytest.approx(0.2 * Lander.MASS_KG / (13 * 4 / 30), rel=1e-12)
    assert 0.5 < Lander.HOVER_POWER < 0.6  # the real engine can hold the lander: hover is above its 50 % cut-off


def test_hover_power_balances_gravity_and_engine_off_falls_at_g():
    hover = lander(REST, jnp.array([Lander.HOVER_POWER, 0.0]), 0)
    np.testing.assert_allclose(hover, REST, atol=1e-15)  # at rest, held exactly
    fall = lander(REST, jnp.zeros(2), 0)
    np.testing.assert_allclose(fall[3], -10.0 / 50 / 7.5, rtol=1e-12)  # one step of g, in observation units
    np.testing.assert_allclose(fall[1], REST[1] + fall[3] * 7.5 / 50 / (20 / 3), rtol=1e-12)  # then moves


def test_side_thrust_pushes_along_the_body_and_turns_it_clockwise():
    nxt = lander(REST, jnp.array([Lander.HOVER_POWER, 1.0]), 0)
    assert nxt[2] > 0 and nxt[5] < 0  # +x push, negative angular velocity (the source's signs)
    tilted = REST.at[4].set(0.3)
    up = lander(tilted, jnp.array([1.0, 0.0]), 0)
    assert up[2] < 0  # thrust along a body tilted counter-clockwise pushes to -x


@pytest.mark.parametrize("aim", sorted(tp.AIMS))
def test_costs_are_smallest_at_the_aim_with_the_engines_off(aim):
    running, terminal = tp.costs(tp.AIMS[aim])
    target = jnp.array([0.0, tp.AIMS[aim], 0.0, 0.0, 0.0, 0.0])
    assert float(running(target, jnp.zeros(2), 0)) == 0.0 and float(terminal(target)) == 0.0
    np.testing.assert_allclose(jax.grad(terminal)(target), 0.0, atol=1e-15)
    assert float(terminal(target.at[1].add(0.1))) == pytest.approx(100 * 0.01, rel=1e-12)
    assert float(running(target, jnp.array([Lander.HOVER_POWER, 0.0]), 0)) == pytest.approx(
        0.1 * 0.3 * Lander.HOVER_POWER**2, rel=1e-12)


@pytest.mark.slow
def test_a_plan_stuck_after_the_continuations_converges_when_restarted():
    # Reset seed 18 of LunarLanderContinuous-v3 (its first observation, to 8 digits; no Box2D needed), settle
    # cost: full DDP from the hover guess flips the lander over and still crawls downhill after DDP 200, iLQR
    # 500 and DDP 500 (the chain before the restart); iLQR from the hover guess converges (about 17 s).
    from jaxrl_approx import ddp
    from jaxrl_approx.learning import PLAN_FALLBACKS, plan_in_model

    x0 = jnp.array([0.00650425, 1.41972423, 0.65879679, 0.39127856, -0.00753003, -0.14922732])
    running, terminal = tp.costs(tp.AIMS["settle"])
    us0 = jnp.tile(jnp.array([Lander.HOVER_POWER, 0.0]), (tp.HORIZON, 1))
    problem = ja.ControlProblem(lander, running, terminal, x0, us0, jnp.asarray(Lander.LOWER),
                                jnp.asarray(Lander.UPPER))
    first = ddp.DDP(max_iter=200)  # the learning solver's default plan
    old = plan_in_model(problem, solver=first, fallbacks=PLAN_FALLBACKS[:2])
    assert old.result == ddp.RESULTS.max_iterations and float(old.cost) > 300  # measured 326.3
    assert float(np.abs(old.xs[:, 4]).max()) > 5.0  # upside down and round (5.7 rad)
    new = plan_in_model(problem, solver=first)
    assert bool(new.success)
    assert float(new.cost) == pytest.approx(26.1517, abs=1e-3)  # measured 26.15172
    assert float(np.abs(new.xs[:, 4]).max()) < 1.0  # upright (0.62 rad at most)


@pytest.mark.slow
def test_model_against_the_box2d_lander():
    pytest.importorskip("Box2D")
    env = make_lander_env()
    env.reset(seed=0)
    assert env.unwrapped.lander.mass == pytest.approx(Lander.MASS_KG, rel=1e-6)
    obs, *_ = env.step(np.array([-1.0, 0.0], np.float32))
    steps = [env.step(np.array([-1.0, 0.0], np.float32))[0] for _ in range(3)]
    np.testing.assert_allclose(steps[-1][3] - steps[-2][3], -10.0 / 50 / 7.5, rtol=0.02)  # free fall at g
    vy = [env.step(Lander.to_action(np.array([Lander.HOVER_POWER, 0.0])))[0][3] for _ in range(20)]
    assert abs(np.mean(np.diff(vy))) < 0.1 * 10.0 / 50 / 7.5  # the model's hover power nearly holds it


@pytest.mark.slow
def test_lander_events_and_the_vector_system_on_box2d():
    pytest.importorskip("Box2D")
    H = tp.HORIZON
    off = Policy.open_loop(jnp.zeros((H, 2)), jnp.zeros((H + 1, 6)))
    full = Policy.open_loop(jnp.tile(jnp.array([0.7, 0.0]), (H, 1)), jnp.zeros((H + 1, 6)))
    hover = Policy.open_loop(jnp.tile(jnp.array([Lander.HOVER_POWER, 0.0]), (H, 1)), jnp.zeros((H + 1, 6)))
    sequential = tp.lander_system(3).run([off, full, hover])
    assert sequential[0].event == "crash" and sequential[0].rewards[sequential[0].done_at - 1] == -100
    vec = tp.lander_system(3, vector=3, asynchronous=False)
    for a, b in zip(vec.run([off, full, hover]), sequential):
        np.testing.assert_allclose(a.xs, b.xs, atol=1e-12)
        np.testing.assert_allclose(a.rewards, b.rewards, atol=1e-12)
        assert (a.done_at, a.event) == (b.done_at, b.event)


@pytest.mark.slow
def test_learn_with_the_defaults_lands_seed_0_and_counts_every_episode():
    pytest.importorskip("Box2D")
    row, result = tp.run_seed(0, "settle", lambda msg: None)
    assert row["pi0"]["success"] and row["learned"]["success"]  # measured: both land (rewards 297 and 306)
    assert row["learned"]["cost"] <= row["pi0"]["cost"] and row["learned"]["total_reward"] >= 200
    assert row["episodes_used"] == len(result.trials) <= tp.BUDGET
    assert [t["index"] for t in row["trials"]] == list(range(row["episodes_used"]))


@pytest.mark.slow
def test_the_wind_repeats_in_every_episode_of_a_seed():
    # the premise of the wind runs: the environment's wind is a fixed function of the step from an offset drawn
    # at reset(seed), so the time-varying bias of one episode describes the next; it is not in the model
    pytest.importorskip("Box2D")
    H = tp.HORIZON
    hover = Policy.open_loop(jnp.tile(jnp.array([Lander.HOVER_POWER, 0.0]), (H, 1)), jnp.zeros((H + 1, 6)))
    first, again = tp.lander_system(6, tp.WIND).run([hover, hover])
    calm = tp.lander_system(6).run([hover])[0]
    np.testing.assert_array_equal(first.xs, again.xs)
    assert first.done_at == again.done_at and first.event == again.event
    steps = min(first.done_at or H, calm.done_at or H)
    drift = np.abs(first.xs[:steps, 2] - calm.xs[:steps, 2]).max()
    assert drift > 0.5  # measured 1.08 (5.4 m/s) within 84 steps: the wind pushes sideways
    # the problem starts where the windy environment's reset leaves the lander (reset takes one step, in wind)
    windy, still = (np.asarray(tp.problem_for(6, tp.AIMS["settle"], w).x0) for w in (tp.WIND, None))
    assert abs(windy[5] - still[5]) > 5e-3  # measured 0.0117 of angular velocity from one step of turbulence


def test_a_solver_variant_needs_runs_and_each_changes_one_part_of_the_defaults(capsys, monkeypatch):
    from jaxrl_approx.learning import BiasCorrectedDDP

    with pytest.raises(SystemExit) as exit_:
        tp.main(["--variant", "no_replan"])
    assert exit_.value.code == 2 and "--variant needs --runs" in capsys.readouterr().err
    default = BiasCorrectedDDP()
    assert repr(tp.VARIANTS["default"]()) == repr(default)
    assert eqx.tree_equal(default, BiasCorrectedDDP.from_options())  # what learn flies without solver=
    changed = {"ridge1": ("model", "first_order", "ridge", 1.0),
               "first_order_iterations3": ("model", "first_order", "iterations", 3),
               "replan_backoff16": ("hooks", "replan", "backoff", 16.0),
               "open_loop_replan": ("hooks", "replan", "closed_loop", None)}
    off = {"no_replan": ("hooks", "replan"), "no_probe": ("hooks", "probe")}
    assert set(changed) | set(off) == set(tp.VARIANTS) - {"default"}
    for name, (part, sub, field, value) in changed.items():
        solver = tp.VARIANTS[name]()
        here, there = getattr(getattr(solver, part), sub), getattr(getattr(default, part), sub)
        assert getattr(here, field) == value != getattr(there, field)
        assert repr(solver.replace(**{part: getattr(default, part)})) == repr(default)  # nothing else
    for name, (part, sub) in off.items():
        solver = tp.VARIANTS[name]()
        assert getattr(getattr(solver, part), sub) is None and getattr(getattr(default, part), sub) is not None
        assert repr(solver.replace(**{part: getattr(default, part)})) == repr(default)
    assert tp.RUNS["settle_wind_events"] == ("settle", {"success": -10.0, "crash": 10.0}, tp.WIND)
    # a seed whose plan is refused is diagnosed with the variant's solver, only its plan allowed unconverged
    flown = {}

    def learn(problem, system, **kw):
        flown.update(kw)
        raise KeyboardInterrupt  # stop there: nothing is flown

    monkeypatch.setattr(tp.ja, "learn", learn)
    monkeypatch.setattr(tp, "lander_system", lambda seed, env=None, **kw: None)
    running, terminal = tp.costs(tp.AIMS["pad"])  # the problem from a lander state, no Box2D reset
    problem = ja.ControlProblem(lander, running, terminal, REST, jnp.tile(jnp.array([Lander.HOVER_POWER, 0.0]),
                                (tp.HORIZON, 1)), jnp.asarray(Lander.LOWER), jnp.asarray(Lander.UPPER))
    with pytest.raises(KeyboardInterrupt):
        tp.plan_failure(0, "pad", problem, None, RuntimeError("refused"), tp.VARIANTS["no_replan"]())
    assert flown["solver"].plan.allow_unconverged and flown["solver"].hooks.replan is None


def test_the_report_says_where_the_event_probe_flew_and_landed():
    def row(seed, *labels_events):
        return {"seed": seed, "trials": [{"label": lab, "success": ev == "success"} for lab, ev in labels_events]}

    rows = [row(3, ("pi0", None), ("probe", "success")), row(5, ("pi0", None)), row(8, ("probe", None))]
    assert tp.probe_sentence(rows) == " The event probe flew on 2 seeds (3, 8); its episode landed on 1 (3)."
    assert tp.probe_sentence([row(5, ("pi0", None))]) == ""
    one = " The event probe flew on 1 seed (8); its episode landed on 0."
    assert tp.probe_sentence([row(8, ("probe", None))]) == one


def test_the_model_crash_test_is_the_hull_at_the_pad_height():
    # Upright the hull's bottom (10 px below the centre) meets the pad when the centre is LEG_DOWN - 10 = 8 px
    # above the legs' touchdown height: observation y = -8/30 / (20/3) = -0.04. Tilted, a corner reaches it
    # sooner; off the screen is a crash too. The legs are not in the model.
    touches = jax.jit(hull_touches)
    y_flat = -(18 - 10) / 30 / (20 / 3)
    assert not bool(touches(jnp.array([0.0, y_flat + 1e-6, 0, 0, 0.0, 0])))
    assert bool(touches(jnp.array([0.0, y_flat - 1e-6, 0, 0, 0.0, 0])))
    assert bool(touches(jnp.array([0.0, y_flat + 0.01, 0, 0, 0.5, 0])))  # tilted: the corner (-17, -10) is lower
    assert bool(touches(jnp.array([1.0, 0.5, 0, 0, 0.0, 0]))) and not bool(touches(REST))
    us0 = jnp.tile(jnp.array([Lander.HOVER_POWER, 0.0]), (tp.HORIZON, 1))
    problem = ja.ControlProblem(lander, *tp.costs(tp.AIMS["settle"]), REST, us0,
                                events=tp.MODEL_EVENTS["settle_wind_crash_test"])  # what problem_for builds
    assert [e for e, _ in problem.events] == ["crash"]
    assert tp.RUNS["settle_wind_crash_test"] == tp.RUNS["settle_wind_events"]  # the same costs, the model's test
    assert set(tp.MODEL_EVENTS) <= set(tp.RUNS)
