"""Batched learning (issue 11): learn_batch in every mode equals single runs; the rendezvous; sharding; sweep."""

import os
import subprocess
import sys
import textwrap

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrl_approx as ja
import jaxrl_approx.core._lockstep as _lockstep
from jaxrl_approx import ddp
from jaxrl_approx.learning import LearningError, learn_batch

H = 20


class Drift(eqx.Module):
    """A real system the model does not know: a constant drift and a wrong gain (array fields, so the
    systems of a batch share their static structure and meet in one group)."""

    c: jax.Array
    g: jax.Array

    def __call__(self, x, u, t):
        return x + 0.1 * self.g * u + self.c


def model(x, u, t):
    return x + 0.1 * u


def running(x, u, t):
    return (x[0] - 1.0) ** 2 + 0.1 * u @ u


def terminal(x):
    return 10.0 * (x[0] - 1.0) ** 2


PROBLEM = ja.ControlProblem(model, running, terminal, jnp.zeros(1), jnp.zeros((H, 1)))
POINTS = [(0.0, 1.0), (0.02, 1.0), (0.05, 0.8), (-0.03, 1.3), (0.04, 1.1)]


def systems():
    return [ja.JaxSystem(Drift(jnp.asarray(c), jnp.asarray(g)), jnp.zeros(1), H) for c, g in POINTS]


@pytest.fixture(scope="module")
def singles():
    return [ja.learn(PROBLEM, s, budget=10, progress=False) for s in systems()]


def _same(a, b, rtol):
    assert a.trials_used == b.trials_used
    assert a.stop_reason == b.stop_reason
    np.testing.assert_allclose([t.cost for t in a.trials], [t.cost for t in b.trials], rtol=rtol)
    np.testing.assert_allclose(np.asarray(a.policy.us), np.asarray(b.policy.us), rtol=rtol, atol=1e-12)


def test_lockstep_equals_single_runs(singles):
    results, stats = learn_batch([PROBLEM] * len(POINTS), systems(), budget=10, mode="lockstep", return_stats=True)
    for a, b in zip(results, singles):
        _same(a, b, rtol=1e-9)  # a vmapped dot may sum in another order: rounding only
    assert stats["mode"] == "lockstep" and stats["batched_calls"] > 0
    # every problem took part in the batched rounds (5 workers, each iteration's calls grouped)
    assert stats["batched_calls"] >= 5 * 3


def test_serial_equals_single_runs_exactly(singles):
    results = learn_batch([PROBLEM] * len(POINTS), systems(), budget=10, mode="serial")
    for a, b in zip(results, singles):
        _same(a, b, rtol=0.0)


def test_per_problem_budgets_and_trial_accounting(singles):
    budgets = [1, 3, 10, 4, 2]
    results = learn_batch([PROBLEM] * len(POINTS), systems(), budget=budgets, mode="lockstep")
    for r, b in zip(results, budgets):
        assert r.trials_used <= b == r.budget
        assert [t.index for t in r.trials] == list(range(r.trials_used))


@pytest.mark.slow  # heavy (30-150 s on 2 shared cores): run with -m slow
def test_a_failing_problem_is_returned_or_raised_after_the_others():
    bad = ja.ControlProblem(lambda x, u, t: x * jnp.inf + u, running, terminal, jnp.ones(1), jnp.zeros((H, 1)))
    problems = [PROBLEM, bad, PROBLEM]
    out = learn_batch(problems, systems()[:3], budget=3, mode="lockstep", return_exceptions=True)
    assert isinstance(out[1], LearningError)
    assert out[0].trials_used >= 1 and out[2].trials_used >= 1
    with pytest.raises(LearningError):  # lockstep raising after the others: the rendezvous test below
        learn_batch(problems, systems()[:3], budget=3, mode="serial")


def test_bad_input_names_the_argument():
    s = systems()
    with pytest.raises(ValueError, match="one real system per problem"):
        learn_batch([PROBLEM] * 2, s[:1])
    with pytest.raises(ValueError, match="distinct objects"):
        learn_batch([PROBLEM] * 2, [s[0], s[0]])
    with pytest.raises(ValueError, match="mode must be one of"):
        learn_batch([PROBLEM], s[:1], mode="fast")
    with pytest.raises(ValueError, match="budget must be one number or one per problem"):
        learn_batch([PROBLEM] * 2, s[:2], budget=[3])
    with pytest.raises(ValueError, match="budget must be an integer"):
        learn_batch([PROBLEM], s[:1], budget=0)
    with pytest.raises(ValueError, match="devices must be"):
        learn_batch([PROBLEM], s[:1], devices="gpu")
    with pytest.raises(ValueError, match="shards a lockstep batch"):
        learn_batch([PROBLEM], s[:1], mode="serial", devices=[jax.devices()[0]] * 2)
    with pytest.raises(TypeError, match="either solver= or the flat options"):
        learn_batch([PROBLEM], s[:1], solver=ja.learning.BiasCorrectedDDP(), alphas=(1.0,))


def test_the_flat_options_of_learn_batch_warn_and_learn_what_solver_learns():
    flat_options = dict(alphas=(1.0, 0.3), patience=1000)
    with pytest.warns(DeprecationWarning, match=r"^learn_batch\(\.\.\., alphas=, patience=\.\.\.\) is deprecated; "
                                                r"use solver=BiasCorrectedDDP\.from_options\(alphas=\.\.\., "
                                                r"patience=\.\.\.\), or the parts .* \(see docs/jobs\.md\)\.$") as w:
        flat = learn_batch([PROBLEM] * 2, systems()[1:3], budget=6, **flat_options)
    assert len(w) == 1 and w[0].filename == __file__  # once, at the caller's line (not once per problem)
    assert any(t.alpha == 0.3 for r in flat for t in r.trials)  # the flat alphas flew
    solver = ja.learning.BiasCorrectedDDP.from_options(**flat_options)
    assert solver.search.alphas == (1.0, 0.3) and solver.stop.patience == 1000  # not the defaults
    parts = learn_batch([PROBLEM] * 2, systems()[1:3], budget=6, solver=solver)
    for a, b in zip(flat, parts):
        _same(a, b, rtol=1e-12)
        assert [t.alpha for t in a.trials[1:]] == [t.alpha for t in b.trials[1:]]  # pi_0 flies with alpha NaN
        np.testing.assert_allclose(a.cost, b.cost, rtol=1e-12)
    with pytest.warns(DeprecationWarning, match=r"^sweep\(\.\.\., line_serch=\.\.\.\) is deprecated; use solver="), \
            pytest.raises(TypeError, match="unknown learning option.*line_serch"):  # checked before anything flies
        ja.sweep([ja.Scenario.default()], budget=2, line_serch="parallel")


# -- the rendezvous ------------------------------------------------------------------------------------
@_lockstep.batchable
@jax.jit
def _square_sum(x, y):
    return {"s": jnp.sum(x**2) + y}


def test_batchable_outside_a_lockstep_is_the_function():
    out = _square_sum(jnp.arange(3.0), 1.0)
    assert float(out["s"]) == 6.0


def test_rendezvous_groups_by_shape_and_returns_each_its_own_slice():
    inputs = [jnp.arange(3.0) + i for i in range(4)] + [jnp.arange(5.0)]
    tasks = [lambda x=x: float(_square_sum(x, jnp.asarray(1.0))["s"]) for x in inputs]
    results, lock = _lockstep.run_workers(tasks)
    assert results == pytest.approx([float(jnp.sum(x**2)) + 1.0 for x in inputs], rel=1e-12)
    assert lock.batched_calls == 4 and lock.single_calls == 1  # the (5,) input met no other of its shape


def test_a_call_that_cannot_be_vmapped_runs_alone_with_the_right_answer():
    @_lockstep.batchable
    def host(x):  # a host round trip: concrete values only, so vmap of it fails
        return jnp.asarray(float(np.sum(np.asarray(x))))

    tasks = [lambda i=i: float(host(jnp.full(3, float(i)))) for i in range(3)]
    results, lock = _lockstep.run_workers(tasks)
    assert results == [0.0, 3.0, 6.0]
    assert lock.single_calls == 3 and lock.batched_calls == 0


def test_worker_exceptions_reach_the_caller_after_the_others_finished():
    finished = []

    def boom():
        raise RuntimeError("task failed")

    def fine():
        out = float(_square_sum(jnp.ones(2), jnp.asarray(0.0))["s"])
        finished.append(out)
        return out

    with pytest.raises(RuntimeError, match="task failed"):
        _lockstep.run_workers([boom, fine])
    assert finished == [2.0]
    out, _ = _lockstep.run_workers([fine, boom], return_exceptions=True)
    assert out[0] == 2.0 and isinstance(out[1], RuntimeError)


def test_workers_with_host_work_between_calls_meet_in_every_round():
    # each worker does a different amount of host work and a different number of calls; every round
    # batches the workers that are still running, and each gets its own answers in order
    def task(k):
        def run():
            got = []
            for step in range(k):
                _ = sum(range(1000 * (k + step)))  # host work between calls
                got.append(float(_square_sum(jnp.full(2, float(step)), jnp.asarray(float(k)))["s"]))
            return got
        return run

    results, lock = _lockstep.run_workers([task(k) for k in (1, 3, 2)])
    assert results == [[2.0 * s * s + k for s in range(k)] for k in (1, 3, 2)]
    assert lock.rounds == 3
    assert lock.batched_calls == 3 + 2 and lock.single_calls == 1  # round 3: the k=3 worker alone


def test_groups_keep_the_batch_bucket_as_workers_finish_so_each_function_compiles_once_per_bucket():
    # five workers with 5, 4, 3, 2, 1 calls: the rounds have 5, 4, 3 and 2 callers (the last a single call);
    # every vmapped group runs in the batch's bucket of 8 lanes, so one vmapped program serves them all
    @_lockstep.batchable
    @jax.jit
    def cube(x):
        return jnp.sum(x**3)

    def task(k):
        return lambda: [float(cube(jnp.full(2, float(k + s)))) for s in range(k)]

    inner = _lockstep.vmapped(cube.__wrapped_batchable__)
    results, lock = _lockstep.run_workers([task(k) for k in (5, 4, 3, 2, 1)])
    assert results == [[2.0 * (k + s) ** 3 for s in range(k)] for k in (5, 4, 3, 2, 1)]
    assert lock.lane_counts == {8} and inner._cache_size() == 1
    assert lock.batched_calls == 5 + 4 + 3 + 2 and lock.single_calls == 1
    _lockstep.run_workers([task(k) for k in (3, 2, 2, 1, 1, 1)])  # another batch of the bucket: nothing compiles
    assert inner._cache_size() == 1
    _, stats = learn_batch([PROBLEM] * 3, systems()[:3], budget=5, mode="lockstep", return_stats=True)
    assert stats["lane_counts"] == [4]


def test_a_second_lockstep_batch_with_new_values_does_not_compile_again():
    inner = _lockstep.vmapped(_square_sum.__wrapped_batchable__)
    for scale in (1.0, 2.0):
        tasks = [lambda i=i, s=scale: float(_square_sum(jnp.full(3, s * i), jnp.asarray(0.0))["s"]) for i in range(3)]
        _lockstep.run_workers(tasks)
        if scale == 1.0:
            size = inner._cache_size()
    assert inner._cache_size() == size


SHARDED = textwrap.dedent(
    """
    import os
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2 --xla_cpu_multi_thread_eigen=false"
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp, numpy as np
    import jaxrl_approx as ja
    from jaxrl_approx.learning import learn_batch
    sys_path = {path!r}
    import sys; sys.path.insert(0, sys_path)
    from test_batch_learning import PROBLEM, POINTS, systems
    assert len(jax.local_devices()) == 2
    import warnings
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        a, sa = learn_batch([PROBLEM] * 3, systems()[:3], budget=5, mode="lockstep", devices="all",
                            return_stats=True)
    assert any("several host CPU devices" in str(w.message) for w in caught), [str(w.message) for w in caught]
    b = learn_batch([PROBLEM] * 3, systems()[:3], budget=5, mode="lockstep")
    assert sa["devices"] == 2 and sa["sharded_calls"] > 0, sa
    for x, y in zip(a, b):
        assert x.trials_used == y.trials_used, (x.trials_used, y.trials_used)
        np.testing.assert_allclose([t.cost for t in x.trials], [t.cost for t in y.trials], rtol=1e-9)
    print("OK", sa["sharded_calls"])
    """
)


@pytest.mark.parametrize("name", ["solve", "eigh", "cholesky"])
def test_small_linear_algebra_is_one_matrix_per_lapack_call_under_vmap(name):
    # A batched LAPACK call splits its batch over XLA:CPU's intra-op thread pool and waits for the parts; on
    # several host devices every thread of the pool was such a wait, and the sharded craft sweep hung at 0 %
    # CPU. Under vmap, ddp.linalg loops over the batch instead (one matrix per call), with the same results.
    rng = np.random.default_rng(0)
    g = rng.random((5, 8, 8))
    a = jnp.asarray(g @ np.swapaxes(g, -1, -2) + 8 * np.eye(8))  # m = 8: past the unrolled Cholesky
    b = jnp.asarray(rng.random((5, 8)))
    cases = {"solve": (ddp.linalg.solve, jax.vmap(jnp.linalg.solve), (a, b)),
             "eigh": (ddp.linalg.eigh, jnp.linalg.eigh, (a,)),
             "cholesky": (lambda m: ddp.linalg.cholesky(m)[0], jnp.linalg.cholesky, (a,))}  # fmt: skip
    ours, reference, args = cases[name]
    text = jax.jit(jax.vmap(ours)).lower(*args).as_text()
    calls = [line for line in text.splitlines() if "custom_call @lapack" in line]
    assert calls and all("tensor<5x" not in line for line in calls), calls  # no batched LAPACK call
    for x, y in zip(jax.tree_util.tree_leaves(jax.vmap(ours)(*args)), jax.tree_util.tree_leaves(reference(*args))):
        np.testing.assert_array_equal(np.abs(x) if name == "eigh" else x, np.abs(y) if name == "eigh" else y)


@pytest.mark.slow  # heavy (30-150 s on 2 shared cores): run with -m slow
def test_sharded_lockstep_equals_unsharded_on_two_cpu_devices():
    code = SHARDED.format(path=os.path.dirname(__file__))
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.startswith("OK")


# -- the sweep ----------------------------------------------------------------------------------------
def test_sweep_rejects_bad_input():
    with pytest.raises(ValueError, match="at least one scenario"):
        ja.sweep([])
    with pytest.raises(ValueError, match=r"scenarios\[0\] must be a jaxrl_approx.Scenario"):
        ja.sweep([PROBLEM])


@pytest.mark.slow
def test_sweep_on_the_craft_serial_equals_single_runs_and_lockstep_starts_equal():
    base = ja.Scenario.default()
    scs = [base.variant(true_craft={"mass_kg": m}, name=f"mass {m}") for m in (1.1, 1.3)]
    singles = [ja.learn(sc.problem(), sc.real_system(), budget=4, progress=False) for sc in scs]
    serial = ja.sweep(scs, budget=4, mode="serial")
    assert set(serial) == set(ja.pilots.SWEEP_COLUMNS)
    assert all(len(v) == 2 for v in serial.values())
    assert serial["name"] == ["mass 1.1", "mass 1.3"]
    for i, single in enumerate(singles):
        assert serial["trials"][i] == single.trials_used
        assert serial["learned_cost"][i] == single.cost  # the serial sweep is the loop of single runs
        assert serial["improvement"][i] == pytest.approx(single.pi0_cost / single.cost, rel=1e-12)
        assert serial["error"][i] is None and serial["collision"][i] == ja.evaluate(single.trajectory, scs[i])[
            "collision"]
    lock = ja.sweep(scs, budget=4, mode="lockstep")
    for i, single in enumerate(singles):
        # the plan behind pi_0, solved in the same vmapped call for both, is the single plan to rounding;
        # the re-plan from a crashed first flight (DDP from far away, 100 iterations) amplifies rounding,
        # so later trials are not compared
        assert lock["pi0_cost"][i] == pytest.approx(single.pi0_cost, rel=1e-12)
        r = lock["result"][i]
        assert lock["trials"][i] == r.trials_used <= 4
        assert lock["learned_cost"][i] == r.cost <= r.pi0_cost
