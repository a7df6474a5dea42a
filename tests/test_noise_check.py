"""Noise found out, not declared: ``NoiseCheck`` (the default evaluation) flies ``pi_0`` twice and learns as the
system is; on a system that cannot be seeded, each flight's disturbance is replayed under the other policy
(``Replay``) so that comparisons are paired; the model's leaves are identified from noisy flights."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrl_approx as ja
from jaxrl_approx.learning import (
    BiasCorrectedDDP,
    Model,
    NoiseCheck,
    PairedComparison,
    RepeatedTrials,
    Replay,
    SingleTrial,
    real_cost_function,
)
from jaxrl_approx.pilots import held_out
from jaxrl_approx.systems import AbstractRandomDynamics, BlackBoxSystem, JaxSystem, Trial, TrialRecorder

H, DT = 25, 0.1
BOX = (-jnp.full(1, 5.0), jnp.full(1, 5.0))


class Cart(eqx.Module):
    """A cart pushed to x = 1 against a constant pull and drag, under a per-step force ``force (H,)``."""

    mass: jax.Array
    force: jax.Array

    def __call__(self, x, u, t):
        return x + DT * jnp.stack([x[1], (u[0] - 2.0 + self.force[t]) / self.mass - 0.5 * x[1]])


class NoisyCart(AbstractRandomDynamics):
    spread: float = 0.6

    def realise(self, key):
        return Cart(jnp.asarray(1.2), self.spread * jax.random.normal(key, (H,)))


def running(x, u, t):
    return (x[0] - 1.0) ** 2 + 0.01 * u[0] ** 2


def terminal(x):
    return 100.0 * ((x[0] - 1.0) ** 2 + x[1] ** 2)


X0 = jnp.zeros(2)


def problem(mass=1.2, learnable=None):
    """The cart problem in a model of the right form (no noise) with ``mass``."""
    return ja.ControlProblem(Cart(jnp.asarray(mass), jnp.zeros(H)), running, terminal, X0, jnp.zeros((H, 1)), *BOX,
                             learnable=learnable)


def black_box(spread, seed=0):
    """The noisy cart as a black box: its own generator draws every trial's force."""
    rng, state = np.random.default_rng(seed), {}

    def reset():
        state.update(t=0, x=np.zeros(2), force=spread * rng.normal(size=H))
        return state["x"]

    def step(u):  # Cart's step with mass 1.2, in NumPy (a black box need not be JAX; this keeps the tests fast)
        x, t = state["x"], state["t"]
        state["x"] = x + DT * np.array([x[1], (float(np.asarray(u)[0]) - 2.0 + state["force"][t]) / 1.2 - 0.5 * x[1]])
        state["t"] += 1
        return state["x"]

    return BlackBoxSystem(reset, step, H, *BOX)


def test_a_replayed_flight_is_what_the_other_policy_flies_in_the_same_noise():
    # The force is additive and the model exact: replaying policy A's flight under policy B is B's real
    # flight in the same draw, to rounding (1e-9 relative).
    p = problem()
    real = JaxSystem(NoisyCart(), X0, H, *BOX)
    plan = ja.plan_in_model(p, solver=ja.ddp.DDP(max_iter=200))
    a = plan.policy
    b = ja.Policy.open_loop(0.8 * plan.us, plan.xs)
    recorder = TrialRecorder(real, real_cost_function(running, terminal), budget=8, progress=False)
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    flown_a = recorder.run([a] * 3, keys=list(keys))
    flown_b = recorder.run([b] * 3, keys=list(keys))
    replay = Replay(Model(), p, p.dynamics)
    for ta, tb, xa, xb in zip(flown_a, flown_b, replay.biases(flown_a), replay.biases(flown_b)):
        assert replay.cost(b, xa) == pytest.approx(tb.cost, rel=1e-9)
        assert replay.cost(a, xb) == pytest.approx(ta.cost, rel=1e-9)
        assert replay.cost(a, xa) == pytest.approx(ta.cost, rel=1e-9)  # a flight's own policy flies it again
    assert len({round(t.cost, 6) for t in flown_a}) == 3  # three different draws



def test_a_flight_that_started_elsewhere_is_replayed_from_where_it_started():
    # A black box that draws its start (as Gymnasium's lander draws its initial push at every reset): each flight's
    # own policy replayed in its bias flies it again only from its own first state, to rounding; from the problem's
    # x0 it would not (the first bias is about the state the flight started in).
    p = problem()
    rng, state = np.random.default_rng(5), {}

    def reset():
        state.update(t=0, x=np.array([0.0, rng.normal(0.0, 0.5)]), force=0.6 * rng.normal(size=H))
        return state["x"]

    def step(u):
        x, t = state["x"], state["t"]
        state["x"] = x + DT * np.array([x[1], (float(np.asarray(u)[0]) - 2.0 + state["force"][t]) / 1.2 - 0.5 * x[1]])
        state["t"] += 1
        return state["x"]

    box = BlackBoxSystem(reset, step, H, *BOX)
    plan = ja.plan_in_model(p, solver=ja.ddp.DDP(max_iter=200))
    recorder = TrialRecorder(box, real_cost_function(running, terminal), budget=3, progress=False)
    flown = recorder.run([plan.policy] * 3)
    assert len({round(float(t.xs[0][1]), 6) for t in flown}) == 3  # three different starts
    replay = Replay(Model(), p, p.dynamics)
    for t, b in zip(flown, replay.biases(flown)):
        assert replay.cost(plan.policy, b, np.asarray(t.xs)[0]) == pytest.approx(t.cost, rel=1e-9)
        assert replay.cost(plan.policy, b) != pytest.approx(t.cost, rel=1e-2)


def test_replayed_pairs_detect_a_small_gain_that_independent_samples_cannot():
    # Eight flights of each policy on a black box: the model's plan with its LQR gains against the same plan with
    # half the gains, which costs more in the noise. The replay pairs each of the candidate's flights with the
    # incumbent in its draw; the raw costs have no such pairing.
    p = problem()
    box = black_box(spread=1.5, seed=1)
    plan = ja.plan_in_model(p, solver=ja.ddp.DDP(max_iter=200))
    worse = ja.Policy(us=plan.us, xs=plan.xs, K=0.5 * plan.K)  # the same plan, half its feedback
    better = ja.Policy(us=plan.us, xs=plan.xs, K=plan.K)
    recorder = TrialRecorder(box, real_cost_function(running, terminal), budget=800, progress=False)
    ev, replay, reps = RepeatedTrials(), Replay(Model(), p, p.dynamics), 50
    paired_count = plain = raw = 0
    paired_gaps, raw_gaps = [], []
    for _ in range(reps):
        inc, cand = recorder.run([worse] * 8), recorder.run([better] * 8)
        c, i, paired = ev.compared(cand, inc, recorder, replay)
        paired_count += paired
        plain += PairedComparison().accepts(c, i, paired)
        a, b = np.array([t.cost for t in cand]), np.array([t.cost for t in inc])
        raw += np.mean(a) < np.mean(b)
        paired_gaps.append(np.mean(c - i))
        raw_gaps.append(np.mean(a) - np.mean(b))
    assert paired_count / reps > 0.9  # the replayed costs agree with the real ones: the pairing is used
    # the pairs estimate the gain with about half the spread of the raw means (measured 0.51), and the mean rule on
    # them picks the better policy more often (measured 0.98 against 0.90 on these seeds)
    assert np.std(paired_gaps) < 0.7 * np.std(raw_gaps)
    assert plain / reps > raw / reps and plain / reps > 0.9


def test_replay_false_accept_rate_on_equal_policies_is_within_the_rule_bound():
    # Two different policies of the same expected cost (mirror images about the plan): every acceptance is a
    # false accept. The replay is exact here, so the paired test keeps its level: at most error_rate plus
    # three binomial standard errors.
    p = problem()
    box = black_box(spread=1.0, seed=2)
    plan = ja.plan_in_model(p, solver=ja.ddp.DDP(max_iter=200))
    one = ja.Policy(us=plan.us, xs=plan.xs, K=plan.K)
    other = ja.Policy(us=plan.us, xs=plan.xs, K=plan.K)  # the same law under another name: the same costs
    recorder = TrialRecorder(box, real_cost_function(running, terminal), budget=600, progress=False)
    ev, replay, rule, reps = RepeatedTrials(), Replay(Model(), p, p.dynamics), PairedComparison(0.05), 100
    accepted = 0
    pairs = 0
    for _ in range(reps):
        inc, cand = recorder.run([one] * 3), recorder.run([other] * 3)
        c, i, paired = ev.compared(cand, inc, recorder, replay)
        if paired:  # the same law: the pairs find no difference
            pairs += 1
            assert np.allclose(c, i, rtol=1e-9)
        accepted += rule.accepts(c, i, paired)
    assert pairs > reps / 2
    assert accepted / reps <= 0.05 + 3 * np.sqrt(0.05 * 0.95 / reps)


def test_replay_does_not_credit_a_candidate_fitted_to_the_incumbents_own_flights():
    # The candidate cancels the average force of the incumbent's flights (open loop, as a direction computed from
    # their average bias would): in fresh draws it is no better, and worse by the extra variance. Replayed in the
    # incumbent's own flights it would look better, in sample; the candidate's own (fresh) flights are the pairs,
    # so the paired test's false-accept rate stays at most error_rate plus three binomial standard errors.
    p = problem()
    box = black_box(spread=1.0, seed=3)
    plan = ja.plan_in_model(p, solver=ja.ddp.DDP(max_iter=200))
    incumbent = ja.Policy(us=plan.us, xs=plan.xs, K=jnp.zeros_like(plan.K))
    recorder = TrialRecorder(box, real_cost_function(running, terminal), budget=800, progress=False)
    ev, replay, rule, reps = RepeatedTrials(), Replay(Model(), p, p.dynamics), PairedComparison(0.05), 100
    accepted = in_sample = mean_rule = 0
    for _ in range(reps):
        inc = recorder.run([incumbent] * 4)
        force = np.mean([np.asarray(b)[:, 1] / DT * 1.2 for b in replay.biases(inc)], axis=0)  # their mean force
        fitted = ja.Policy(us=plan.us - jnp.asarray(force)[:, None], xs=plan.xs, K=jnp.zeros_like(plan.K))
        cand = recorder.run([fitted] * 4)
        c, i, paired = ev.compared(cand, inc, recorder, replay)
        assert paired
        accepted += rule.accepts(c, i, paired)
        mean_rule += PairedComparison().accepts(c, i, paired)
        own = np.array([t.cost for t in inc])  # the incumbent's flights, the candidate replayed in them
        in_sample += PairedComparison().accepts(np.array([replay.cost(fitted, b) for b in replay.biases(inc)]),
                                                own, True)
    assert accepted / reps <= 0.05 + 3 * np.sqrt(0.05 * 0.95 / reps)
    # on the candidate's own flights even the mean rule prefers the incumbent (measured 0.28 accepts); the
    # incumbent's own flights, in sample, would credit the candidate twice as often (measured 0.58)
    assert mean_rule / reps < 0.5
    assert in_sample / reps > mean_rule / reps + 0.15


class _ScriptedReplay:
    """A replay whose costs are given: the incumbent replayed in each of the candidate's flights costs ``costs[i]``."""

    def __init__(self, costs):
        self.costs = list(costs)

    def biases(self, flights):
        return list(range(len(flights)))

    def cost(self, policy, b, start=None):
        return self.costs[b]

    def _replace(self, **kw):
        return self


def _flights(costs, policy="p"):
    return [Trial(index=i, iteration=1, alpha=1.0, cost=float(c), xs=np.zeros((H + 1, 2)), us=None, done_at=None,
                  policy=policy, label="line_search") for i, c in enumerate(costs)]


def test_a_replay_wild_in_every_flight_is_not_used_as_pairs():
    # Measured on the lunar lander with fresh draws: the incumbent's real costs 16.1 and 9.8, replayed in the
    # candidate's two flights 66 086 and 23 214 (the model crashed where the lander flew home). The mean check alone
    # passed, its band widened by the replay's own spread; the spread check refuses the pairs, and the costs are
    # compared as independent samples.
    recorder = TrialRecorder(black_box(spread=1.0), real_cost_function(running, terminal), budget=4, progress=False)
    ev = RepeatedTrials()
    cand, inc = _flights([302.2, 17.5]), _flights([16.1, 9.8], policy="q")
    a, b, paired = ev.compared(cand, inc, recorder, _ScriptedReplay([66086.4, 23214.1]))
    assert not paired and np.allclose(b, [16.1, 9.8])
    # a replay that agrees (in mean and spread) is used
    a, b, paired = ev.compared(cand, inc, recorder, _ScriptedReplay([15.2, 12.0]))
    assert paired and np.allclose(b, [15.2, 12.0])
    # a valid replay is a draw from the real costs' distribution: skewed (squared normal) costs, four flights
    # each, agree in at least 99 % of 2000 repetitions (measured 99.75 %)
    rng = np.random.default_rng(0)
    agree = 0
    for _ in range(2000):
        real, replayed = (10.0 + 5.0 * rng.normal(size=(2, 4)) ** 2)
        agree += ev.compared(_flights(real + 1.0), _flights(real, "q"), recorder, _ScriptedReplay(replayed))[2]
    assert agree / 2000 >= 0.99


class _ReplayByTrial(_ScriptedReplay):
    """The incumbent replayed in the flight of trial ``i`` costs ``script(trial)``."""

    def __init__(self, script):
        self.script = script

    def biases(self, flights):
        return list(flights)

    def cost(self, policy, b, start=None):
        return self.script(b)


@pytest.mark.parametrize("wild", [True, False])
def test_a_candidate_whose_further_flights_void_its_pairs_is_not_kept(wild):
    # A step accepted on two flights with a small gain is flown twice more (the evidence was thin). Measured on the
    # lunar lander with fresh draws: kept on all four flights although their mean (112) was far above the
    # incumbent's (13), because the model's replay, which had paired the first two, was wild in the other two.
    # On all its flights the pairs are checked again: where the replay no longer agrees, the candidate is compared
    # as independent samples, and here (the same law as the incumbent) it is not kept; the incumbent gets the
    # further flights instead, and the candidate's further trials are not marked accepted. Where the replay still
    # agrees (``wild=False``), the candidate is kept on its four flights.
    p = problem()
    plan = ja.plan_in_model(p, solver=ja.ddp.DDP(max_iter=200))
    law = ja.Policy(us=plan.us, xs=plan.xs, K=plan.K)
    recorder = TrialRecorder(black_box(spread=1.0, seed=4), real_cost_function(running, terminal), budget=12,
                             progress=False)
    ev = RepeatedTrials(common_keys=False, grow_below=1.0)  # any gain under 100 % is small: the step is flown more
    (incumbent,) = ev.fly(recorder, [law], [float("nan")], 0, "pi0", 2)
    for t in incumbent:
        recorder.mark_accepted(t)
    (candidate,) = ev.fly(recorder, [law], [1.0], 1, "line_search", 2)
    first = {t.index for t in candidate}

    def script(trial):  # the first two flights: the incumbent would have cost 1 % more there
        return trial.cost * 1.01 if trial.index in first or not wild else 1e5

    cost = float(np.mean([t.cost for t in incumbent]))
    replay = _ReplayByTrial(script)
    first_look = [ev.compared(candidate, incumbent, recorder, replay)]  # what the line search computed
    accepted, retry, improved = BiasCorrectedDDP._accept(recorder, ev, PairedComparison(), cost, incumbent,
                                                         [candidate], first_look, replay)
    assert improved  # on its first two flights the rule accepted it
    if wild:
        assert accepted == [] and retry
        pi0 = [t for t in recorder.trials if t.label == "pi0"]
        assert len(pi0) == 4 and all(t.accepted for t in pi0)
        assert not any(t.accepted for t in recorder.trials if t.label == "line_search")
    else:
        assert len(accepted) == 4 and not retry and len(recorder.trials) == 6


def _pi0_trials(result):
    return [t for t in result.trials if t.label == "pi0"]


class Dragless(eqx.Module):
    """The cart without its drag: a model of the wrong form, whose fitted mass depends on what it is fitted to."""

    mass: jax.Array

    def __call__(self, x, u, t):
        return x + DT * jnp.stack([x[1], (u[0] - 2.0) / self.mass])


def test_the_check_says_deterministic_on_a_deterministic_black_box_at_the_cost_of_one_trial():
    # the mass is fitted to the trials: pi_0's repeated flight is left out of the fit, so after the check the run
    # is the one that never checked, trial for trial
    p = ja.ControlProblem(Dragless(jnp.asarray(1.0)), running, terminal, X0, jnp.zeros((H, 1)), *BOX,
                          learnable=lambda m: m.mass)
    quiet = black_box(spread=0.0)
    checked = ja.learn(p, quiet, budget=30, progress=False)
    plain = ja.learn(p, black_box(spread=0.0), budget=30, progress=False,
                     solver=BiasCorrectedDDP(evaluation=SingleTrial()))
    assert len(_pi0_trials(checked)) == 2 and len(_pi0_trials(plain)) == 1
    assert not NoiseCheck().noisy_in(checked.trials)
    assert checked.trials_used == plain.trials_used + 1
    assert checked.cost == pytest.approx(plain.cost, rel=1e-9)  # the same run after the check
    np.testing.assert_allclose([t.cost for t in checked.trials[1:]], [t.cost for t in plain.trials], rtol=1e-9)
    assert [t.label for t in checked.trials[1:]] == [t.label for t in plain.trials]
    fitted = [v["fitted"] for v in checked.learned.values()] + [v["fitted"] for v in plain.learned.values()]
    assert fitted[0] == pytest.approx(fitted[1], rel=1e-9) and abs(float(fitted[0]) - 1.0) > 1e-3  # it was fitted
    assert all(len([u for u in checked.trials if u.iteration == t.iteration and u.label == t.label
                    and u.alpha == t.alpha]) == 1 for t in checked.trials if t.label == "line_search")


def test_a_budget_of_one_flies_pi0_once_unchecked():
    res = ja.learn(problem(mass=1.0), black_box(spread=0.6), budget=1, progress=False)
    assert [t.label for t in res.trials] == ["pi0"] and res.trials_used == 1
    assert res.cost == res.trials[0].cost and np.isfinite(res.cost)


def test_the_check_costs_nothing_on_a_system_known_to_be_deterministic():
    p = problem(mass=1.0)
    real = JaxSystem(Cart(jnp.asarray(1.2), jnp.zeros(H)), X0, H, *BOX)
    assert real.deterministic and not JaxSystem(NoisyCart(), X0, H, *BOX).deterministic
    checked = ja.learn(p, real, budget=20, progress=False)
    plain = ja.learn(p, real, budget=20, progress=False, solver=BiasCorrectedDDP(evaluation=SingleTrial()))
    assert len(_pi0_trials(checked)) == 1
    assert checked.trials_used == plain.trials_used and checked.cost == plain.cost
    assert [h.real_cost for h in checked.history] == [h.real_cost for h in plain.history]


@pytest.mark.parametrize("seeded", [True, False])
def test_the_check_says_noisy_on_a_noisy_system_and_learns_noise_aware(seeded):
    # a crude model: no pull, no drag, unit mass
    p = ja.ControlProblem(lambda x, u, t: x + DT * jnp.stack([x[1], u[0]]), running, terminal, X0,
                          jnp.zeros((H, 1)), *BOX)
    real = JaxSystem(NoisyCart(), X0, H, *BOX) if seeded else black_box(spread=0.6)
    res = ja.learn(p, real, budget=30, progress=False)
    pi0 = _pi0_trials(res)
    assert len(pi0) == 2 and pi0[0].cost != pi0[1].cost
    assert NoiseCheck().noisy_in(res.trials)
    evaluation, rule = NoiseCheck().resolve(res.trials, ja.learning.Improvement())
    assert isinstance(evaluation, RepeatedTrials) and isinstance(rule, PairedComparison)
    # every later policy is flown at least twice (pi_0's two flights were its first evaluation)
    groups = {}
    for t in res.trials[2:]:
        groups.setdefault((t.iteration, t.label, None if np.isnan(t.alpha) else t.alpha), []).append(t)
    assert groups and all(len(g) >= 2 for g in groups.values())
    if seeded:  # by default every flight is a fresh draw, paired by the replay, also where keys could be given
        assert len({t.key for t in res.trials}) == len(res.trials)
        # with common keys pi_0 flies on the first two, and so does every evaluation after it
        solver = BiasCorrectedDDP(evaluation=NoiseCheck(noisy=RepeatedTrials(seed=5)))
        again = ja.learn(p, real, budget=12, progress=False, solver=solver)
        common = [tuple(int(v) for v in k) for k in RepeatedTrials(seed=5).keys(type("R", (), {"system": real})())]
        assert [t.key for t in _pi0_trials(again)] == common[:2]
        assert {t.key for t in again.trials} <= set(common)
    else:
        assert all(t.key is None for t in res.trials)
    test = jax.random.split(jax.random.PRNGKey(99), 64)  # held-out draws
    seeded = JaxSystem(NoisyCart(), X0, H, *BOX)
    learned, first = held_out(res.policy, p, seeded, test), held_out(pi0[0].policy, p, seeded, test)
    assert learned.expected_cost < 0.9 * first.expected_cost


def test_the_check_reads_its_decision_from_the_two_flights():
    check = NoiseCheck(tolerance=1e-9)

    def trial(xs, cost, label="pi0", done_at=None):
        xs = np.asarray(xs, float)
        return ja.systems.Trial(index=0, iteration=0, alpha=float("nan"), cost=cost, xs=xs, us=np.zeros((2, 1)),
                                done_at=done_at, policy=None, label=label)

    base = [[0.0, 1.0], [1.0, 2.0], [2.0, 3.0]]
    assert not check.noisy_in([trial(base, 5.0), trial(base, 5.0)])
    assert not check.noisy_in([trial(base, 5.0), trial(np.asarray(base) * (1 + 1e-12), 5.0)])  # rounding
    assert check.noisy_in([trial(base, 5.0), trial(np.asarray(base) + 1e-6, 5.0)])
    assert check.noisy_in([trial(base, 5.0), trial(base, 5.0, done_at=2)])  # one ended early
    assert not check.noisy_in([trial(base, 5.0)])  # one flight: taken as deterministic
    assert not check.noisy_in([trial(base, 5.0), trial(np.asarray(base) + 1.0, 5.0, label="line_search")])
    checked, plain = SingleTrial(checked=True), SingleTrial()
    flights = [trial(base, 5.0), trial(base, 5.0), trial(base, 4.0, label="line_search")]
    assert checked.data(flights) == [flights[0], flights[2]] and plain.data(flights) == flights
    assert checked.data(flights[::2]) == flights[::2]  # no second pi_0 flight: nothing left out
    with pytest.raises(TypeError, match="NoiseCheck.noisy must be a RepeatedTrials"):
        NoiseCheck(noisy=SingleTrial())
    with pytest.raises(ValueError, match="tolerance"):
        NoiseCheck(tolerance=-1.0)


def test_the_mass_is_identified_from_noisy_flights():
    # The model has the right form and a mass 25 % low; the real cart flies in a random force. Least squares
    # over every noisy transition recovers the mass to 4 % (measured 1.164 from 16 trials, 1.171 from 32: which
    # policies fly moves it by a few thousandths).
    p = problem(mass=0.9, learnable=lambda m: m.mass)
    solver = BiasCorrectedDDP(evaluation=NoiseCheck(noisy=RepeatedTrials(identify=True)))
    res = ja.learn(p, JaxSystem(NoisyCart(), X0, H, *BOX), budget=16, progress=False, solver=solver)
    (fitted,) = [v["fitted"] for v in res.learned.values()]
    assert float(fitted) == pytest.approx(1.2, rel=0.04)
    assert NoiseCheck().noisy_in(res.trials)
    assert ja.learn(p, JaxSystem(NoisyCart(), X0, H, *BOX), budget=16, progress=False).learned == {}  # default: off
