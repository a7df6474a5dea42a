"""Swing-ups on MuJoCo through dm_control, learned from a crude textbook model.

Run from the repository root (needs ``dm_control``; headless: ``MUJOCO_GL=disable`` is set here)::

    python benchmarks/mujoco.py                      # cartpole/swingup, seeds 0-9, every variant
    python benchmarks/mujoco.py --quick              # seeds 0-1, the default variant only (a smoke run)
    python benchmarks/mujoco.py --variants default multistart --seeds 0 1 2 3 4

Writes ``mujoco.json`` and ``mujoco.md`` to ``--out`` (default ``benchmarks/results``).

The real system is dm_control's ``cartpole``/``swingup`` (MuJoCo, RK4 at 0.01 s, one physics step per
control step, force ``10 u`` with ``|u| <= 1``, the pole a capsule of 0.1 kg and length 1 on a 1 kg cart,
angle 0 upright; the start is the pole hanging, angle pi plus 0.01 rad noise). Each trial re-seeds the task's
``RandomState`` (``env.task.random``) before ``reset``, so every trial of a seed starts from the same state;
the state is ``(qpos, qvel) = (x, theta, x_dot, theta_dot)``. Only the first ``HORIZON`` control steps of
dm_control's 1000 are flown. dm_control's own reward (in [0, 1] per step) is recorded and reported as its
mean over the flown steps; the learning loop minimises the cost below.

The crude model is the textbook cart-pole (Barto, Sutton & Anderson 1983; the form of Florian 2007 with
frictionless cart and pole): a uniform rod of half-length ``l`` on a cart, explicit Euler at the control step,
no damping, with the cart mass, the pole mass and the half-length 20-30 % off and the force gain as given,
all four ``learnable``.

Success (stated here, measured on every flight): the pole upright (cos theta > 0.95) and the cart centred
(|x| < 0.25 m) at every step of the last second (100 steps) of the flight.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "disable")
# run as a script, this file's folder is first on the path and its name would shadow the mujoco package
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxrl_approx as ja  # noqa: E402
from jaxrl_approx.learning import BiasCorrectedDDP, ParameterFit, plan_in_model  # noqa: E402

DT = 0.01
HORIZON = 400
BUDGET = 20
LAST = 100  # steps of the last second
G = 9.81
LOWER, UPPER = np.array([-1.0]), np.array([1.0])
#: The crude textbook models: (cart mass, pole mass, pole half-length, force per unit control); the truth is
#: about (1.0, 0.1, 0.5, 10.0) (the capsule's centre of mass at 0.5 m, its length 1.09 m with the caps).
MODELS = {"textbook_off": (1.25, 0.07, 0.6, 10.0)}


class CartPole(eqx.Module):
    """The textbook cart-pole, state ``(x, theta, x_dot, theta_dot)`` (theta 0 upright, positive towards +x),
    control ``u`` (force ``gain * u``), explicit Euler at ``DT``; the four parameters are leaves."""

    mc: jax.Array = eqx.field(converter=jnp.asarray)
    mp: jax.Array = eqx.field(converter=jnp.asarray)
    l: jax.Array = eqx.field(converter=jnp.asarray)  # noqa: E741 - the textbook's half-length
    gain: jax.Array = eqx.field(converter=jnp.asarray)

    def __call__(self, x, u, t):
        _, th, xd, thd = x
        total = self.mc + self.mp
        s, c = jnp.sin(th), jnp.cos(th)
        f = self.gain * u[0]
        tmp = (f + self.mp * self.l * thd ** 2 * s) / total
        thdd = (G * s - c * tmp) / (self.l * (4.0 / 3.0 - self.mp * c ** 2 / total))
        xdd = tmp - self.mp * self.l * thdd * c / total
        return x + DT * jnp.stack([xd, thd, xdd, thdd])


def running(x, u, t):
    return (1.0 - jnp.cos(x[1])) + 0.1 * x[0] ** 2 + 1e-3 * (x[2] ** 2 + x[3] ** 2) + 1e-2 * u[0] ** 2


def terminal(x):
    return 100.0 * ((1.0 - jnp.cos(x[1])) + 0.1 * x[0] ** 2 + 0.01 * (x[2] ** 2 + x[3] ** 2))


def dm_control_system(seed: int, horizon: int = HORIZON) -> ja.BlackBoxSystem:
    """The thin glue (to be replaced by the library's dm_control adapter): dm_control's cartpole/swingup as a
    :class:`~jaxrl_approx.BlackBoxSystem`, every trial started from reset seed ``seed``."""
    step, reset = _dm_control_glue(seed)
    return ja.BlackBoxSystem(reset, step, horizon, lower=LOWER, upper=UPPER)


def _dm_control_glue(seed: int):
    """``(step, reset)`` of dm_control's cartpole/swingup: ``reset`` re-seeds the task's random state and
    returns ``(qpos, qvel)``; ``step(u)`` returns ``(x_next, done, {"reward": r})``."""
    from dm_control import suite

    env = suite.load("cartpole", "swingup", task_kwargs={"random": seed})
    physics = env.physics

    def state():
        return np.concatenate([physics.data.qpos, physics.data.qvel]).astype(float)

    def reset():
        env.task.random.seed(seed)  # dm_control draws a new start at every reset otherwise
        env.reset()
        return state()

    def step(u):
        ts = env.step(np.asarray(u, float))
        return state(), bool(ts.last()), {"reward": float(ts.reward)}

    return step, reset


def start_state(seed: int) -> np.ndarray:
    return _dm_control_glue(seed)[1]()


def problem(seed: int, params, us0=None) -> ja.ControlProblem:
    us0 = jnp.zeros((HORIZON, 1)) if us0 is None else us0
    return ja.ControlProblem(CartPole(*params), running, terminal, jnp.asarray(start_state(seed)), us0,
                             jnp.asarray(LOWER), jnp.asarray(UPPER),
                             learnable=lambda m: (m.mc, m.mp, m.l, m.gain))


def success(trial) -> bool:
    """Upright (cos theta > 0.95) and centred (|x| < 0.25) at every step of the last second."""
    xs = np.asarray(trial.xs)
    if trial.done_at is not None and trial.done_at < HORIZON:
        return False
    last = xs[-LAST:]
    return bool(np.all(np.cos(last[:, 1]) > 0.95) and np.all(np.abs(last[:, 0]) < 0.25))


def mean_reward(trial) -> float:
    r = getattr(trial, "rewards", None)
    return float(np.mean(r)) if r is not None and len(r) else float("nan")


def _solver(variant: str) -> BiasCorrectedDDP:
    return BiasCorrectedDDP()


def run_case(seed: int, model: str, variant: str) -> dict:
    t0 = time.perf_counter()
    res = ja.learn(problem(seed, MODELS[model]), dm_control_system(seed), budget=BUDGET, progress=False,
                   solver=_solver(variant))
    seconds = time.perf_counter() - t0
    best = next(t for t in res.trials if t.policy is res.policy)
    wins = [t.index for t in res.trials if success(t)]
    return {"seed": seed, "model": model, "variant": variant, "pi0_success": success(res.trials[0]),
            "success": success(best), "first_success_episode": (wins[0] + 1) if wins else None,
            "pi0_cost": res.pi0_cost, "cost": res.cost, "pi0_reward": mean_reward(res.trials[0]),
            "reward": mean_reward(best), "episodes": res.trials_used, "stop": res.stop_reason,
            "plan_cost": float(res.model_solution.cost), "seconds": seconds,
            "seconds_per_episode": seconds / res.trials_used,
            "costs": [round(float(t.cost), 3) for t in res.trials], "labels": [t.label for t in res.trials]}


#: The receding-horizon pilot: a window of WINDOW steps re-planned every EVERY steps from the measured state
#: with MPC_ITERS iLQR iterations warm-started from the last window's shifted plan, its TV-LQR gains in between.
WINDOW, EVERY, MPC_ITERS = 150, 5, 10


def _window_solve(model, x, start):
    return ja.ddp.solve(model, running, terminal, jnp.asarray(x), start, ja.ddp.ILQR(max_iter=MPC_ITERS),
                        lower=jnp.asarray(LOWER), upper=jnp.asarray(UPPER), throw=False)


def mpc_episode(seed: int, model, warm_us) -> dict:
    """One real episode flown by receding-horizon re-planning in ``model`` (``warm_us``: the first window's
    initial controls); the states, controls and dm_control rewards."""
    env_step, reset = _dm_control_glue(seed)
    x = reset()
    xs, us, rewards, sol = [x], [], [], None
    for t in range(HORIZON):
        if t % EVERY == 0:
            start = (jnp.asarray(warm_us[:WINDOW]) if sol is None
                     else jnp.concatenate([sol.us[EVERY:], jnp.repeat(sol.us[-1:], EVERY, 0)]))
            sol, k0 = _window_solve(model, x, start), t
        i = t - k0
        u = np.clip(np.asarray(sol.us[i] + sol.K[i] @ (jnp.asarray(x) - sol.xs[i])), LOWER, UPPER)
        x, _, info = env_step(u)
        xs.append(x), us.append(u), rewards.append(info["reward"])
    return {"xs": np.array(xs), "us": np.array(us), "rewards": np.array(rewards), "done_at": None}


class _Flight:
    def __init__(self, xs, us, rewards, done_at=None):
        self.xs, self.us, self.rewards, self.done_at = xs, us, rewards, done_at


def _fit(model, flights):
    x = np.concatenate([f.xs[:-1] for f in flights])
    u = np.concatenate([f.us for f in flights])
    x_next = np.concatenate([f.xs[1:] for f in flights])
    t = np.concatenate([np.arange(len(f.us)) for f in flights])
    return ParameterFit().fit_transitions(model, jnp.asarray(x), jnp.asarray(u), jnp.asarray(t),
                                          jnp.asarray(x_next), jnp.ones(len(t), bool),
                                          learnable=lambda m: (m.mc, m.mp, m.l, m.gain))


def run_mpc_case(seed: int, model: str, variant: str) -> dict:
    """pi_0 (the model plan with its gains, as ``learn`` flies it), then receding-horizon episodes in the model
    fitted to every flight so far (``mpc_fitted``) or in the crude model (``mpc_crude``), until a success or the
    budget."""
    t0 = time.perf_counter()
    p = problem(seed, MODELS[model])
    plan = plan_in_model(p, solver=ja.ddp.DDP(max_iter=200))
    (pi0,) = dm_control_system(seed).run([plan.policy])
    flights = [_Flight(np.asarray(pi0.xs), np.asarray(pi0.us), np.asarray(pi0.rewards), pi0.done_at)]
    fitted = p.dynamics
    # in the crude model every pilot episode of a seed is the same flight (deterministic physics): fly it once
    limit = BUDGET if variant == "mpc_fitted" else 2
    while len(flights) < limit and not success(flights[-1]):
        fitted = _fit(p.dynamics, flights) if variant == "mpc_fitted" else p.dynamics
        f = mpc_episode(seed, fitted, plan.us)
        flights.append(_Flight(f["xs"], f["us"], f["rewards"]))
    seconds = time.perf_counter() - t0
    costs = [float(p.cost(jnp.asarray(f.xs), jnp.asarray(f.us))) for f in flights]
    wins = [i for i, f in enumerate(flights) if success(f)]
    best = wins[0] if wins else len(flights) - 1
    return {"seed": seed, "model": model, "variant": variant, "pi0_success": success(flights[0]),
            "success": bool(wins), "first_success_episode": (wins[0] + 1) if wins else None,
            "pi0_cost": costs[0], "cost": costs[best], "pi0_reward": mean_reward(flights[0]),
            "reward": mean_reward(flights[best]), "episodes": len(flights), "stop": "success" if wins else "budget",
            "plan_cost": float(plan.cost), "seconds": seconds, "seconds_per_episode": seconds / len(flights),
            "fitted": [float(v) for v in ParameterFit().values(fitted, learnable=lambda m: (m.mc, m.mp, m.l, m.gain))],
            "costs": [round(c, 3) for c in costs], "labels": ["pi0"] + ["mpc"] * (len(flights) - 1)}


VARIANTS = {"default": "learn with its defaults",
            "mpc_fitted": f"pi_0, then receding-horizon iLQR ({WINDOW}-step window, re-planned every {EVERY} steps, "
                          f"{MPC_ITERS} iterations) in the model fitted to every flight so far (ParameterFit)",
            "mpc_crude": "the same receding-horizon pilot in the crude model (no fit)"}


def summary(rows) -> list[dict]:
    out = []
    for (model, variant) in dict.fromkeys((r["model"], r["variant"]) for r in rows):
        rs = [r for r in rows if r["model"] == model and r["variant"] == variant]
        firsts = [r["first_success_episode"] for r in rs if r["first_success_episode"] is not None]
        out.append({"model": model, "variant": variant, "seeds": [r["seed"] for r in rs],
                    "pi0_success": sum(r["pi0_success"] for r in rs), "success": sum(r["success"] for r in rs),
                    "median_first_success": float(np.median(firsts)) if firsts else None,
                    "pi0_reward": float(np.mean([r["pi0_reward"] for r in rs])),
                    "reward": float(np.mean([r["reward"] for r in rs])),
                    "seconds_per_episode": float(sum(r["seconds"] for r in rs) / sum(r["episodes"] for r in rs))})
    return out


def markdown(out: dict) -> str:
    lines = ["# Swing-ups on MuJoCo (dm_control) from a crude textbook model", "",
             f"Generated by `benchmarks/mujoco.py` on {out['date']} (commit `{out['commit']}`, jax {out['jax']}, "
             f"float64, 2 shared CPU cores under load); runtime {out['seconds']:.0f} s. cartpole/swingup, "
             f"horizon {HORIZON} steps (4 s), budget {BUDGET} episodes. Success: cos theta > 0.95 and |x| < 0.25 m "
             f"at every step of the last {LAST} steps. Reward: dm_control's mean per-step reward (in [0, 1]) over "
             "the flown steps. Seconds per episode: wall time of `learn` (model solves and trials, compile "
             "included) over the episodes flown.", "",
             "| model | variant | seeds | π0 success | learned success | median first success | π0 reward | "
             "learned reward | s/episode |", "|---|---|---|---|---|---|---|---|---|"]
    for s in out["summary"]:
        seeds = f"{min(s['seeds'])}-{max(s['seeds'])}"
        first = "-" if s["median_first_success"] is None else f"{s['median_first_success']:g}"
        lines.append(f"| {s['model']} | `{s['variant']}` | {seeds} | {s['pi0_success']}/{len(s['seeds'])} | "
                     f"{s['success']}/{len(s['seeds'])} | {first} | {s['pi0_reward']:.3f} | {s['reward']:.3f} | "
                     f"{s['seconds_per_episode']:.2f} |")
    lines += ["", "| variant | seed | π0 ok | learned ok | first success | π0 cost | cost | π0 reward | reward | "
              "episodes | stop |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in out["rows"]:
        lines.append(f"| `{r['variant']}` | {r['seed']} | {'yes' if r['pi0_success'] else 'no'} | "
                     f"{'yes' if r['success'] else 'no'} | {r['first_success_episode'] or '-'} | "
                     f"{r['pi0_cost']:.1f} | {r['cost']:.1f} | {r['pi0_reward']:.3f} | {r['reward']:.3f} | "
                     f"{r['episodes']} | {r['stop']} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(10)), help="reset seeds (default 0-9)")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--quick", action="store_true", help="seeds 0-1, the default variant")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    parser.add_argument("--name", default="mujoco", help="file stem of the results (default mujoco)")
    args = parser.parse_args(argv)
    seeds, variants = ([0, 1], ["default"]) if args.quick else (args.seeds, args.variants)
    t0 = time.perf_counter()
    rows = []
    for variant in variants:
        for seed in seeds:
            for model in MODELS:
                row = (run_mpc_case if variant.startswith("mpc") else run_case)(seed, model, variant)
                print(f"{variant:12s} seed {seed} {model}: pi0 {row['pi0_success']} learned {row['success']} "
                      f"first {row['first_success_episode']} cost {row['pi0_cost']:.1f} -> {row['cost']:.1f} "
                      f"reward {row['pi0_reward']:.3f} -> {row['reward']:.3f} in {row['episodes']} "
                      f"({row['seconds']:.0f} s) {row['labels']} {row['costs']}", flush=True)
                rows.append(row)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    out = {"benchmark": "mujoco", "date": datetime.date.today().isoformat(), "commit": commit,
           "jax": jax.__version__, "python": platform.python_version(), "budget": BUDGET, "horizon": HORIZON,
           "models": MODELS, "variants": {v: VARIANTS[v] for v in variants}, "seconds": time.perf_counter() - t0,
           "summary": summary(rows), "rows": rows}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.name}.json").write_text(json.dumps(out, indent=2) + "\n")
    (args.out / f"{args.name}.md").write_text(markdown(out))
    print(markdown(out))


if __name__ == "__main__":
    main()
