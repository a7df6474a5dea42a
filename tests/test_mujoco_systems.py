"""Physics engines as real systems: DmControlSystem (suite tasks, any control.Environment), MujocoSystem (an MJCF
model), the start-drift flag of the trial recorder, and BlackBoxSystem's advice for what it cannot take."""

import json
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "disable")
mujoco = pytest.importorskip("mujoco")
pytest.importorskip("dm_control")

from _problems import killed_then_resumed  # noqa: E402
from dm_control import suite  # noqa: E402
from dm_control.rl import control  # noqa: E402
from dm_control.suite import pendulum as dm_pendulum  # noqa: E402

import jaxrl_approx as ja  # noqa: E402
from jaxrl_approx import Policy  # noqa: E402
from jaxrl_approx.systems import (  # noqa: E402
    BlackBoxSystem,
    DmControlSystem,
    MujocoSystem,
    StartDriftError,
    TrialRecorder,
    qpos_qvel,
)

ROOT = Path(__file__).resolve().parents[1]
PENDULUM_XML = ROOT / "tests" / "data" / "pendulum.xml"
UNLIMITED_XML = PENDULUM_XML.read_text().replace('ctrllimited="true" ctrlrange="-2 2"', 'ctrllimited="false"')


def hold(u, H, n=2):
    """Open-loop controls ``u`` ``(m,)`` or ``(H, m)`` for ``H`` steps (states unused)."""
    us = jnp.broadcast_to(jnp.atleast_1d(jnp.asarray(u, float)), (H, np.size(u) if np.ndim(u) < 2 else u.shape[1]))
    return Policy.open_loop(jnp.asarray(us), jnp.zeros((H + 1, n)))


def cost(xs, us):
    return float(np.sum(np.asarray(xs) ** 2) + np.sum(np.asarray(us) ** 2))


# -- MujocoSystem -----------------------------------------------------------------------------------------------

def test_mujoco_system_resets_to_x0_reads_qpos_qvel_and_applies_the_motor():
    system = MujocoSystem(PENDULUM_XML, 5, x0=[0.0, 0.0])
    np.testing.assert_array_equal(system.lower, [-2.0])  # from the actuator's ctrlrange
    np.testing.assert_array_equal(system.upper, [2.0])
    assert system.dt == pytest.approx(0.01, rel=1e-15) and not system.seedable
    first, clipped = system.run([hold(1.5, 5), hold(5.0, 5)])
    np.testing.assert_array_equal(first.xs[0], [0.0, 0.0])
    np.testing.assert_array_equal(clipped.xs[0], [0.0, 0.0])  # every trial starts again at x0
    np.testing.assert_array_equal(clipped.us, 2.0)  # clipped to ctrlrange, and recorded as applied
    # From rest at the bottom gravity has no moment: one semi-implicit Euler step gives qvel = dt * u / I, where I is
    # the joint-space inertia MuJoCo computes (the capsule about the hinge); qpos = dt * qvel.
    d = mujoco.MjData(system.model)
    mujoco.mj_forward(system.model, d)
    full = np.zeros((1, 1))
    mujoco.mj_fullM(system.model, d, full)
    inertia = float(full[0, 0])
    assert inertia == pytest.approx(1.0 * 0.5**2 / 3, rel=0.05)  # a thin 0.5 m rod of 1 kg: m l^2 / 3
    np.testing.assert_allclose(first.xs[1], [0.01 * 0.01 * 1.5 / inertia, 0.01 * 1.5 / inertia], rtol=1e-12)
    (again,) = system.run([hold(1.5, 5)])
    np.testing.assert_array_equal(again.xs, first.xs)  # deterministic: the same trial twice
    tilted = MujocoSystem(PENDULUM_XML.read_text(), 5, x0=[0.3, -1.0])  # the XML as a string
    (t,) = tilted.run([hold(0.0, 5)])
    np.testing.assert_array_equal(t.xs[0], [0.3, -1.0])
    assert t.xs[1][1] < -1.0  # gravity pulls a pendulum tilted by +0.3 rad back (negative acceleration)


def test_frame_skip_equals_manual_stepping():
    us = np.array([[1.0], [-0.5], [2.0], [0.25], [-1.5], [0.0]])
    x0 = np.array([0.4, 0.2])
    system = MujocoSystem(mujoco.MjModel.from_xml_path(str(PENDULUM_XML)), len(us), x0=x0, frame_skip=4)
    assert system.dt == pytest.approx(0.04, rel=1e-15)
    (out,) = system.run([Policy.open_loop(jnp.asarray(us), jnp.zeros((len(us) + 1, 2)))])
    m = mujoco.MjModel.from_xml_path(str(PENDULUM_XML))
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = x0[:1], x0[1:]
    mujoco.mj_forward(m, d)
    manual = [np.concatenate([d.qpos, d.qvel])]
    for u in us:
        d.ctrl[:] = u
        for _ in range(4):
            mujoco.mj_step(m, d)
        manual.append(np.concatenate([d.qpos, d.qvel]))
    np.testing.assert_allclose(out.xs, np.stack(manual), rtol=0, atol=1e-12)
    assert np.abs(out.xs[-1] - out.xs[0]).max() > 0.05  # it moved


def test_mujoco_crash_test_and_an_unstable_simulation_end_the_trial(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # without dm_control's log handler MuJoCo writes its warning to ./MUJOCO_LOG.TXT
    system = MujocoSystem(PENDULUM_XML, 40, crashed=lambda x: x[0] > 0.3)
    assert system.events == ("crash", "raised")
    (out,) = system.run([hold(2.0, 40)])
    assert out.event == "crash" and 0 < out.done_at < 40
    assert out.xs[out.done_at][0] > 0.3 and out.xs[out.done_at - 1][0] <= 0.3  # the first crashed state ...
    np.testing.assert_array_equal(out.xs[out.done_at:], np.tile(out.xs[out.done_at], (41 - out.done_at, 1)))  # held
    unlimited = MujocoSystem(UNLIMITED_XML, 5)
    assert unlimited.lower is None and unlimited.upper is None  # no ctrlrange: no box
    (bad,) = unlimited.run([Policy.open_loop(jnp.array([[1.0], [1e200], [1.0], [1.0], [1.0]]), jnp.zeros((6, 2)))])
    assert bad.event == "raised" and bad.done_at == 2 and "mjWARN_BADCTRL" in bad.info["error"]
    np.testing.assert_array_equal(bad.xs[2:], np.tile(bad.xs[1], (4, 1)))  # the last good state is held
    (ok,) = unlimited.run([hold(1.0, 5)])  # the next trial starts clean (the warning was reset)
    assert ok.done_at is None


def test_mujoco_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match=r"lower has 2 control\(s\) per step, but the model has 1 actuator"):
        MujocoSystem(UNLIMITED_XML, 5, lower=[-1.0, -1.0], upper=[1.0, 1.0])
    with pytest.raises(ValueError, match=r"lower has shape \(2,\), but the model's 1 actuator\(s\) has 1 control"):
        MujocoSystem(PENDULUM_XML, 5, lower=[-1.0, -1.0])
    with pytest.raises(ValueError, match="upper = \\[3.0\\] reaches beyond .* ctrlrange|upper = \\[3.0\\] reaches"):
        MujocoSystem(PENDULUM_XML, 5, upper=[3.0])
    with pytest.raises(ValueError, match=r"x0 has shape \(3,\).*nq \+ nv = 1 \+ 1 = 2"):
        MujocoSystem(PENDULUM_XML, 5, x0=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="no actuators"):
        MujocoSystem("<mujoco><worldbody><body><joint type='hinge'/><geom size='0.1'/></body></worldbody></mujoco>", 5)
    with pytest.raises(FileNotFoundError, match="neither an MJCF file nor an XML string"):
        MujocoSystem("no_such_model.xml", 5)
    with pytest.raises(ValueError, match="crashed\\(x\\) must return one boolean"):
        MujocoSystem(PENDULUM_XML, 5, crashed=lambda x: x)
    with pytest.raises(ValueError, match="deterministic"):
        MujocoSystem(PENDULUM_XML, 5).run([hold(0.0, 5)], keys=jax.random.split(jax.random.PRNGKey(0), 1))
    system = MujocoSystem(PENDULUM_XML, 5, lower=[-1.0], upper=[1.0])  # a box inside ctrlrange is kept
    np.testing.assert_array_equal(system.upper, [1.0])


# -- DmControlSystem --------------------------------------------------------------------------------------------

def manual_episode(seed, actions, domain="pendulum", task="swingup", **task_kwargs):
    """The same episode flown by hand on a separate environment: start, states, rewards, last()."""
    env = suite.load(domain, task, task_kwargs={"random": seed, **task_kwargs})
    env.reset()
    xs, rewards, last = [qpos_qvel(env.physics)], [], []
    for a in actions:
        ts = env.step(a)
        xs.append(qpos_qvel(env.physics))
        rewards.append(ts.reward)
        last.append(ts.last())
    return np.stack(xs), np.array(rewards), last


def test_dm_control_state_seed_and_rewards_match_the_environment_flown_by_hand():
    H = 15
    system = DmControlSystem(suite.load("pendulum", "swingup"), H, seed=3)
    assert system.time_limit == 1000 and system.seedable and system.events == ("terminated", "truncated")
    np.testing.assert_array_equal(system.lower, [-1.0])  # the action spec
    np.testing.assert_array_equal(system.upper, [1.0])
    us = np.linspace(-1.5, 1.5, H)[:, None]  # beyond the spec at both ends: clipped
    a, b = system.run([Policy.open_loop(jnp.asarray(us), jnp.zeros((H + 1, 2)))] * 2)
    xs, rewards, last = manual_episode(3, np.clip(us, -1, 1))
    np.testing.assert_allclose(a.xs, xs, rtol=0, atol=1e-12)  # qpos, qvel read from env.physics
    np.testing.assert_allclose(a.rewards, rewards, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.us, np.clip(us, -1, 1))
    np.testing.assert_array_equal(a.xs, b.xs)  # same seed, same trial
    assert a.done_at is None and not any(last)
    np.testing.assert_allclose(system.start_state(), xs[0], rtol=0, atol=0)
    other = system.start_state(seed=4)
    assert np.abs(other - xs[0]).max() > 1e-3  # another seed starts elsewhere (pendulum: uniform angle)
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    k0, k1, k0_again = system.run([hold(0.0, H)] * 3, keys=jnp.stack([keys[0], keys[1], keys[0]]))
    np.testing.assert_array_equal(k0.xs, k0_again.xs)  # a key repeats a trial
    assert np.abs(k0.xs[0] - k1.xs[0]).max() > 1e-3  # another key, another start
    assert k0.key == tuple(int(v) for v in np.asarray(keys[0], np.uint32))


def test_dm_control_fresh_draws_differ_repeat_with_the_seed_and_keep_their_keys():
    system = DmControlSystem("pendulum/swingup", 5, fresh=True)
    assert system.seedable and system.stream is not None
    flown = system.run([hold(0.0, 5)] * 3)
    starts = [o.xs[0] for o in flown]
    assert min(np.abs(starts[i] - starts[j]).max() for i, j in ((0, 1), (0, 2), (1, 2))) > 1e-6
    again = DmControlSystem("pendulum/swingup", 5, fresh=True).run([hold(0.0, 5)] * 3)  # the same seed (0)
    for a, b in zip(flown, again):
        np.testing.assert_array_equal(a.xs, b.xs)
        assert a.key == b.key and a.key is not None
    other = DmControlSystem("pendulum/swingup", 5, fresh=True, seed=3).run([hold(0.0, 5)])[0]
    assert np.abs(other.xs[0] - starts[0]).max() > 1e-6  # another seed, another stream
    (replayed,) = system.run([hold(0.0, 5)], keys=jnp.asarray([flown[1].key], jnp.uint32))
    np.testing.assert_array_equal(replayed.xs, flown[1].xs)  # a trial's key repeats it
    system.stream, later = flown[0].key, system.stream  # the stream set back draws the same keys again
    assert system.draw_keys(1).shape == (1, 2)
    system.stream = later
    with pytest.raises(ValueError, match="no one start state"):
        system.start_state()
    with pytest.raises(ValueError, match="stream: this system has no stream"):
        DmControlSystem("pendulum/swingup", 5, seed=1).stream = (0, 1)


def test_a_resumed_fresh_dm_control_run_draws_the_starts_the_run_it_continues_would_have(tmp_path, monkeypatch):
    x0 = DmControlSystem("pendulum/swingup", 10, seed=0).start_state()
    learn = dict(problem=_problem(x0), budget=5, **KEEP_GOING)
    system = lambda: DmControlSystem("pendulum/swingup", 10, fresh=True, seed=4)  # noqa: E731
    with pytest.warns(UserWarning, match="started away"):
        whole = ja.learn(real_system=system(), progress=False, **learn)
        resumed = killed_then_resumed(monkeypatch, system, tmp_path / "run", 2, **learn)
    assert len(whole.trials) == len(resumed.trials) == 5
    for a, b in zip(whole.trials, resumed.trials):
        assert (a.label, a.key) == (b.label, b.key) and a.cost == pytest.approx(b.cost, rel=1e-12)
        np.testing.assert_allclose(a.xs, b.xs, rtol=0, atol=1e-12)


def test_cartpole_last_step_is_a_truncated_event_and_rewards_are_recorded():
    # cartpole/swingup over 0.1 s: 10 control steps of 0.01 s, then TimeStep.last()
    system = DmControlSystem("cartpole/swingup", 10, seed=1, task_kwargs={"time_limit": 0.1})
    assert system.time_limit == 10 and system.lower.shape == (1,)
    (out,) = system.run([hold(0.7, 10, n=4)])
    xs, rewards, last = manual_episode(1, np.full((10, 1), 0.7), "cartpole", "swingup", time_limit=0.1)
    assert out.xs.shape == (11, 4)  # slider, hinge; their velocities
    np.testing.assert_allclose(out.xs, xs, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.rewards, rewards, rtol=0, atol=1e-12)
    assert last == [False] * 9 + [True] and out.done_at == 10 and out.event == "truncated"
    assert 0.0 < rewards.min() and rewards.max() < 0.5  # hanging down: upright = (cos + 1) / 2 is about 0
    with pytest.raises(ValueError, match="beyond the environment's time limit of 10 steps"):
        DmControlSystem("cartpole/swingup", 12, task_kwargs={"time_limit": 0.1})
    long = DmControlSystem("cartpole/swingup", 12, task_kwargs={"time_limit": 0.1}, allow_truncation=True)
    (cut,) = long.run([hold(0.7, 12, n=4)])
    assert cut.done_at == 10 and cut.event == "truncated" and np.isnan(cut.rewards[10:]).all()
    np.testing.assert_array_equal(cut.xs[10:], np.tile(cut.xs[10], (3, 1)))


class _Topples(dm_pendulum.SwingUp):
    """The pendulum task, ended by the task (discount 0) once the pole turns faster than 1 rad/s."""

    def get_termination(self, physics):
        return 0.0 if abs(float(physics.data.qvel[0])) > 1.0 else None


def test_any_control_environment_a_state_function_and_a_task_that_terminates():
    physics = dm_pendulum.Physics.from_xml_string(*dm_pendulum.get_model_and_assets())
    env = control.Environment(physics, _Topples(random=0), time_limit=2.0)
    # the state function may return a view into physics.data: the system copies it
    system = DmControlSystem(env, 100, seed=0, state=lambda ph: ph.data.qvel)
    (out,) = system.run([hold(1.0, 100, n=1)])
    assert out.xs.shape == (101, 1) and out.event == "terminated" and out.done_at < 100
    assert abs(out.xs[out.done_at][0]) > 1.0 and abs(out.xs[out.done_at - 1][0]) <= 1.0
    assert len(np.unique(out.xs[: out.done_at + 1, 0])) == out.done_at + 1  # no aliasing of one array


def test_dm_control_bad_input_is_a_clear_error():
    env = suite.load("pendulum", "swingup", task_kwargs={"random": 0})
    with pytest.raises(ValueError, match="dm_control TimeStep.*DmControlSystem"):
        BlackBoxSystem(env.reset, lambda u: env.step(u), 5).run([hold(0.0, 5, n=1)])
    env.reset()
    with pytest.raises(ValueError, match="step\\(u\\) returned a dm_control TimeStep at step 0.*DmControlSystem"):
        BlackBoxSystem(lambda: np.zeros(2), lambda u: env.step(u), 5).run([hold(0.0, 5)])
    with pytest.raises(TypeError, match="dm_control.rl.control.Environment.*GymnasiumSystem"):
        DmControlSystem(object(), 5)
    with pytest.raises(ValueError, match="not a dm_control suite task"):
        DmControlSystem("pendulum/fly", 5)
    with pytest.raises(ValueError, match="reaches beyond the action spec"):
        DmControlSystem(env, 5, lower=[-2.0])
    with pytest.raises(ValueError, match=r"upper has shape \(2,\), but the action spec has 1 control"):
        DmControlSystem(env, 5, upper=[1.0, 1.0])
    with pytest.raises(TypeError, match="task_kwargs"):
        DmControlSystem(env, 5, task_kwargs={"time_limit": 1})
    unseeded = suite.load("pendulum", "swingup", task_kwargs={"random": 0})
    unseeded.task._random = None  # a task without a RandomState to re-seed
    for fresh in (False, True):
        with pytest.raises(TypeError, match=r"no numpy RandomState at env.task.random.*random=<seed>"):
            DmControlSystem(unseeded, 5, fresh=fresh)


# -- BlackBoxSystem's advice ------------------------------------------------------------------------------------

def test_black_box_refuses_an_old_gym_step_and_a_done_that_is_not_a_bool():
    reset = lambda: np.zeros(1)  # noqa: E731
    with pytest.raises(ValueError, match="tuple of 4. That looks like the old Gym API.*GymnasiumSystem"):
        BlackBoxSystem(reset, lambda u: (np.zeros(1), 0.5, False, {}), 3).run([hold(0.0, 3, n=1)])
    with pytest.raises(ValueError, match="done = 'no' \\(of type str\\) at step 0; done must be a bool"):
        BlackBoxSystem(reset, lambda u: (np.zeros(1), "no"), 3).run([hold(0.0, 3, n=1)])
    with pytest.raises(ValueError, match="done = 1 \\(of type int\\)"):
        BlackBoxSystem(reset, lambda u: (np.zeros(1), 1, {}), 3).run([hold(0.0, 3, n=1)])
    with pytest.raises(ValueError, match="done = 0.5 .*If that item is a reward"):  # (x, reward) read as (x, done)
        BlackBoxSystem(reset, lambda u: (np.zeros(1), 0.5), 3).run([hold(0.0, 3, n=1)])
    for done in (np.bool_(True), np.array(True), jnp.array(True)):  # booleans of NumPy and JAX are booleans
        (out,) = BlackBoxSystem(reset, lambda u, d=done: (np.zeros(1), d), 3).run([hold(0.0, 3, n=1)])
        assert out.done_at == 1


# -- the start-drift flag ---------------------------------------------------------------------------------------

def test_a_trial_that_starts_away_from_x0_is_flagged_warned_once_and_strict_is_an_error():
    system = DmControlSystem("pendulum/swingup", 5, fresh=True)
    x0 = np.zeros(2)
    recorder = TrialRecorder(system, cost, 10, progress=False, x0=x0)
    with pytest.warns(UserWarning, match="started away from the problem's x0") as caught:
        trials = recorder.run([hold(0.0, 5)] * 2) + recorder.run([hold(0.0, 5)])
    assert len(caught) == 1  # once per recorder
    for t in trials:
        assert t.drifted and t.start_drift == pytest.approx(np.abs(t.xs[0] - x0).max(), rel=1e-15)
        assert t.summary()["drifted"] is True and t.summary()["start_drift"] == pytest.approx(t.start_drift)
    seeded = DmControlSystem("pendulum/swingup", 5, seed=2)
    at = TrialRecorder(seeded, cost, 2, progress=False, x0=seeded.start_state())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (t,) = at.run([hold(0.0, 5)])
    assert not t.drifted and t.start_drift == 0.0
    # within the tolerance |x - x0| <= tol (1 + |x0|): 1e-7 off is not flagged, 1e-3 off is
    near = TrialRecorder(seeded, cost, 2, progress=False, x0=seeded.start_state() + 1e-7)
    assert not near.run([hold(0.0, 5)])[0].drifted
    strict = DmControlSystem("pendulum/swingup", 5, seed=2, strict=True)
    rec = TrialRecorder(strict, cost, 2, progress=False, x0=strict.start_state() + 1e-3)
    with pytest.raises(StartDriftError, match="1 trial\\(s\\) started away .* beyond start_tolerance 1e-06"):
        rec.run([hold(0.0, 5)])
    assert rec.used == 1 and rec.trials[0].drifted  # the trial flew and is recorded; then the error
    assert rec.trials[0].start_drift == pytest.approx(1e-3, rel=1e-6)


def test_any_system_is_checked_against_x0_and_can_be_made_strict():
    box = BlackBoxSystem(lambda: np.ones(2), lambda u: np.ones(2), 3)
    (t,) = TrialRecorder(box, cost, 1, progress=False, x0=np.ones(2) + 1.5e-6).run([hold(0.0, 3)])
    assert not t.drifted and t.start_drift == pytest.approx(1.5e-6, rel=1e-6)  # within 1e-6 * (1 + |x0|)
    with pytest.warns(UserWarning, match="largest difference 3e-06, in state 0"):
        (t,) = TrialRecorder(box, cost, 1, progress=False, x0=np.ones(2) + 3e-6).run([hold(0.0, 3)])
    assert t.drifted and t.start_drift == pytest.approx(3e-6, rel=1e-6)
    box.strict = True
    with pytest.raises(StartDriftError, match="started at \\[1.0, 1.0\\], x0 is \\[0.0, 0.0\\]"):
        TrialRecorder(box, cost, 1, progress=False, x0=np.zeros(2)).run([hold(0.0, 3)])
    box.start_tolerance = 1.0  # |1 - 0| <= 1 * (1 + 0)
    (t,) = TrialRecorder(box, cost, 1, progress=False, x0=np.zeros(2)).run([hold(0.0, 3)])
    assert not t.drifted and t.start_drift == 1.0
    jax_system = ja.JaxSystem(lambda x, u, t: x + u, jnp.array([0.5]), 3)  # a JAX system started elsewhere
    with pytest.warns(UserWarning, match="started away"):
        (t,) = TrialRecorder(jax_system, cost, 1, progress=False, x0=np.zeros(1)).run([hold(0.0, 3, n=1)])
    assert t.drifted and t.start_drift == 0.5
    (t,) = TrialRecorder(jax_system, cost, 1, progress=False).run([hold(0.0, 3, n=1)])  # no x0: not checked
    assert t.start_drift is None and not t.drifted and "drifted" not in t.summary()


def _pendulum_model(x, u, t):
    """A crude pendulum (dm_control's: angle from upright, 0.02 s steps)."""
    th, w = x[0], x[1]
    w = w + 0.02 * (9.0 * jnp.sin(th) + 2.0 * u[0])
    return jnp.stack([th + 0.02 * w, w])


def _problem(x0, H=10):
    """Turn the pendulum 0.05 rad on from ``x0`` and stop it there, against an effort cost that keeps |u| < 1."""
    aim = float(x0[0]) + 0.05
    return ja.ControlProblem(_pendulum_model, lambda x, u, t: (x[0] - aim) ** 2 + u @ u,
                             lambda x: 10 * (x[0] - aim) ** 2 + x[1] ** 2, jnp.asarray(x0), jnp.zeros((H, 1)),
                             -jnp.ones(1), jnp.ones(1))


KEEP_GOING = dict(solver=ja.learning.BiasCorrectedDDP.from_options(min_improvement=0.0, patience=1000,
                                                                    alphas=(1.0, 0.5)))


def test_learn_flags_drifted_trials_in_the_result_the_run_folder_and_on_resume(tmp_path):
    system = DmControlSystem("pendulum/swingup", 10, seed=5)
    x0 = system.start_state() + np.array([0.2, 0.0])  # the model plans from 0.2 rad away from the real start
    with pytest.warns(UserWarning, match="started away"):
        res = ja.learn(_problem(x0), system, budget=3, progress=False, run_dir=tmp_path / "run", **KEEP_GOING)
    assert res.drifted_trials == [0, 1, 2] and res.trials_used == 3
    assert all(t.start_drift == pytest.approx(0.2, rel=1e-9) for t in res.trials)
    record = json.loads((tmp_path / "run" / "trials" / "000000.json").read_text())
    assert record["drifted"] is True and record["start_drift"] == pytest.approx(0.2, rel=1e-9)
    with pytest.warns(UserWarning, match="started away"):
        again = ja.learn(_problem(x0), system, budget=3, progress=False, run_dir=tmp_path / "run", resume=True,
                         **KEEP_GOING)
    assert again.drifted_trials == res.drifted_trials and again.cost == res.cost
    fine = ja.learn(_problem(system.start_state()), system, budget=2, progress=False, **KEEP_GOING)
    assert fine.drifted_trials == [] and all(t.start_drift == 0.0 for t in fine.trials)


def test_a_seeded_dm_control_system_is_deterministic_so_learn_flies_pi0_once():
    seeded = DmControlSystem("pendulum/swingup", 10, seed=5)
    assert seeded.deterministic and not DmControlSystem("pendulum/swingup", 10, fresh=True).deterministic
    a, b = seeded.run([hold(0.3, 10)] * 2)
    np.testing.assert_array_equal(a.xs, b.xs)  # what the flag promises: the same policy, the same trial
    res = ja.learn(_problem(seeded.start_state()), seeded, budget=3, progress=False, **KEEP_GOING)
    assert [t.label for t in res.trials][:2] == ["pi0", "line_search"]  # no second pi_0 to look for noise
    told = DmControlSystem("pendulum/swingup", 10, seed=5, deterministic=False)  # randomness the adapter cannot see
    res = ja.learn(_problem(told.start_state()), told, budget=3, progress=False, **KEEP_GOING)
    assert [t.label for t in res.trials][:2] == ["pi0", "pi0"]  # flown twice: the noise check finds none
    with pytest.raises(ValueError, match="deterministic=True with fresh=True"):
        DmControlSystem("pendulum/swingup", 10, fresh=True, deterministic=True)
    with pytest.raises(TypeError, match="deterministic must be True, False or None"):
        DmControlSystem("pendulum/swingup", 10, deterministic="yes")


def test_a_run_folder_written_without_the_flag_still_resumes_and_is_checked(tmp_path):
    system = DmControlSystem("pendulum/swingup", 5, seed=0)
    old = TrialRecorder(system, cost, 3, run_dir=tmp_path, progress=False)  # no x0: records without the field
    old.run([hold(0.5, 5), hold(-0.5, 5)])
    old.close()
    assert "start_drift" not in json.loads((tmp_path / "trials" / "000000.json").read_text())
    x0 = system.start_state() + 0.1
    resumed = TrialRecorder(system, cost, 3, run_dir=tmp_path, resume=True, progress=False, x0=x0)
    with pytest.warns(UserWarning, match="started away"):
        replayed = resumed.run([hold(0.5, 5), hold(-0.5, 5)])
    assert [t.drifted for t in replayed] == [True, True]  # from the stored first states
    assert replayed[0].start_drift == pytest.approx(0.1, rel=1e-9)
    resumed.close()


def test_the_report_says_which_trials_started_away_from_x0():
    from jaxrl_approx import Comparison, PilotResult, Scenario, Trajectory, report
    from jaxrl_approx.systems import Trial

    traj = Trajectory(xs=np.zeros((121, 6)), us=np.zeros((120, 2)))
    trials = [Trial(index=i, iteration=0, alpha=float("nan"), cost=1.0, xs=traj.xs, us=traj.us, done_at=None,
                    policy=None, start_drift=d, drifted=d > 1e-6) for i, d in enumerate((0.0, 0.25, 0.5))]
    history = [{"iteration": 0, "trials": 1, "real_cost": 1.0, "alpha": float("nan")}]

    def comparison(drifted):
        learning = SimpleNamespace(trials_used=3, iterations=0, stop_reason="budget", history=history,
                                   trajectory=traj, trials=trials, drifted_trials=drifted)
        pilot = PilotResult("learned", None, 1.0, traj, trials, learning=learning, searches=True)
        return Comparison(Scenario.from_file(str(ROOT / "tests" / "data" / "hop.toml")), {"learned": pilot},
                          {"learned": {"collision": False}})

    doc = report.as_json(comparison([1, 2]))
    assert doc["learning"]["start_drift"] == {"trials": [1, 2], "largest": 0.5}
    md = report.markdown(comparison([1, 2]))
    assert ("**Start drift:** 2 of 3 trials started away from the problem's x0 (trials 1, 2; largest difference "
            "0.5)") in md
    assert "start_drift" not in report.as_json(comparison([]))["learning"]  # none drifted: the report as before
    assert "Start drift" not in report.markdown(comparison([]))


# -- the optional extra ------------------------------------------------------------------------------------------

def test_the_package_imports_without_mujoco_and_the_adapters_say_how_to_install_it():
    code = ("import sys\nsys.modules['mujoco'] = None\nsys.modules['dm_control'] = None\n"
            "import jaxrl_approx\nfrom jaxrl_approx.systems import MujocoSystem, DmControlSystem\n"
            "for make in (lambda: MujocoSystem('m.xml', 5), lambda: DmControlSystem('pendulum/swingup', 5)):\n"
            "    try:\n        make()\n    except ImportError as e:\n        print('ImportError:', e)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT,
                          env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert done.returncode == 0, done.stderr
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("ImportError:")]
    assert len(lines) == 2 and all("pip install 'jaxrl_approx[mujoco]'" in ln for ln in lines)
    assert "needs MuJoCo" in lines[0] and "needs dm_control" in lines[1]


def test_the_mujoco_extra_pins_a_tested_range_and_ci_installs_it():
    import tomllib
    from importlib.metadata import version

    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert "jaxrl_approx[mujoco]" in extras["test"]
    pins = {re.split(r"[<>=]", r)[0]: r for r in extras["mujoco"]}
    assert set(pins) == {"mujoco", "mujoco-mjx", "dm_control", "gymnasium[mujoco]"}
    for name in ("mujoco", "mujoco-mjx", "dm_control"):  # the installed versions are inside the pinned range
        pin = pins[name]
        low, high = re.findall(r">=([\d.]+),<([\d.]+)", pin)[0]
        have = tuple(int(v) for v in version(name).split(".")[:3])
        assert tuple(int(v) for v in low.split(".")) <= have < tuple(int(v) for v in high.split(".")), (name, pin)


# -- the docs page ----------------------------------------------------------------------------------------------

@pytest.mark.slow  # heavy (30-150 s on 2 shared cores): run with -m slow
def test_the_docs_real_system_snippets_run():
    text = (ROOT / "docs" / "mujoco.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.DOTALL)
    assert len(blocks) >= 2
    namespace = {}
    with pytest.warns(UserWarning, match="started away from the problem's x0"):  # the fresh system's, as it says
        for block in blocks:
            exec(compile(block, "docs/mujoco.md", "exec"), namespace)  # noqa: S102 - the page's own examples
    ns = SimpleNamespace(**namespace)
    assert ns.outcome.xs.shape == (51, 2) and ns.result.drifted_trials == [] and ns.result.cost <= ns.result.pi0_cost
    assert ns.drifting.drifted_trials == list(range(ns.drifting.trials_used))
    assert ns.real.dt == pytest.approx(0.05) and ns.flight.xs.shape == (41, 2) and ns.flight.done_at is None
    assert ns.swung.stop_reason == "success" and ns.swung.trials_used == 2  # the pendulum swing-up, episode 2
    assert ns.episode.event == "terminated" and ns.episode.done_at < 100 and ns.episode.xs.shape == (101, 4)
    start = np.concatenate([ns.env.unwrapped.init_qpos, ns.env.unwrapped.init_qvel])
    np.testing.assert_allclose(ns.episode.xs[0], start, atol=0.011)  # Gymnasium's reset noise: +-0.01 around it
