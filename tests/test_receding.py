"""The receding-horizon controller on a sequential system, and learn_receding with the one trial recorder.

The toy: a pendulum near upright, ``theta'' = a sin(theta) + b u`` by explicit Euler; the real system has
``a = 10`` (NumPy, a BlackBoxSystem), the model ``a = 6``, only ``a`` learnable."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrl_approx as ja
from jaxrl_approx import ddp
from jaxrl_approx.learning import ParameterFit, RecedingHorizon, learn_receding

DT, H, TRUE_A, MODEL_A = 0.05, 20, 10.0, 6.0
TRACES = [0]


class Pend(eqx.Module):
    a: jax.Array = eqx.field(converter=jnp.asarray)
    b: jax.Array = eqx.field(converter=jnp.asarray, default=1.0)

    def __call__(self, x, u, t):
        TRACES[0] += 1  # Python runs here only while JAX traces
        return x + DT * jnp.stack([x[1], self.a * jnp.sin(x[0]) + self.b * u[0]])


def running(x, u, t):
    return x[0] ** 2 + 0.1 * x[1] ** 2 + 0.01 * u @ u


def terminal(x):
    return 10.0 * (x[0] ** 2 + 0.1 * x[1] ** 2)


X0 = np.array([0.4, 0.0])
LO, HI = np.array([-8.0]), np.array([8.0])


def real_step(x, u):
    return x + DT * np.array([x[1], TRUE_A * np.sin(x[0]) + u[0]])


class Real:
    """A NumPy pendulum as a BlackBoxSystem; counts the steps it flies (and may break at a trial)."""

    def __init__(self, break_at=None):
        self.steps, self.resets, self.break_at = 0, 0, break_at
        self.system = ja.BlackBoxSystem(self.reset, self.step, H, lower=LO, upper=HI)

    def reset(self):
        if self.break_at is not None and self.resets == self.break_at:
            raise RuntimeError("the rig broke")
        self.resets += 1
        self.x = X0.copy()
        return self.x.copy()

    def step(self, u):
        self.steps += 1
        self.x = real_step(self.x, u)
        return self.x.copy()


def problem(a=MODEL_A, learnable=lambda m: (m.a,)):
    return ja.ControlProblem(Pend(a), running, terminal, jnp.asarray(X0), jnp.zeros((H, 1)), jnp.asarray(LO),
                             jnp.asarray(HI), learnable=learnable)


def hand_rolled(model, window, every, iterations, warm, restart=True):
    """The benchmark's pilot loop, written out: re-plan from the measured state, each window started from the
    last plan shifted by ``every`` steps (its controls, states and gains, the last step repeated) rolled out
    closed loop and (``restart``) also from zero controls (the problem's ``us0``), the cheaper plan kept, and fly
    the plan with its gains."""
    x, sol, k0, xs = X0.copy(), None, 0, [X0.copy()]

    def shift(a):
        return jnp.concatenate([a[every:], jnp.repeat(a[-1:], every, 0)])

    def solve(start):
        return ddp.solve(model, running, terminal, jnp.asarray(x), start, ddp.ILQR(max_iter=iterations),
                         lower=jnp.asarray(LO), upper=jnp.asarray(HI), throw=False)

    for t in range(H):
        if t % every == 0:
            starts = ([ja.Policy.open_loop(np.concatenate([warm, np.zeros((window, 1))])[:window],
                                           np.zeros((window + 1, 2)))] if sol is None
                      else [ja.Policy(shift(sol.us), shift(sol.xs), shift(sol.K))]
                      + ([ja.Policy.open_loop(np.zeros((window, 1)), np.zeros((window + 1, 2)))] if restart else []))
            sol, k0 = min((solve(s) for s in starts), key=lambda s: float(s.cost)), t
        i = t - k0
        u = np.clip(np.asarray(sol.us[i] + sol.K[i] @ (jnp.asarray(x) - sol.xs[i])), LO, HI)
        x = real_step(x, u)
        xs.append(x)
    return np.array(xs)


def test_replans_every_steps_from_the_measured_state_and_equals_the_hand_rolled_loop(monkeypatch):
    warm = np.full((H, 1), 0.1)
    controller = RecedingHorizon(problem(), window=8, every=3, iterations=4, warm_us=warm)
    seen, solve = [], ddp.solve
    monkeypatch.setattr(ddp, "solve", lambda f, l, lf, x, *a, **k: (seen.append(np.asarray(x)), solve(f, l, lf, x, *a,
                                                                                                       **k))[1])
    (out,) = Real().system.run([controller])
    assert out.info["controller"] == {"solves": 7, "kept": 0}  # steps 0, 3, ..., 18 of 20
    assert len(seen) == 1 + 2 * 6  # the first window from the warm start, every later one from two starts
    np.testing.assert_array_equal(np.stack(seen), out.xs[[0] + [t for t in range(3, H, 3) for _ in (0, 1)]])
    monkeypatch.setattr(ddp, "solve", solve)
    np.testing.assert_allclose(out.xs, hand_rolled(Pend(MODEL_A), 8, 3, 4, warm), rtol=0, atol=1e-12)
    assert abs(out.xs[-1, 0]) < 0.25  # it holds the pendulum up on the real system (the model 40 % off)
    (one,) = Real().system.run([RecedingHorizon(problem(), window=8, every=3, iterations=4, warm_us=warm,
                                                restart=False)])
    np.testing.assert_allclose(one.xs, hand_rolled(Pend(MODEL_A), 8, 3, 4, warm, restart=False), rtol=0, atol=1e-12)


def swing_running(x, u, t):
    return (1.0 - jnp.cos(x[0])) + 1e-3 * x[1] ** 2 + 1e-2 * u @ u


def swing_terminal(x):
    return 10.0 * (1.0 - jnp.cos(x[0]))


def window_cost(plan):
    return float(jnp.sum(jax.vmap(swing_running)(jnp.asarray(plan.xs[:-1]), jnp.asarray(plan.us), jnp.arange(H)))
                 + swing_terminal(jnp.asarray(plan.xs[-1])))


def test_a_window_also_solved_from_the_problem_s_us0_leaves_a_falling_plan_s_basin():
    """The true pendulum (a = 10) near upright with a torque of at most 3 (gravity's moment reaches 10): a plan
    that pushed it over at the box, shifted into the next window, keeps iLQR in its basin (the pendulum falls
    round, ``1 - cos`` pays a fall like a turn); the window solved from ``us0`` as well catches and holds it."""
    p = ja.ControlProblem(Pend(TRUE_A), swing_running, swing_terminal, jnp.asarray([0.1, 0.0]), jnp.zeros((H, 1)),
                          jnp.asarray([-3.0]), jnp.asarray([3.0]))
    both, plain = (RecedingHorizon(p, window=H, every=2, iterations=10, restart=f) for f in (True, False))
    pushed = ja.rollout_policy(p.dynamics, p.x0, ja.Policy.open_loop(jnp.full((H, 1), 3.0), jnp.zeros((H + 1, 2))),
                               p.lower, p.upper)
    state = dataclasses.replace(both.start(p.x0), plan=type(both.replan(both.start(p.x0), p.x0, 0).plan)(
        np.asarray(pushed.us), np.asarray(pushed.xs), np.zeros((H, 1, 2))), solves=1)
    x = np.asarray(pushed.xs[2])
    stuck, caught = plain.replan(state, x, 2), both.replan(state, x, 2)
    from_us0 = ddp.solve(p.dynamics, swing_running, swing_terminal, jnp.asarray(x),
                         ja.Policy.open_loop(jnp.zeros((H, 1)), jnp.zeros((H + 1, 2))), ddp.ILQR(max_iter=10),
                         lower=p.lower, upper=p.upper, throw=False)
    assert caught.solves == stuck.solves == 2  # one re-plan each, however many starts
    assert stuck.plan.xs[-1, 0] > np.pi / 2 and window_cost(stuck.plan) > 20.0  # it falls
    assert abs(caught.plan.xs[-1, 0]) < 0.2 and window_cost(caught.plan) < 1.5  # it holds
    assert window_cost(caught.plan) == pytest.approx(float(from_us0.cost), rel=1e-9)
    with pytest.raises(TypeError, match="restart"):
        RecedingHorizon(problem(), window=8, restart=1)


def test_a_window_starts_from_the_shifted_plan_rolled_out_with_its_gains():
    c = RecedingHorizon(problem(), window=8, every=3, iterations=4)
    state = c.replan(c.start(X0), X0, 0)
    p, guess = state.plan, c._initial(state, 3, 2)
    np.testing.assert_array_equal(guess.us, p.us[[3, 4, 5, 6, 7, 7, 7, 7]])  # the last step held past the end
    np.testing.assert_array_equal(guess.xs, p.xs[[3, 4, 5, 6, 7, 8, 8, 8, 8]])
    np.testing.assert_array_equal(guess.K, p.K[[3, 4, 5, 6, 7, 7, 7, 7]])
    assert np.abs(p.K).max() > 1.0  # real gains: the guess is a feedback law, not open-loop controls
    first = c._initial(c.start(X0), 0, 2)
    np.testing.assert_array_equal(first.K, 0.0)  # before any plan: the warm start, open loop
    np.testing.assert_array_equal(first.us, c.warm_us)


def test_the_closed_loop_warm_start_keeps_an_unstable_hold_that_open_loop_controls_lose():
    """Held upright, a stiff pendulum (a = 400) amplifies a 0.02 rad error e^20-fold over a window; from the
    shifted plan's open-loop controls the window's first rollout falls, from its closed-loop rollout it stays."""
    stiff = ja.ControlProblem(Pend(400.0, 20.0), running, terminal, jnp.asarray(X0), jnp.zeros((H, 1)),
                              jnp.asarray([-40.0]), jnp.asarray([40.0]))
    c = RecedingHorizon(stiff, window=H, every=2, iterations=1)
    state = c.start(X0)
    for _ in range(8):  # a hold at the top (iLQR from its own plan converges there)
        state = c.replan(state, np.zeros(2), 0)
    moved = np.array([0.02, 0.0])
    closed = ja.rollout_policy(stiff.dynamics, jnp.asarray(moved), c._initial(state, 2, 2), stiff.lower, stiff.upper)
    shifted = c._initial(state, 2, 2)
    opened = ja.rollout_policy(stiff.dynamics, jnp.asarray(moved), ja.Policy.open_loop(shifted.us, shifted.xs),
                                stiff.lower, stiff.upper)
    assert np.abs(np.asarray(closed.xs[:, 0])).max() < 0.05
    assert np.abs(np.asarray(opened.xs[:, 0])).max() > 1.0


def test_one_compile_for_every_window_and_every_fitted_model():
    state = (c := RecedingHorizon(problem(), window=8, every=2, iterations=3)).start(X0)
    state = c.replan(state, X0, 0)
    traced = TRACES[0]
    for t in (2, 4, 6):  # windows from other states, with other warm starts
        state = c.replan(state, X0 + 0.01 * t, t)
    Real().system.run([RecedingHorizon(problem(7.5), window=8, every=2, iterations=3)])  # another model's values
    assert TRACES[0] == traced


def test_a_window_with_a_non_finite_plan_keeps_flying_the_previous_plan():
    good = RecedingHorizon(problem(), window=8, every=2, iterations=3)
    bad = RecedingHorizon(problem(), Pend(jnp.nan), window=8, every=2, iterations=3)
    state = good.replan(good.start(X0), X0, 0)
    kept = bad.replan(state, X0, 2)
    assert (kept.solves, kept.kept, kept.k0) == (2, 1, 0) and kept.plan is state.plan
    u, _ = bad.control(kept, X0, 3)
    p = state.plan
    np.testing.assert_allclose(u, p.us[3] + p.K[3] @ (X0 - p.xs[3]), rtol=0, atol=1e-15)
    first = bad.replan(bad.start(X0), X0, 0)  # no plan yet: the warm start, open loop
    assert first.kept == 1 and np.all(np.isfinite(first.plan.us))
    (out,) = Real().system.run([bad])
    assert np.all(np.isfinite(out.xs)) and out.info["controller"] == {"solves": 10, "kept": 10}


def test_learn_receding_records_counts_and_fits_the_wrong_parameter(tmp_path):
    real = Real()
    res = learn_receding(problem(), real.system, budget=4, window=8, every=3, iterations=4, patience=None,
                         run_dir=tmp_path / "run", progress=False)
    assert [t.label for t in res.trials] == ["pi0", "receding", "receding", "receding"]
    assert res.trials_used == 4 and res.stop_reason == "budget" and real.steps == 4 * H
    np.testing.assert_allclose(res.leaves[0], TRUE_A, rtol=1e-4)  # from 40 % off, noiseless transitions
    assert float(res.nominal[0]) == MODEL_A
    assert res.cost == min(t.cost for t in res.trials) and res.cost < res.pi0_cost
    assert isinstance(res.controller, RecedingHorizon)
    np.testing.assert_allclose(float(res.controller.dynamics.a), TRUE_A, rtol=1e-3)  # flown in the fitted model
    again = Real()
    back = learn_receding(problem(), again.system, budget=4, window=8, every=3, iterations=4, patience=None,
                          run_dir=tmp_path / "run", resume=True, progress=False)
    assert again.steps == 0 and [t.cost for t in back.trials] == [t.cost for t in res.trials]


def test_each_episode_starts_from_the_plan_in_the_model_fitted_before_it():
    res = learn_receding(problem(), Real().system, budget=2, window=8, every=3, iterations=4, patience=None,
                         progress=False)
    flown = res.trials[1].policy  # the receding episode's controller, in the model fitted to pi_0's trial
    fitted = ParameterFit().fit(Pend(MODEL_A), res.trials[:1], learnable=lambda m: (m.a,))
    np.testing.assert_allclose(float(flown.dynamics.a), float(fitted.a), rtol=1e-12)
    p = problem()
    plan = ddp.solve(fitted, running, terminal, p.x0, p.us0, ddp.DDP(max_iter=200), lower=p.lower, upper=p.upper,
                     throw=False)
    np.testing.assert_allclose(np.asarray(flown.warm_us), np.asarray(plan.us)[:8], rtol=0, atol=1e-9)
    assert np.abs(np.asarray(flown.warm_us) - np.asarray(res.model_solution.us)[:8]).max() > 1e-3  # not pi_0's
    crude = learn_receding(problem(), Real().system, budget=2, window=8, every=3, iterations=4, patience=None,
                           fit=None, progress=False)  # no fit: the problem's own model, so pi_0's plan
    np.testing.assert_array_equal(np.asarray(crude.trials[1].policy.warm_us), np.asarray(crude.model_solution.us)[:8])


def test_an_interrupted_run_resumes_without_repeating_a_trial(tmp_path):
    broken = Real(break_at=2)
    with pytest.raises(RuntimeError, match="the rig broke"):
        learn_receding(problem(), broken.system, budget=4, window=8, every=3, iterations=4, patience=None,
                       run_dir=tmp_path / "run", progress=False)
    assert broken.steps == 2 * H
    healthy = Real()
    res = learn_receding(problem(), healthy.system, budget=4, window=8, every=3, iterations=4, patience=None,
                         run_dir=tmp_path / "run", resume=True, progress=False)
    assert healthy.resets == 2 and res.trials_used == 4  # trials 0 and 1 replayed, 2 and 3 flown
    whole = learn_receding(problem(), Real().system, budget=4, window=8, every=3, iterations=4, patience=None,
                           progress=False)
    np.testing.assert_allclose([t.cost for t in res.trials], [t.cost for t in whole.trials], rtol=1e-12)
    with pytest.raises(ja.systems.RunDirectoryError, match="other settings"):
        learn_receding(problem(), Real().system, budget=4, window=8, every=2, iterations=4, patience=None,
                       run_dir=tmp_path / "run", resume=True, progress=False)


def test_the_stop_rules_success_and_patience():
    res = learn_receding(problem(), Real().system, budget=10, window=8, every=3, iterations=4,
                         success=lambda t: t.label == "receding" and abs(t.xs[-1, 0]) < 0.25, progress=False)
    assert res.stop_reason == "success" and res.trials_used == 2
    real = Real()  # no fit: every episode flies the same model on a deterministic system, so none improves
    res = learn_receding(problem(), real.system, budget=10, window=8, every=3, iterations=4, patience=2, fit=None,
                         progress=False)
    costs = [t.cost for t in res.trials]
    assert res.stop_reason == "converged" and res.leaves == () and len(costs) <= 1 + 1 + 2
    assert min(costs[-2:]) >= min(costs[:-2])


def test_bad_input_is_refused_with_the_fix():
    p = problem()
    with pytest.raises(ValueError, match="every must be"):
        RecedingHorizon(p, window=8, every=0)
    with pytest.raises(ValueError, match="every <= window"):
        RecedingHorizon(p, window=8, every=9)
    with pytest.raises(ValueError, match=f"window <= {H}"):
        RecedingHorizon(p, window=H + 1)
    with pytest.raises(ValueError, match=r"warm_us must have shape \(k, 1\)"):
        RecedingHorizon(p, window=8, warm_us=np.zeros(5))
    jax_system = ja.JaxSystem(Pend(TRUE_A), X0, H, lower=LO, upper=HI)
    with pytest.raises(TypeError, match="JaxSystem cannot fly an AbstractEpisodeController"):
        jax_system.run([RecedingHorizon(p, window=8)])
    with pytest.raises(TypeError, match="sequential system"):
        learn_receding(p, jax_system, window=8)
    with pytest.raises(ValueError, match="learnable="):
        learn_receding(problem(learnable=None), Real().system, window=8)
    with pytest.raises(ValueError, match="patience must be"):
        learn_receding(p, Real().system, window=8, patience=0)
    assert ParameterFit().values(Pend(1.0), learnable=lambda m: (m.a,))[0] == 1.0


def test_a_time_varying_box_is_sliced_per_window_and_held_past_the_horizon(monkeypatch):
    lower = -np.linspace(8.0, 4.0, H)[:, None]
    p = ja.ControlProblem(Pend(MODEL_A), running, terminal, jnp.asarray(X0), jnp.zeros((H, 1)), jnp.asarray(lower),
                          -jnp.asarray(lower))
    boxes, solve = [], ddp.solve
    monkeypatch.setattr(ddp, "solve", lambda *a, **k: (boxes.append(np.asarray(k["lower"])), solve(*a, **k))[1])
    c = RecedingHorizon(p, window=8, every=6, iterations=3)
    state = c.start(X0)
    for t in (0, 6, 12, 18):
        state = c.replan(state, X0, t)
    expected = [lower[np.minimum(np.arange(t, t + 8), H - 1)] for t in (0, 6, 6, 12, 12, 18, 18)]  # 2 starts later
    np.testing.assert_array_equal(np.stack(boxes), np.stack(expected))


def test_a_vector_gymnasium_system_refuses_the_pilot():
    gym = pytest.importorskip("gymnasium")
    system = ja.GymnasiumSystem(lambda: gym.make("Pendulum-v1"), lambda obs: np.asarray(obs, float),
                                lambda u: np.asarray(u, np.float32), 5, seed=0, vector=2, asynchronous=False)
    p = ja.ControlProblem(lambda x, u, t: x, lambda x, u, t: u @ u, lambda x: x @ x, jnp.zeros(3), jnp.zeros((5, 1)))
    try:
        with pytest.raises(TypeError, match=r"GymnasiumSystem\(vector=...\) cannot fly"):
            system.run([RecedingHorizon(p, window=3, every=1, iterations=1)])
    finally:
        system.close()


def test_learn_flies_its_replan_closed_loop_in_the_fitted_model_on_a_sequential_system():
    """On a black box, ``learn``'s re-plan is flown as receding-horizon iLQR in the identified model, its first
    window the re-plan itself (here asked for whatever the box; the default rule is the next test's);
    ``Replan(closed_loop=None)`` and a JaxSystem fly the plan open loop with its gains."""
    from jaxrl_approx.learning import BiasCorrectedDDP, ClosedLoop, Hooks, Replan

    always = BiasCorrectedDDP(hooks=Hooks(replan=Replan(closed_loop=ClosedLoop(min_clamped=0.0))))
    res = ja.learn(problem(), Real().system, budget=6, solver=always, progress=False)
    replans = [t for t in res.trials if t.label == "replan"]
    assert replans and all(isinstance(t.policy, RecedingHorizon) for t in replans)
    c = replans[0].policy
    assert (c.window, c.every, c.iterations, c.restart) == (H, 5, 10, True)  # the window cut to the horizon
    np.testing.assert_allclose(float(c.dynamics.a), TRUE_A, rtol=1e-3)  # the model fitted to pi_0's flights
    row = next(r for r in res.history if r.replanned)
    plan = ja.rollout(c.dynamics, jnp.asarray(X0), c.warm_us)  # its first window: the re-plan's controls
    predicted = sum(float(running(x, u, 0)) for x, u in zip(plan.xs[:-1], plan.us)) + float(terminal(plan.xs[-1]))
    np.testing.assert_allclose(predicted, row.predicted_cost, rtol=1e-9)
    (again,) = Real().system.run([c])
    np.testing.assert_allclose(again.xs, replans[0].xs, rtol=0, atol=1e-12)  # what was flown is that controller
    best = res.best_trial  # the kept flight's record, whatever flew it
    assert best.policy is res.policy and best.cost == res.cost == min(t.cost for t in res.trials)
    np.testing.assert_array_equal(best.xs, np.asarray(res.trajectory.xs))

    open_loop = BiasCorrectedDDP(hooks=Hooks(replan=Replan(closed_loop=None)))
    off = ja.learn(problem(), Real().system, budget=6, solver=open_loop, progress=False)
    assert [type(t.policy) for t in off.trials if t.label == "replan"] == [ja.Policy]
    p = problem()
    jax_system = ja.JaxSystem(Pend(TRUE_A), p.x0, H, lower=p.lower, upper=p.upper)
    on_jax = ja.learn(p, jax_system, budget=6, solver=always, progress=False)
    assert {type(t.policy) for t in on_jax.trials if t.label == "replan"} == {ja.Policy}
    with pytest.raises(TypeError, match=r"Replan.closed_loop must be a ClosedLoop\(...\) or None"):
        Replan(closed_loop=True)
    with pytest.raises((TypeError, ValueError), match="window"):
        ClosedLoop(window=0)
    with pytest.raises(ValueError, match="min_clamped"):
        ClosedLoop(min_clamped=1.5)


def test_by_default_only_a_replan_that_leans_on_the_box_flies_closed_loop():
    """The box QP zeroes the gains of clamped controls: a re-plan clamped on at least a quarter of its control
    rows is flown closed loop (the toy in a box of 4, where the fitted model leans on it), one with its gains
    intact (the toy's box of 8) open loop with them."""
    from jaxrl_approx.learning import ClosedLoop

    rule = ClosedLoop()
    K = np.ones((8, 2, 3))
    assert not rule.wanted(K)
    K[:3, 0] = 0.0  # 3 of 16 rows clamped: under a quarter
    assert not rule.wanted(K) and ClosedLoop(min_clamped=0.15).wanted(K)
    K[3, 1] = 0.0  # 4 of 16
    assert rule.wanted(K) and ClosedLoop(min_clamped=0.0).wanted(np.ones((8, 2, 3)))

    wide = ja.learn(problem(), Real().system, budget=6, progress=False)
    assert {type(t.policy) for t in wide.trials if t.label == "replan"} == {ja.Policy}
    real = Real()
    system = ja.BlackBoxSystem(real.reset, real.step, H, lower=[-4.0], upper=[4.0])
    tight = ja.ControlProblem(Pend(MODEL_A), running, terminal, jnp.asarray(X0), jnp.zeros((H, 1)),
                              jnp.asarray([-4.0]), jnp.asarray([4.0]), learnable=lambda m: (m.a,))
    clamped = ja.learn(tight, system, budget=6, progress=False)
    replans = [t for t in clamped.trials if t.label == "replan"]
    assert replans and all(isinstance(t.policy, RecedingHorizon) for t in replans)


def _controller_trials(n=1, done_after=None):
    """``n`` trials of a RecedingHorizon on the toy, the pendulum stopped after ``done_after`` steps."""
    real, steps = Real(), [0]

    def step(u):
        steps[0] += 1
        return real.step(u), done_after is not None and steps[0] == done_after

    def reset():
        steps[0] = 0
        return real.reset()

    system = ja.BlackBoxSystem(reset, step, H, lower=LO, upper=HI)
    recorder = ja.TrialRecorder(system, ja.learning.real_cost_function(running, terminal), budget=n, progress=False)
    return recorder.run([RecedingHorizon(problem(), window=8, every=2, iterations=3)] * n)


def test_a_controller_flight_that_ended_early_goes_on_in_the_model_with_the_controls_it_gave():
    """The nominal of a trial flown by a controller (no Policy to roll out): the record up to ``done_at``, then
    the model flown from the frozen state with the controls recorded there, open loop."""
    from jaxrl_approx.learning import nominal_trajectory

    (trial,) = _controller_trials(done_after=7)
    assert trial.done_at == 7
    model = Pend(MODEL_A)
    traj = nominal_trajectory(model, trial, jnp.asarray(X0), jnp.asarray(LO), jnp.asarray(HI))
    np.testing.assert_array_equal(np.asarray(traj.xs[:8]), trial.xs[:8])
    x = trial.xs[7]
    for t in range(7, H):  # the model's own steps from the last recorded state
        x = np.asarray(model(jnp.asarray(x), jnp.clip(jnp.asarray(trial.us[t]), LO, HI), t))
        np.testing.assert_allclose(np.asarray(traj.xs[t + 1]), x, rtol=0, atol=1e-12)
    assert np.abs(np.asarray(traj.xs[-1]) - trial.xs[-1]).max() > 1e-3  # not the frozen record


def test_an_incumbent_flown_by_a_controller_is_compared_unpaired_on_an_unseedable_system():
    """The replay pairs a candidate with the incumbent's policy rolled out in the candidate's disturbance; a
    controller that re-plans in Python has no such rollout, so the costs are compared as independent samples."""
    from jaxrl_approx.learning import RepeatedTrials

    flights = _controller_trials(n=2)
    recorder = ja.TrialRecorder(Real().system, lambda xs, us: 0.0, budget=1, progress=False)
    a, b, paired = RepeatedTrials().compared(flights[:1], flights[1:], recorder, replay=object())  # never used
    assert paired is False
    np.testing.assert_array_equal(a, [flights[0].cost])
    np.testing.assert_array_equal(b, [flights[1].cost])
