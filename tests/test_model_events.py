"""Event terms on the model's side (learning/_events.py): a problem's event tests stop a model rollout where the
real system would end the trial, and charge the same event cost, so the free screen sees a predicted crash."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrl_approx as ja
from jaxrl_approx.learning import BiasCorrectedDDP, ModelEvents, Replan, SequentialSearch, real_cost_function
from jaxrl_approx.systems import JaxSystem, TrialRecorder

H, DT, WALL = 40, 0.1, 1.03


def cart(gain):
    def f(x, u, t):
        return jnp.stack([x[0] + DT * x[1], x[1] + DT * gain * u[0]])

    return f


MODEL, TRUE = cart(1.0), cart(1.5)  # the real motor is 50 % stronger than the model's


def wall(x):
    return x[0] > WALL  # a crash: the cart hits a wall just past its goal at x = 1


def running(x, u, t):
    return 0.1 * ((x[0] - 1.0) ** 2 + 0.01 * u @ u)


def terminal(x):
    return 10.0 * ((x[0] - 1.0) ** 2 + x[1] ** 2)


LOW, HIGH = -3.0 * jnp.ones(1), 3.0 * jnp.ones(1)


def problem(events=None):
    return ja.ControlProblem(MODEL, running, terminal, jnp.zeros(2), jnp.zeros((H, 1)), LOW, HIGH, events=events)


def system():
    return JaxSystem(TRUE, jnp.zeros(2), H, LOW, HIGH, crashed=wall)


def test_problem_events_are_checked_and_kept_by_its_copies():
    p = problem({"crash": wall})
    assert p.events == (("crash", wall),)
    assert p.with_dynamics(TRUE).events == p.events and p.with_initial_guess(jnp.ones((H, 1))).events == p.events
    assert problem().events == () and p.with_events(None).events == ()
    with pytest.raises(TypeError, match=r"events must be a dict"):
        problem([wall])
    with pytest.raises(ValueError, match=r"an events key must be one of crash, success"):
        problem({"hit": wall})
    with pytest.raises(TypeError, match=r"events\['crash'\] must be a function"):
        problem({"crash": 1.0})
    with pytest.raises(ValueError, match=r"events\['crash'\]\(x\) must return one boolean .* got shape \(2,\)"):
        problem({"crash": lambda x: x > 1.0})


def test_the_event_term_is_the_first_event_reached():
    events = ModelEvents.of(problem({"crash": lambda x: x[0] > 1.0, "success": lambda x: x[1] > 1.0}),
                            {"crash": 7.0})  # success is not priced: its penalty is 0
    np.testing.assert_array_equal(np.asarray(events.penalties), [7.0, 0.0])
    xs = jnp.array([[0.0, 0.0], [0.5, 2.0], [2.0, 2.0]])  # success at step 1, crash (and success) at step 2
    assert float(events.term(xs)) == 0.0
    assert float(events.term(xs[jnp.array([0, 2, 2])])) == 7.0  # both at once: the first in the problem's order
    assert float(events.term(jnp.zeros((3, 2)))) == 0.0
    assert ModelEvents.of(problem(), {"crash": 7.0}) is None


def test_a_model_rollout_with_events_costs_what_the_real_trial_does():
    # With the true dynamics as the model, a crashing policy's model-side cost (stopped and charged where the
    # test holds) equals the recorder's real cost of the same policy, event term included.
    events = ModelEvents.of(problem({"crash": wall}), {"crash": 5.0})
    policy = ja.Policy.open_loop(jnp.full((H, 1), 0.6), jnp.zeros((H + 1, 2)))
    rolled = ja.rollout_policy(events.dynamics(TRUE), jnp.zeros(2), policy, LOW, HIGH)
    model_cost = float(events.cost(rolled, problem().cost(rolled.xs, rolled.us)))
    recorder = TrialRecorder(system(), real_cost_function(running, terminal), budget=1, event_costs={"crash": 5.0})
    (trial,) = recorder.run([policy])
    assert trial.event == "crash" and 5 < trial.done_at < H
    np.testing.assert_allclose(np.asarray(rolled.xs), trial.xs, rtol=0, atol=1e-12)
    assert model_cost == pytest.approx(trial.cost, rel=1e-12)
    through = ja.rollout_policy(TRUE, jnp.zeros(2), policy, LOW, HIGH)
    without = float(problem().cost(through.xs, through.us))
    assert without > trial.cost + 1.0  # flying on through the wall costs far more than the frozen crash


def _learned(events, event_costs):
    solver = BiasCorrectedDDP(search=ja.learning.LineSearch(flying=SequentialSearch()))
    return ja.learn(problem(events), system(), budget=12, progress=False, event_costs=event_costs, solver=solver)


@pytest.mark.parametrize("event_costs", [None, {"crash": 5.0}])
def test_the_screen_keeps_steps_the_model_predicts_to_crash_off_the_real_system(event_costs):
    # The stronger real motor makes the bias-corrected full step overshoot into the wall. Without the model's
    # wall, 8 of the 12 trials crash; with it the screen sees those steps crash in the corrected model (pi0's
    # flight is replayed exactly, the wall is the real one) and flies smaller ones: none crashes, and the run
    # ends at least as low.
    blind, seeing = _learned(None, event_costs), _learned({"crash": wall}, event_costs)
    crashes = [sum(t.event == "crash" for t in r.trials) for r in (blind, seeing)]
    assert crashes[0] >= 5 and crashes[1] == 0
    assert blind.trials_used == seeing.trials_used == 12  # the same budget spent either way
    assert seeing.cost <= blind.cost + 1e-6
    assert blind.cost == pytest.approx(0.52646, abs=1e-4) and seeing.cost == pytest.approx(0.52640, abs=1e-4)


def test_a_test_for_an_event_the_system_never_reports_is_refused_before_any_trial():
    recorder = TrialRecorder(system(), real_cost_function(running, terminal), budget=3)
    with pytest.raises(ValueError, match=r"problem.events tests success, which JaxSystem never reports"):
        BiasCorrectedDDP().init(problem({"success": wall}), recorder)
    assert recorder.used == 0
    with pytest.raises(ValueError, match=r"problem.events tests crash, which JaxSystem never reports \(it reports: no"):
        ja.learn(problem({"crash": wall}), JaxSystem(TRUE, jnp.zeros(2), H, LOW, HIGH), budget=3, progress=False)


def test_the_scenario_problem_carries_the_deck_crash_test_on_request():
    sc = ja.Scenario.default()
    assert sc.problem().events == ()
    ((name, test),) = sc.problem(events=True).events
    assert name == "crash" and test == sc.deck.collides and not bool(test(sc.x0))


def test_the_screen_keeps_its_ratio_test_on_the_smooth_rollouts_and_needs_the_charged_cost_to_fall():
    screen = ja.learning.ModelScreen(min_ratio=0.1)
    grid = (1.0, 0.5, 0.25)
    smooth = np.array([8.0, 9.0, 9.5])  # from 10: all improve, ratios 2/4, 1/2, 0.5/1 pass
    expected = np.array([4.0, 2.0, 1.0])
    assert screen.passing(grid, 10.0, smooth, expected, 3) == [1.0, 0.5, 0.25]
    assert screen.passing(grid, 10.0, smooth, expected, 3, charged=(10.0, smooth)) == [1.0, 0.5, 0.25]
    # the full step crashes in the model (charged 15 > 10): not flown; the others fly on
    assert screen.passing(grid, 10.0, smooth, expected, 3, charged=(10.0, np.array([15.0, 9.0, 9.5]))) == [0.5, 0.25]
    # a crashed incumbent: every charged cost falls a little, far less than the backward pass predicts of the
    # smooth rollouts; the ratio test on the charged costs (0.1 / 4) would refuse every step
    assert screen.passing(grid, 10.0, smooth, expected, 2, charged=(392.0, np.array([391.9, 391.8, 393.0]))) == [1.0,
                                                                                                               0.5]


def test_model_events_batch_in_lockstep_and_resume(tmp_path):
    single = _learned({"crash": wall}, {"crash": 5.0})
    batch = ja.learning.learn_batch([problem({"crash": wall}), problem({"crash": wall})], [system(), system()],
                                    budget=12,
                                    solver=BiasCorrectedDDP(search=ja.learning.LineSearch(flying=SequentialSearch())),
                                    event_costs={"crash": 5.0})
    for r in batch:  # one vmapped screen for both, each its own penalties and tests
        assert r.cost == pytest.approx(single.cost, rel=1e-9) and sum(t.event == "crash" for t in r.trials) == 0
    solver = BiasCorrectedDDP(search=ja.learning.LineSearch(flying=SequentialSearch()))
    first = ja.learn(problem({"crash": wall}), system(), budget=6, progress=False, solver=solver, run_dir=tmp_path)
    again = ja.learn(problem({"crash": wall}), system(), budget=6, progress=False, solver=solver, run_dir=tmp_path,
                     resume=True)
    assert again.cost == first.cost and again.trials_used == first.trials_used
    with pytest.raises(ja.systems.RunDirectoryError, match="another problem or other solver settings"):
        ja.learn(problem(), system(), budget=6, progress=False, solver=solver, run_dir=tmp_path, resume=True)


class DriftCart(eqx.Module):
    """The cart with a learnable motor gain; the real one is pushed toward the wall by a drift the model lacks."""

    gain: jax.Array
    drift: float = 0.0

    def __call__(self, x, u, t):
        return jnp.stack([x[0] + DT * x[1], x[1] + DT * (self.gain * u[0] + self.drift)])


def test_the_replan_screen_sees_a_crashed_incumbent_through_the_model_events():
    # pi0 drifts into the wall. Without the model's test a re-plan after a crash is never screened (the
    # continuation's model cost is not the real cost) and both re-plans fly and crash; with it the incumbent's
    # replay stops at the wall, as the real trial did, so the screen compares real-like costs and flies none.
    def run(events):
        p = ja.ControlProblem(DriftCart(jnp.asarray(1.0)), running, terminal, jnp.zeros(2), jnp.zeros((H, 1)), LOW,
                              HIGH, learnable=lambda m: m.gain, events=events)
        s = JaxSystem(DriftCart(jnp.asarray(1.0), 0.6), jnp.zeros(2), H, LOW, HIGH, crashed=wall)
        solver = BiasCorrectedDDP(search=ja.learning.LineSearch(flying=SequentialSearch()),
                                  hooks=ja.learning.Hooks(replan=Replan(screen=True)))
        return ja.learn(p, s, budget=10, progress=False, event_costs={"crash": 5.0}, solver=solver)

    blind, seeing = run(None), run({"crash": wall})
    assert [t.label for t in blind.trials].count("replan") == 2 and blind.trials[0].event == "crash"
    assert [t.label for t in seeing.trials].count("replan") == 0
    assert seeing.cost <= blind.cost and seeing.trials_used < blind.trials_used


def test_a_second_run_with_other_penalties_compiles_nothing(caplog):
    import logging

    _learned({"crash": wall}, {"crash": 5.0})
    with caplog.at_level(logging.WARNING, logger="jax"), jax.log_compiles():
        again = _learned({"crash": wall}, {"crash": 7.0})  # the penalties are traced, the tests the same functions
    compiled = [r.getMessage() for r in caplog.records if r.getMessage().startswith("Compiling")]
    assert again.trials_used == 12 and compiled == [], compiled
