"""The models, glue, success test and fit of ``benchmarks/mujoco.py`` (dm_control swing-ups)."""

import importlib.util
import os
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("dm_control")
os.environ.setdefault("MUJOCO_GL", "disable")

_SPEC = importlib.util.spec_from_file_location(
    "mujoco_benchmark", Path(__file__).resolve().parents[1] / "benchmarks" / "mujoco.py")
mb = importlib.util.module_from_spec(_SPEC)
sys.modules[_SPEC.name] = mb  # its equinox modules are dataclasses, which look their module up
_SPEC.loader.exec_module(mb)

#: The textbook models with the XMLs' values: (model, largest one-step error allowed against MuJoCo).
TRUE = {"cartpole": (mb.CartPole(1.0, 0.1, 0.5, 10.0), 8e-3),
        "pendulum": (mb.Pendulum(1.0, 0.5, 1.0, 0.1, dt=0.02), 8e-3),
        "acrobot": (mb.Acrobot(1.0, 1.0, 1.0, 1.0, 2.0), 2.5e-2)}


@pytest.mark.parametrize("name", list(TRUE))
def test_the_textbook_model_with_the_xmls_values_steps_close_to_mujoco(name):
    # the same sign conventions as dm_control's state (angle 0 upright, positive towards +x); what is left is
    # Euler against MuJoCo's integrator, uniform rods against capsules and the damping the model leaves out
    task, (model, tol) = mb.TASKS[name], TRUE[name]
    from dm_control import suite

    env = suite.load(task.domain, task.task, task_kwargs={"random": 0})
    env.reset()
    physics, rng = env.physics, np.random.default_rng(1)
    nq = physics.model.nq
    for _ in range(5):
        x, u = rng.uniform(-1, 1, 2 * nq), rng.uniform(-1, 1, 1)
        physics.data.qpos[:], physics.data.qvel[:] = x[:nq], x[nq:]
        physics.forward()  # dm_control's Euler step reuses the last forward pass: a state set by hand needs one
        env.step(u)
        real = np.concatenate([physics.data.qpos, physics.data.qvel])
        predicted = np.asarray(model(jnp.asarray(x), jnp.asarray(u), 0))
        error = np.max(np.abs(predicted - real))
        assert error < tol and error < 0.25 * np.max(np.abs(real - x))  # a small part of the step's motion


def test_the_glue_restarts_every_trial_of_a_seed_from_the_same_state_and_records_rewards():
    task = mb.TASKS["cartpole"]
    system = mb.dm_control_system(task, 3, horizon=20)
    policy = mb.ja.Policy.open_loop(jnp.full((20, 1), 0.5), jnp.zeros((21, 4)))
    first, second = system.run([policy, policy])
    np.testing.assert_array_equal(first.xs, second.xs)  # dm_control would draw a new start without the re-seed
    assert abs(first.xs[0][1] - np.pi) < 0.05 and first.xs[0].shape == (4,)  # (x, theta, x_dot, theta_dot)
    assert first.rewards.shape == (20,) and np.all((first.rewards >= 0) & (first.rewards <= 1))
    other = mb.start_state(task, 4)
    assert not np.allclose(other, first.xs[0])


def test_the_success_test_wants_the_whole_last_second_upright_and_centred():
    task = mb.TASKS["cartpole"]

    class Flight:
        done_at = None

    up = Flight()
    up.xs = np.zeros((task.horizon + 1, 4))
    assert mb.success(task, up)
    off = Flight()
    off.xs = up.xs.copy()
    off.xs[-task.last, 0] = 0.3  # off-centre at the first step of the last second
    assert not mb.success(task, off)
    early = Flight()
    early.xs, early.done_at = up.xs, task.horizon - 1
    assert not mb.success(task, early)
    fallen = Flight()
    fallen.xs = up.xs.copy()
    fallen.xs[-task.last - 1, 1] = np.pi  # before the last second: allowed
    assert mb.success(task, fallen)


def test_the_pilots_fit_recovers_the_cartpole_from_flights_of_the_textbook_truth():
    task, truth = mb.TASKS["cartpole"], TRUE["cartpole"][0]
    rng = np.random.default_rng(0)
    xs, us = [jnp.array([0.0, np.pi, 0.0, 0.0])], rng.uniform(-1, 1, (200, 1))
    for u in us:
        xs.append(truth(xs[-1], jnp.asarray(u), 0))
    flight = mb.Flight(np.asarray(jnp.stack(xs)), us, None)
    fitted = mb.fit_model(task, task.models["textbook_off"], [flight])
    mc, mp, half, gain = (float(v) for v in task.learnable(fitted))
    # the cart-pole's motion depends on the masses and the gain through their ratios only (scaling all three
    # changes nothing); the prior toward the crude values picks the scale: the ratios and the length are found
    np.testing.assert_allclose([gain / (mc + mp), mp / (mc + mp), half], [10.0 / 1.1, 0.1 / 1.1, 0.5], rtol=1e-2)
    crude = [float(v) for v in task.learnable(task.models["textbook_off"])]
    assert abs(crude[3] / (crude[0] + crude[1]) - 10.0 / 1.1) > 1.0  # the crude model's ratio was far off


def test_the_oracle_flies_the_task_s_own_xml_and_the_other_variants_the_models_asked_for():
    cartpole, acrobot = mb.TASKS["cartpole"], mb.TASKS["acrobot"]
    assert mb.case_models(cartpole, "mpc_oracle", ["textbook_off"]) == ["mjx_true"]
    assert mb.case_models(cartpole, "mpc_fitted", ["mjx_off", "mjx_true", "nope"]) == ["mjx_off"]
    assert mb.case_models(cartpole, "mpc_fitted", ["textbook_off"]) == ["textbook_off"]
    assert mb.case_models(acrobot, "mpc_oracle", ["textbook_off"]) == ([] if "mjx_true" not in acrobot.models
                                                                       else ["mjx_true"])
    with pytest.raises(ValueError, match="the oracle flies the task's own XML"):
        mb.run_mpc_case(cartpole, 0, "mjx_off", "mpc_oracle")
    assert "mpc_oracle" in mb.VARIANTS and "mjx_true" in mb.VARIANTS["mpc_oracle"]


def test_the_model_free_baseline_spends_its_budget_on_knotted_open_loop_flights_and_keeps_the_cheapest(monkeypatch):
    """The cross-entropy baseline, cut to 2 generations of 4 on a 60-step pendulum: every flight a trial of the
    recorder (label ``cem``), piecewise-constant controls in the box, the row's cost the cheapest flight's; its
    sampler is seeded, so a case is repeatable."""
    monkeypatch.setattr(mb, "CEM_GENERATIONS", 2)
    monkeypatch.setattr(mb, "CEM_POPULATION", 4)
    monkeypatch.setattr(mb, "CEM_ELITE", 2)
    task = mb.TASKS["pendulum"]._replace(horizon=60)
    assert mb.case_models(task, "model_free", ["textbook_off"]) == ["none"]
    row = mb.run_model_free_case(task, 3, "none", "model_free")
    assert row["episodes"] == 8 and row["labels"] == ["cem"] * 8 and row["stop"] == "budget"
    assert row["cost"] == pytest.approx(min(row["costs"]), abs=1e-3) and row["pi0_cost"] == pytest.approx(
        row["costs"][0], abs=1e-3)
    again = mb.run_model_free_case(task, 3, "none", "model_free")
    assert again["costs"] == row["costs"]
    assert mb.run_model_free_case(task, 4, "none", "model_free")["costs"] != row["costs"]
    assert "10x the budget" in mb.VARIANTS["model_free"] and "model_free" in mb.VARIANTS
