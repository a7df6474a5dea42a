"""A third-party environment: Gymnasium's LunarLanderContinuous-v3 (Box2D) flown from a crude model.

Run from the repository root (needs ``pip install -e '.[box2d]'``)::

    python benchmarks/third_party.py             # 20 seeds x (5 runs + 2 with vector=3), timing (~9 min)
    python benchmarks/third_party.py --quick     # 2 seeds, one cost (~1 min)
    python benchmarks/third_party.py --first-seed 20 --seeds 40 --runs settle_wind_reward,pad_reward,settle
                                                 # held-out seeds 20-59 -> third_party_seeds20-59.*
    python benchmarks/third_party.py --runs settle_reward --seeds 30 --stem third_party_settle_reward_seeds0-29
    python benchmarks/third_party.py --runs settle_reward --first-seed 30 --seeds 30 \
        --stem third_party_settle_reward_seeds30-59   # calm air with the landing reward, seeds 0-59 (two halves)
    python benchmarks/third_party.py --runs pad_reward --seeds 130 --variant no_replan
                            # a solver variant (VARIANTS) -> third_party_no_replan_pad_reward_seeds0-129.*

Writes ``third_party.json`` and ``third_party.md`` to ``--out`` (default ``benchmarks/results``).

Nobody here wrote the environment: the lander is a Box2D body on two sprung
legs, with contact, a random initial push at every ``reset``, a main engine
that only fires above 50 % throttle (``action[0] > 0`` gives 50-100 % power)
and side engines that only fire above 50 % (``|action[1]| > 0.5``), with a
random dispersion of every impulse. The crude model is what a user writes in a
few lines from the Gymnasium docs and source (``jaxrl_approx.envs.Lander``): a rigid body in
the environment's observation units, thrust along the body axis, gravity, a
side thrust that also turns the body, no legs, no ground, no dead zones, no
dispersion; mass and inertia from the polygon in the source, nothing fitted.

The model's controls are ``u = (p, s)``: main-engine power ``p`` in [0, 1]
(action ``2 p - 1``, so the model is right above 50 % and wrong below it,
where the real engine is off) and side power ``s`` in [-1, 1] (action ``s``,
wrong for ``|s| < 0.5``).

Success is the environment's own criterion for a landing: the episode
terminates because the lander came to rest (``not lander.awake``, the +100
branch of ``step``) without a crash (``game_over``) or leaving the screen,
with the lander between the pad's flags. An episode that ends by ``game_over``
or ``|x| >= 1`` is a crash; at rest off the pad is ``at_rest``. The total
reward, and whether it reaches Gymnasium's "solved" threshold of 200, is
reported beside it (the reward is counted over this benchmark's horizon,
not the environment's 1000-step limit, so it is a second opinion, not the
criterion). Each of 20 seeds is one environment ``reset`` seed (terrain, initial
push, engine dispersion); every episode is one trial of ``learn`` with its
default options, budget 20, counted at the environment's own ``reset``.

Three costs, all what a user would write (track to the pad, land softly, save
fuel): ``pad`` aims at the observation's zero height (where the legs touch);
``settle`` aims 0.05 below it, so that the model (which has no ground) wants
the lander to press onto the pad, not hover over it; ``pad_reward`` is
``pad`` with a landing reward through ``learn(..., event_costs={"success":
-10})``: the real cost of every episode that ended with the environment's own
landing is lowered by 10 cost units (about half of a typical flight's cost,
15-30; the reward only reorders flights, and a landing and a hover differ by
1-2 units: rewards of 3, 10 and 100 flew the same episodes on seeds 0, 2 and
5). The model and its improvement direction do not see the reward: it
acts through which flights the loop accepts, and through ``learn``'s event
probe (``EventProbe``): before a run ends with no episode landed, one episode
flies the incumbent with the engines off from halfway between its arrival and
the horizon, the episode a landing needs (a firing engine keeps the body awake, so it never
rests). ``settle`` and ``settle_reward``
(``settle`` with the same landing reward) are also learned with ``vector=3``
(``AsyncVectorEnv``: the line search flies its three steps at once), and the
vector part times a 3-step line search on the sequential ``GymnasiumSystem``
against ``vector=3``.

``settle_wind`` and ``settle_wind_reward`` fly ``settle`` and ``settle_reward``
in the environment's own wind (:data:`WIND`, ``enable_wind=True`` at its
documented defaults), which the model does not have: a disturbance that
repeats in every episode of a seed, the setting of the thesis's time-varying
bias, and the runs where the first flight (π0) fails on some seeds because of
the model's error rather than the cost's design. ``settle_wind_events`` adds a
crash penalty of 10 to the landing reward; ``settle_wind_crash_test`` flies the
same costs with the model's own crash test (``jaxrl_approx.envs.hull_touches``,
``ControlProblem(events=...)``), so the learning loop's screen stops and charges
a model rollout where the hull would meet the pad.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import functools
import json
import os
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import gymnasium as gym  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import Stopwatch, git_commit, md_table, write_json  # noqa: E402
from _common import fmt as _f  # noqa: E402

import jaxrl_approx as ja  # noqa: E402
from jaxrl_approx import envs  # noqa: E402
from jaxrl_approx.envs import Lander, hull_touches, lander_learnable, make_lander_env  # noqa: E402
from jaxrl_approx.learning import (  # noqa: E402
    BiasCorrectedDDP,
    FirstOrderCorrection,
    Hooks,
    LearningError,
    Model,
    Replan,
    plan_in_model,
    real_cost_function,
)
from jaxrl_approx.systems import GymnasiumSystem, TrialRecorder  # noqa: E402

ENV_ID = "LunarLanderContinuous-v3"
HORIZON = 400  # 8 s at 50 steps/s; the environment's limit is 1000
BUDGET = 20

# --- the crude model and the environment: jaxrl_approx.envs --------------------------------------------------
ENV_ID, FPS = Lander.ENV_ID, Lander.FPS
MASS_KG, INERTIA_KG_M2, HOVER_POWER = Lander.MASS_KG, Lander.INERTIA_KG_M2, Lander.HOVER_POWER
LOWER, UPPER = Lander.LOWER, Lander.UPPER
lander = Lander()
to_state, to_action, make_env = Lander.to_state, Lander.to_action, make_lander_env

#: The model's event tests of a run (``ControlProblem(events=...)``; none for a run not named here).
MODEL_EVENTS = {"settle_wind_crash_test": {"crash": hull_touches}}


# --- the costs: track to the pad, land softly, save fuel -----------------------------------------------
AIMS = {"pad": 0.0, "settle": -0.05}  # target height in observation units (0: where the legs touch)
LANDING_REWARD = 10.0  # cost units off the real cost of an episode that landed (the pad_reward cost)
CRASH_PENALTY = 10.0  # cost units on the real cost of an episode that crashed (settle_wind_events only)
#: The environment's own wind option at its documented defaults (``wind_power`` 15, ``turbulence_power`` 1.5):
#: a force and a torque while no leg touches, a fixed function of the step from an offset drawn at ``reset``,
#: so the same seed blows the same way in every episode. The crude model has no wind.
WIND = {"enable_wind": True, "wind_power": 15.0, "turbulence_power": 1.5}
#: The benchmark's runs: the aim, the event terms ``learn`` adds to the real cost (``event_costs``), and the
#: keyword arguments of ``gym.make`` (``None``: the environment as registered).
RUNS = {"settle": ("settle", None, None), "pad": ("pad", None, None),
        "pad_reward": ("pad", {"success": -LANDING_REWARD}, None),
        "settle_reward": ("settle", {"success": -LANDING_REWARD}, None),
        "settle_wind": ("settle", None, WIND), "settle_wind_reward": ("settle", {"success": -LANDING_REWARD}, WIND),
        "settle_wind_events": ("settle", {"success": -LANDING_REWARD, "crash": CRASH_PENALTY}, WIND),
        "settle_wind_crash_test": ("settle", {"success": -LANDING_REWARD, "crash": CRASH_PENALTY}, WIND)}
#: Solver variants ``--variant`` flies instead of the defaults (``learn(..., solver=VARIANTS[name]())``): the
#: measurements of ``benchmarks/README.md`` ("Lander variants measured and not adopted").
VARIANTS = {"default": BiasCorrectedDDP,
            "ridge1": lambda: BiasCorrectedDDP(model=Model(first_order=FirstOrderCorrection(ridge=1.0))),
            "first_order_iterations3": lambda: BiasCorrectedDDP(
                model=Model(first_order=FirstOrderCorrection(iterations=3))),
            "replan_backoff16": lambda: BiasCorrectedDDP(hooks=Hooks(replan=Replan(backoff=16.0))),
            "no_replan": lambda: BiasCorrectedDDP(hooks=Hooks(replan=None)),
            "open_loop_replan": lambda: BiasCorrectedDDP(hooks=Hooks(replan=Replan(closed_loop=None))),
            "no_probe": lambda: BiasCorrectedDDP(hooks=Hooks(probe=None))}


@functools.lru_cache(maxsize=None)
def costs(aim: float):
    """``running(x, u, t)`` and ``terminal(x)`` aiming at height ``aim`` over the pad: the same two functions
    for every seed (jitted code is keyed by the function, so new ones would compile every kernel again)."""

    def running(x, u, t):
        track = x[0] ** 2 + (x[1] - aim) ** 2 + x[2] ** 2 + x[3] ** 2 + x[4] ** 2 + 0.1 * x[5] ** 2
        return 0.1 * (track + 0.3 * u[0] ** 2 + 0.03 * u[1] ** 2)

    def terminal(x):
        return 100 * (x[0] ** 2 + (x[1] - aim) ** 2 + x[2] ** 2 + x[3] ** 2) + 50 * x[4] ** 2 + 10 * x[5] ** 2

    return running, terminal


def lander_system(seed: int, env: dict | None = None, **kw) -> GymnasiumSystem:
    """The lander at reset seed ``seed`` for the benchmark's horizon; ``env`` goes to ``gym.make``."""
    return envs.lander_system(seed, HORIZON, env, **kw)


def problem_for(seed: int, aim: float, env: dict | None = None, events: dict | None = None) -> ja.ControlProblem:
    obs, _ = make_env(**(env or {})).reset(seed=seed)
    running, terminal = costs(aim)
    us0 = jnp.tile(jnp.array([HOVER_POWER, 0.0]), (HORIZON, 1))
    return ja.ControlProblem(lander, running, terminal, jnp.asarray(to_state(obs)), us0, jnp.asarray(LOWER),
                             jnp.asarray(UPPER), learnable=lander_learnable, events=events)


# --- one seed ----------------------------------------------------------------------------------------------
def trial_record(t, cost, event_costs=None) -> dict:
    """One trial's summary; ``cost(xs, us)`` is the real cost without event terms, ``event_costs`` those
    ``learn`` added to ``t.cost``."""
    us = np.asarray(t.us)
    end = t.done_at or HORIZON
    idle = us.copy()
    idle[end:] = 0.0  # the controls the policy would have given after the episode ended, not flown
    near = np.asarray(t.xs)[:end, 1] < 0.02  # within 0.02 (13 cm) of the legs' touchdown height
    reward = t.total_reward
    events = (event_costs or {}).get(t.event, 0.0)
    return {"index": t.index, "iteration": t.iteration, "alpha": None if np.isnan(t.alpha) else t.alpha,
            "label": t.label, "accepted": t.accepted, "cost": t.cost, "event_cost": events, "event": t.event,
            "done_at": t.done_at,
            "total_reward": reward, "solved_200": bool(reward is not None and reward >= 200),
            "success": t.event == "success", "end_state": np.asarray(t.xs)[end].round(4).tolist(),
            "steps_near_pad": int(near.sum()),
            "main_on_near_pad": int(np.sum(near & (us[:end, 0] > 0.5))),
            "side_on_near_pad": int(np.sum(near & (np.abs(us[:end, 1]) > 0.5))),
            "cost_of_unflown_controls": t.cost - events - float(cost(t.xs, idle))}


def probe_sentence(rows) -> str:
    """Where the event probe (``EventProbe``: the incumbent with its engines off after its arrival) flew, and
    where its episode landed; empty when it flew nowhere."""
    probes = {r["seed"]: t for r in rows for t in r["trials"] if t["label"] == "probe"}
    if not probes:
        return ""
    landed = [s for s, t in probes.items() if t["success"]]
    seeds = "seed" if len(probes) == 1 else "seeds"
    return (f" The event probe flew on {len(probes)} {seeds} ({', '.join(map(str, probes))}); its episode landed on "
            f"{len(landed)}" + (f" ({', '.join(map(str, landed))})." if landed else "."))


def outcome(r: dict) -> dict:
    return {k: r[k] for k in ("index", "event", "success", "done_at", "total_reward", "solved_200", "cost",
                              "event_cost", "end_state", "main_on_near_pad")}


def learn_record(seed: int, name: str, problem, result, seconds: float, vector) -> dict:
    """The record of one seed's learning run: the outcomes, every episode, the history."""
    events = RUNS[name][1]
    cost = real_cost_function(problem.running_cost, problem.terminal_cost)
    trials = [trial_record(t, cost, events) for t in result.trials]
    first = next((r["index"] + 1 for r in trials if r["success"]), None)
    best = next(t for t in result.trials if t.policy is result.policy)
    landed = [r for r in trials if r["success"]]
    for r, t in zip(trials, result.trials):  # an episode that flew exactly as an earlier one taught nothing new
        r["repeats_trial"] = next((e.index for e in result.trials[:t.index] if np.array_equal(e.xs, t.xs)), None)
    return {"seed": seed, "cost": name, "x0": np.asarray(problem.x0).round(4).tolist(),
            "vector": vector, "model_plan": {"converged": bool(result.model_solution.success),
                                             "model_cost": float(result.model_solution.cost)},
            "pi0": outcome(trials[0]), "learned": outcome(trials[best.index]), "episodes_used": result.trials_used,
            "episodes_to_first_success": first, "any_success": first is not None,
            "cheapest_landing": min(landed, key=lambda r: r["cost"])["index"] if landed else None,
            "repeated_flights": sum(r["repeats_trial"] is not None for r in trials),
            "stop_reason": result.stop_reason, "seconds": seconds, "trials": trials,
            "history": [{k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                         for k, v in h._asdict().items()} for h in result.history]}


def plan_failure(seed: int, name: str, problem, vector, error: Exception,
                 solver: BiasCorrectedDDP | None = None) -> dict:
    """The record of a seed whose model plan did not converge (``learn`` refuses it before any episode): how
    the solve of ``solver`` (default: the library's) ended, and, as a diagnosis only, what that plan and
    learning from it with the same solver do when flown."""
    solver = solver if solver is not None else BiasCorrectedDDP()
    plan = plan_in_model(problem, solver=solver.plan.solver, fallbacks=solver.plan.fallbacks)
    t0 = time.perf_counter()
    flown = ja.learn(problem, lander_system(seed, RUNS[name][2]), budget=BUDGET, progress=False,
                     solver=solver.replace(plan=dataclasses.replace(solver.plan, allow_unconverged=True)),
                     event_costs=RUNS[name][1])
    diagnosis = learn_record(seed, name, problem, flown, time.perf_counter() - t0, None)
    return {"seed": seed, "cost": name, "x0": np.asarray(problem.x0).round(4).tolist(), "vector": vector,
            "model_plan": {"converged": bool(plan.success), "error": str(error), "status": ja.ddp.RESULTS[plan.result],
                           "iterations": int(plan.iterations), "grad_norm": float(plan.grad_norm),
                           "model_cost": float(plan.cost), "max_abs_theta": float(np.abs(plan.xs[:, 4]).max()),
                           "min_y": float(np.min(plan.xs[:, 1]))},
            "pi0": None, "learned": None, "episodes_used": 0, "episodes_to_first_success": None,
            "any_success": False, "cheapest_landing": None, "repeated_flights": 0, "stop_reason": "plan_failed",
            "seconds": None, "trials": [], "history": [], "unconverged_plan_flown": diagnosis}


def run_seed(seed: int, name: str, log, vector: int | None = None, solver: BiasCorrectedDDP | None = None
             ) -> tuple[dict, object]:
    aim, events, env = RUNS[name]
    problem = problem_for(seed, AIMS[aim], env, MODEL_EVENTS.get(name))
    system = lander_system(seed, env, vector=vector)
    t0 = time.perf_counter()
    try:
        result = ja.learn(problem, system, budget=BUDGET, progress=False, event_costs=events, solver=solver)
    except LearningError as e:  # the default refuses an unconverged plan before any episode
        result = None
        row = plan_failure(seed, name, problem, vector, e, solver)
    else:
        row = learn_record(seed, name, problem, result, time.perf_counter() - t0, vector)
    finally:
        if vector:
            system.close()
    shown = row if result is not None else row["unconverged_plan_flown"]
    log(f"seed {seed:2d} {name:10s}{' vector' if vector else ''}: "
        + ("" if result is not None else "PLAN NOT CONVERGED (no episode); flown anyway: ")
        + f"pi0 {shown['pi0']['event']} ({shown['pi0']['total_reward']:.0f}) -> learned {shown['learned']['event']} "
        f"({shown['learned']['total_reward']:.0f}, trial {shown['learned']['index']}), first success at episode "
        f"{shown['episodes_to_first_success']}, {shown['episodes_used']} episodes, {shown['stop_reason']}")
    return row, result


# --- parallel trials: a 3-step line search, sequential against vector environments ------------------------
class Latency(gym.Wrapper):
    """Sleeps ``seconds`` in every step: a slower simulator or a robot's control period, which a vector
    environment overlaps (the sleep leaves the CPU free)."""

    def __init__(self, env, seconds: float):
        super().__init__(env)
        self.seconds = seconds

    def step(self, action):
        time.sleep(self.seconds)
        return self.env.step(action)


def make_slow_env(seconds: float):
    return Latency(make_env(), seconds) if seconds > 0 else make_env()


def timing_systems(seed: int, n: int, latency_s: float) -> dict:
    make = functools.partial(make_slow_env, latency_s)
    kw = dict(seed=seed, lower=LOWER, upper=UPPER)
    return {"sequential": GymnasiumSystem(make(), to_state, to_action, HORIZON, **kw),
            "SyncVectorEnv": GymnasiumSystem(make, to_state, to_action, HORIZON, vector=n, asynchronous=False, **kw),
            "AsyncVectorEnv": GymnasiumSystem(make, to_state, to_action, HORIZON, vector=n, **kw)}


def vector_timing(seed: int, policies: list, cost, repeats: int, latency_s: float, log) -> dict:
    """Wall time of flying ``policies`` (one line search) through a recorder: in turn, and ``vector=len``
    on a ``SyncVectorEnv`` and an ``AsyncVectorEnv``, each step delayed by ``latency_s``."""
    n = len(policies)
    t0 = time.perf_counter()
    systems = timing_systems(seed, n, latency_s)
    build = time.perf_counter() - t0
    times, flown = {k: [] for k in systems}, {}
    try:
        for rep in range(repeats + 1):  # the first round compiles the policies' controls and is not timed
            for name, system in systems.items():
                recorder = TrialRecorder(system, cost, n, progress=False)
                t0 = time.perf_counter()
                flown[name] = recorder.run(policies, alphas=[1.0, 0.5, 0.25][:n], label="line_search")
                if rep:
                    times[name].append(time.perf_counter() - t0)
                recorder.close()
    finally:
        for system in systems.values():
            system.close()
    ref = flown["sequential"]
    diff = max(float(np.max(np.abs(a.xs - b.xs))) for k in systems for a, b in zip(ref, flown[k]))
    same = all(a.done_at == b.done_at and a.event == b.event for k in systems for a, b in zip(ref, flown[k]))
    med = {k: float(np.median(v)) for k, v in times.items()}
    log(f"line search of {n} on seed {seed}, step latency {1e3 * latency_s:g} ms: "
        + ", ".join(f"{k} {v:.3f} s" for k, v in med.items()) + f"; max |xs diff| {diff:.1e}")
    return {"seed": seed, "trials": n, "repeats": repeats, "latency_ms": 1e3 * latency_s, "seconds": times,
            "median_s": med, "speedup": {k: med["sequential"] / v for k, v in med.items()},
            "build_s": build, "max_abs_state_diff": diff, "same_events": same,
            "episode_steps": [t.done_at or HORIZON for t in ref], "cpu_count": os.cpu_count()}


# --- tables --------------------------------------------------------------------------------------------------
def _oc(o) -> str:
    return f"{o['event'] or 'none (hovering at the horizon)'}"


def _cost(o) -> str:
    """The real cost, with the flight's cost and the event term apart when there is one."""
    e = o.get("event_cost") or 0.0
    return _f(o["cost"]) + (f" ({_f(o['cost'] - e)} {e:+g})" if e else "")


def seed_rows(rows) -> tuple[list, list]:
    header = ["seed", "π0 outcome", "π0 reward", "π0 cost", "learned outcome", "learned reward", "learned cost",
              "first success (episode)", "episodes used", "stop"]
    out = []
    for r in rows:
        if r["pi0"] is None:  # no episode: the model plan did not converge
            out.append([r["seed"], "plan not converged: no episode", "—", "—", "—", "—", "—", "—", 0, r["stop_reason"]])
            continue
        out.append([r["seed"], _oc(r["pi0"]), _f(r["pi0"]["total_reward"], "{:.0f}"), _cost(r["pi0"]),
                    _oc(r["learned"]), _f(r["learned"]["total_reward"], "{:.0f}"), _cost(r["learned"]),
                    _f(r["episodes_to_first_success"], "{}"), r["episodes_used"], r["stop_reason"]])
    return header, out


def _ok(o, key="success") -> bool:
    return o is not None and bool(o[key])


def summary(rows) -> dict:
    return {"seeds": len(rows), "pi0_success": sum(_ok(r["pi0"]) for r in rows),
            "learned_success": sum(_ok(r["learned"]) for r in rows),
            "any_success_within_budget": sum(r["any_success"] for r in rows),
            "pi0_solved_200": sum(_ok(r["pi0"], "solved_200") for r in rows),
            "learned_solved_200": sum(_ok(r["learned"], "solved_200") for r in rows),
            "repeated_flights": sum(r["repeated_flights"] for r in rows),
            "plan_not_converged": [r["seed"] for r in rows if r["pi0"] is None],
            "learned_fails_where_pi0_succeeds": [r["seed"] for r in rows if _ok(r["pi0"]) and not _ok(r["learned"])],
            "learned_succeeds_where_pi0_fails": [r["seed"] for r in rows if _ok(r["learned"]) and not _ok(r["pi0"])]}


def _run(r) -> str:
    return r["cost"] + (f", vector={r['vector']}" if r["vector"] else "")


def diagnose(r) -> str:
    """What the incumbent of a seed that did not land did, from its recorded trials."""
    if r["pi0"] is None:
        plan, flown = r["model_plan"], r["unconverged_plan_flown"]
        return (f"seed {r['seed']} ({_run(r)}): no episode: `learn` refused the model plan ({plan['status']}; "
                f"{plan['iterations']} iterations of the last fallback, gradient norm {plan['grad_norm']:.3g}; "
                f"model cost {plan['model_cost']:.4g}, the plan tilts to |theta| = {plan['max_abs_theta']:.2f} rad and "
                f"sinks to y = {plan['min_y']:.2f}, through the ground the model does not have). "
                f"Flown anyway as a diagnosis (allow_unconverged_plan=True, not the default): pi0 "
                f"{flown['pi0']['event']}, learned {flown['learned']['event']} after {flown['episodes_used']} "
                f"episodes, first landing at episode {flown['episodes_to_first_success']}")
    best = next(t for t in r["trials"] if t["index"] == r["learned"]["index"])
    events = {}
    for t in r["trials"]:
        events[str(t["event"])] = events.get(str(t["event"]), 0) + 1
    what = {None: f"never came to rest within {HORIZON} steps: {best['steps_near_pad']} steps within 0.02 of "
                  f"touchdown height, {best['main_on_near_pad']} of them with the main engine firing (p > 0.5), "
                  f"{best['side_on_near_pad']} with a side engine firing (|s| > 0.5)",
            "crash": f"crashed at step {best['done_at']}", "at_rest": "came to rest off the pad"}[best["event"]]
    improved = sum(1 for h in r["history"][1:] if h["improved"])
    landing = r["cheapest_landing"]
    ranked = ("" if landing is None else f"; the cheapest landing flown, trial {landing}, costs "
              f"{r['trials'][landing]['cost']:.4g} (of which {r['trials'][landing]['cost_of_unflown_controls']:.3g} "
              "for controls after it came to rest), more than the incumbent: the cost ranks this non-landing first")
    repeats = [(t["index"], t["repeats_trial"]) for t in r["trials"] if t["repeats_trial"] is not None]
    ranked += f"; episodes that repeated an earlier flight exactly (episode, repeated): {repeats}" if repeats else ""
    return (f"seed {r['seed']} ({_run(r)}): incumbent trial {best['index']} {what}; end state "
            f"{best['end_state']}; events over {r['episodes_used']} episodes {events}; {improved} of "
            f"{len(r['history']) - 1} iterations improved the real cost ({r['pi0']['cost']:.4g} -> "
            f"{r['learned']['cost']:.4g}); stop: {r['stop_reason']}{ranked}")


def markdown(result: dict) -> str:
    s = result["settings"]
    lines = [f"# Third-party environment: {ENV_ID}" + (" (quick smoke run)" if s["quick"] else ""), "",
             f"Generated by `benchmarks/third_party.py` on {result['date']} "
             f"(commit `{(result['commit'] or '?')[:10]}`, "
             f"gymnasium {result['gymnasium']}, jax {result['jax']}, {result['cpu_count']} cores, float64); runtime "
             f"{result['seconds']:.0f} s. `learn` with "
             + ("the library's default options" if result.get("variant", "default") == "default"
                else f"the solver variant `{result['variant']}`")
             + f" (`{' '.join(result['solver'].split())}`), budget "
             f"{s['budget']} episodes per seed, horizon {s['horizon']} steps ({s['horizon'] / FPS:.0f} s); one "
             "episode = one trial, counted at the environment's own `reset(seed=seed)`, reset seeds "
             f"{s['seeds'][0]}-{s['seeds'][-1]}.", "",
             "Success: the episode terminates because the lander is at rest (`not lander.awake`) between the "
             "flags, without `game_over`; *reward* is the episode's total over the horizon (Gymnasium's 'solved' is "
             "200); *cost* is the real cost J of the recorded flight under the benchmark's cost, with the event term "
             "`learn` added (shown apart in brackets: flight, event).", ""]
    for name, block in result["runs"].items():
        sm = block["summary"]
        lines += [f"## Cost `{name}`" + (" (vector=3, parallel line search)" if block["vector"] else ""), "",
                  f"Aim {block['aim']:+g} in observation height"
                  + (f", event costs {block['event_costs']} (`learn(..., event_costs=...)`)"
                     if block.get("event_costs") else ", no event costs")
                  + (f", the environment made with {block['env']} (wind the model does not have)"
                     if block.get("env") else "")
                  + (", the model's crash test `hull_touches` (`ControlProblem(events=...)`: the screened model "
                     "rollouts stop and are charged where the hull meets the pad's height)"
                     if name.removesuffix("_vector3") in MODEL_EVENTS else "")
                  + f". π0 succeeds on {sm['pi0_success']} of {sm['seeds']} "
                  f"seeds, the learned policy on {sm['learned_success']}; some episode succeeds within the budget on "
                  f"{sm['any_success_within_budget']}. Reward ≥ 200: π0 {sm['pi0_solved_200']}, learned "
                  f"{sm['learned_solved_200']}. Episodes that flew exactly as an earlier one of the same seed: "
                  f"{sm['repeated_flights']}." + probe_sentence(block["rows"]), "", md_table(*seed_rows(block["rows"])),
                  ""]
    if result["vector_timing"]:
        v0 = result["vector_timing"][0]
        lines += ["## Parallel trials: a 3-step line search", "",
                  f"The first three line-search policies of seed {v0['seed']} (cost `settle`; episodes of "
                  f"{v0['episode_steps']} steps) flown through a `TrialRecorder`: in turn, and with "
                  f"`GymnasiumSystem(make_env, ..., vector={v0['trials']})` on a `SyncVectorEnv` "
                  "(`asynchronous=False`) and an `AsyncVectorEnv` (default), median wall time of "
                  f"{v0['repeats']} rounds after an untimed one, on {v0['cpu_count']} shared cores. The second "
                  "row delays every step by a sleep (a slower simulator, or a robot's control period).", "",
                  md_table(["step latency", *[f"{k} (s)" for k in v0["median_s"]], "speed-up Sync / Async"],
                           [[f"{v['latency_ms']:g} ms", *[f"{x:.3f}" for x in v["median_s"].values()],
                             f"×{v['speedup']['SyncVectorEnv']:.2f} / ×{v['speedup']['AsyncVectorEnv']:.2f}"]
                            for v in result["vector_timing"]]), "",
                  "Every vector trial equals the sequential one (max |Δx| "
                  f"{max(v['max_abs_state_diff'] for v in result['vector_timing']):.1e}, same ends and events: "
                  f"{all(v['same_events'] for v in result['vector_timing'])}).", ""]
    lines += ["## Diagnosis of the seeds that did not land", ""]
    failed = [r for block in result["runs"].values() for r in block["rows"] if not _ok(r["learned"])]
    lines += diagnosis_summary(failed, result["runs"]) + [f"- {diagnose(r)}" for r in failed] or ["Every seed landed."]
    return "\n".join(lines) + "\n"


def diagnosis_summary(failed: list, runs: dict) -> list[str]:
    """What the failures have in common, counted from the records (the mechanisms are the environment's)."""
    refused = [r for r in failed if r["pi0"] is None]
    failed = [r for r in failed if r["pi0"] is not None]
    head = ([f"{len(refused)} runs spent no episode: the model plan did not converge, even after the default "
             "fallbacks (continued, then solved again from the initial controls), and `learn` refuses to fly it "
             "(the seeds and what the plan does when flown anyway are listed below)."] if refused else [])
    if not failed:
        return head + [""] if head else []
    inc = [next(t for t in r["trials"] if t["index"] == r["learned"]["index"]) for r in failed]
    half = [max(t["main_on_near_pad"], t["side_on_near_pad"]) > t["steps_near_pad"] / 2 for t in inc]
    hover = sum(t["event"] is None and h for t, h in zip(inc, half))
    main = sum(t["event"] is None and t["main_on_near_pad"] > t["steps_near_pad"] / 2 for t in inc)
    ranked = sum(r["cheapest_landing"] is not None for r in failed)
    flipped = sum(r["cheapest_landing"] is not None and (lambda t, b: t["cost"] - t["cost_of_unflown_controls"] <
                  b["cost"] - b["cost_of_unflown_controls"])(r["trials"][r["cheapest_landing"]], b) for r, b in
                  zip(failed, inc))
    landings = [t for block in runs.values() for r in block["rows"] for t in r["trials"] if t["success"]]
    charged = np.median([t["cost_of_unflown_controls"] for t in landings]) if landings else float("nan")
    gave_up = sum(r["stop_reason"] == "line_search_failed" for r in failed)
    never = sum(r["cheapest_landing"] is None for r in failed)
    never_rewarded = sum(r["cheapest_landing"] is None and bool(RUNS[r["cost"]][1]) for r in failed)
    crashed = sum(t["event"] == "crash" for t in inc)
    return head + [
            f"{len(failed)} learned policies did not land ({crashed} of them crashed). {hover} of them end on (or "
            "just over) the legs with an "
            f"engine firing in most of their steps near the pad ({main} the main engine, the rest a side engine): "
            "an engine impulse wakes the Box2D body, so the "
            "episode cannot terminate at rest while an engine fires. The crude model has no ground, so cutting "
            "the engine there drops the model lander below its aim, and the corrected model keeps the crude "
            "model's derivatives: the improvement direction keeps the engines on. Without event terms the real "
            "cost does not see the rest either: a trial that ended is held in its last state while its cost "
            f"still counts the controls the policy would have given (median {charged:.3g} cost units per "
            "landing, `cost_of_unflown_controls`). In "
            f"{ranked} of the {len(failed)} runs a landing was flown and costs more than the non-landing kept; "
            f"without the charge for unflown controls it would rank first in {flipped} of them. In {never} of "
            f"the {len(failed)} runs no episode landed at all ({never_rewarded} of them with a landing reward, "
            "which changes only which flown episodes are kept, so it acts only after a first landing). "
            f"{gave_up} stopped on `line_search_failed` before the budget.", ""]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="2 seeds, the settle cost only, fewer timing rounds")
    parser.add_argument("--seeds", type=int, default=20, help="how many reset seeds (default 20)")
    parser.add_argument("--first-seed", type=int, default=0,
                        help="the first reset seed (default 0); other than 0 (held-out seeds) or with --runs, "
                        "the results go to third_party_seeds<first>-<last>.*")
    parser.add_argument("--runs", type=lambda v: v.split(","), default=None, metavar="NAME,...",
                        help=f"only these runs, without vector=3 and timing (of {', '.join(RUNS)})")
    parser.add_argument("--no-vector-learn", action="store_true", help="skip learn on vector=3 (parallel search)")
    parser.add_argument("--variant", default="default", choices=sorted(VARIANTS),
                        help="fly this solver variant instead of the defaults (with --runs; results go to "
                        "third_party_<variant>_<run>+..._seeds<first>-<last>.* unless --stem is given)")
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"))
    parser.add_argument("--stem", default=None,
                        help="the results' file name without .json/.md (default: third_party, or "
                        "third_party_seeds<first>-<last> for held-out seeds or --runs)")
    parser.add_argument("--markdown-only", action="store_true", help="rewrite the .md from the .json in --out")
    args = parser.parse_args(argv)
    unknown = sorted(set(args.runs or ()) - set(RUNS))
    if unknown:
        parser.error(f"unknown run(s) {', '.join(unknown)}; the runs are {', '.join(RUNS)}")
    if args.variant != "default" and args.runs is None:
        parser.error("--variant needs --runs (a variant is measured on chosen runs, without the timing part)")
    if args.seeds < 1 or args.first_seed < 0:
        parser.error("--seeds must be at least 1 and --first-seed at least 0")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = range(args.first_seed, args.first_seed + (2 if args.quick else args.seeds))
    stem = args.stem or ("third_party" if args.first_seed == 0 and args.runs is None
                         else f"third_party_seeds{seeds[0]}-{seeds[-1]}" if args.variant == "default"
                         else f"third_party_{args.variant}_{'+'.join(args.runs)}_seeds{seeds[0]}-{seeds[-1]}")
    solver = VARIANTS[args.variant]()
    if args.markdown_only:
        (out / f"{stem}.md").write_text(markdown(json.loads((out / f"{stem}.json").read_text())))
        return 0
    log = lambda msg: print(msg, flush=True)  # noqa: E731
    plan = [("settle", None)] if args.quick else [("settle", None), ("pad", None), ("pad_reward", None),
                                                  ("settle_wind", None), ("settle_wind_reward", None)]
    if args.runs is not None:
        plan = [(name, None) for name in args.runs]
    plan += [] if args.no_vector_learn or args.quick or args.runs is not None else [("settle", 3), ("settle_reward", 3)]
    clock = Stopwatch()
    commit = git_commit()  # at start-up: the checkout may move on while the benchmark runs
    runs, results = {}, {}
    for name, vector in plan:
        key = name + ("_vector3" if vector else "")
        pairs = []
        for seed in seeds:
            pairs.append(run_seed(seed, name, log, vector, solver))
            # when each seed made its own cost functions, and so compiled its own kernels, a run that kept
            # them all died after 88 seed runs ("LLVM compilation error: Cannot allocate memory", then a
            # segfault), as when the process's memory maps (vm.max_map_count 65530) run out; the costs are
            # now the same functions for every seed (costs is cached), so the kernels are compiled once
            if os.environ.get("THIRD_PARTY_MAPS"):
                log(f"memory maps: {len(Path('/proc/self/maps').read_text().splitlines())}")
        rows = [p[0] for p in pairs]
        results[key] = [p[1] for p in pairs]
        runs[key] = {"aim": AIMS[RUNS[name][0]], "event_costs": RUNS[name][1], "env": RUNS[name][2],
                     "vector": vector,
                     "summary": summary(rows), "rows": rows}
    timing = []
    k = next((i for i, r in enumerate(results.get("settle", ())) if r is not None), None)  # its plan converged
    if args.runs is None and k is not None:
        first, seed0 = results["settle"][k], runs["settle"]["rows"][k]["seed"]
        cost = real_cost_function(*costs(AIMS["settle"]))
        # three policies after pi_0 that a vector environment flies (a re-plan flown closed loop is a controller)
        flyable = [t.policy for t in first.trials[1:] if isinstance(t.policy, ja.Policy)][:3]
        timing = [vector_timing(seed0, flyable, cost, 3 if args.quick else 10, lat, log)
                  for lat in (0.0, 0.002)] if len(flyable) == 3 else []
    result = {"benchmark": "third_party", "env": ENV_ID, "date": datetime.date.today().isoformat(),
              "commit": commit, "jax": jax.__version__, "gymnasium": gym.__version__,
              "python": platform.python_version(), "cpu_count": os.cpu_count(),
              "solver": repr(solver), "variant": args.variant, "seconds": clock(),
              "settings": {"quick": args.quick, "budget": BUDGET, "horizon": HORIZON, "seeds": list(seeds),
                           "aims": AIMS,
                           "runs": {k: {"aim": a, "event_costs": e, "env": w} for k, (a, e, w) in RUNS.items()},
                           "model": {"mass_kg": MASS_KG, "inertia_kg_m2": INERTIA_KG_M2,
                                                   "hover_power": HOVER_POWER}},
              "runs": runs, "vector_timing": timing}
    write_json(out / f"{stem}.json", result, compact=True)  # ~1200 episodes
    (out / f"{stem}.md").write_text(markdown(result))
    for block in runs.values():
        log(json.dumps(block["summary"]))
    print(f"wrote {out / f'{stem}.json'} and .md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
