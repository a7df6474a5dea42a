"""DDP / iLQR throughput on the craft tracking problem, with CasADi + Ipopt as the reference.

What it measures (``benchmarks/README.md``, section "DDP throughput"):

- single solves: the default scenario's running and terminal costs on the
  approximate model and on the true simulator, the same ~60 s flight
  discretised at H = 200, 600, 2000 steps (``craft.dt_s = 60 / H``), both
  methods, float64 and float32, with and without the control box; compile
  time (first call minus the fastest steady call), steady solve time (min and
  median of repeats, ``block_until_ready``), iterations, time per iteration,
  final cost and status. Warm start: the autopilot flown in the system being
  optimised (``Scenario.initial_controls()`` for the model, ``fly_autopilot``
  on the true craft for the true simulator) of each variant.
- float32 runs in a subprocess with ``jax_enable_x64`` off and every float
  array of the scenario cast with ``tree_map(astype)``, so no float64 value can
  exist in the solve; the script checks the dtypes of the solution.
- a batch of 64 perturbed starts: ``jax.vmap(solve, throw=False)``, a Python
  loop of single solves, and ``ddp.solve_batch`` (lanes refilled as they
  finish): solves per second and the converged fraction.
- CasADi + Ipopt (direct multiple shooting on the same Euler-discretised
  approximate model and the same costs, written out in CasADi and checked
  against the JAX cost) against DDP: cost and time, with and without the box,
  from the same warm start and from hover (cold).

    python benchmarks/ddp_throughput.py            # full run (~10 min on 2 shared cores)
    python benchmarks/ddp_throughput.py --quick    # smoke run (H = 200, approx model)
    python benchmarks/ddp_throughput.py --out DIR  # default benchmarks/results
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from _common import git_commit, md_table, write_json

FLIGHT_S = 60.0
ROOT = Path(__file__).resolve().parents[1]


def _configure(dtype: str) -> None:
    import jax

    jax.config.update("jax_enable_x64", dtype == "float64")


# ------------------------------------------------------------------ problems


def scenario(horizon: int):
    from jaxrl_approx import Scenario

    return Scenario.default().variant(horizon=horizon, craft={"dt_s": FLIGHT_S / horizon})


def cast(tree, dtype):
    """Every floating array of ``tree`` as ``dtype`` (jax.tree_util.tree_map with astype)."""
    import jax
    import jax.numpy as jnp

    def one(a):
        if isinstance(a, (jax.Array, np.ndarray)) and jnp.issubdtype(a.dtype, jnp.floating):
            return jnp.asarray(a).astype(dtype)
        return a

    return jax.tree_util.tree_map(one, tree)


def problem(sc, which: str, dtype):
    """``(dynamics, running, terminal, x0, us0, lower, upper)`` cast to ``dtype``."""
    import jax.numpy as jnp

    from jaxrl_approx import fly_autopilot

    dyn = sc.approx if which == "approx" else sc.true
    # The autopilot flown in the system being optimised: in the model that is
    # ``initial_controls()``; replayed open loop on the true craft those
    # controls tumble it, so the true problem starts from the true flight.
    us0 = sc.initial_controls() if which == "approx" else fly_autopilot(sc, sc.true).us
    parts = (dyn, sc.running_cost, sc.terminal_cost, sc.x0, us0, sc.lower, sc.upper)
    return cast(parts, jnp.dtype(dtype))


def _block(tree):
    import jax

    return jax.block_until_ready(tree)


def timed(fn, repeats: int) -> tuple[float, list[float], object]:
    """First-call time, steady times, last result."""
    t0 = time.perf_counter()
    out = _block(fn())
    first = time.perf_counter() - t0
    steady = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = _block(fn())
        steady.append(time.perf_counter() - t0)
    return first, steady, out


def timed_cpu(fn, repeats: int) -> tuple[float, list[float], object, list[float]]:
    """``timed`` with the process CPU seconds of each steady call (all threads): on a shared machine a
    call's CPU time counts what it computed, its wall time also the time other processes held the cores."""
    t0 = time.perf_counter()
    out = _block(fn())
    first = time.perf_counter() - t0
    steady, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        out = _block(fn())
        steady.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return first, steady, out, cpu


def solve_case(which, horizon, method, dtype, limits, repeats, max_iter) -> dict:
    import jax.numpy as jnp

    from jaxrl_approx import ddp

    sc = scenario(horizon)
    f, l, lf, x0, us0, lo, hi = problem(sc, which, dtype)
    box = dict(lower=lo, upper=hi) if limits else {}

    def run():
        return ddp.solve(f, l, lf, x0, us0, method=method, max_iter=max_iter, throw=False, **box)

    first, steady, sol = timed(run, repeats)
    it = int(sol.iterations)
    best = min(steady)
    assert sol.us.dtype == jnp.dtype(dtype) and sol.cost.dtype == jnp.dtype(dtype), "solve did not run in " + dtype
    return dict(
        problem=which, horizon=horizon, dt_s=FLIGHT_S / horizon, method=method, dtype=dtype, limits=limits,
        compile_s=first - best, solve_s=best, solve_median_s=float(np.median(steady)), iterations=it,
        ms_per_iter=1e3 * best / max(it, 1), cost=float(sol.cost), status=_status(sol.result),
        converged=bool(sol.success), dtype_checked=str(sol.us.dtype),
    )  # fmt: skip


def _status(result) -> str:
    from jaxrl_approx import ddp

    for name in ("successful", "max_iterations", "line_search_failed", "nonfinite", "regularisation_exhausted"):
        if bool(result == getattr(ddp.RESULTS, name)):
            return name
    return "unknown"


def solve_cases(dtype, horizons, problems, repeats, max_iter, log) -> list[dict]:
    out = []
    for which in problems:
        for horizon in horizons:
            for limits in (False, True):
                for method in ("ilqr", "ddp"):
                    r = solve_case(which, horizon, method, dtype, limits, repeats, max_iter)
                    log(f"  {which:6s} H={horizon:4d} {method:4s} {dtype} limits={limits!s:5s} "
                        f"compile {r['compile_s']:.2f} s  {r['ms_per_iter']:.2f} ms/it  it {r['iterations']:3d}  "
                        f"J {r['cost']:.6f}  {r['status']}")  # fmt: skip
                    out.append(r)
    return out


# --------------------------------------------------------------------- batch


def batch(horizon, n_starts, method, repeats, log) -> dict:
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from jaxrl_approx import Autopilot, ddp, simulate

    sc = scenario(horizon)
    f, l, lf, x0, _, lo, hi = problem(sc, "approx", "float64")
    rng = np.random.default_rng(0)
    half = np.array([5.0, 5.0, 0.3, 2.0, 2.0, 0.5])
    x0s = jnp.asarray(np.asarray(x0) + rng.uniform(-1, 1, size=(n_starts, 6)) * half)
    # Warm start per start: the autopilot flown in the model from that start
    # (the nominal autopilot's open-loop controls tumble a perturbed craft).
    pilot = Autopilot.from_scenario(sc)
    us0 = jax.vmap(lambda x: simulate(f, x, pilot, sc.horizon, lo, hi).us)(x0s)
    opts = dict(method=method, lower=lo, upper=hi, max_iter=200)

    @eqx.filter_jit
    def vmapped(f, l, lf, x0s, us0):
        return jax.vmap(lambda x, u: ddp.solve(f, l, lf, x, u, throw=False, **opts))(x0s, us0)

    def loop():
        return [ddp.solve(f, l, lf, x, u, throw=False, **opts) for x, u in zip(x0s, us0)]

    rec = dict(horizon=horizon, method=method, limits=True, starts=n_starts, perturbation_half_width=half.tolist(),
               initial_guess="autopilot flown in the approximate model from each start")
    first, steady, sols = timed(lambda: vmapped(f, l, lf, x0s, us0), repeats)
    its = np.asarray(sols.iterations)
    rec["vmap"] = dict(compile_s=first - min(steady), seconds=min(steady), solves_per_s=n_starts / min(steady),
                       converged=float(np.mean(np.asarray(sols.success))), iterations_mean=float(its.mean()),
                       iterations_max=int(its.max()), lane_iterations_run=int(its.max()) * n_starts)  # fmt: skip
    costs_vmap = np.asarray(sols.cost)
    log(f"  vmap     {rec['vmap']['solves_per_s']:.1f} solves/s  converged {rec['vmap']['converged']:.2f}  "
        f"iterations mean {its.mean():.1f} max {its.max()}")  # fmt: skip
    first, steady, sols_loop = timed(loop, 1)
    conv = np.mean([bool(s.success) for s in sols_loop])
    rec["python_loop"] = dict(seconds=min(steady), solves_per_s=n_starts / min(steady), converged=float(conv))
    log(f"  loop     {rec['python_loop']['solves_per_s']:.1f} solves/s  converged {conv:.2f}")
    rec["refill"] = []
    for lanes, chunk in ((16, 5), (32, 5), (16, 10)):

        def refill(lanes=lanes, chunk=chunk):  # bound now: called in this iteration only
            return ddp.solve_batch(f, l, lf, x0s, us0, lanes=lanes, chunk=chunk, **opts)

        first, steady, sols_r = timed(refill, repeats)
        same = bool(np.allclose(np.asarray(sols_r.cost), costs_vmap, rtol=1e-9, equal_nan=True))
        r = dict(lanes=lanes, chunk=chunk, compile_s=first - min(steady), seconds=min(steady),
                 solves_per_s=n_starts / min(steady), converged=float(np.mean(np.asarray(sols_r.success))),
                 same_costs_as_vmap=same)  # fmt: skip
        rec["refill"].append(r)
        log(f"  refill lanes={lanes} chunk={chunk}  {r['solves_per_s']:.1f} solves/s  converged {r['converged']:.2f}"
            f"  same costs as vmap: {same}")  # fmt: skip
    best = max(rec["refill"], key=lambda r: r["solves_per_s"])
    rec["vmap_over_loop"] = rec["vmap"]["solves_per_s"] / rec["python_loop"]["solves_per_s"]
    rec["refill_over_vmap"] = best["solves_per_s"] / rec["vmap"]["solves_per_s"]
    rec["refill_over_loop"] = best["solves_per_s"] / rec["python_loop"]["solves_per_s"]
    return rec


# --------------------------------------------------------------------- Ipopt


def casadi_problem(sc):
    """The craft problem in CasADi: Euler approximate model, the scenario's costs term by term."""
    import casadi as ca

    p = sc.approx.params
    dt, mass, inertia, g = (float(v) for v in (p.dt_s, p.mass_kg, p.inertia_kg_m2, p.gravity_m_s2))
    tracking, effort, smooth, clear = sc.running_cost.terms
    deck = clear.deck
    vx_, vy_ = np.asarray(deck.vertices[:, 0]), np.asarray(deck.vertices[:, 1])
    hull = np.asarray(deck.hull)
    half, reach = float(np.max(np.abs(hull[:, 0]))), float(-np.min(hull[:, 1]))
    offsets = np.linspace(-1.0, 1.0, 5) * half

    def height(xm):  # jnp.interp: piecewise linear, flat beyond the ends
        h = float(vy_[0])
        for i in range(len(vx_) - 1):
            slope = (vy_[i + 1] - vy_[i]) / (vx_[i + 1] - vx_[i])
            h = h + float(slope) * ca.fmin(ca.fmax(xm - float(vx_[i]), 0.0), float(vx_[i + 1] - vx_[i]))
        return h

    def softplus(z):
        return ca.fmax(z, 0.0) + ca.log1p(ca.exp(-ca.fabs(z)))

    def margin(xm):
        scale = 1.0
        for pad in (deck.start_pad, deck.landing_pad):
            outside = ca.fmax(ca.fabs(xm - pad.x_m) - pad.half_width_m, 0.0)
            scale = ca.fmin(scale, ca.fmin(outside / float(clear.pad_fade_m), 1.0))
        return float(clear.margin_m) * scale

    x, u, r = ca.SX.sym("x", 6), ca.SX.sym("u", 2), ca.SX.sym("r", 4)
    rates = ca.vertcat(x[3], x[4], x[5], -u[0] * ca.sin(x[2]) / mass, u[0] * ca.cos(x[2]) / mass - g, u[1] / inertia)
    x_next = x + dt * rates
    dp, dv = x[0:2] - r[0:2], x[3:5] - r[2:4]
    cost = float(tracking.w_pos) * ca.dot(dp, dp) + float(tracking.w_vel) * ca.dot(dv, dv)
    cost += float(tracking.w_theta) * x[2] ** 2
    du = u - np.asarray(effort.u_hover)
    cost += ca.dot(np.asarray(effort.weights) * du, du)
    jerk = u[0] * x[5] / float(smooth.mass_kg)
    cost += float(smooth.w_jerk) * jerk**2 + float(smooth.w_omega) * x[5] ** 2
    k, mg = float(clear.sharpness_per_m), margin(x[0])
    pen = 0
    for off in offsets:
        gap = x[1] - reach - height(x[0] + float(off))
        z = softplus(k * (mg - gap)) / k
        pen += z * z
    cost += float(clear.weight) * pen
    stage = ca.Function("stage", [x, u, r], [x_next, cost])
    lc = sc.terminal_cost
    dpf = x[0:2] - np.asarray(lc.target_xy)
    term = ca.Function("terminal", [x], [float(lc.w_pos) * ca.dot(dpf, dpf) + float(lc.w_vel) * ca.dot(x[3:5], x[3:5])
                                         + float(lc.w_theta) * x[2] ** 2 + float(lc.w_omega) * x[5] ** 2])  # fmt: skip
    ref = np.concatenate([np.asarray(sc.reference.xy[:-1]), np.asarray(sc.reference.vxy[:-1])], axis=1).T
    return stage, term, ref


def ipopt_solve(sc, us0, limits: bool, max_iter=3000) -> dict:
    import casadi as ca
    import jax.numpy as jnp

    from jaxrl_approx import ddp, rollout

    t0 = time.perf_counter()
    horizon = sc.horizon
    stage, term, ref = casadi_problem(sc)
    X = ca.MX.sym("X", 6, horizon + 1)
    U = ca.MX.sym("U", 2, horizon)
    x_next, costs = stage.map(horizon)(X[:, :horizon], U, ref)
    objective = ca.sum2(costs) + term(X[:, horizon])
    gaps = ca.vertcat(X[:, 0] - np.asarray(sc.x0), ca.vec(X[:, 1:] - x_next))
    nlp = {"x": ca.veccat(X, U), "f": objective, "g": gaps}
    opts = {"print_time": False, "ipopt": {"print_level": 0, "max_iter": max_iter, "sb": "yes", "max_cpu_time": 300.0}}
    solver = ca.nlpsol("ipopt", "ipopt", nlp, opts)
    n_x = 6 * (horizon + 1)
    lbx, ubx = np.full(n_x + 2 * horizon, -np.inf), np.full(n_x + 2 * horizon, np.inf)
    if limits:
        lbx[n_x:] = np.tile(np.asarray(sc.lower), horizon)
        ubx[n_x:] = np.tile(np.asarray(sc.upper), horizon)
        us0 = jnp.clip(us0, sc.lower, sc.upper)
    guess = rollout(sc.approx, sc.x0, us0)
    x_init = np.concatenate([np.asarray(guess.xs).ravel(), np.asarray(guess.us).ravel()])
    setup = time.perf_counter() - t0
    # The CasADi cost is the JAX cost: check at the initial guess.
    jax_cost0 = float(ddp.total_cost(sc.running_cost, sc.terminal_cost, guess))
    ca_cost0 = float(ca.Function("J", [nlp["x"]], [objective])(x_init))
    t0 = time.perf_counter()
    out = solver(x0=x_init, lbx=lbx, ubx=ubx, lbg=0, ubg=0)
    seconds = time.perf_counter() - t0
    stats = solver.stats()
    z = np.asarray(out["x"]).ravel()
    us = z[n_x:].reshape(horizon, 2)
    shot = rollout(sc.approx, sc.x0, jnp.asarray(us))
    return dict(
        horizon=horizon, limits=limits, setup_s=setup, seconds=seconds, iterations=int(stats["iter_count"]),
        status=str(stats["return_status"]), success=bool(stats["success"]), cost=float(out["f"]),
        cost_single_shooting=float(ddp.total_cost(sc.running_cost, sc.terminal_cost, shot)),
        max_defect=float(np.max(np.abs(np.asarray(out["g"])))), cost_check_jax=jax_cost0, cost_check_casadi=ca_cost0,
    )  # fmt: skip


def reference_comparison(horizons, repeats, log, skip_h=()) -> list[dict]:
    import jax.numpy as jnp

    from jaxrl_approx import ddp

    out = []
    for horizon in horizons:
        sc = scenario(horizon)
        starts = {"warm": sc.initial_controls(), "cold": sc.hover_controls()}
        for start, us0 in starts.items():
            for limits in (False, True):
                box = dict(lower=sc.lower, upper=sc.upper) if limits else {}
                row = dict(horizon=horizon, start=start, limits=limits)
                for method in ("ddp", "ilqr"):

                    def run(sc=sc, us0=us0, method=method, box=box):  # bound now: called in this iteration
                        return ddp.solve(sc.approx, sc.running_cost, sc.terminal_cost, sc.x0, us0, method=method,
                                         max_iter=500, throw=False, **box)  # fmt: skip

                    first, steady, sol = timed(run, 1)
                    row[method] = dict(cost=float(sol.cost), seconds=min(steady), compile_s=first - min(steady),
                                       iterations=int(sol.iterations), status=_status(sol.result))  # fmt: skip
                if horizon in skip_h:
                    row["ipopt"] = dict(skipped=f"H={horizon}: skipped (see README)")
                else:
                    row["ipopt"] = ipopt_solve(sc, jnp.asarray(us0), limits)
                    ref = row["ipopt"]["cost_single_shooting"]
                    for method in ("ddp", "ilqr"):
                        row[method]["gap_to_ipopt"] = row[method]["cost"] / ref - 1
                ip = row["ipopt"]
                log(f"  H={horizon:4d} {start} limits={limits!s:5s}  DDP J {row['ddp']['cost']:.6f} "
                    f"({row['ddp']['seconds']:.2f} s, {row['ddp']['status']})  iLQR J {row['ilqr']['cost']:.6f} "
                    f"({row['ilqr']['seconds']:.2f} s, {row['ilqr']['status']})  Ipopt "
                    + (f"J {ip['cost_single_shooting']:.6f} ({ip['seconds']:.2f} s, {ip['status']})"
                       if "cost" in ip else ip["skipped"]))  # fmt: skip
                out.append(row)
    return out


# ----------------------------------------------------- planar craft (shared problem)

SINGLE_KERNEL_ENV = "JAXRL_APPROX_SINGLE_KERNEL"  # "0": every scan on XLA's thunk runtime (jaxrl_approx.ddp)
PLANAR_FILE = ROOT.parent / "shared" / "bench" / "planar_craft.py"
PLANAR = dict(M=1.0, I=0.5, G=9.81, DT=0.05, W_U=1e-3)


def planar_problem(horizon: int):
    """``(f, l, l_f, x0, us0)`` of the planar thrust+torque tracking problem, a JAX port of
    ``../shared/bench/planar_craft.py`` (the problem other libraries were timed on): Euler at 0.05 s,
    tracking cost, start zeros(6), hover controls. New callables on every call (a fresh jit trace)."""
    import jax.numpy as jnp

    mass, inertia, g, dt, w_u = (PLANAR[k] for k in ("M", "I", "G", "DT", "W_U"))
    u_hover = jnp.array([g * mass, 0.0])
    s = np.arange(horizon + 1) / horizon
    ref = jnp.asarray(np.stack([100.0 * s, 20.0 * np.sin(np.pi * s / 2)], axis=1))

    def f(x, u, t):
        th = x[2]
        return x + dt * jnp.stack([x[3], x[4], x[5], -(u[0] / mass) * jnp.sin(th), (u[0] / mass) * jnp.cos(th) - g,
                                   u[1] / inertia])  # fmt: skip

    def running(x, u, t):
        e, du = x[:2] - ref[t], u - u_hover
        return 0.5 * jnp.sum(e**2) + 0.5 * w_u * jnp.sum(du**2)

    def terminal(x):
        return 10.0 * (jnp.sum((x[:2] - ref[horizon]) ** 2) + jnp.sum(x[3:5] ** 2))

    return f, running, terminal, jnp.zeros(6), jnp.tile(u_hover, (horizon, 1))


def planar_check(horizon: int) -> dict:
    """The JAX port's cost of a perturbed hover rollout against the NumPy original (when it is there)."""
    import importlib.util

    from jaxrl_approx import ddp, rollout

    if not PLANAR_FILE.exists():
        return dict(checked=False, reason=f"{PLANAR_FILE} not found")
    spec = importlib.util.spec_from_file_location("planar_craft", PLANAR_FILE)
    ref = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ref)
    f, l, lf, x0, us0 = planar_problem(horizon)
    us = np.asarray(us0) + 0.3 * np.sin(np.arange(horizon))[:, None]
    ours = float(ddp.total_cost(l, lf, rollout(f, x0, us)))
    theirs = float(ref.rollout_cost(us, horizon))
    return dict(checked=True, jax_cost=ours, numpy_cost=theirs, rel_diff=abs(ours / theirs - 1))


def fast_path_meta() -> dict:
    """``jaxrl_approx.ddp.fast_path()`` with the environment switch unset: whether the installed jax is the
    range the DDP fast path was tested on (the planar cases force it on and off with the switch)."""
    from jaxrl_approx import ddp

    saved = os.environ.pop(SINGLE_KERNEL_ENV, None)
    try:
        info = ddp.fast_path()._asdict()
    finally:
        if saved is not None:
            os.environ[SINGLE_KERNEL_ENV] = saved
    return info


def planar_cases(horizons, repeats, log) -> list[dict]:
    """µs per knot per iteration on the planar craft, with single-kernel scans on (default) and off."""
    import jax

    from jaxrl_approx import ddp

    out = []
    for horizon in horizons:
        for method in ("ilqr", "ddp"):
            for single in ("1", "0"):
                os.environ[SINGLE_KERNEL_ENV] = single
                f, l, lf, x0, us0 = planar_problem(horizon)

                def run(f=f, l=l, lf=lf, x0=x0, us0=us0, method=method):
                    return ddp.solve(f, l, lf, x0, us0, method=method, max_iter=300, throw=False)

                first, steady, sol, cpu = timed_cpu(run, repeats)
                it, best = int(sol.iterations), min(steady)
                r = dict(horizon=horizon, method=method, single_kernel=single == "1", compile_s=first - best,
                         solve_s=best, iterations=it, us_per_knot_iter=1e6 * best / (it * horizon),
                         cpu_us_per_knot_iter=1e6 * min(cpu) / (it * horizon),
                         cost=float(sol.cost), status=_status(sol.result), load_average=list(os.getloadavg()))
                out.append(r)
                log(f"  planar H={horizon} {method:4s} single_kernel={single}  {r['us_per_knot_iter']:.2f} us/knot/it  "
                    f"it {it}  compile {r['compile_s']:.2f} s  J {r['cost']:.9f}  {r['status']}")  # fmt: skip
    os.environ.pop(SINGLE_KERNEL_ENV, None)
    jax.clear_caches()
    return out


def kernel_floor(horizon: int, repeats: int, log) -> dict:
    """XLA:CPU's cost per kernel: a scan of ``horizon`` steps whose body is ``k`` dependent scalar
    fusions (``sqrt`` of a product: XLA does not fuse it across uses), on the thunk runtime and as
    one kernel (the ``xla_cpu_small_call`` attribute that ``jaxrl_approx.ddp`` sets)."""
    import jax
    import jax.numpy as jnp
    from jax.experimental.xla_metadata import set_xla_metadata

    def chain(k):
        def run(v, xs):
            def step(v, x):
                for _ in range(k):
                    v = jnp.sqrt(v[0, 0] * v[1, 1] + x[0, 0]) * v
                return v, v[0]

            return jax.lax.scan(step, v, xs)

        return run

    def single(fun):
        inner = jax.jit(fun, inline=False)

        def call(*args):
            with set_xla_metadata(xla_cpu_small_call="true", inlineable="false"):
                return inner(*args)

        return call

    v0, xs = jnp.ones((9, 9)), jnp.full((horizon, 9, 9), 0.01)
    rows = []
    for k in (1, 4, 16):
        row = dict(fusions=k)
        for name, wrap in (("thunks", lambda fn: fn), ("single_kernel", single)):
            fn = jax.jit(wrap(chain(k)), compiler_options={"xla_cpu_use_fusion_emitters": False})
            _, steady, _ = timed(lambda fn=fn: fn(v0, xs), max(repeats, 5) * 4)
            row[name + "_ns_per_step"] = 1e9 * min(steady) / horizon
        rows.append(row)
        log(f"  floor k={k:2d} fusions/step: thunk runtime {row['thunks_ns_per_step']:.0f} ns/step, "
            f"single kernel {row['single_kernel_ns_per_step']:.0f} ns/step")  # fmt: skip
    per_kernel = (rows[-1]["thunks_ns_per_step"] - rows[0]["thunks_ns_per_step"]) / (rows[-1]["fusions"] - 1)
    per_kernel_single = (rows[-1]["single_kernel_ns_per_step"] - rows[0]["single_kernel_ns_per_step"]) / (
        rows[-1]["fusions"] - 1)
    return dict(horizon=horizon, rows=rows, ns_per_kernel_thunks=per_kernel,
                ns_per_fusion_single_kernel=per_kernel_single)


# -------------------------------------------------------------------- report


# --------------------------------------------------------------------------- batched learning
SHARDED_TIMEOUT_S = 420
SHARDED_WORKER = """
import json, os, sys, time
os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2 --xla_cpu_multi_thread_eigen=false"
sys.path.insert(0, {bench!r})
import jax
jax.config.update("jax_enable_x64", True)
from ddp_throughput import timed_sweeps
print(json.dumps(timed_sweeps({quick!r}, [("lockstep", "all")], passes=1)))
"""


def _sweep_scenarios(quick: bool):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import learning_efficiency as le

    from jaxrl_approx import Scenario

    base = Scenario.default()
    points = le.sweep_points(le.QUICK if quick else le.FULL, grid=False)
    return [base.variant(true_craft=tc, name=f"{axis} {v}") for axis, v, tc in points]


def timed_sweeps(quick: bool, modes, passes: int = 2) -> list[dict]:
    """``jaxrl_approx.sweep`` of the learning benchmark's one-factor points (the learned pilot's defaults,
    sequential line search, budget 30) in each ``(mode, devices)``, ``passes`` times each: wall seconds per
    pass (the first compiles what no earlier pass did), the table's costs and trials."""
    import jaxrl_approx as ja
    from jaxrl_approx.learning import BiasCorrectedDDP, LineSearch, SequentialSearch, learn_batch

    scenarios = _sweep_scenarios(quick)
    solver = BiasCorrectedDDP(search=LineSearch(flying=SequentialSearch()))
    out = []
    for mode, devices in modes:
        for p in range(passes):
            t = time.perf_counter()
            problems = [sc.problem() for sc in scenarios]
            systems = [sc.real_system() for sc in scenarios]
            results, stats = learn_batch(problems, systems, budget=30, solver=solver, mode=mode, devices=devices,
                                         return_exceptions=True, return_stats=True)
            seconds = time.perf_counter() - t
            ok = [r for r in results if isinstance(r, ja.LearningResult)]
            out.append(dict(mode=mode, devices=stats["devices"], pass_=p + 1, seconds=seconds, stats=stats,
                            points=len(scenarios), failed=len(results) - len(ok),
                            costs=[float(r.cost) if isinstance(r, ja.LearningResult) else None for r in results],
                            trials=[int(r.trials_used) if isinstance(r, ja.LearningResult) else None
                                    for r in results],
                            load_average=list(os.getloadavg())))
    return out


def _agreement(runs, ref) -> dict:
    """How a run's costs and trial counts compare with the reference run's (the serial loop)."""
    pairs = [(a, b) for a, b in zip(runs["costs"], ref["costs"]) if a is not None and b is not None]
    rel = max((abs(a - b) / abs(b) for a, b in pairs), default=0.0)
    same = sum(a == b for a, b in zip(runs["trials"], ref["trials"]))
    ratio = [a / b for a, b in pairs]
    return dict(max_rel_cost_diff=rel, same_trial_counts=same, worst_cost_ratio=max(ratio, default=1.0),
                best_cost_ratio=min(ratio, default=1.0))


def batched_learning(quick: bool, log) -> dict:
    """The learning benchmark's one-factor sweep as a loop of single runs, in lockstep, and in lockstep
    sharded over two host CPU devices (a subprocess, ``--xla_force_host_platform_device_count=2``)."""
    runs = timed_sweeps(quick, [("serial", None), ("lockstep", None)], passes=2)
    for r in runs:
        log(f"  {r['mode']:9s} pass {r['pass_']}: {r['seconds']:.1f} s ({r['points']} points)")
    code = SHARDED_WORKER.format(bench=str(ROOT / "benchmarks"), quick=quick)
    sharded, hung = [], None
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    try:
        stdout, stderr = proc.communicate(timeout=SHARDED_TIMEOUT_S)
        if proc.returncode != 0:
            sys.stderr.write(stderr[-4000:])
            raise RuntimeError("sharded worker failed")
        sharded = json.loads(stdout.strip().splitlines()[-1])
    except subprocess.TimeoutExpired:
        cpu = [_cpu_seconds(proc.pid)]
        time.sleep(10)
        cpu.append(_cpu_seconds(proc.pid))
        proc.kill()
        proc.communicate()
        hung = dict(after_s=SHARDED_TIMEOUT_S, cpu_s_in_last_10_s=cpu[1] - cpu[0])
        log(f"  lockstep sharded over 2 host devices: not finished within {SHARDED_TIMEOUT_S} s "
            f"({hung['cpu_s_in_last_10_s']:.2f} CPU s in its last 10 s)")
    for r in sharded:
        log(f"  {r['mode']:9s} devices {r['devices']} pass {r['pass_']}: {r['seconds']:.1f} s (2 forced host devices)")
    ref = next(r for r in runs if r["mode"] == "serial" and r["pass_"] == 2)
    for r in runs + sharded:
        r["vs_serial"] = _agreement(r, ref)
    return dict(points=ref["points"], budget=30, runs=runs, sharded=sharded, sharded_hung_after_s=hung, gpu=None)


def _cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a running process (Linux ``/proc``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def cache_effect(log) -> dict:
    """``jaxrl-approx run`` on the default scenario twice with an empty persistent compilation cache."""
    import tempfile

    exe = Path(sys.executable).with_name("jaxrl-approx")
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "JAXRL_APPROX_CACHE_DIR": str(Path(tmp) / "xla")}
        env.pop("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", None)
        seconds = []
        for i in range(2):
            t = time.perf_counter()
            proc = subprocess.run([str(exe), "run", "--out", str(Path(tmp) / f"run{i}"), "--quiet"],
                                  capture_output=True, text=True, env=env)
            seconds.append(time.perf_counter() - t)
            if proc.returncode != 0:
                sys.stderr.write(proc.stderr[-4000:])
                raise RuntimeError("jaxrl-approx run failed")
            log(f"  jaxrl-approx run #{i + 1}: {seconds[-1]:.1f} s")
        size = sum(f.stat().st_size for f in (Path(tmp) / "xla").rglob("*") if f.is_file())
    return dict(first_s=seconds[0], second_s=seconds[1], speedup=seconds[0] / seconds[1], cache_mb=size / 1e6,
                load_average=list(os.getloadavg()))


def batched_report(data) -> list[str]:
    parts = []
    b = data.get("batched_learning")
    if b:
        rows = []
        for r in b["runs"] + b["sharded"]:
            ag = r["vs_serial"]
            st = r["stats"]
            how = r["mode"] + (f", sharded over {r['devices']} host devices" if r["devices"] > 1 else "")
            if r in b["sharded"]:
                how += " (subprocess with 2 forced host devices)"
            rows.append([how, r["pass_"], f"{r['seconds']:.1f}", f"{ag['max_rel_cost_diff']:.1e}",
                         f"{ag['same_trial_counts']} / {r['points']}",
                         f"{ag['best_cost_ratio']:.4f}–{ag['worst_cost_ratio']:.4f}",
                         st.get("batched_calls", "—"), st.get("single_calls", "—"), st.get("rounds", "—"),
                         f"{r['load_average'][0]:.1f}"])
        serial = {r["pass_"]: r["seconds"] for r in b["runs"] if r["mode"] == "serial"}
        best = min((r for r in b["runs"] + b["sharded"] if r["pass_"] == 2), key=lambda r: r["seconds"])
        parts += [f"## Batched learning: the learning benchmark's {b['points']}-point one-factor sweep "
                  f"(`jaxrl_approx.learning.learn_batch`, budget {b['budget']}, sequential line search)", "",
                  md_table(["how", "pass", "wall s", "max rel. cost diff vs serial", "same trial count",
                            "cost / serial cost", "batched calls", "single calls", "rounds", "load (1 min)"],
                           rows), "",
                  "- Pass 1 compiles what no earlier pass in the process did (the serial pass compiles the "
                  "single-run programs, lockstep's first pass its vmapped ones); pass 2 is warm.",
                  f"- Fastest warm pass: {best['mode']} ({best['devices']} device(s)), {best['seconds']:.1f} s against "
                  f"{serial.get(2, float('nan')):.1f} s for the loop of single runs: "
                  f"{serial.get(2, float('nan')) / best['seconds']:.2f}× (goal ≥ 4×).",
                  (f"- Sharded over 2 forced host CPU devices: the subprocess had not finished after "
                   f"{b['sharded_hung_after_s']['after_s']} s and was stopped; in its last 10 s it used "
                   f"{b['sharded_hung_after_s']['cpu_s_in_last_10_s']:.2f} CPU s (idle: wedged, as two Python "
                   f"threads running XLA:CPU programs at once were). `tests/test_batch_learning.py` shards a small "
                   f"batch on two host devices and checks it equals the unsharded one." if
                   b.get("sharded_hung_after_s") else ""),
                  "- GPU batch of ≥ 1024 problems: not measured (no GPU was lent to this project's sessions)." if not
                  b.get("gpu") else "", ""]  # fmt: skip
    c = data.get("cache")
    if c:
        parts += ["## Persistent compilation cache: `jaxrl-approx run` twice, empty cache before the first", "",
                  md_table(["first run s", "second run s", "speedup (goal ≥ 2×)", "cache MB"],
                           [[f"{c['first_s']:.1f}", f"{c['second_s']:.1f}", f"{c['speedup']:.2f}×",
                             f"{c['cache_mb']:.0f}"]]), ""]  # fmt: skip
    return parts


def report(data) -> str:
    parts = [f"# DDP throughput ({data['meta']['machine']})", ""]
    rows = [[c["problem"], c["horizon"], c["method"], c["dtype"], "yes" if c["limits"] else "no",
             f"{c['compile_s']:.2f}", f"{c['ms_per_iter']:.2f}", c["iterations"], f"{1e3 * c['solve_s']:.0f}",
             f"{c['cost']:.6f}", c["status"]] for c in data["cases"]]  # fmt: skip
    parts += ["## Single solves (warm start: the autopilot flown in the same system)", "",
              md_table(["model", "H", "method", "dtype", "limits", "compile s", "ms/iter", "iters", "solve ms",
                        "cost", "status"], rows), ""]  # fmt: skip
    parts += planar_report(data)
    parts += batched_report(data)
    if data.get("batch"):
        b = data["batch"]
        rows = [["vmap(solve)", f"{b['vmap']['solves_per_s']:.1f}", f"{b['vmap']['converged']:.2f}", ""],
                ["Python loop", f"{b['python_loop']['solves_per_s']:.1f}", f"{b['python_loop']['converged']:.2f}", ""]]
        rows += [[f"solve_batch lanes={r['lanes']} chunk={r['chunk']}", f"{r['solves_per_s']:.1f}",
                  f"{r['converged']:.2f}", "yes" if r["same_costs_as_vmap"] else "no"] for r in b["refill"]]
        parts += [f"## Batch: {b['starts']} perturbed starts, H={b['horizon']}, {b['method']}, limits", "",
                  md_table(["how", "solves/s", "converged", "same costs as vmap"], rows), "",
                  f"vmap / loop: {b['vmap_over_loop']:.2f}x; best refill / vmap: {b['refill_over_vmap']:.2f}x; "
                  f"best refill / loop: {b['refill_over_loop']:.2f}x "
                  f"(vmap lane iterations: mean {b['vmap']['iterations_mean']:.1f}, max {b['vmap']['iterations_max']})",
                  ""]  # fmt: skip
    if data.get("reference"):
        rows = []
        for r in data["reference"]:
            ip = r["ipopt"]
            ipc = f"{ip['cost_single_shooting']:.6f}" if "cost" in ip else "skipped"
            ips = f"{ip['seconds']:.2f}" if "cost" in ip else ""
            gap = lambda m, r=r: f"{100 * r[m]['gap_to_ipopt']:+.4f}%" if "gap_to_ipopt" in r[m] else ""  # noqa: E731
            rows.append([r["horizon"], r["start"], "yes" if r["limits"] else "no",
                         f"{r['ddp']['cost']:.6f}", gap("ddp"), f"{r['ddp']['seconds']:.2f}", r["ddp"]["iterations"],
                         f"{r['ilqr']['cost']:.6f}", gap("ilqr"), f"{r['ilqr']['seconds']:.2f}",
                         ipc, ips, ip.get("iterations", ""), ip.get("status", "")])  # fmt: skip
        parts += ["## DDP vs CasADi + Ipopt (approximate model, float64)", "",
                  md_table(["H", "start", "limits", "DDP cost", "vs Ipopt", "DDP s", "DDP it", "iLQR cost", "vs Ipopt",
                            "iLQR s", "Ipopt cost", "Ipopt s", "Ipopt it", "Ipopt status"], rows), ""]  # fmt: skip
    for note in data["meta"].get("notes", []):
        parts.append(f"- {note}")
    return "\n".join(parts) + "\n"


def true_ratio(cases, horizon=600) -> list[dict]:
    """DDP / iLQR time per iteration on the true simulator (float64), with and without the box."""
    out = []
    for limits in (False, True):
        pick = {c["method"]: c for c in cases if c["problem"] == "true" and c["horizon"] == horizon
                and c["dtype"] == "float64" and c["limits"] == limits}  # fmt: skip
        if {"ddp", "ilqr"} <= set(pick):
            out.append(dict(horizon=horizon, limits=limits, ddp_ms_per_iter=pick["ddp"]["ms_per_iter"],
                            ilqr_ms_per_iter=pick["ilqr"]["ms_per_iter"],
                            ratio=pick["ddp"]["ms_per_iter"] / pick["ilqr"]["ms_per_iter"]))  # fmt: skip
    return out


def planar_report(data) -> list[str]:
    parts = []
    if data.get("planar"):
        pc = data["planar"]
        chk = pc["check"]
        rows = [[c["horizon"], c["method"], "on" if c["single_kernel"] else "off (thunks)",
                 f"{c['us_per_knot_iter']:.2f}", f"{c['cpu_us_per_knot_iter']:.2f}" if "cpu_us_per_knot_iter" in c
                 else "", c["iterations"], f"{c['compile_s']:.2f}", f"{c['cost']:.9f}", c["status"],
                 f"{c['load_average'][0]:.1f}"] for c in pc["cases"]]  # fmt: skip
        parts += ["## Planar craft (`../shared/bench/planar_craft.py`, float64, hover start, no box)", "",
                  md_table(["H", "method", "single-kernel scans", "µs/knot/iter", "CPU µs/knot/iter", "iters",
                            "compile s", "cost", "status", "load (1 min)"], rows), ""]  # fmt: skip
        for h in sorted({c["horizon"] for c in pc["cases"]}):
            by = {(c["method"], c["single_kernel"]): c for c in pc["cases"] if c["horizon"] == h}
            if ("ilqr", True) in by and ("ddp", True) in by:
                il, dd = by[("ilqr", True)]["us_per_knot_iter"], by[("ddp", True)]["us_per_knot_iter"]
                parts.append(f"- H={h}: iLQR {il:.2f} µs/knot/iter (goal ≤ 1.0; crocoddyl native 0.7), full DDP "
                             f"{dd:.2f} = {dd / il:.2f}× iLQR per iteration (goal ≤ 1.5×).")
        parts.append("- JAX port checked against the NumPy original: " + (
            f"cost of a perturbed hover rollout {chk['jax_cost']:.6f} vs {chk['numpy_cost']:.6f} "
            f"(rel. diff {chk['rel_diff']:.1e})" if chk.get("checked") else chk.get("reason", "not checked")))
        parts.append("")
    if data.get("floor"):
        fl = data["floor"]
        rows = [[r["fusions"], f"{r['thunks_ns_per_step']:.0f}", f"{r['single_kernel_ns_per_step']:.0f}"]
                for r in fl["rows"]]
        parts += [f"## Per-kernel floor of XLA:CPU (scan of {fl['horizon']} steps, k dependent scalar fusions)", "",
                  md_table(["fusions per step", "thunk runtime ns/step", "single kernel ns/step"], rows), "",
                  f"- thunk runtime: {fl['ns_per_kernel_thunks']:.0f} ns per kernel launch; in one kernel "
                  f"{fl['ns_per_fusion_single_kernel']:.0f} ns per fused op.", ""]  # fmt: skip
    ratios = true_ratio(data.get("cases", []))
    if ratios:
        parts += ["## True simulator (RK4, 4 sub-steps): DDP / iLQR per iteration, H=600, float64", "",
                  md_table(["limits", "DDP ms/iter", "iLQR ms/iter", "ratio (goal ≤ 3)"],
                           [["yes" if r["limits"] else "no", f"{r['ddp_ms_per_iter']:.2f}",
                             f"{r['ilqr_ms_per_iter']:.2f}", f"{r['ratio']:.2f}"] for r in ratios]), ""]  # fmt: skip
    return parts


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="small smoke run (H=200, approx model)")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"), help="output folder")
    parser.add_argument("--repeats", type=int, default=None, help="steady-state repeats per case")
    parser.add_argument("--worker", choices=["float32"], help=argparse.SUPPRESS)
    parser.add_argument("--only", choices=["planar", "batched"],
                        help="only the planar-craft and per-kernel-floor sections, or only batched learning and the "
                             "compilation cache (either merged into the results already in --out)")
    args = parser.parse_args(argv)
    quick = args.quick
    repeats = args.repeats or (2 if quick else 3)
    horizons = (200,) if quick else (200, 600, 2000)
    problems = ("approx",) if quick else ("approx", "true")
    max_iter = 300

    def log(msg):
        print(msg, flush=True)

    if args.worker:  # float32 cases, x64 off: printed as JSON for the parent
        _configure("float32")
        cases = solve_cases("float32", horizons, problems, repeats, max_iter, lambda m: print(m, file=sys.stderr))
        print(json.dumps(cases))
        return 0

    _configure("float64")
    import jax

    t_start = time.perf_counter()
    if args.only == "batched":
        return batched_main(args, quick, log)
    log("planar craft (shared problem), single-kernel scans on and off")
    planar = dict(check=planar_check(600), cases=planar_cases((200,) if quick else (200, 600, 2000), repeats, log))
    log("per-kernel floor of XLA:CPU")
    floor = kernel_floor(600, repeats, log)
    if args.only == "planar":
        return planar_main(args, quick, planar, floor, log)
    log("float64 single solves")
    cases = solve_cases("float64", horizons, problems, repeats, max_iter, log)
    log("float32 single solves (subprocess, jax_enable_x64 off)")
    cmd = [sys.executable, __file__, "--worker", "float32", "--repeats", str(repeats)] + (["--quick"] if quick else [])
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env={**os.environ, "JAX_ENABLE_X64": "0"})
    sys.stderr.write(proc.stderr)
    if proc.returncode != 0:
        raise RuntimeError("float32 worker failed")
    cases += json.loads(proc.stdout.strip().splitlines()[-1])
    log("batch of perturbed starts")
    bat = batch(200 if quick else 600, 16 if quick else 64, "ddp", repeats, log)
    log("batched learning (the learning benchmark's one-factor sweep)")
    batched = batched_learning(quick, log)
    log("persistent compilation cache")
    cache = cache_effect(log)
    log("CasADi + Ipopt reference")
    try:
        import casadi

        reference = reference_comparison((200,) if quick else (200, 600, 2000), 1, log)
        casadi_version = casadi.__version__
    except ImportError:
        reference, casadi_version = [], None
        log("  casadi is not installed (pip install -e '.[bench]'): skipped")
    notes = [
        "single-kernel scans (jaxrl_approx.ddp): on CPU the DDP backward scan is compiled as one XLA kernel "
        "(xla_cpu_small_call) in top-level calls; 'off (thunks)' = JAXRL_APPROX_SINGLE_KERNEL=0, every fusion of a "
        "scan step its own thunk (~0.1 us each, see the per-kernel floor). The line search's rollouts (a round's "
        "step sizes side by side, core.rollout_policies) are a kernel of their own. The XLA internals this rests on, "
        "and the jax range they were tested on, are in jaxrl_approx/ddp/_xla.py (meta.fast_path).",
        "planar craft: us/knot/iter = fastest steady solve / (iterations * H); failed backward passes (mu raised) "
        "and line-search rounds are inside that time, not counted as iterations.",
        "compile s = first call minus the fastest steady call (tracing, lowering, XLA compile); ms/iter = fastest "
        "steady solve / iterations (the initial rollout included); costs and statuses are float64 unless dtype says "
        "float32.",
        "float32 runs in a subprocess with jax_enable_x64 off; each solution's us and cost dtypes are checked.",
        "Ipopt: direct multiple shooting (X, U variables, Euler defects as equalities), exact Hessian, MUMPS, "
        "tol 1e-8, warm-started from the same controls and their rollout; its cost is that of its controls rolled "
        "out in the JAX model (single shooting), 'vs Ipopt' = J_DDP / J_Ipopt - 1.",
    ]
    data = dict(
        meta=dict(machine=f"{platform.machine()} CPU, {os.cpu_count()} cores (shared)", platform=platform.platform(),
                  python=platform.python_version(), jax=jax.__version__, casadi=casadi_version,
                  commit=git_commit(), load_average=list(os.getloadavg()), quick=quick, repeats=repeats,
                  flight_s=FLIGHT_S, wall_s=None, notes=notes, fast_path=fast_path_meta()),  # fmt: skip
        planar=planar,
        floor=floor,
        true_ratio=true_ratio(cases),
        cases=cases,
        batch=bat,
        batched_learning=batched,
        cache=cache,
        reference=reference,
    )
    data["meta"]["wall_s"] = time.perf_counter() - t_start
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = "ddp_throughput_quick" if quick else "ddp_throughput"
    write_json(out / f"{name}.json", data)
    text = report(data)
    (out / f"{name}.md").write_text(text)
    log("")
    log(text)
    log(f"wrote {out / (name + '.json')} and {out / (name + '.md')} in {data['meta']['wall_s']:.0f} s")
    return 0


def planar_main(args, quick: bool, planar: dict, floor: dict, log) -> int:
    """``--only planar``: the planar-craft and per-kernel-floor sections, merged into the saved results."""
    out = Path(args.out)
    name = "ddp_throughput_quick" if quick else "ddp_throughput"
    path = out / f"{name}.json"
    data = json.loads(path.read_text()) if path.exists() else dict(meta=dict(notes=[]), cases=[])
    data["planar"], data["floor"] = planar, floor
    data["meta"]["planar_commit"] = git_commit()
    data["meta"]["planar_load_average"] = list(os.getloadavg())
    data["meta"]["fast_path"] = fast_path_meta()
    data["meta"].setdefault("machine", f"{platform.machine()} CPU, {os.cpu_count()} cores (shared)")
    out.mkdir(parents=True, exist_ok=True)
    write_json(path, data)
    text = report(data)
    (out / f"{name}.md").write_text(text)
    log("\n".join(planar_report(data)))
    log(f"wrote {path} and {out / (name + '.md')}")
    return 0


def batched_main(args, quick: bool, log) -> int:
    """``--only batched``: batched learning and the cache effect, merged into the saved results."""
    out = Path(args.out)
    name = "ddp_throughput_quick" if quick else "ddp_throughput"
    path = out / f"{name}.json"
    data = json.loads(path.read_text()) if path.exists() else dict(meta=dict(notes=[]), cases=[])
    log("batched learning (the learning benchmark's one-factor sweep)")
    data["batched_learning"] = batched_learning(quick, log)
    log("persistent compilation cache")
    data["cache"] = cache_effect(log)
    data["meta"]["batched_commit"] = git_commit()
    data["meta"]["batched_load_average"] = list(os.getloadavg())
    data["meta"].setdefault("machine", f"{platform.machine()} CPU, {os.cpu_count()} cores (shared)")
    out.mkdir(parents=True, exist_ok=True)
    write_json(path, data)
    text = report(data)
    (out / f"{name}.md").write_text(text)
    log(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
