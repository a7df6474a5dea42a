"""The event probe: one trial for an event the cost rewards but no trial has reached (learning/_parts.py)."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxrl_approx as ja
from jaxrl_approx.learning import BiasCorrectedDDP, EventProbe
from jaxrl_approx.systems import BlackBoxSystem, Trial

H, DT = 40, 0.1


class Park:
    """A cart pushed toward x = 1 on a floor with static friction: while its motor is off (|u| < 1e-6) and it
    is slow it sticks, and after 3 steps stuck the episode ends at rest (``success`` within 0.2 of the goal).
    Its motor is 30 % weaker than the model's. A policy that keeps the motor on, however little, never rests."""

    def __init__(self):
        self.episodes = 0

    def reset(self):
        self.episodes += 1
        self.x, self.still = np.zeros(2), 0
        return self.x.copy()

    def step(self, u):
        p, v = self.x
        if abs(u[0]) < 1e-6 and abs(v) < 0.2:
            v, self.still = 0.0, self.still + 1
        else:
            v, self.still = v + DT * 0.7 * u[0], 0
        self.x = np.array([p + DT * v, v])
        if self.still >= 3:
            return self.x.copy(), True, {"event": "success" if abs(p - 1.0) < 0.2 else "at_rest"}
        return self.x.copy()


def cart(x, u, t):
    return jnp.stack([x[0] + DT * (x[1] + DT * u[0]), x[1] + DT * u[0]])


PROBLEM = ja.ControlProblem(cart, lambda x, u, t: (x[0] - 1) ** 2 + 0.1 * x[1] ** 2 + 0.01 * u[0] ** 2,
                            lambda x: 10 * ((x[0] - 1) ** 2 + x[1] ** 2), jnp.zeros(2), jnp.zeros((H, 1)),
                            lower=-jnp.ones(1), upper=jnp.ones(1))
REWARD = {"success": -5.0}
DEFAULT = EventProbe()


def fly(budget=8, event_costs=REWARD, probe=DEFAULT, **kw):
    park = Park()
    system = BlackBoxSystem(park.reset, park.step, H, lower=-np.ones(1), upper=np.ones(1))
    res = ja.learn(PROBLEM, system, budget=budget, progress=False, event_costs=event_costs,
                   solver=BiasCorrectedDDP(hooks=ja.learning.Hooks(probe=probe)), **kw)
    return res, park


def test_the_probe_reaches_a_rewarded_event_the_line_search_never_flies():
    res, park = fly()
    labels = [t.label for t in res.trials]
    assert labels.count("probe") == 1 and park.episodes == res.trials_used <= 8
    (probe,) = [t for t in res.trials if t.label == "probe"]
    before = [t for t in res.trials[: probe.index] if t.accepted][-1]
    assert all(t.event is None for t in res.trials[: probe.index])  # no trial before it rested
    assert probe.event == "success" and probe.accepted and res.policy is probe.policy
    # the reward is what makes it the incumbent: its cost without the reward is within 0.1 of the flight it holds
    assert probe.cost == pytest.approx(float(PROBLEM.cost(probe.xs, probe.us)) - 5.0, rel=1e-12)
    assert abs(float(PROBLEM.cost(probe.xs, probe.us)) - before.cost) < 0.1
    # held from halfway between the arrival and the horizon: the incumbent's controls before, exactly 0 after
    k = EventProbe().held_from(before.xs)
    assert 0 < k < probe.done_at
    np.testing.assert_array_equal(np.asarray(probe.policy.us[:k]), np.asarray(before.policy.us[:k]))
    np.testing.assert_allclose(np.asarray(probe.policy.us[k:]), 0.0, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(probe.policy.K[k:]), 0.0)
    # the run went on after the probe landed (the loop had stopped converged with trials left)
    assert res.trials[-1].index > probe.index and res.history[-1]["iteration"] > 0
    # the probe's row keeps the correction it flew under (no row of the history is NaN there)
    assert all(np.isfinite(h["bias_norm"]) for h in res.history)


def test_no_probe_without_a_reward_or_when_switched_off():
    for kw in (dict(event_costs=None), dict(probe=None), dict(event_costs={"success": 5.0})):  # a penalty: no reward
        res, _ = fly(**kw)
        assert "probe" not in [t.label for t in res.trials]
        assert all(t.event is None for t in res.trials)
        assert res.stop_reason == "converged"


def test_the_probe_keeps_the_last_trial_of_the_budget():
    res, park = fly(budget=4)  # pi_0 twice: the default NoiseCheck finds the park deterministic
    assert [t.label for t in res.trials] == ["pi0", "pi0", "line_search", "probe"] and park.episodes == 4
    assert res.trials[-1].event == "success" and res.stop_reason == "budget"


def test_a_run_with_its_probe_resumes_without_flying_again(tmp_path):
    first, park = fly(run_dir=tmp_path)
    again, park_again = fly(run_dir=tmp_path, resume=True)
    assert park_again.episodes == 0  # every trial came back from the run directory
    assert [(t.label, t.event, t.cost) for t in again.trials] == [(t.label, t.event, t.cost) for t in first.trials]
    assert again.cost == first.cost


def test_arrival_is_the_first_step_near_the_final_state_and_the_hold_waits_half_the_rest():
    t = np.arange(11.0)
    xs = np.stack([np.minimum(t, 5.0), np.where(t < 5, 1.0, 0.0)], axis=1)  # moves 5 steps, then still
    # RMS of the relative distances at step 4: sqrt((0.2² + 1²) / 2) = 0.72; at step 5: 0
    assert EventProbe().arrival(xs) == 5 and EventProbe().held_from(xs) == 5 + 5 // 2
    assert EventProbe(arrived=1.0).arrival(xs) == 0  # sqrt((1 + 1) / 2) = 1 at the start
    assert EventProbe(wait=0.0).held_from(xs) == 5 and EventProbe(wait=0.9).held_from(xs) == 5 + 4
    late = xs.copy()
    late[9, 1] = 0.5  # a late excursion (RMS 0.35) does not move the first arrival
    assert EventProbe().arrival(late) == 5
    # components that never move do not dilute the distance (with ten of them step 4 would read 0.29)
    still = np.concatenate([xs, np.ones((11, 10))], axis=1)
    assert EventProbe().arrival(still) == 5
    assert EventProbe().arrival(np.ones((4, 2))) == 0 and EventProbe().held_from(np.ones((4, 2))) == 1
    going = np.stack([t, t], axis=1)  # still moving at the end: it arrives only there
    assert EventProbe().arrival(going) == 7 and EventProbe(arrived=0.05).arrival(going) == 10


def _trial(m=2):
    t = np.arange(11.0)
    xs = np.stack([np.minimum(t, 5.0)], axis=1)  # within 30 % of its range (1.5) of the end from step 4
    policy = ja.Policy(us=jnp.full((10, m), 0.3), xs=jnp.asarray(xs), K=jnp.ones((10, m, 1)))
    return Trial(index=0, iteration=0, alpha=float("nan"), cost=1.0, xs=xs, us=np.full((10, m), 0.3), done_at=None,
                 policy=policy)


def _problem(running_cost, m=2):
    return ja.ControlProblem(lambda x, u, t: x, running_cost, lambda x: 0.0 * x[0], jnp.zeros(1), jnp.zeros((10, m)),
                             lower=-jnp.ones(m), upper=jnp.ones(m))


def test_the_held_control_is_the_box_minimiser_of_the_running_cost():
    cost = lambda x, u, t: (u[0] - 2.0) ** 2 + (u[1] + 0.5) ** 2 + x[0] * u[1]  # noqa: E731
    trial = _trial()
    assert EventProbe().arrival(trial.xs) == 4 and EventProbe().held_from(trial.xs) == 7
    pol = EventProbe().policy(_problem(cost), trial)  # at x = 5: u1 = -0.5 - 5 / 2, clipped
    np.testing.assert_allclose(np.asarray(pol.us[7:]), [[1.0, -1.0]] * 3, atol=1e-10)  # 2 clipped to 1
    np.testing.assert_array_equal(np.asarray(pol.us[:7]), 0.3)  # the incumbent's until the hold
    np.testing.assert_array_equal(np.asarray(pol.K[7:]), 0.0)
    np.testing.assert_array_equal(np.asarray(pol.K[:7]), 1.0)
    loose = EventProbe(arrived=0.5, wait=0.0).policy(_problem(lambda x, u, t: (u[0] - 0.5) ** 2 + u[1] ** 2),
                                                     trial)
    np.testing.assert_allclose(np.asarray(loose.us[3:]), [[0.5, 0.0]] * 7, atol=1e-10)  # inside the box: exact
    concave = lambda x, u, t: -(u[0] ** 2)  # noqa: E731  (no cheapest control: no probe)
    assert EventProbe().policy(_problem(concave, 1), _trial(1)) is None
    late = _trial()
    late.xs[-1, 0] = 9.0  # still moving at the end: it never arrives
    assert EventProbe().policy(_problem(cost), late) is None


def test_bad_probe_options_are_clear_errors():
    for bad in (0.0, -0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="EventProbe.arrived"):
            EventProbe(arrived=bad)
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(ValueError, match="EventProbe.wait"):
            EventProbe(wait=bad)
