"""The fast paths of DDP give the reference results: single-kernel scans (on by default on CPU)
against the plain thunk-per-fusion scans (``JAXRL_APPROX_SINGLE_KERNEL=0``), the second-order
term as the Hessian of ``V_x · f`` against the full Hessian tensor contracted with ``V_x``, and
no solve function compiles again for new values of the same shapes. Speed itself is measured in
``benchmarks/ddp_throughput.py``, never here."""

import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _problems import planar_craft

from jaxrl_approx import Scenario, Trajectory, ddp, fly_autopilot, rollout
from jaxrl_approx.ddp import dynamics_curvature

SWITCH = "JAXRL_APPROX_SINGLE_KERNEL"
H = 200


@pytest.fixture(scope="module")
def sc():
    return Scenario.default().variant(horizon=H, craft={"dt_s": 60.0 / H})


def fresh(fun):
    """A new callable object around ``fun``: the solve's jit cache misses, so it traces again."""
    return lambda *args: fun(*args)



def solve_both(monkeypatch, dynamics, running, terminal, x0, us0, **kw):
    out = []
    for value in ("0", "1"):
        monkeypatch.setenv(SWITCH, value)
        out.append(ddp.solve(fresh(dynamics), fresh(running), fresh(terminal), x0, us0, throw=False, **kw))
    return out


def assert_same_solution(plain, fast):
    assert int(fast.iterations) == int(plain.iterations)
    assert bool(fast.result == plain.result)
    np.testing.assert_allclose(fast.cost, plain.cost, rtol=1e-10)
    np.testing.assert_allclose(fast.us, plain.us, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(fast.K, plain.K, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("method", ["ilqr", "ddp"])
@pytest.mark.parametrize("limits", [False, True], ids=["free", "box"])
def test_single_kernel_solve_equals_plain_on_the_craft(monkeypatch, sc, method, limits):
    box = dict(lower=sc.lower, upper=sc.upper) if limits else {}
    plain, fast = solve_both(monkeypatch, sc.approx, sc.running_cost, sc.terminal_cost, sc.x0,
                             sc.initial_controls(), method=method, **box)  # fmt: skip
    assert plain.result == ddp.RESULTS.successful
    assert_same_solution(plain, fast)


@pytest.mark.slow  # ~50 s: the true simulator's one-kernel DDP compiles for ~20 s (the craft model's are in the suite)
@pytest.mark.parametrize("method", ["ilqr", "ddp"])
def test_single_kernel_solve_equals_plain_on_the_true_craft_and_planar_craft(monkeypatch, sc, method):
    us0 = fly_autopilot(sc, sc.true).us
    plain, fast = solve_both(monkeypatch, sc.true, sc.running_cost, sc.terminal_cost, sc.x0, us0, method=method)
    assert_same_solution(plain, fast)
    f, l, lf = planar_craft(100)
    hover = jnp.tile(jnp.array([9.81, 0.0]), (100, 1))
    plain, fast = solve_both(monkeypatch, f, l, lf, jnp.zeros(6), hover, method=method, max_iter=200)
    assert plain.result == ddp.RESULTS.successful
    assert_same_solution(plain, fast)


@pytest.fixture
def dumped(tmp_path):
    """The text of the modules JAX compiles while the fixture is active (``jax_dump_ir_to``)."""

    class Dump:
        def text(self):
            return "".join(p.read_text(errors="ignore") for p in tmp_path.rglob("*") if p.is_file())

    jax.config.update("jax_dump_ir_to", str(tmp_path))
    try:
        yield Dump()
    finally:
        jax.config.update("jax_dump_ir_to", "")


def test_single_kernel_improvement_equals_plain_and_the_path_is_taken(monkeypatch, sc, dumped):
    traj = fly_autopilot(sc, sc.approx)
    dirs = []
    for value in ("0", "1"):
        monkeypatch.setenv(SWITCH, value)
        dirs.append(ddp.improvement(fresh(sc.approx), sc.running_cost, sc.terminal_cost, traj, method="ilqr",
                                    mu=1e-3, lower=sc.lower, upper=sc.upper))  # fmt: skip
    assert "xla_cpu_small_call" in dumped.text()  # the top-level call took the single-kernel path
    plain, fast = dirs
    assert bool(plain.success) and bool(fast.success)
    for name in ("k", "K", "Qu_norm", "kQu", "kQuuk"):
        np.testing.assert_allclose(getattr(fast, name), getattr(plain, name), rtol=1e-9, atol=1e-12)


def test_line_search_rollouts_are_a_kernel_of_their_own(monkeypatch, dumped):
    # Both loops of an iteration, the backward pass and the line search's rollouts (its alpha_batch lanes
    # side by side), are single kernels; the solve equals the thunk path's (also box-clipped, alpha_batch 1).
    f, l, lf = planar_craft(100)
    hover = jnp.tile(jnp.array([9.81, 0.0]), (100, 1))
    monkeypatch.setenv(SWITCH, "1")
    ddp.solve(fresh(f), fresh(l), fresh(lf), jnp.zeros(6), hover, method="ilqr", max_iter=200, throw=False)
    kernels = set(re.findall(r"func\.func private @(kernel\w*)", dumped.text()))
    assert len(kernels) >= 2, kernels
    for kw in (dict(method="ilqr", alpha_batch=1),
               dict(method="ddp", lower=jnp.array([0.0, -2.0]), upper=jnp.array([12.0, 2.0]))):
        plain, fast = solve_both(monkeypatch, f, l, lf, jnp.zeros(6), hover, max_iter=200, **kw)
        assert plain.result == ddp.RESULTS.successful, kw
        assert_same_solution(plain, fast)


CAPTURED_TABLE = """
import os
import jax, numpy as np
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
from jaxrl_approx import ddp
H = 300
table = jnp.asarray(1e-3 * np.cos(np.arange(6 * H)).reshape(H, 6))  # a captured (H, 6) array: a constant

def f(x, u, t):
    th = x[2]
    step = jnp.stack([x[3], x[4], x[5], -u[0] * jnp.sin(th), u[0] * jnp.cos(th) - 9.81, u[1] / 0.5])
    return x + 0.05 * step + table[t]

ref = jnp.asarray(np.stack([np.linspace(0, 30, H + 1), np.zeros(H + 1)], axis=1))
l = lambda x, u, t: 0.5 * jnp.sum((x[:2] - ref[t]) ** 2) + 0.5e-3 * jnp.sum((u - jnp.array([9.81, 0.0])) ** 2)
lf = lambda x: 10.0 * jnp.sum((x[:2] - ref[H]) ** 2)
for switch in ("1", "0"):  # single kernels, then every scan on thunks (read when a solve is traced)
    os.environ["JAXRL_APPROX_SINGLE_KERNEL"] = switch
    for method in ("ddp", "ilqr"):
        sol = ddp.solve(lambda *a: f(*a), l, lf, jnp.zeros(6), jnp.tile(jnp.array([9.81, 0.0]), (H, 1)), method=method,
                        max_iter=200)
        ok = "successful" if sol.result == ddp.RESULTS.successful else "failed"
        print(switch, method, ok, repr(float(sol.cost)))
"""


def test_model_capturing_an_array_solves_in_one_kernel_and_as_plain():
    # XLA sank a captured array into the single kernel as a constant, and its emitter aborted the process
    # (a fatal CHECK, not an exception): full DDP on such a model killed Python. Run in a subprocess, both paths.
    run = subprocess.run([sys.executable, "-c", CAPTURED_TABLE], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    out = {(w[0], w[1]): (w[2], float(w[3])) for w in (line.split() for line in run.stdout.splitlines())}
    assert len(out) == 4, run.stdout
    for method in ("ddp", "ilqr"):
        assert out["1", method][0] == "successful" == out["0", method][0], out
        np.testing.assert_allclose(out["1", method][1], out["0", method][1], rtol=1e-9)


def test_single_kernel_only_at_top_level_and_for_plain_bodies(monkeypatch, sc, dumped):
    monkeypatch.setenv(SWITCH, "1")
    traj = fly_autopilot(sc, sc.approx)

    def under_jit(xs, us):  # a user's jit: its compile options and batching are not the package's to know
        return ddp.improvement(sc.approx, sc.running_cost, sc.terminal_cost, (xs, us), method="ilqr")

    assert "xla_cpu_small_call" not in jax.jit(under_jit).lower(traj.xs, traj.us).as_text()

    def sorted_dynamics(x, u, t):  # sort: beyond the single-kernel emitter, so the scan stays plain
        return jnp.sort(x + 0.1 * u)

    l = lambda x, u, t: 0.5 * (x @ x + u @ u)  # noqa: E731
    lf = lambda x: 0.5 * x @ x  # noqa: E731
    small = rollout(sorted_dynamics, jnp.array([1.0, 2.0]), jnp.zeros((5, 2)))
    assert bool(ddp.improvement(sorted_dynamics, l, lf, small, method="ddp").success)
    assert "xla_cpu_small_call" not in dumped.text()


def test_batched_solves_compile_and_equal_single_solves(sc):
    # Lanes of solve_batch and a user's vmap run plain scans (batched bodies are beyond the
    # single-kernel emitter); results equal the single solves.
    x0s = sc.x0[None] + jnp.array([[0.0] * 6, [0.1, 0.05, 0.0, 0.0, 0.0, 0.0], [-0.1, 0.05, 0.0, 0.05, 0.0, 0.0]])
    us0 = sc.initial_controls()
    kw = dict(method="ddp", lower=sc.lower, upper=sc.upper, max_iter=50)
    batch = ddp.solve_batch(sc.approx, sc.running_cost, sc.terminal_cost, x0s, us0, lanes=2, chunk=5, **kw)
    vmapped = jax.jit(jax.vmap(lambda x: ddp.solve(sc.approx, sc.running_cost, sc.terminal_cost, x, us0, throw=False,
                                                   **kw)))(x0s)  # fmt: skip
    for i, x0 in enumerate(x0s):
        single = ddp.solve(sc.approx, sc.running_cost, sc.terminal_cost, x0, us0, throw=False, **kw)
        np.testing.assert_allclose(batch.cost[i], single.cost, rtol=1e-9)
        np.testing.assert_allclose(vmapped.cost[i], single.cost, rtol=1e-9)
        assert int(batch.iterations[i]) == int(single.iterations) == int(vmapped.iterations[i])


# ------------------------------------------- second-order term: Hessian of V_x · f


def _random_points(key, n, m, count, scale):
    kx, ku, kv = jax.random.split(key, 3)
    xs = scale * jax.random.normal(kx, (count, n))
    us = jnp.abs(jax.random.normal(ku, (count, m))) * 5.0 + 1.0
    vs = jax.random.normal(kv, (count, n)) * 10.0
    return xs, us, vs


@pytest.mark.parametrize("model", ["approx", pytest.param("true", marks=pytest.mark.slow), "planar"])
def test_curvature_equals_full_hessian_contraction(sc, model, key):
    f = {"approx": sc.approx, "true": sc.true, "planar": planar_craft(10)[0]}[model]
    n, m = 6, 2
    xs, us, vs = _random_points(key, n, m, 8, 3.0)
    for x, u, v in zip(xs, us, vs):
        hxx, huu, hux = dynamics_curvature(f, v, x, u, jnp.array(0))
        tensor = jax.hessian(lambda z: f(z[:n], z[n:], jnp.array(0)))(jnp.concatenate([x, u]))  # (n, p, p)
        full = jnp.einsum("i,ijk->jk", v, tensor)
        scale = 1.0 + float(jnp.max(jnp.abs(full)))
        np.testing.assert_allclose(hxx, full[:n, :n], atol=1e-10 * scale, rtol=0)
        np.testing.assert_allclose(huu, full[n:, n:], atol=1e-10 * scale, rtol=0)
        np.testing.assert_allclose(hux, full[n:, :n], atol=1e-10 * scale, rtol=0)


# ------------------------------------------------------ no recompilation for new values


class _Compiles:
    def __init__(self):
        self.events = []

    def __call__(self, event, duration, **_):
        if "backend_compile" in event:
            self.events.append(event)

    def __enter__(self):
        jax.monitoring.register_event_duration_secs_listener(self)
        return self

    def __exit__(self, *exc):
        jax.monitoring.unregister_event_duration_listener(self)


def _again(call, first_args, second_args):
    first = call(*first_args)
    jax.block_until_ready(first)
    with _Compiles() as compiles:
        second = jax.block_until_ready(call(*second_args))
    return first, second, compiles.events


def test_no_solve_function_recompiles_for_new_values(sc):
    f, l, lf = sc.approx, sc.running_cost, sc.terminal_cost
    us0 = sc.initial_controls()
    x1, us1 = sc.x0 + jnp.array([0.5, 0.2, 0.01, 0.1, 0.0, 0.0]), 0.98 * us0
    lo1, hi1 = 0.9 * sc.lower, 0.95 * sc.upper

    def solve(x0, us, lo, hi, rtol):
        return ddp.solve(f, l, lf, x0, us, ddp.DDP(rtol=rtol), lower=lo, upper=hi, throw=False)

    a, b, events = _again(solve, (sc.x0, us0, sc.lower, sc.upper, 1e-10), (x1, us1, lo1, hi1, 1e-9))
    assert events == [] and float(a.cost) != float(b.cost)

    def improvement(xs, us, mu):
        return ddp.improvement(f, l, lf, (xs, us), mu=mu, lower=sc.lower, upper=sc.upper, method="ilqr")

    t0, t1 = rollout(f, sc.x0, us0), rollout(f, x1, us1)
    a, b, events = _again(improvement, (t0.xs, t0.us, 0.0), (t1.xs, t1.us, 1e-3))
    assert events == [] and float(a.kQu) != float(b.kQu)

    x0s = jnp.stack([sc.x0, x1, sc.x0 + 0.1])

    def batch(x0s, us):
        return ddp.solve_batch(f, l, lf, x0s, us, method="ilqr", lanes=2, chunk=5, max_iter=30)

    a, b, events = _again(batch, (x0s, us0), (x0s + 0.05, us1))
    assert events == [] and not np.allclose(a.cost, b.cost)

    def feasible(x0, us):
        return ddp.feasible_start(f, l, lf, x0, us, lower=sc.lower, upper=sc.upper)

    a, b, events = _again(feasible, (sc.x0, us0), (x1, us1))
    assert events == []


@pytest.mark.slow  # ~15 s of true-simulator compiles; the craft model's no-recompile test is in the suite
def test_true_craft_ddp_does_not_recompile_for_new_parameters(sc):
    us0 = fly_autopilot(sc, sc.true).us

    def solve(dyn, x0):
        return ddp.solve(dyn, sc.running_cost, sc.terminal_cost, x0, us0, method="ddp", throw=False, max_iter=3,
                         feasibility_phase=False)

    other = jax.tree_util.tree_map(lambda a: a * 1.01 if isinstance(a, jax.Array) and a.dtype == jnp.float64 else a,
                                   sc.true)  # fmt: skip
    a, b, events = _again(solve, (sc.true, sc.x0), (other, sc.x0 + 0.1))
    assert events == [] and isinstance(b.trajectory, Trajectory)
