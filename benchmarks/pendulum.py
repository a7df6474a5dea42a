"""A second third-party environment: Gymnasium's Pendulum-v1 swung up from a crude model.

Run from the repository root (needs Gymnasium, in ``pip install -e '.[test]'``)::

    python benchmarks/pendulum.py            # 10 seeds x 3 model errors x 2 re-plan rules (~30 s on 2 cores)
    python benchmarks/pendulum.py --seeds 2  # a smoke run

Writes ``pendulum.json`` and ``pendulum.md`` to ``--out`` (default ``benchmarks/results``).

The environment (not written here) is the classic torque-limited pendulum:
``theta = 0`` upright, ``|torque| <= 2``, the speed clipped at 8 rad/s, a
random start at every ``reset(seed=seed)``, 100 steps (5 s) of its 200. The
crude model is what a user writes from its documentation, in the
observation ``(cos, sin, omega)``: the same equation of motion with a guessed
gravity and mass (the two marked ``learnable``), and no speed clip
(``jaxrl_approx.envs.Pendulum``). The cost
asks for the pendulum upright and still, with a little torque. A swing-up has
several local optima (swing one way or the other, once or twice), so the plan
found depends on where a solve starts: this is the case for the re-plan's
``restart`` (:class:`jaxrl_approx.learning.Replan`), measured here on and off.

The reference is the plan of the environment's own equations (gravity 10,
mass 1, the speed clip), planned by ``learn`` (budget one episode: its pi0) from the same initial
controls (zeros) and flown once. It is a local optimum too, so a learned
policy can end below it (ratio < 1).
"""

from __future__ import annotations

import argparse
import datetime
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import gymnasium as gym  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import Stopwatch, git_commit, write_json  # noqa: E402

import jaxrl_approx as ja  # noqa: E402
from jaxrl_approx.envs import Pendulum, pendulum_system  # noqa: E402
from jaxrl_approx.learning import BiasCorrectedDDP, Hooks, Replan  # noqa: E402
from jaxrl_approx.systems import GymnasiumSystem  # noqa: E402

ENV_ID = Pendulum.ENV_ID
HORIZON = 100
BUDGET = 15
#: The crude models: (gravity, mass) a user guessed; the environment has (10, 1).
MODELS = {"heavy": (9.81, 1.3), "light": (9.0, 0.8), "heavy_strong_gravity": (10.5, 1.15)}
RULES = {"restart": Replan(), "warm_start_only": Replan(restart=False)}


def running(x, u, t):
    return (1 - x[0]) ** 2 + x[1] ** 2 + 0.1 * x[2] ** 2 + 1e-3 * u[0] ** 2


def terminal(x):
    return 10.0 * ((1 - x[0]) ** 2 + x[1] ** 2 + 0.1 * x[2] ** 2)


LOWER, UPPER = Pendulum.LOWER, Pendulum.UPPER


def system(seed: int) -> GymnasiumSystem:
    return pendulum_system(seed, HORIZON)


def problem(seed: int, g: float, m: float) -> ja.ControlProblem:
    obs, _ = gym.make(ENV_ID).reset(seed=seed)
    return ja.ControlProblem(Pendulum(g=g, m=m), running, terminal, jnp.asarray(obs, float),
                             jnp.zeros((HORIZON, 1)), jnp.asarray(LOWER), jnp.asarray(UPPER),
                             learnable=lambda p: (p.g, p.m))


def upright(trial) -> bool:
    """Upright at the end: cos theta above 0.95 over the last 20 steps."""
    return bool(np.min(np.asarray(trial.xs)[-20:, 0]) > 0.95)


def run(seeds: int, log) -> list[dict]:
    for replan in RULES.values():  # compile every kernel once, so that the times below are of the work alone
        ja.learn(problem(0, *MODELS["heavy"]), system(0), budget=BUDGET, progress=False,
                 solver=BiasCorrectedDDP(hooks=Hooks(replan=replan)))
    rows = []
    for seed in range(seeds):
        true = ja.learn(problem(seed, 10.0, 1.0).with_dynamics(Pendulum(max_speed=8.0)), system(seed), budget=1,
                        progress=False)  # its pi_0 is the reference: the plan of the environment's own equations
        (reference,), plan = true.trials, true.model_solution
        for name, (g, m) in MODELS.items():
            p = problem(seed, g, m)
            row = {"seed": seed, "model": name, "g": g, "m": m, "reference_cost": reference.cost,
                   "reference_plan_converged": bool(plan.success), "reference_upright": upright(reference)}
            for rule, replan in RULES.items():
                t0 = time.perf_counter()
                res = ja.learn(p, system(seed), budget=BUDGET, progress=False,
                               solver=BiasCorrectedDDP(hooks=Hooks(replan=replan)))
                best = next(t for t in res.trials if t.policy is res.policy)
                row[rule] = {"pi0_cost": res.pi0_cost, "cost": res.cost, "ratio": res.cost / reference.cost,
                             "pi0_ratio": res.pi0_cost / reference.cost, "trials": res.trials_used,
                             "kept_trial": best.index, "stop": res.stop_reason, "upright": upright(best),
                             "pi0_upright": upright(res.trials[0]),
                             "replans": [round(t.cost, 4) for t in res.trials if t.label == "replan"],
                             "seconds": time.perf_counter() - t0}
            log(f"seed {seed} {name:21s} reference {reference.cost:8.2f} | pi0 {row['restart']['pi0_ratio']:.3f}x"
                + "".join(f" | {k} {row[k]['ratio']:.3f}x in {row[k]['trials']}" for k in RULES))
            rows.append(row)
    return rows


def summary(rows) -> dict:
    out = {}
    for rule in RULES:
        r = np.array([row[rule]["ratio"] for row in rows])
        out[rule] = {"cases": len(rows), "median_ratio": float(np.median(r)), "worst_ratio": float(r.max()),
                     "within_1.02": int(np.sum(r <= 1.02)), "upright": int(sum(row[rule]["upright"] for row in rows)),
                     "pi0_upright": int(sum(row[rule]["pi0_upright"] for row in rows)),
                     "median_trials": float(np.median([row[rule]["trials"] for row in rows])),
                     # wall time of learn (model-side solves and episodes; compiled before the first case);
                     # per episode too, so the rules' different episode counts do not decide it
                     "median_seconds": float(np.median([row[rule]["seconds"] for row in rows])),
                     "seconds_per_episode": float(sum(row[rule]["seconds"] for row in rows)
                                                  / sum(row[rule]["trials"] for row in rows))}
    return out


def markdown(out: dict) -> str:
    s = out["summary"]
    lines = [f"# Second third-party environment: {ENV_ID} (swing-up)", "",
             f"Generated by `benchmarks/pendulum.py` on {out['date']} (commit `{out['commit']}`, gymnasium "
             f"{out['gymnasium']}, jax {out['jax']}, float64); runtime {out['seconds']:.0f} s. `learn` with its "
             f"defaults, budget {BUDGET} episodes, horizon {HORIZON} steps; crude models (gravity, mass) "
             + ", ".join(f"`{k}` {v}" for k, v in MODELS.items())
             + " against the environment's (10, 1); `restart` is the default re-plan, `warm_start_only` is "
             "`Replan(restart=False)`. Ratio: learned real cost / the reference (the environment's own equations "
             "planned from the same start and flown; a local optimum, so below 1 is possible). Upright: cos theta "
             "> 0.95 over the last 20 steps. Seconds: the wall time of one case's `learn` (model-side solves and "
             "episodes; every kernel compiled before the first case), and summed over the cases per episode.", "",
             "| re-plan rule | cases | median ratio | worst ratio | within 1.02x | upright (π0) | median episodes | "
             "median seconds | seconds per episode |",
             "|---|---|---|---|---|---|---|---|---|"]
    for rule, v in s.items():
        lines.append(f"| `{rule}` | {v['cases']} | {v['median_ratio']:.4f} | {v['worst_ratio']:.3f} | "
                     f"{v['within_1.02']} | {v['upright']} ({v['pi0_upright']}) | {v['median_trials']:g} | "
                     f"{v['median_seconds']:.2f} | {v['seconds_per_episode']:.3f} |")
    lines += ["", "| seed | model | reference | π0 ratio | "
              + " | ".join(f"{k} ratio (episodes)" for k in RULES) + " |",
              "|---|---|---|---|" + "---|" * len(RULES)]
    for row in out["rows"]:
        lines.append(f"| {row['seed']} | {row['model']} | {row['reference_cost']:.2f} | "
                     f"{row['restart']['pi0_ratio']:.3f} | "
                     + " | ".join(f"{row[k]['ratio']:.4f} ({row[k]['trials']})" for k in RULES) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10, help="reset seeds 0..N-1 (default 10)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    args = parser.parse_args(argv)
    clock = Stopwatch()
    rows = run(args.seeds, lambda s: print(s, flush=True))
    commit = git_commit(short=True) or ""
    out = {"benchmark": "pendulum", "env": ENV_ID, "date": datetime.date.today().isoformat(), "commit": commit,
           "jax": jax.__version__, "gymnasium": gym.__version__, "python": platform.python_version(),
           "budget": BUDGET, "horizon": HORIZON, "models": MODELS, "seconds": clock(),
           "summary": summary(rows), "rows": rows}
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "pendulum.json", out, indent=2)
    (args.out / "pendulum.md").write_text(markdown(out))
    print(markdown(out))


if __name__ == "__main__":
    main()
