"""MuJoCo tasks (dm_control's swing-ups, Gymnasium's inverted pendulum), learned from crude textbook models.

Run from the repository root (needs ``dm_control``; headless: ``MUJOCO_GL=disable`` is set here)::

    python benchmarks/mujoco.py                      # cartpole/swingup, seeds 0-9, every variant
    python benchmarks/mujoco.py --quick              # cartpole, seeds 0-1, learn's defaults (a smoke run)
    python benchmarks/mujoco.py --tasks pendulum acrobot --variants default mpc_fitted --seeds 0 1 2 3 4
    python benchmarks/mujoco.py --tasks pendulum --models textbook_off_semi_implicit --variants mpc_fitted
    python benchmarks/mujoco.py --tasks inverted_pendulum --variants default mpc_fitted --name mujoco_inverted_pendulum
    python benchmarks/mujoco.py --tasks pendulum --models mjx_off --variants mpc_fitted --seeds 0 --progress
    python benchmarks/mujoco.py --tasks pendulum --variants mpc_oracle --seeds 0 --name mujoco_mjx_oracle

Writes ``<name>.json`` and ``<name>.md`` to ``--out`` (default ``benchmarks/results``, name ``mujoco``), after
every case. The tasks, their crude models, costs and success tests are ``jaxrl_approx.envs.MUJOCO_TASKS``.

The real systems are dm_control suite tasks (MuJoCo): ``cartpole``/``swingup`` (RK4 at 0.01 s, force ``10 u``, the
pole a 0.1 kg capsule of length 1 on a 1 kg cart, hanging at the start: angle pi plus 0.01 rad noise),
``pendulum``/``swingup`` (Euler at 0.02 s, torque ``u``, a 1 kg ball at 0.5 m, a random start angle) and
``acrobot``/``swingup`` (RK4 at 0.01 s, torque ``2 u`` at the elbow, two 1 kg capsules of length 1, random start
angles); ``|u| <= 1`` everywhere, angle 0 upright. Gymnasium's ``InvertedPendulum-v5`` (a balance, ``|u| <= 3``,
flown through ``GymnasiumSystem``, a quadratic cost in the angle) is the fourth. Each trial re-seeds the task's
``RandomState`` (``env.task.random``) before ``reset``, so every trial of a seed starts from the same state; the
state is ``(qpos, qvel)``. Only the first ``horizon`` control steps are flown. dm_control's own reward (in [0, 1]
per step) is recorded and reported as its mean over the flown steps; the learning loop minimises the task's cost
below (``1 - cos`` of the angles, small speed and effort terms, 100 times at the end).

The crude models are textbook equations (cart-pole: Barto, Sutton & Anderson 1983; pendulum: a point mass;
acrobot: two uniform rods, the manipulator equations), explicit Euler at the control step, no damping, with the
masses and lengths 20-30 % off, all parameters ``learnable``.

Success (stated per task, measured on every flight): the task's upright test at every step of the last
second of the flight (cart-pole: also the cart within 0.25 m of the centre).

Variants: ``default`` is ``learn`` with its defaults; ``mpc_fitted`` is ``learn_receding``: ``pi_0``, then a
receding-horizon pilot (:class:`~jaxrl_approx.learning.RecedingHorizon`, iLQR windows re-planned from the
measured state, each window started from the last plan rolled out with its gains) in the model fitted to every
trial so far, flown on the task's system through the trial recorder; ``mpc_crude`` is that pilot in the crude
model, as a control; ``mpc_oracle`` is that pilot in the task's own XML through MJX (``mjx_true``), no fit.

A second kind of crude model, ``--models mjx_off`` (cart-pole, pendulum, acrobot): the task's own XML through
MJX with the masses and lengths 20-30 % off and no damping, its XML fields learnable (``benchmarks/README.md``).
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

import numpy as np  # noqa: E402

import jaxrl_approx as ja  # noqa: E402
from jaxrl_approx.envs import MUJOCO_TASKS, SwingUp, TextbookAcrobot, TextbookCartPole, TextbookPendulum  # noqa: E402
from jaxrl_approx.learning import BiasCorrectedDDP, LearningError, ParameterFit, learn_receding  # noqa: E402

BUDGET = 20
#: The receding-horizon pilot, one setting for every task: a window of WINDOW steps re-planned every EVERY
#: steps from the measured state with MPC_ITERS iLQR iterations, each window started from the last window's plan
#: shifted and rolled out with its gains (the first window from pi_0's plan), its time-varying LQR gains in between.
WINDOW, EVERY, MPC_ITERS = 150, 5, 10
#: The model-free baseline: the cross-entropy method over open-loop controls held piecewise constant on
#: CEM_KNOTS knots, CEM_POPULATION flights per generation, the CEM_ELITE best refit (mean and spread, smoothed by
#: CEM_SMOOTH), CEM_GENERATIONS generations: 10 times the learners' budget, on the same real cost.
CEM_KNOTS, CEM_POPULATION, CEM_ELITE, CEM_GENERATIONS, CEM_SMOOTH = 20, 20, 4, 10, 0.7

#: The tasks, their crude models, costs and success tests: the library's (jaxrl_approx.envs).
Task = SwingUp
TASKS = MUJOCO_TASKS
CartPole, Pendulum, Acrobot = TextbookCartPole, TextbookPendulum, TextbookAcrobot
LOWER, UPPER = np.array([-1.0]), np.array([1.0])


def dm_control_system(task: Task, seed: int, horizon: int | None = None) -> ja.BlackBoxSystem:
    """The thin glue (to be replaced by the library's dm_control adapter): a dm_control task as a
    :class:`~jaxrl_approx.BlackBoxSystem`, every trial started from reset seed ``seed``."""
    step, reset = _dm_control_glue(task, seed)
    return ja.BlackBoxSystem(reset, step, task.horizon if horizon is None else horizon, lower=LOWER, upper=UPPER)


def _dm_control_glue(task: Task, seed: int):
    """``(step, reset)`` of a dm_control suite task: ``reset`` re-seeds the task's random state and returns
    ``(qpos, qvel)``; ``step(u)`` returns ``(x_next, done, {"reward": r})``."""
    from dm_control import suite

    env = suite.load(task.domain, task.task, task_kwargs={"random": seed})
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


def start_state(task: Task, seed: int) -> np.ndarray:
    return _dm_control_glue(task, seed)[1]()


def problem(task: Task, seed: int, model: str) -> ja.ControlProblem:
    return task.problem(seed, model)


def success(task: Task, trial) -> bool:
    """The task's test at every step of the last second of a flight that flew its whole horizon."""
    return task.success(trial)


def mean_reward(trial) -> float:
    r = getattr(trial, "rewards", None)
    r = None if r is None else np.asarray(r, dtype=float)
    return float(np.nanmean(r)) if r is not None and np.any(np.isfinite(r)) else float("nan")  # the flown steps


def run_case(task: Task, seed: int, model: str, variant: str) -> dict:
    t0 = time.perf_counter()
    try:
        res = ja.learn(problem(task, seed, model), task.system(seed), budget=BUDGET, progress=False,
                       solver=BiasCorrectedDDP())
    except LearningError as e:  # no trial was spent (a model plan that is not finite): a failed case, recorded
        nan = float("nan")
        return {"task": task.domain, "seed": seed, "model": model, "variant": variant, "pi0_success": False,
                "success": False, "first_success_episode": None, "pi0_cost": nan, "cost": nan, "pi0_reward": nan,
                "reward": nan, "episodes": 0, "stop": "refused", "error": str(e),
                "seconds": time.perf_counter() - t0, "costs": [], "labels": []}
    seconds = time.perf_counter() - t0
    best = res.best_trial
    wins = [t.index for t in res.trials if success(task, t)]
    return {"task": task.domain, "seed": seed, "model": model, "variant": variant,
            "pi0_success": success(task, res.trials[0]), "success": success(task, best),
            "first_success_episode": (wins[0] + 1) if wins else None,
            "pi0_cost": res.pi0_cost, "cost": res.cost, "pi0_reward": mean_reward(res.trials[0]),
            "reward": mean_reward(best), "episodes": res.trials_used, "stop": res.stop_reason,
            "plan_cost": float(res.model_solution.cost), "seconds": seconds,
            "seconds_per_episode": seconds / res.trials_used, **_saturation(res.model_solution, task.bound),
            "costs": [round(float(t.cost), 3) for t in res.trials], "labels": [t.label for t in res.trials]}


class Flight:
    """A flight flown outside a recorder: its states, controls, dm_control rewards and early end (or None)."""

    def __init__(self, xs, us, rewards, done_at=None):
        self.xs, self.us, self.rewards, self.done_at = xs, us, rewards, done_at


def fit_model(task: Task, model, flights, learnable=None):
    """``model`` with its learnable leaves fitted (:class:`~jaxrl_approx.learning.ParameterFit`, its defaults) to
    every flying transition of ``flights`` (trials, or :class:`Flight` s), as ``learn_receding`` fits them
    (``learnable``: the model's picker, ``task.model(name)[1]``; default the task's)."""
    return ParameterFit().fit(model, flights, learnable=task.learnable if learnable is None else learnable)


class CompileClock:
    """Seconds JAX spent tracing, lowering and compiling since the last ``lap()`` (JAX's own duration events)."""

    EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration",
              "/jax/core/compile/backend_compile_duration")

    def __init__(self):
        self.total = 0.0
        jax.monitoring.register_event_duration_secs_listener(self._listen)

    def _listen(self, event, duration, **_):
        if event in self.EVENTS:
            self.total += duration

    def lap(self) -> float:
        total, self.total = self.total, 0.0
        return total


COMPILE = CompileClock()


#: Where the pilot's cases write every trial as it is flown (``--run-dir``; ``None``: nowhere) and whether they
#: print a line per trial (``--progress``): a case cut short by a timeout leaves its flights there.
RUN_DIR, PROGRESS = None, False


def run_mpc_case(task: Task, seed: int, model: str, variant: str) -> dict:
    """:func:`~jaxrl_approx.learning.learn_receding` on the task's :class:`~jaxrl_approx.systems.DmControlSystem`:
    pi_0 (the model plan with its own gains), then receding-horizon episodes in the model fitted to every trial
    so far (``mpc_fitted``) or in the crude model (``mpc_crude``), until a success or the budget."""
    if variant == "mpc_oracle" and model != "mjx_true":
        raise ValueError(f"the oracle flies the task's own XML (model 'mjx_true'), not {model!r}.")
    t0 = time.perf_counter()
    COMPILE.lap()
    p = problem(task, seed, model)
    system = task.system(seed)
    fitted = variant == "mpc_fitted"
    # in a fixed model every pilot episode of a seed is the same flight (deterministic physics): fly it once
    res = learn_receding(p, system, budget=BUDGET if fitted else 2, window=WINDOW, every=EVERY, iterations=MPC_ITERS,
                         patience=None, success=lambda t: success(task, t), fit=ParameterFit() if fitted else None,
                         progress=PROGRESS,
                         run_dir=None if RUN_DIR is None else Path(RUN_DIR) / f"{task.domain}_{model}_{variant}_{seed}")
    seconds = time.perf_counter() - t0
    compile_s = COMPILE.lap()
    flights = res.trials
    costs = [float(t.cost) for t in flights]
    wins = [t.index for t in flights if success(task, t)]
    best = wins[0] if wins else len(flights) - 1
    return {"task": task.domain, "seed": seed, "model": model, "variant": variant,
            "pi0_success": success(task, flights[0]), "success": bool(wins),
            "first_success_episode": (wins[0] + 1) if wins else None,
            "pi0_cost": costs[0], "cost": costs[best], "pi0_reward": mean_reward(flights[0]),
            "reward": mean_reward(flights[best]), "episodes": len(flights), "stop": res.stop_reason,
            "plan_cost": float(res.model_solution.cost), "seconds": seconds,
            "seconds_per_episode": seconds / len(flights), "compile_s": compile_s,
            "fitted": [float(v) for leaf in ParameterFit().values(res.model, learnable=p.learnable)
                       for v in np.ravel(leaf)],
            **({"leaves": {k: np.ravel(v).tolist() for k, v in res.model.parameters().items()},
                "nominal": {k: np.ravel(v).tolist() for k, v in p.dynamics.parameters().items()}}
               if isinstance(res.model, ja.envs.MjxModel) else {}),
            "upright_last_second": [float(np.mean(task.upright(np.asarray(t.xs)[-task.last:]))) for t in flights],
            "saturated": [float(np.mean(np.abs(np.asarray(t.us)) >= task.bound - 1e-6)) for t in flights],
            "drifted": [t.index for t in flights if t.drifted],
            "costs": [round(c, 3) for c in costs], "labels": [t.label for t in flights]}


def _saturation(plan, bound: float = 1.0) -> dict:
    """How much of pi_0's plan rides the box, and on how many steps its feedback gains are zero (the box QP
    zeroes the gain rows of clamped controls: there the flight has no feedback at all)."""
    us, K = np.asarray(plan.us), np.asarray(plan.K)
    return {"pi0_saturated": float(np.mean(np.any(np.abs(us) >= bound - 1e-6, axis=1))),
            "pi0_zero_gains": float(np.mean(np.all(np.abs(K) < 1e-12, axis=(1, 2))))}


VARIANTS = {"default": "learn with its defaults",
            "mpc_fitted": f"pi_0, then receding-horizon iLQR ({WINDOW}-step window, re-planned every {EVERY} steps, "
                          f"{MPC_ITERS} iterations) in the model fitted to every flight so far (ParameterFit)",
            "mpc_crude": "the same receding-horizon pilot in the crude model (no fit), flown once",
            "mpc_oracle": "the same receding-horizon pilot in the task's own XML through MJX (model mjx_true: the "
                          "exact model, no fit), flown once",
            "model_free": f"no model: the cross-entropy method over open-loop controls on {CEM_KNOTS} knots, "
                          f"{CEM_POPULATION} flights per generation, {CEM_GENERATIONS} generations (10x the budget)"}




def run_model_free_case(task: Task, seed: int, model: str, variant: str) -> dict:
    """The cross-entropy method on the task's real system with no model: ``CEM_GENERATIONS * CEM_POPULATION``
    episodes (10x ``BUDGET``), every one a trial of the one recorder, the sampler seeded by ``seed``."""
    t0 = time.perf_counter()
    H, n = task.horizon, len(task.start_state(seed))
    system = task.system(seed)
    budget = CEM_GENERATIONS * CEM_POPULATION
    recorder = ja.TrialRecorder(system, ja.learning.real_cost_function(task.running, task.terminal), budget,
                                progress=False)
    rng = np.random.default_rng(seed)
    mean, std = np.zeros(CEM_KNOTS), np.full(CEM_KNOTS, task.bound)
    hold = np.minimum(np.arange(H) * CEM_KNOTS // H, CEM_KNOTS - 1)  # the knot of every step
    try:
        for _ in range(CEM_GENERATIONS):
            knots = np.clip(mean + std * rng.standard_normal((CEM_POPULATION, CEM_KNOTS)), -task.bound, task.bound)
            flights = recorder.run([ja.Policy.open_loop(k[hold][:, None], np.zeros((H + 1, n))) for k in knots],
                                   label="cem")
            elite = knots[np.argsort([t.cost for t in flights])[:CEM_ELITE]]
            mean = CEM_SMOOTH * elite.mean(axis=0) + (1 - CEM_SMOOTH) * mean
            std = CEM_SMOOTH * elite.std(axis=0) + (1 - CEM_SMOOTH) * std
    finally:
        recorder.close()
    seconds = time.perf_counter() - t0
    flights = recorder.trials
    best = min(flights, key=lambda t: t.cost)
    wins = [t.index for t in flights if success(task, t)]
    return {"task": task.domain, "seed": seed, "model": model, "variant": variant, "pi0_success": False,
            "success": success(task, best), "first_success_episode": (wins[0] + 1) if wins else None,
            "pi0_cost": float(flights[0].cost), "cost": float(best.cost), "pi0_reward": mean_reward(flights[0]),
            "reward": mean_reward(best), "episodes": len(flights), "stop": "budget", "seconds": seconds,
            "seconds_per_episode": seconds / len(flights), "costs": [round(float(t.cost), 3) for t in flights],
            "labels": [t.label for t in flights]}


def case_models(task: Task, variant: str, wanted) -> list[str]:
    """The models a variant flies on a task: those of ``wanted`` the task has, or for ``mpc_oracle`` the task's
    own XML (``mjx_true``) where it has one; the model-free baseline flies none (``"none"``)."""
    if variant == "mpc_oracle":
        return ["mjx_true"] if "mjx_true" in task.models else []
    if variant == "model_free":
        return ["none"]
    return [m for m in task.models if m in wanted and m != "mjx_true"]


def summary(rows) -> list[dict]:
    out = []
    for key in dict.fromkeys((r["task"], r["model"], r["variant"]) for r in rows):
        rs = [r for r in rows if (r["task"], r["model"], r["variant"]) == key]
        firsts = [r["first_success_episode"] for r in rs if r["first_success_episode"] is not None]
        out.append({"task": key[0], "model": key[1], "variant": key[2], "seeds": [r["seed"] for r in rs],
                    "pi0_success": sum(r["pi0_success"] for r in rs), "success": sum(r["success"] for r in rs),
                    "median_first_success": float(np.median(firsts)) if firsts else None,
                    "worst_first_success": max(firsts) if len(firsts) == len(rs) else None,
                    "pi0_reward": float(np.nanmean([r["pi0_reward"] for r in rs])),
                    "reward": float(np.nanmean([r["reward"] for r in rs])),
                    "seconds_per_episode": float(sum(r["seconds"] for r in rs)
                                                 / max(1, sum(r["episodes"] for r in rs)))})
    return out


def markdown(out: dict) -> str:
    tasks = "; ".join(f"{k}/{t.task} ({t.horizon} steps of {t.dt} s, success: {t.test} over the last {t.last} "
                      f"steps; truth {t.truth})" for k, t in TASKS.items() if k in out["tasks"])
    lines = ["# MuJoCo tasks (dm_control swing-ups, Gymnasium's inverted pendulum) from a crude textbook model", "",
             f"Generated by `benchmarks/mujoco.py` on {out['date']} (commit `{out['commit']}`, jax {out['jax']}, "
             f"float64, 2 shared CPU cores under load); runtime {out['seconds']:.0f} s; budget {BUDGET} episodes. "
             f"Tasks: {tasks}. Reward: the environment's mean per-step reward (in [0, 1]) over the flown steps of the "
             "kept flight (`default`: the incumbent; the pilots: the first success, else the last flight). "
             "Seconds per episode: wall time of a case (model solves and trials, the first case's compiles "
             "included) over its episodes.", "",
             "| task | model | variant | seeds | π0 success | learned success | median (worst) first success | "
             "π0 reward | learned reward | s/episode |", "|---|---|---|---|---|---|---|---|---|---|"]
    for s in out["summary"]:
        seeds = ",".join(str(v) for v in s["seeds"])
        first = "-" if s["median_first_success"] is None else f"{s['median_first_success']:g}"
        first += "" if s["worst_first_success"] is None else f" ({s['worst_first_success']})"
        lines.append(f"| {s['task']} | {s['model']} | `{s['variant']}` | {seeds} | {s['pi0_success']}/"
                     f"{len(s['seeds'])} | {s['success']}/{len(s['seeds'])} | {first} | {s['pi0_reward']:.3f} | "
                     f"{s['reward']:.3f} | {s['seconds_per_episode']:.2f} |")
    lines += ["", "| task | variant | seed | π0 ok | learned ok | first success | π0 cost | cost | π0 reward | "
              "reward | episodes | stop |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in out["rows"]:
        lines.append(f"| {r['task']} | `{r['variant']}` | {r['seed']} | {'yes' if r['pi0_success'] else 'no'} | "
                     f"{'yes' if r['success'] else 'no'} | {r['first_success_episode'] or '-'} | "
                     f"{r['pi0_cost']:.1f} | {r['cost']:.1f} | {r['pi0_reward']:.3f} | {r['reward']:.3f} | "
                     f"{r['episodes']} | {r['stop']} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["cartpole"], choices=list(TASKS))
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(10)), help="reset seeds (default 0-9)")
    parser.add_argument("--variants", nargs="+", default=[v for v in VARIANTS if v not in ("mpc_oracle", "model_free")],
                        choices=list(VARIANTS),
                        help="default: default, mpc_fitted, mpc_crude (mpc_oracle's MJX model compiles for tens of "
                             "minutes on a CPU; model_free flies 10x the budget)")
    parser.add_argument("--models", nargs="+", default=["textbook_off"],
                        help="crude models by name (default textbook_off; cartpole also has textbook_off_other_way, "
                             "pendulum textbook_off_semi_implicit, acrobot textbook_off_substeps; every swing-up has "
                             "mjx_off, the task's XML through MJX, 20-30 %% off, and cartpole and acrobot "
                             "mjx_off_euler, that XML stepped by MuJoCo's Euler (cartpole's without constraints); "
                             "the mpc_oracle variant flies "
                             "mjx_true, the XML as it is, whatever this says)")
    parser.add_argument("--quick", action="store_true", help="seeds 0-1, cartpole, the default variant")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    parser.add_argument("--name", default="mujoco", help="file stem of the results (default mujoco)")
    parser.add_argument("--run-dir", type=Path, default=None,
                        help="write every trial of the pilot's cases under this folder as it is flown")
    parser.add_argument("--progress", action="store_true", help="a line per trial of the pilot's cases")
    args = parser.parse_args(argv)
    global RUN_DIR, PROGRESS
    RUN_DIR, PROGRESS = args.run_dir, args.progress
    seeds, variants, tasks = (([0, 1], ["default"], ["cartpole"]) if args.quick
                              else (args.seeds, args.variants, args.tasks))
    t0 = time.perf_counter()
    rows = []
    for name in tasks:
        task = TASKS[name]
        for variant in variants:
            for seed in seeds:
                for model in case_models(task, variant, args.models):
                    run = (run_mpc_case if variant.startswith("mpc") else
                           run_model_free_case if variant == "model_free" else run_case)
                    row = run(task, seed, model, variant)
                    print(f"{name} {variant:12s} seed {seed} {model}: pi0 {row['pi0_success']} learned "
                          f"{row['success']} first {row['first_success_episode']} cost {row['pi0_cost']:.1f} -> "
                          f"{row['cost']:.1f} reward {row['pi0_reward']:.3f} -> {row['reward']:.3f} in "
                          f"{row['episodes']} ({row['seconds']:.0f} s) {row['labels']} {row['costs']}", flush=True)
                    rows.append(row)
                    out = write(args, tasks, variants, rows, time.perf_counter() - t0)  # after every case
    print(markdown(out))


def write(args, tasks, variants, rows, seconds) -> dict:
    """Write the results so far (``<name>.json`` and ``<name>.md``): a run cut short keeps its finished cases."""
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    out = {"benchmark": "mujoco", "date": datetime.date.today().isoformat(), "commit": commit,
           "jax": jax.__version__, "python": platform.python_version(), "budget": BUDGET, "tasks": tasks,
           "window": WINDOW, "every": EVERY, "mpc_iterations": MPC_ITERS,
           "models": {k: {m: repr(v) for m, v in TASKS[k].models.items()} for k in tasks},
           "variants": {v: VARIANTS[v] for v in variants}, "seconds": seconds,
           "summary": summary(rows), "rows": rows}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.name}.json").write_text(json.dumps(out, indent=2) + "\n")
    (args.out / f"{args.name}.md").write_text(markdown(out))
    return out


if __name__ == "__main__":
    main()
