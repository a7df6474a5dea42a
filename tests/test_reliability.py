"""Reliability: one writer per run directory, verified resumes, files that are whole and readable,
bounded loops, and bad input refused up front with the argument (or the file) named.

Each test is one defect of the reliability issue (or a family of them); ``tests/test_fault_injection.py``
kills runs and corrupts files at random.
"""

import gc
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _problems import killed_then_resumed

import jaxrl_approx as ja
from jaxrl_approx import ddp
from jaxrl_approx.core import ResourceError
from jaxrl_approx.core._files import atomic_write_bytes, json_checksum, sha256_hex
from jaxrl_approx.core._resources import ddp_bytes
from jaxrl_approx.craft.io import DataFileError, read_controls
from jaxrl_approx.systems import (
    AbstractRandomDynamics,
    BlackBoxSystem,
    JaxSystem,
    RunDirectory,
    RunDirectoryError,
    TrialRecorder,
)

H = 20
X0 = jnp.zeros(1)


def real(x, u, t):
    return x + 0.1 * u + 0.05


def cost(xs, us):
    return float(np.sum((np.asarray(xs)[:, 0] - 1.0) ** 2) + 0.1 * np.sum(np.asarray(us) ** 2))


def policy(level: float):
    return ja.Policy.open_loop(jnp.full((H, 1), level), jnp.zeros((H + 1, 1)))


class Counting(BlackBoxSystem):
    """A black-box system that counts the trials it flies."""

    def __init__(self):
        self.flown = 0
        state = {}

        def reset():
            self.flown += 1
            state["x"] = np.zeros(1)
            return state["x"]

        def step(u):
            state["x"] = state["x"] + 0.1 * u + 0.05
            return state["x"]

        super().__init__(reset, step, H)


def record(run_dir, levels=(0.5, 1.0), **kw):
    rec = TrialRecorder(JaxSystem(real, X0, H), cost, 4, run_dir=run_dir, progress=False, **kw)
    trials = rec.run([policy(a) for a in levels])
    rec.close()
    return trials


def resume(run_dir, levels=(0.5, 1.0), cost_fn=cost):
    rec = TrialRecorder(JaxSystem(real, X0, H), cost_fn, 4, run_dir=run_dir, resume=True, progress=False)
    try:
        return rec.run([policy(a) for a in levels])
    finally:
        rec.close()


# -------------------------------------------------------------------------------- the lock
def test_a_second_writer_in_the_same_process_fails_naming_the_holder(tmp_path):
    first = TrialRecorder(JaxSystem(real, X0, H), cost, 4, run_dir=tmp_path, progress=False, name="mine")
    first.run([policy(0.5)])
    holder = f"pid {os.getpid()} on {socket.gethostname()} since .* \\(mine\\)"
    with pytest.raises(RunDirectoryError, match=f"in use by another run: {holder}"):
        TrialRecorder(JaxSystem(real, X0, H), cost, 4, run_dir=tmp_path, resume=True, progress=False, name="mine")
    with pytest.raises(RunDirectoryError, match="in use by another run"):
        RunDirectory(tmp_path, "other", H, 4, resume=False)  # refused before it can clear anything
    assert len(list((tmp_path / "trials").glob("*.json"))) == 1
    first.close()
    RunDirectory(tmp_path, "mine", H, 4, resume=True).close()  # released: the run can go on


def test_the_lock_goes_with_garbage_collection(tmp_path):
    rec = TrialRecorder(JaxSystem(real, X0, H), cost, 4, run_dir=tmp_path, progress=False)
    del rec
    gc.collect()
    RunDirectory(tmp_path, "run", H, 4, resume=True).close()


HOLD = """
import sys, time
from jaxrl_approx.systems import RunDirectory
d = RunDirectory(sys.argv[1], "holder", 20, 4, resume=False)
print("held", flush=True)
time.sleep(120)
"""


def test_a_lock_held_by_another_process_and_its_stale_lock_after_a_kill(tmp_path):
    child = subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "held"
        with pytest.raises(RunDirectoryError, match=f"in use by another run: pid {child.pid} on .* \\(holder\\)"):
            RunDirectory(tmp_path, "holder", H, 4, resume=True)
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    d = RunDirectory(tmp_path, "holder", H, 4, resume=True)  # the kernel dropped the lock with the process
    assert d.stale_holder["pid"] == child.pid and d.stale_holder["name"] == "holder"
    d.close()
    assert RunDirectory(tmp_path, "holder", H, 4, resume=True).stale_holder is None  # a clean release leaves none


def test_a_stale_lock_file_of_a_dead_pid_is_taken_over(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / "run.lock").write_text(json.dumps({"pid": dead.pid, "host": socket.gethostname(),
                                                   "since": "2026-01-01T00:00:00+00:00", "name": "killed"}))
    d = RunDirectory(tmp_path, "run", H, 4, resume=False)
    assert d.stale_holder["pid"] == dead.pid and d.locked
    d.close()
    assert not d.locked


# ------------------------------------------------------------------ resume verifies what it reads
def _rewrite(path, edit):
    """Apply ``edit`` to a record and write it back with a fresh checksum (a consistent, hostile edit)."""
    rec = json.loads(path.read_text())
    rec.pop("checksum")
    edit(rec)
    path.write_text(json.dumps({**rec, "checksum": json_checksum(rec)}))


def _replace_npz(run_dir, index, change):
    """Change a trial's arrays and fix both checksums, so that only the cost check can tell."""
    npz = run_dir / "trials" / f"{index:06d}.npz"
    with np.load(npz) as z:
        arrays = {k: z[k] for k in z.files}
    change(arrays)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    npz.write_bytes(buf.getvalue())
    _rewrite(npz.with_suffix(".json"), lambda r: r.update(npz_sha256=sha256_hex(buf.getvalue())))


def _nan_states(a):
    a["xs"] = a["xs"].copy()
    a["xs"][3, 0] = np.nan


CORRUPTIONS = {
    "cost edited": (lambda d: (d / "trials/000001.json").write_text(
        (d / "trials/000001.json").read_text().replace('"cost": ', '"cost": 0.001 + 0 * ')), "000001.json"),
    "cost edited, checksum redone": (lambda d: _rewrite(d / "trials/000001.json", lambda r: r.update(cost=0.001)),
                                     "000001.json.*says cost 0.001"),
    "states scaled, checksums redone": (lambda d: _replace_npz(d, 0, lambda a: a.update(xs=a["xs"] * 1.5)),
                                        "000000.json.*says cost"),
    "states NaN, checksums redone": (lambda d: _replace_npz(d, 1, _nan_states), "000001.json.*says cost"),
    "npz truncated": (lambda d: (d / "trials/000000.npz").write_bytes((d / "trials/000000.npz").read_bytes()[:100]),
                      "000000.npz does not match the checksum"),
    "npz not a zip, checksum redone": (lambda d: _garbage_npz(d), "000000.npz is unreadable"),
    "npz without xs, checksums redone": (lambda d: _replace_npz(d, 0, lambda a: a.pop("xs")),
                                         "000000.npz has no array 'xs'"),
    "npz of another horizon": (lambda d: _replace_npz(d, 0, lambda a: a.update(xs=a["xs"][:5])),
                               "000000.npz holds arrays of the wrong shape"),
    "shared array changed": (lambda d: _first_blob(d).write_bytes(_first_blob(d).read_bytes()[:-8] + b"\x01" * 8),
                             "shared/[0-9a-f]{64}.npy does not match its name"),
    "shared array missing": (lambda d: _first_blob(d).unlink(), r"shared/[0-9a-f]{64}.npy \(named by .*000000.json\) "
                             "is unreadable"),
    "shared array named wrongly, checksum redone": (
        lambda d: _rewrite(d / "trials/000000.json", lambda r: r["shared"].update(policy_K="../../run")),
        "000000.json names a shared array '../../run', which is not a SHA-256"),
    "shared array of another horizon, names redone": (lambda d: _shared_of_another_horizon(d),
                                                      "000000.npz holds arrays of the wrong shape"),
    "record without a key": (lambda d: _rewrite(d / "trials/000000.json", lambda r: r.pop("done_at")),
                             "000000.json has no 'done_at'"),
    "record of the wrong type": (lambda d: _rewrite(d / "trials/000000.json", lambda r: r.update(label=3)),
                                 "000000.json: label = 3"),
    "record is a list": (lambda d: (d / "trials/000001.json").write_text("[1, 2]"),
                         "000001.json holds a JSON list"),
    "record truncated": (lambda d: (d / "trials/000001.json").write_text('{"index": 1, "co'),
                         "000001.json is unreadable"),
    "record without checksum": (lambda d: (d / "trials/000000.json").write_text(json.dumps({"index": 0})),
                                "000000.json has no checksum"),
    "first trial missing": (lambda d: (d / "trials/000000.json").unlink(), "missing trial 000000"),
    "run.json is a list": (lambda d: (d / "run.json").write_text("[]"), "run.json holds a JSON list"),
    "run.json edited": (lambda d: _rewrite(d / "run.json", lambda r: r.update(horizon=21)), "horizon 21"),
}


def _first_blob(d):
    return sorted((d / "trials/shared").glob("*.npy"))[0]


def _shared_of_another_horizon(d):
    buf = io.BytesIO()
    np.save(buf, np.zeros((H - 1, 1, 1)))
    data = buf.getvalue()
    (d / "trials/shared" / f"{sha256_hex(data)}.npy").write_bytes(data)
    _rewrite(d / "trials/000000.json", lambda r: r["shared"].update(policy_K=sha256_hex(data)))


def test_arrays_that_repeat_between_trials_are_stored_once_and_read_back_whole(tmp_path):
    levels = (0.5, 1.0, 0.7, 0.2)
    flown = record(tmp_path, levels=levels)  # open-loop policies: the same nominal states and (zero) gains
    shared = sorted((tmp_path / "trials/shared").glob("*.npy"))
    assert len(shared) == 2  # policy_xs and policy_K, once each for the four trials
    for i in range(len(levels)):
        rec = json.loads((tmp_path / f"trials/{i:06d}.json").read_text())
        assert sorted(rec["shared"]) == ["policy_K", "policy_xs"]
        with np.load(tmp_path / f"trials/{i:06d}.npz") as z:
            assert sorted(z.files) == ["policy_us", "us", "xs"]
    rec = TrialRecorder(JaxSystem(real, X0, H), cost, 4, run_dir=tmp_path, resume=True, progress=False)
    try:
        back = rec.restore(len(levels))  # policies rebuilt from the stored arrays, shared ones included
    finally:
        rec.close()
    for a, b in zip(flown, back):
        assert a.cost == b.cost
        for name in ("us", "xs", "K"):
            np.testing.assert_array_equal(np.asarray(getattr(a.policy, name)), np.asarray(getattr(b.policy, name)))


def _garbage_npz(d):
    data = b"not a zip file at all"
    (d / "trials/000000.npz").write_bytes(data)
    _rewrite(d / "trials/000000.json", lambda r: r.update(npz_sha256=sha256_hex(data)))


@pytest.mark.parametrize("what", sorted(CORRUPTIONS))
def test_a_corrupted_or_edited_run_is_refused_with_the_file_named(tmp_path, what):
    corrupt, match = CORRUPTIONS[what]
    record(tmp_path)
    corrupt(tmp_path)
    with pytest.raises(RunDirectoryError, match=match):
        resume(tmp_path)


def test_a_resume_with_another_objective_is_refused(tmp_path):
    record(tmp_path)
    with pytest.raises(RunDirectoryError, match="000000.json says cost .* under the current objective"):
        resume(tmp_path, cost_fn=lambda xs, us: 2 * cost(xs, us))
    assert [t.cost for t in resume(tmp_path)] == [t.cost for t in record(tmp_path / "again")]


def test_trial_files_carry_checksums(tmp_path):
    record(tmp_path)
    rec = json.loads((tmp_path / "trials/000000.json").read_text())
    assert rec["npz_sha256"] == sha256_hex((tmp_path / "trials/000000.npz").read_bytes())
    assert rec.pop("checksum") == json_checksum(rec)


def test_the_saved_state_is_verified(tmp_path):
    d = RunDirectory(tmp_path, "run", H, 4, resume=False)
    d.save_arrays("plan", {"a": np.arange(3.0)})
    d.save_state({"k": 1})
    d.save_arrays("plan", {"a": np.arange(4.0)})  # a kill here leaves the old pair intact
    d.close()
    d = RunDirectory(tmp_path, "run", H, 4, resume=True)
    assert d.load_state() == {"k": 1}
    np.testing.assert_array_equal(d.load_arrays("plan")["a"], np.arange(3.0))
    d.close()
    (plan,) = [p for p in (tmp_path / "state").glob("plan.*.npz") if p.stat().st_size == _size(np.arange(3.0))]
    plan.write_bytes(plan.read_bytes()[:-10])
    d = RunDirectory(tmp_path, "run", H, 4, resume=True)
    with pytest.raises(RunDirectoryError, match="plan.* does not match the checksum recorded in .*state.json"):
        d.load_arrays("plan")
    (tmp_path / "state/state.json").write_text("[]")
    with pytest.raises(RunDirectoryError, match="state.json holds a JSON list"):
        d.load_state()
    d.close()


def _size(a) -> int:
    buf = io.BytesIO()
    np.savez_compressed(buf, a=a)  # as the run directory stores arrays
    return len(buf.getvalue())


# ------------------------------------------------------------------------- writable, whole files
def test_an_unwritable_trials_folder_is_refused_before_anything_flies(tmp_path):
    (tmp_path / "trials").write_text("a file where the folder should be")
    system = Counting()
    with pytest.raises(RunDirectoryError, match="cannot write to .*trials.*nothing has been flown"):
        problem = ja.ControlProblem(lambda x, u, t: x + 0.1 * u, lambda x, u, t: (x[0] - 1) ** 2 + 0.1 * u @ u,
                                    lambda x: 10 * (x[0] - 1) ** 2, X0, jnp.zeros((H, 1)))
        ja.learn(problem, system, budget=3, run_dir=tmp_path, progress=False)
    assert system.flown == 0


@pytest.mark.skipif(shutil.which("chattr") is None, reason="needs chattr")
def test_a_read_only_trials_folder_is_refused_before_anything_flies(tmp_path):
    (tmp_path / "trials").mkdir()
    if subprocess.run(["chattr", "+i", str(tmp_path / "trials")], capture_output=True).returncode != 0:
        pytest.skip("chattr +i is not supported here")
    try:
        system = Counting()
        with pytest.raises(RunDirectoryError, match="cannot write to .*trials"):
            TrialRecorder(system, cost, 3, run_dir=tmp_path, progress=False)
        assert system.flown == 0
    finally:
        subprocess.run(["chattr", "-i", str(tmp_path / "trials")])


def test_orphaned_temporary_files_are_removed_on_opening(tmp_path):
    record(tmp_path)
    orphans = [tmp_path / ".run.json.ab3_x9k2.tmp", tmp_path / "trials" / ".000002.npz.q1w2e3r4.tmp"]
    for p in orphans:
        p.write_bytes(b"half a file")
    (tmp_path / "notes.tmp").write_text("not ours")
    resume(tmp_path)
    assert not any(p.exists() for p in orphans) and (tmp_path / "notes.tmp").exists()


def test_files_are_created_with_the_umask_not_0600(tmp_path):
    old = os.umask(0o022)
    try:
        record(tmp_path / "run")
        for p in (tmp_path / "run").rglob("*.*"):
            if p.is_file():
                assert oct(p.stat().st_mode & 0o777) == "0o644", p
        os.umask(0o077)
        assert oct(atomic_write_bytes(tmp_path / "private", b"x").stat().st_mode & 0o777) == "0o600"
        os.chmod(tmp_path / "private", 0o640)
        assert oct(atomic_write_bytes(tmp_path / "private", b"y").stat().st_mode & 0o777) == "0o640"  # kept
    finally:
        os.umask(old)


# ---------------------------------------------------------------------- bounded loops, options
def unactuated(x, u, t):
    return x + 0.0 * u  # f_u = 0: no μ makes the backward pass succeed


def nonconvex(x, u, t):
    return 0.5 * x @ x - 0.5 * u @ u


def test_a_backward_pass_that_always_fails_stops(tmp_path):
    args = (unactuated, nonconvex, lambda x: x @ x, jnp.ones(1), jnp.zeros((5, 1)))
    sol = ddp.solve(*args, throw=False)
    assert sol.result == ddp.RESULTS.regularisation_exhausted and int(sol.iterations) == 0
    # a factor barely above 1 would take ~1e10 passes to reach mu_max: the pass count stops it
    slow = ddp.DDP(regularisation=ddp.Regularisation(mu0=1.0, factor=1.0 + 1e-9, accelerate=False))
    t = time.perf_counter()
    sol = ddp.solve(*args, slow, throw=False)
    assert sol.result == ddp.RESULTS.regularisation_exhausted and time.perf_counter() - t < 60


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(mu_max=float("inf")), "mu_max must be a finite number"),
        (dict(mu0=10.0, mu_max=1.0), "mu0 must be <= mu_max"),
        (dict(mu_min=10.0, mu_max=1.0), "mu_min must be <= mu_max"),
        (dict(mu_factor=1.0), "mu_factor"),
        (dict(mu0=float("nan")), "mu0"),
        (dict(min_ratio=float("nan")), "min_ratio"),
        (dict(rtol=float("inf")), "rtol"),
    ],
)
def test_numeric_options_are_checked_with_the_argument_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ddp.options(**kwargs)


def test_learning_options_are_checked_with_the_argument_named():
    for kw, match in ((dict(mu_factor=1.0), "mu_factor"), (dict(mu_max=float("inf")), "mu_max"),
                      (dict(min_ratio=float("nan")), "min_ratio"), (dict(shrink=1.5), "shrink")):
        with pytest.raises(ValueError, match=match):
            ja.learning.BiasCorrectedDDP.from_options(**kw)


# ------------------------------------------------------------------------- shapes at the entries
@pytest.fixture(scope="module")
def sc():
    return ja.Scenario.default()


def test_a_state_of_the_wrong_size_is_named(sc):
    with pytest.raises(ValueError, match=r"dynamics\(x, u, t\) fails for arguments of shapes \(5,\), \(2,\)"):
        ddp.solve(sc.approx, sc.running_cost, sc.terminal_cost, sc.x0[:5], sc.hover_controls(), lower=sc.lower,
                  upper=sc.upper)
    with pytest.raises(ValueError, match=r"do x0 and the controls have the sizes the model expects"):
        ja.ControlProblem(sc.approx, sc.running_cost, sc.terminal_cost, sc.x0[:5], sc.hover_controls())
    with pytest.raises(ValueError, match=r"dynamics\(x, u, t\) fails for arguments of shapes \(7,\)"):
        JaxSystem(sc.approx, jnp.zeros(7), 10, lower=sc.lower, upper=sc.upper)
    with pytest.raises(ValueError, match=r"returned shape \(6,\) for a state of shape \(7,\)"):
        ddp.solve(lambda x, u, t: sc.approx(x[:6], u, t), sc.running_cost, sc.terminal_cost, jnp.zeros(7),
                  sc.hover_controls())


def test_controls_of_the_wrong_count_are_named(sc):
    one = jnp.full((sc.horizon, 1), 9.0)
    with pytest.raises(ValueError, match=r"us0 has 1 control\(s\) per step but lower has 2"):
        ddp.solve(sc.approx, sc.running_cost, sc.terminal_cost, sc.x0, one, lower=sc.lower, upper=sc.upper)
    with pytest.raises(ValueError, match=r"us0 has 1 control\(s\) per step"):
        ja.ControlProblem(sc.approx, sc.running_cost, sc.terminal_cost, sc.x0, one, sc.lower, sc.upper)
    wrong = ja.Policy.open_loop(one, jnp.zeros((sc.horizon + 1, 6)))
    with pytest.raises(ValueError, match=r"policy.us has 1 control\(s\) per step"):
        ja.rollout_policy(sc.approx, sc.x0, wrong, sc.lower, sc.upper)
    with pytest.raises(ValueError, match=r"the policy has 1 control\(s\) per step but the system's box has 2"):
        sc.real_system().run([wrong])
    box = BlackBoxSystem(lambda: np.zeros(6), lambda u: np.zeros(6), sc.horizon, lower=sc.lower, upper=sc.upper)
    with pytest.raises(ValueError, match="the system's box has 2"):
        box.run([wrong])


def test_functions_returning_the_wrong_shape_are_named():
    x0, us0 = jnp.zeros(2), jnp.zeros((5, 1))
    good_f, good_l, good_lf = (lambda x, u, t: x + u[0]), (lambda x, u, t: x @ x + u @ u), (lambda x: x @ x)
    cases = [
        ((lambda x, u, t: jnp.concatenate([x, u]), good_l, good_lf), r"dynamics\(x, u, t\) returned shape \(3,\)"),
        ((good_f, lambda x, u, t: x * 2, good_lf), r"running_cost\(x, u, t\) must return a scalar, got shape \(2,\)"),
        ((good_f, good_l, lambda x: x), r"terminal_cost\(x\) must return a scalar"),
        ((lambda x, u: x, good_l, good_lf), r"dynamics\(x, u, t\) fails for arguments of shapes .*TypeError"),
        ((good_f, good_l, lambda x: (x @ x, x)), r"terminal_cost\(x\) must return one array"),
    ]
    for (f, l, lf), match in cases:
        with pytest.raises(ValueError, match=match):
            ddp.solve(f, l, lf, x0, us0)
        with pytest.raises(ValueError, match=match):
            ja.ControlProblem(f, l, lf, x0, us0)
    with pytest.raises(ValueError, match=r"policy.K must have shape \(H, m, n\) = \(5, 1, 2\)"):
        ja.rollout_policy(good_f, x0, ja.Policy(us=us0, xs=jnp.zeros((6, 2)), K=jnp.zeros((5, 2, 2))))
    with pytest.raises(ValueError, match=r"crashed\(x\) must return one boolean"):
        JaxSystem(good_f, x0, 5, crashed=lambda x: x > 0)
    with pytest.raises(ValueError, match="reset\\(\\) returned a non-finite state"):
        BlackBoxSystem(lambda: np.full(1, np.nan), lambda u: np.zeros(1), H).run([policy(0.0)])


def test_a_float32_start_and_a_float64_model_solve_in_float64_and_a_narrowing_model_is_named():
    # an observation from a Gymnasium environment is float32; a model whose parameters are float64 arrays
    # returns float64 for it: the problem, the solve and learning run in float64 instead of failing in a scan
    gain = jnp.array(0.5, jnp.float64)  # a float64 parameter (x64 is on in the tests)
    f = lambda x, u, t: x + gain * u  # noqa: E731
    l, lf = (lambda x, u, t: (x - 1.0) @ (x - 1.0) + 0.1 * u @ u), (lambda x: 10.0 * (x - 1.0) @ (x - 1.0))
    x0, us0 = np.zeros(1, np.float32), np.zeros((8, 1), np.float32)
    problem = ja.ControlProblem(f, l, lf, x0, us0, lower=np.full(1, -2.0, np.float32), upper=np.full(1, 2.0,
                                                                                                      np.float32))
    assert {a.dtype for a in (problem.x0, problem.us0, problem.lower, problem.upper)} == {jnp.dtype("float64")}
    sol = ddp.solve(f, l, lf, jnp.asarray(x0), jnp.asarray(us0))
    assert sol.xs.dtype == sol.us.dtype == jnp.float64 and bool(sol.success)
    reference = ddp.solve(f, l, lf, jnp.zeros(1), jnp.zeros((8, 1)))
    np.testing.assert_allclose(sol.us, reference.us, rtol=0, atol=1e-12)  # the same solve as from float64
    real = lambda x, u, t: x + 0.7 * u  # noqa: E731
    result = ja.learn(problem, JaxSystem(real, x0, 8), budget=4, progress=False)
    assert result.trials_used >= 2 and result.cost < result.trials[0].cost  # it learned, in float64
    assert result.policy.us.dtype == jnp.float64
    warm = ja.ControlProblem(f, l, lf, x0, sol)  # a Solution as the guess: its counts and status stay integers
    assert warm.us0.us.dtype == jnp.float64 and int(warm.us0.iterations) == int(sol.iterations)
    assert bool(warm.us0.result == ddp.RESULTS.successful)
    batch = ddp.solve_batch(f, l, lf, np.zeros((3, 1), np.float32), us0)
    assert batch.us.dtype == jnp.float64 and bool(np.all(batch.success))
    np.testing.assert_allclose(batch.us[0], reference.us, rtol=0, atol=1e-12)
    narrowing = lambda x, u, t: (x + gain * u).astype(jnp.float32)  # noqa: E731
    for call in (lambda: ddp.solve(narrowing, l, lf, jnp.zeros(1), jnp.zeros((8, 1))),
                 lambda: ddp.solve_batch(narrowing, l, lf, jnp.zeros((2, 1)), jnp.zeros((8, 1))),
                 lambda: ja.ControlProblem(narrowing, l, lf, jnp.zeros(1), jnp.zeros((8, 1)))):
        match = r"returns float32 for a state of float64 .* jnp.asarray\(x_next, x.dtype\)"
        with pytest.raises(ValueError, match=match):
            call()


def test_a_real_system_whose_dynamics_narrow_the_state_to_float32_is_named_before_it_flies():
    # under x64 the state is float64; a step that returns float32 failed inside the rollout's scan ("carry input
    # and carry output must have equal types"), with or without a box, through run and through fly
    assert jax.config.read("jax_enable_x64")
    narrowing = lambda x, u, t: (x + u).astype(jnp.float32)  # noqa: E731
    match = r"JaxSystem: dynamics\(x, u, t\) returns float32 for a state of float64 .* jnp.asarray\(x_next, x.dtype\)"
    policy = ja.Policy.open_loop(jnp.full((5, 2), 0.1), jnp.zeros((6, 2)))
    with pytest.raises(ValueError, match=match):
        JaxSystem(narrowing, np.zeros(2), 5, lower=-np.ones(2), upper=np.ones(2))  # the box gives m: at once
    boxless = JaxSystem(narrowing, np.zeros(2), 5)  # m is known once a policy comes
    for fly in (lambda: boxless.run([policy]), lambda: boxless.fly(lambda x, t: jnp.full(2, 0.1))):
        with pytest.raises(ValueError, match=match):
            fly()
    keeping = JaxSystem(lambda x, u, t: jnp.asarray(x + u, x.dtype), np.zeros(2), 5)  # the fix the message gives
    for outcome in (keeping.run([policy])[0], keeping.fly(lambda x, t: jnp.full(2, 0.1))):
        assert outcome.xs.dtype == np.float64
        np.testing.assert_allclose(outcome.xs[-1], [0.5, 0.5], rtol=0, atol=1e-12)


# ---------------------------------------------------------------------- resources, up front
def test_a_horizon_too_large_for_memory_is_refused_with_the_estimate():
    n, horizon = 200, 100_000  # ~580 GB of DDP arrays; the start state and controls are small
    assert ddp_bytes(horizon, n, 1) > 500e9
    x0, us0 = jnp.zeros(n), jnp.zeros((horizon, 1))
    f, l, lf = (lambda x, u, t: x + u[0]), (lambda x, u, t: x @ x + u @ u), (lambda x: x @ x)
    t = time.perf_counter()
    with pytest.raises(ResourceError, match=r"horizon 100,000 .* needs about .* GiB of memory but only .* GiB"):
        ddp.solve(f, l, lf, x0, us0)
    with pytest.raises(ResourceError, match="GiB"):
        ja.ControlProblem(f, l, lf, x0, us0)
    with pytest.raises(ja.ScenarioError, match=r"'horizon' = 100,000,000: .* needs about .* GiB"):
        ja.Scenario.from_config({"horizon": 10**8})
    assert time.perf_counter() - t < 30  # refused, not attempted


# ------------------------------------------------------------------------- scenario and files
@pytest.mark.parametrize(
    "override, match",
    [
        ({"costs": {"clearance": {"weight": float("nan")}}}, "'costs.clearance.weight' must be a finite number"),
        ({"costs": {"tracking": {"w_pos": -1.0}}}, "'costs.tracking.w_pos' must be a finite number in \\[0"),
        ({"costs": {"effort": {"weights": [0.1, 1.0, 2.0]}}}, "'costs.effort.weights' must be a list of 2"),
        ({"costs": {"effort": {"weights": [0.1, -1.0]}}}, "'costs.effort.weights\\[1\\]'"),
        ({"costs": {"landing": {"w_pos": "200"}}}, "'costs.landing.w_pos' must be a number"),
        ({"costs": {"clearance": {"sharpness_per_m": 0.0}}}, "'costs.clearance.sharpness_per_m'"),
        ({"true_craft": {"saturation": 5.0}}, "'true_craft.saturation' must be a finite number in \\(0, 1\\]"),
        ({"true_craft": {"saturation": 0.0}}, "'true_craft.saturation'"),
        ({"true_craft": {"substeps": 0}}, "'true_craft.substeps' must be an integer >= 1"),
        ({"true_craft": {"mismatch": -1.0}}, "'true_craft.mismatch'"),
        ({"true_craft": {"misalignment_m": float("inf")}}, "'true_craft.misalignment_m'"),
        ({"craft": {"misalignment_m": float("nan")}}, "'craft.misalignment_m' must be a finite number"),
        ({"craft": {"mass_kg": True}}, "'craft.mass_kg' must be a number"),
        ({"craft": {"thrust_max_N": 8.0}}, "'craft.thrust_max_N' = 8 N is not above the model's hover thrust"),
        ({"true_craft": {"mass_kg": 2.5}}, "the real craft cannot hover: its weight .* 24.5"),
        ({"true_craft": {"saturation": 0.4}}, "the real craft cannot hover"),
        ({"waypoints": {"t_s": [0.0, 30.0, 60.0], "xy_m": [[5.0, 0.7], [100.0, 20.0], [250.0, 18.7]]}},
         "'waypoints.xy_m\\[1\\]' = \\[100.0, 20.0\\] puts the hull inside the deck"),
        ({"name": 5}, "'name' must be a string"),
    ],
)
def test_every_scenario_value_is_checked_with_the_key_named(override, match):
    with pytest.raises(ja.ScenarioError, match=match):
        ja.Scenario.from_config(override)


def test_a_nan_in_any_number_of_the_craft_or_costs_is_refused_by_name():
    cfg = ja.default_config()
    names = []
    for section in ("craft", "true_craft", *(f"costs.{k}" for k in cfg["costs"])):
        table = cfg
        for part in section.split("."):
            table = table[part]
        names += [(section, k) for k, v in table.items() if isinstance(v, (int, float, list))]
    assert len(names) > 25
    for section, key in names:
        bad = {}
        leaf = bad
        for part in section.split("."):
            leaf = leaf.setdefault(part, {})
        value = ja.default_config()
        for part in section.split("."):
            value = value[part]
        leaf[key] = [float("nan")] * len(value[key]) if isinstance(value[key], list) else float("nan")
        with pytest.raises(ja.ScenarioError, match=f"'{section}.{key}"):
            ja.Scenario.from_config(bad)


def test_cost_terms_refuse_bad_weights_from_python():
    with pytest.raises(ValueError, match="w_theta must be finite and >= 0"):
        ja.craft.TrackingCost(ja.Scenario.default().reference, w_theta=-1.0)
    with pytest.raises(ValueError, match=r"weights must have shape \(2,\)"):
        ja.craft.EffortCost(jnp.zeros(2), weights=(1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="saturation must be in \\(0, 1\\]"):
        ja.craft.TrueCraftParams(saturation=1.5)


@pytest.mark.parametrize("field, hint", [("9_0", "digit separators"), ("٩", "not a number"), ("1e", "not a number"),
                                         ("infinity", "not finite"), ("1e999", "not finite")])
def test_control_files_take_plain_numbers_only(tmp_path, field, hint):
    p = tmp_path / "c.dat"
    p.write_text(f"# dt_s = 0.1\n0 9 0\n0.1 {field} 0\n")
    with pytest.raises(DataFileError, match=f"line 3: thrust_N = '{field}' .*{hint}"):
        read_controls(p)
    p.write_text("# dt_s = 1_0\n0 9 0\n")
    with pytest.raises(DataFileError, match="line 1: header dt_s"):
        read_controls(p)


# ------------------------------------------------- a resumed run reports every trial it recorded
def _lq():
    """A small linear problem whose input gain is learnable and whose real system has a push the gain cannot
    explain: pi0, then a re-plan of the fitted model that flies worse and is rejected, then line searches."""
    import equinox as eqx

    a, b_model, b_true = jnp.array([[1.0, 0.1], [0.0, 1.0]]), jnp.array([[0.005], [0.1]]), jnp.array([[0.008], [0.16]])
    goal = jnp.array([1.0, 0.0])

    class GainModel(eqx.Module):
        gain: object

        def __call__(self, x, u, t):
            return a @ x + self.gain * b_model @ u

    def pushed(x, u, t):
        return a @ x + b_true @ u + jnp.array([0.0, 0.05]) * jnp.sin(0.3 * t)

    problem = ja.ControlProblem(GainModel(jnp.asarray(1.0)), lambda x, u, t: (x - goal) @ (x - goal) + 0.1 * u @ u,
                                lambda x: 10.0 * (x - goal) @ (x - goal), jnp.zeros(2), jnp.zeros((30, 1)),
                                learnable=lambda m: m.gain)
    return problem, JaxSystem(pushed, jnp.zeros(2), 30)


def _counts(res) -> tuple:
    return (res.trials_used, len(res.trials), res.stop_reason, [t.label for t in res.trials],
            [t.accepted for t in res.trials], [row["trials"] for row in res.history], res.cost)


@pytest.mark.parametrize("budget", [2, 4])
def test_a_resumed_run_reports_every_trial_it_recorded(tmp_path, budget, monkeypatch):
    # budget 2: pi0, then a rejected re-plan with nothing left for the line search; the saved state counted 1
    # trial of 2, so a resume reported 1 while trial 000001 stayed on disk (issue 36, item 1)
    problem, system = _lq()
    whole = ja.learn(problem, system, budget=budget, progress=False, run_dir=tmp_path / "whole")
    assert whole.trials[1].label == "replan" and not whole.trials[1].accepted
    again = ja.learn(problem, system, budget=budget, progress=False, run_dir=tmp_path / "whole", resume=True)
    assert _counts(again) == _counts(whole)
    saved = json.loads((tmp_path / "whole" / "state" / "state.json").read_text())["state"]["learn_state"]
    assert saved["trials"] == whole.trials_used == len(list((tmp_path / "whole" / "trials").glob("*.json")))
    for killed_at in range(whole.trials_used):  # killed just after each recorded trial, then resumed
        resumed = killed_then_resumed(monkeypatch, lambda: system, tmp_path / f"killed{killed_at}", killed_at,
                                       problem=problem, budget=budget)
        assert _counts(resumed) == _counts(whole), f"killed after trial {killed_at}"


class _PushedByGusts(AbstractRandomDynamics):
    """``_lq``'s real system with a gust on the velocity at every step, drawn from the trial's key."""

    def realise(self, key):
        a, b = jnp.array([[1.0, 0.1], [0.0, 1.0]]), jnp.array([[0.008], [0.16]])
        gusts = 0.02 * jax.random.normal(key, (30,))
        return lambda x, u, t: a @ x + b @ u + jnp.array([0.0, 0.05 * jnp.sin(0.3 * t) + gusts[t]])


def _keys(res) -> list:
    return [(t.label, t.key) for t in res.trials]


def test_a_resumed_noisy_run_flies_the_draws_the_uninterrupted_run_flew(tmp_path, monkeypatch):
    # the system drew its keys from a stream that a resume restarted at its seed: a run killed after trial k and
    # resumed flew its later trials in other gusts than the run it continued (and so learned something else)
    problem, _ = _lq()
    system = JaxSystem(_PushedByGusts(), jnp.zeros(2), 30, seed=5)
    whole = ja.learn(problem, system, budget=10, progress=False, run_dir=tmp_path / "whole")
    assert len({t.key for t in whole.trials}) == whole.trials_used == 10  # every trial a fresh draw
    assert all(t.stream is not None for t in whole.trials)
    for killed_at in (0, 2, 4, 5):  # after pi0, within the repeated flights of a policy, later
        resumed = killed_then_resumed(monkeypatch, lambda: JaxSystem(_PushedByGusts(), jnp.zeros(2), 30, seed=5),
                                       tmp_path / f"killed{killed_at}", killed_at, problem=problem, budget=10)
        assert _keys(resumed) == _keys(whole), f"killed after trial {killed_at}"
        assert _counts(resumed) == _counts(whole), f"killed after trial {killed_at}"


def test_the_recorder_sets_the_stream_back_when_it_replays_or_restores(tmp_path):
    def gusty():
        return JaxSystem(_PushedByGusts(), jnp.zeros(2), 30, seed=1)

    two = lambda *levels: [ja.Policy.open_loop(jnp.full((30, 1), a), jnp.zeros((31, 2))) for a in levels]  # noqa: E731
    trace = lambda x, u: float(np.sum(np.asarray(x) ** 2))  # noqa: E731
    rec = TrialRecorder(gusty(), trace, 6, run_dir=tmp_path, progress=False)
    flown = rec.run(two(0.1, 0.2)) + rec.run(two(0.3)) + rec.run(two(0.4, 0.5))
    rec.close()
    assert flown[0].stream == flown[1].stream == (0, 1)  # PRNGKey(1): where the stream stood before the batch
    assert flown[2].stream != flown[0].stream and flown[2].key not in (flown[0].key, flown[1].key)
    replayed = TrialRecorder(gusty(), trace, 6, run_dir=tmp_path, resume=True, progress=False)
    again = replayed.run(two(0.1, 0.2)) + replayed.run(two(0.3))  # replayed from the folder
    assert replayed.system.stream == flown[3].stream  # where the uninterrupted run's stream stood next
    assert [t.key for t in again] == [t.key for t in flown[:3]]
    replayed.close()
    for first in (2, 3):  # restored without replaying (as the learning loop restores finished iterations)
        rec = TrialRecorder(gusty(), trace, 6, run_dir=tmp_path, resume=True, progress=False)
        rec.restore(first)
        later = rec.run(two(0.3)) if first == 2 else []
        later += rec.run(two(0.4, 0.5))
        assert [t.key for t in later] == [t.key for t in flown[first:]]
        assert [t.stream for t in later] == [t.stream for t in flown[first:]]
        rec.close()
    with pytest.raises(ValueError, match="stream: this JaxSystem's dynamics are deterministic"):
        JaxSystem(real, X0, H).stream = (0, 1)


# ------------------------------------------- a resume checks what it resumes against (issue 36, item 4)
def test_a_resume_on_other_real_dynamics_another_x0_or_a_smaller_budget_is_refused(tmp_path):
    record(tmp_path)
    other = (JaxSystem(lambda x, u, t: x + 0.1 * u + 0.06, X0, H), r"its step 0 went to \[0.1\], these dynamics give "
             r"\[0.11\] \(other real dynamics\)")
    moved = (JaxSystem(real, X0 + 0.5, H), r"it starts at \[0.0\], this system at \[0.5\] \(another x0\)")
    for system, match in (other, moved):
        rec = TrialRecorder(system, cost, 4, run_dir=tmp_path, resume=True, progress=False)
        with pytest.raises(RunDirectoryError, match="000000.json was not flown on this real system: " + match):
            rec.run([policy(0.5)])
        rec.close()
    with pytest.raises(RunDirectoryError, match="holds 2 recorded trials, more than the budget of 1"):
        TrialRecorder(JaxSystem(real, X0, H), cost, 1, run_dir=tmp_path, resume=True, progress=False)
    assert [t.cost for t in resume(tmp_path)] == [t.cost for t in record(tmp_path / "again")]  # the same: resumed


def test_learn_resumed_on_other_real_dynamics_is_refused_not_the_old_result(tmp_path):
    problem, system = _lq()
    ja.learn(problem, system, budget=3, progress=False, run_dir=tmp_path)
    other = JaxSystem(lambda x, u, t: system.dynamics(x, u, t) + 1e-3, jnp.zeros(2), 30)
    with pytest.raises(RunDirectoryError, match="not flown on this real system: its step 0"):
        ja.learn(problem, other, budget=3, progress=False, run_dir=tmp_path, resume=True)


# ------------------------------------------------------ every size checked up front (issue 36, item 6)
def test_sizes_that_cannot_fit_in_memory_are_refused_up_front():
    from jaxrl_approx.core import ResourceError

    with pytest.raises(ResourceError, match="max_iter = 1,000,000,000,000 .* lower max_iter"):
        ddp.DDP(max_iter=10**12)  # hung at 0 % CPU
    with pytest.raises(ResourceError, match="max_iter = 1,000,000,000 "):
        ddp.ILQR(max_iter=10**9)  # a raw 48 GB RESOURCE_EXHAUSTED
    assert ddp.DDP(max_iter=10**5).max_iter == 10**5
    with pytest.raises(ResourceError, match="budget = 99,999,999,999,999,999,999 real trials .* lower budget"):
        TrialRecorder(JaxSystem(real, X0, H), cost, 99999999999999999999, progress=False)
    sc = ja.Scenario.from_file("tests/data/hop.toml")
    with pytest.raises(ja.ScenarioError, match=r"substeps must be an integer .* in \[1, 256\], got 1000000000"):
        sc.variant(true_craft={"substeps": 10**9})
    assert sc.variant(true_craft={"substeps": 256}).true.true.substeps == 256
    keys = np.broadcast_to(np.zeros(2, np.uint32), (10**8, 2))  # no memory of its own
    with pytest.raises(ResourceError, match="budget = 100,000,000 real trials"):
        ja.pilots.held_out(policy(0.5), ja.ControlProblem(real, lambda x, u, t: x @ x, lambda x: x @ x, X0,
                                                          jnp.zeros((H, 1))), JaxSystem(real, X0, H), keys)
    with pytest.raises(ValueError, match="held_out needs at least one key"):
        ja.pilots.held_out(policy(0.5), None, JaxSystem(real, X0, H), np.zeros((0, 2), np.uint32))


def test_a_black_box_step_that_never_returns_times_out():
    import threading

    from jaxrl_approx.systems import StepTimeout

    never = threading.Event()
    state = {}

    def reset():
        state["t"] = 0
        return np.zeros(1)

    def step(u):
        state["t"] += 1
        if state["t"] == 3:
            never.wait()  # hangs for ever
        return np.full(1, 0.1 * state["t"])

    box = BlackBoxSystem(reset, step, H, step_timeout=0.2)
    t = time.perf_counter()
    with pytest.raises(StepTimeout, match=r"step\(u\) did not return within step_timeout=0.2 s"):
        box.run([policy(0.5)])
    assert time.perf_counter() - t < 30
    with pytest.raises(StepTimeout, match="unusable"):
        box.run([policy(0.5)])
    never.set()
    timed, plain = Counting(), Counting()
    timed = BlackBoxSystem(timed._reset, timed._step, H, step_timeout=5.0)
    (a,), (b,) = timed.run([policy(0.5)]), plain.run([policy(0.5)])
    np.testing.assert_array_equal(a.xs, b.xs)
    with pytest.raises(ValueError, match="step_timeout"):
        BlackBoxSystem(reset, step, H, step_timeout=0.0)


# -------------------------------------- silent wrong results and raw tracebacks (issue 36, items 7 and 8)
@pytest.mark.parametrize("make", ["jax", "black_box"])
def test_an_empty_or_nan_box_and_complex_numbers_are_refused(make):
    def build(**box):
        if make == "jax":
            return JaxSystem(real, X0, H, **box)
        return BlackBoxSystem(lambda: np.zeros(1), lambda u: np.zeros(1), H, **box)

    with pytest.raises(ValueError, match=r"lower > upper at index \[0\] \(1 > -1\): the box is empty there"):
        build(lower=jnp.ones(1), upper=-jnp.ones(1))  # learned to 38.7 against 2.96
    with pytest.raises(ValueError, match=r"lower > upper at index \[3, 0\]"):
        build(lower=jnp.zeros(1), upper=jnp.ones((H, 1)).at[3].set(-1.0))
    with pytest.raises(ValueError, match=r"lower holds NaN at \[0\]; give a number \(-inf for no bound\)"):
        build(lower=jnp.full(1, jnp.nan), upper=jnp.ones(1))  # stopped as nonfinite_trial, naming nothing
    with pytest.raises(ValueError, match="upper must be real numbers"):
        build(upper=np.ones(1) + 1j)
    assert build(lower=-jnp.ones(1), upper=jnp.ones(1)).lower.tolist() == [-1.0]


def test_a_float_crash_test_a_complex_start_and_a_complex_step_are_refused():
    with pytest.raises(ValueError, match="crashed\\(x\\) must return a boolean .* got float64"):
        JaxSystem(real, X0, H, crashed=lambda x: x[0] - 0.3)  # every trial 'crashed' at step 0
    with pytest.raises(ValueError, match="x0 must be real numbers, got complex"):
        JaxSystem(real, X0 + 1j, H)
    box = BlackBoxSystem(lambda: np.zeros(1), lambda u: np.zeros(1) + 1j, H)
    with pytest.raises(ValueError, match="step\\(u\\) returned a complex state at step 0"):
        box.run([policy(0.5)])
    with pytest.raises(TypeError, match="BlackBoxSystem.run takes a list of policies .* got an item of type ndarray"):
        box.run([np.zeros((H, 1))])


def test_costs_that_are_complex_or_integer_are_refused_by_name():
    f, lf = (lambda x, u, t: x + u), (lambda x: x @ x)
    with pytest.raises(ValueError, match="running_cost\\(x, u, t\\) returns complex128; it must return a real cost"):
        ja.ControlProblem(f, lambda x, u, t: (x @ x + u @ u) * (1 + 1j), lf, X0, jnp.zeros((H, 1)))
    with pytest.raises(ValueError, match="terminal_cost\\(x\\) returns int"):
        ja.ControlProblem(f, lambda x, u, t: x @ x, lambda x: jnp.sum(x > 0), X0, jnp.zeros((H, 1)))
    with pytest.raises(ValueError, match="dynamics\\(x, u, t\\) returns complex128"):
        ja.ControlProblem(lambda x, u, t: x + u * 1j, lambda x, u, t: x @ x, lf, X0, jnp.zeros((H, 1)))


def test_learn_with_something_else_than_a_system_or_a_learning_solver_is_a_clear_type_error():
    problem = ja.ControlProblem(real, lambda x, u, t: (x[0] - 1) ** 2 + 0.1 * u @ u, lambda x: (x[0] - 1) ** 2, X0,
                                jnp.zeros((H, 1)))
    with pytest.raises(TypeError, match="real system must be a JaxSystem, BlackBoxSystem or GymnasiumSystem .* got "
                                        "object"):
        ja.learn(problem, object(), budget=2, progress=False)
    with pytest.raises(TypeError, match=r"solver must be a jaxrl_approx.learning.BiasCorrectedDDP, got DDP \(a DDP "
                                        r"solver is the plan's: BiasCorrectedDDP\(plan=Plan\(solver=DDP\(...\)\)\)\)"):
        ja.learn(problem, JaxSystem(real, X0, H), budget=2, progress=False, solver=ddp.DDP())


def test_a_discrete_gymnasium_environment_is_refused():
    gym = pytest.importorskip("gymnasium")
    env = gym.make("CartPole-v1")
    with pytest.raises(ValueError, match="action space is Discrete\\(2\\): DDP needs continuous actions"):
        ja.GymnasiumSystem(env, lambda o: o, lambda u: int(u[0] > 0), 100)
    env.close()


@pytest.mark.parametrize("text, match", [
    ('{"name": "a", "name": "b"}', "the key 'name' appears twice in one object"),
    ("[" * 100000 + "]" * 100000, "nested too deeply"),
    ('{"name": "hop\\n# injected heading"}', "'name' must be one printable line"),
])
def test_json_scenarios_that_json_reads_wrongly_are_refused(tmp_path, text, match):
    path = tmp_path / "s.json"
    path.write_text(text)
    with pytest.raises(ja.ScenarioError, match=match):
        ja.Scenario.from_file(path)


def test_a_scenario_file_that_is_not_utf8_is_named(tmp_path):
    path = tmp_path / "s.toml"
    path.write_bytes(b'name = "caf\xe9"\n')
    with pytest.raises(ja.ScenarioError, match=f"scenario file '{path}' is not UTF-8 text \\(byte 11"):
        ja.Scenario.from_file(path)


def test_report_json_of_one_held_out_key_has_no_infinity():
    from jaxrl_approx import report
    from jaxrl_approx.pilots import HeldOut

    sc = ja.Scenario.from_file("tests/data/hop.toml").variant(wind={"level": "light"})
    traj = ja.Trajectory(xs=np.zeros((121, 6)), us=np.zeros((120, 2)))
    pilot = ja.PilotResult("oracle", None, 1.0, traj, [])
    one = HeldOut(costs=np.array([2.0]), crashed=np.array([False]), flights=[traj.xs], keys=np.zeros((1, 2)))
    doc = report.as_json(ja.Comparison(sc, {"oracle": pilot}, {"oracle": {}}, {"oracle": one}))
    text = json.dumps(doc, allow_nan=False)  # raised: Infinity is not JSON
    assert json.loads(text)["methods"]["oracle"]["expected_cost_ci95"] == [None, None]


# --------------------------------------------------------------- unclear messages (issue 36, item 9)
@pytest.mark.parametrize("override, match", [
    ({"deck": {"vertices": [[-20.0, 0.0], [12.0], [60.0, 0.0]]}},
     r"'deck.vertices' must be a list of \[x_m, y_m\] pairs; item 1 is \[12.0\]"),  # NumPy's 'inhomogeneous'
    ({"true_craft": {"mass_kg": 1e-300}}, r"'true_craft.mass_kg' = 1e-300 with .*\(raise true_craft.mass_kg"),
])
def test_scenario_errors_name_the_key_at_fault(override, match):
    with pytest.raises(ja.ScenarioError, match=match):
        ja.Scenario.from_file("tests/data/hop.toml").variant(**override)


def test_one_function_gives_a_pilots_criteria_notebook_and_report_alike():
    """Issue 36, item 3: ``evaluate(fly_autopilot(sc), sc)`` flew the true craft without a ground (jerk 0.4746,
    omega std 0.06192) while the report flew the real system (0.5126, 0.06411); and a crashed trial's full
    record (the state held after the crash) was judged over 60 s where the report cut it at the crash."""
    from jaxrl_approx.pilots import AutopilotPilot, flight_metrics, fly_pilots

    sc = ja.Scenario.default()
    notebook = ja.evaluate(ja.fly_autopilot(sc), sc)
    report = flight_metrics(fly_pilots(sc, [AutopilotPilot()])["autopilot"], sc)
    for k, v in report.items():
        assert notebook[k] == pytest.approx(v, rel=1e-12, abs=1e-12), k
    assert report["mean_jerk_m_s3"] == pytest.approx(0.5126, abs=1e-4)  # measured 0.51265
    # A flight sent 40 m below the reference after 15 s hits the terrain: its criteria stop at the crash,
    # whether the record is cut there (as the report's PilotResult.flight) or not (a trial's trajectory).
    low = ja.craft.Reference(xy=sc.reference.xy.at[150:, 1].add(-40.0), vxy=sc.reference.vxy)
    out = sc.real_system().fly(ja.Autopilot(low, sc.approx.params))
    k = out.done_at
    assert k is not None and k < sc.horizon  # measured: step 177
    full = ja.evaluate(ja.Trajectory(jnp.asarray(out.xs), jnp.asarray(out.us)), sc)
    cut = ja.evaluate(ja.Trajectory(jnp.asarray(out.xs[:k + 1]), jnp.asarray(out.us[:k])), sc)
    assert full["collision"] and full["duration_s"] == pytest.approx(k * sc.dt_s)
    for key, v in cut.items():
        assert full[key] == pytest.approx(v, rel=1e-12, abs=1e-12), key


def test_craft_parameters_print_their_values():
    """Issue 36, item 14: the notebook printed ``CraftParams(mass_kg=f64[], ...)``."""
    sc = ja.Scenario.default()
    assert repr(sc.approx.params) == ("CraftParams(mass_kg=1.0, inertia_kg_m2=0.1, gravity_m_s2=9.0, "
                                      "thrust_max_N=25.0, torque_max_N_m=1.0, dt_s=0.1, drag_N_s_m=0.0, "
                                      "rot_drag_N_m_s=0.0, misalignment_m=0.0)")
    assert str(sc.true.true).startswith("TrueCraftParams(gravity_m_s2=9.81, mass_kg=1.1,")
    assert str(sc.true.true).endswith("mismatch=1.0, substeps=4)")
    batched = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), sc.approx.params)
    assert "mass_kg=f64[2]" in repr(batched)  # not scalars: equinox's shapes


def test_a_released_lock_removes_its_file_and_the_next_holder_locks_a_live_one(tmp_path):
    """Issue 36, item 14: ``run.lock`` stayed behind after every clean release. It goes now, and an opener that
    locked the removed file (it opened it before the release) opens the new one instead of holding a ghost."""
    from jaxrl_approx.systems import lock_folder

    first = lock_folder(tmp_path, "first")
    assert (tmp_path / "run.lock").exists()
    with pytest.raises(RunDirectoryError, match="in use by another run"):
        lock_folder(tmp_path, "second")
    first.release()
    assert not (tmp_path / "run.lock").exists()
    # A waiter that opened the old file before the release and locks it after: it must end on the live path.
    old_fd = os.open(tmp_path / "run.lock", os.O_RDWR | os.O_CREAT)
    held = lock_folder(tmp_path, "held")
    os.unlink(tmp_path / "run.lock")  # as a releasing holder does, then someone creates it again
    held.release()
    real_open, calls = os.open, []

    def opening(path, *a, **k):  # the first open hands out the removed file's descriptor
        calls.append(path)
        return os.dup(old_fd) if len(calls) == 1 else real_open(path, *a, **k)

    try:
        os.open = opening
        third = lock_folder(tmp_path, "third")
    finally:
        os.open = real_open
        os.close(old_fd)
    assert len(calls) == 2 and (tmp_path / "run.lock").exists()
    with pytest.raises(RunDirectoryError, match="in use by another run"):
        lock_folder(tmp_path, "fourth")  # the live file is the one held
    third.release()


@pytest.mark.slow  # heavy (30-150 s on 2 shared cores): run with -m slow
def test_the_docs_stepping_example_prints_each_iteration_once(capsys):
    """Issue 36, item 14: the hand-stepped loop of the docs (docs/learning.md; it was the README's) printed its
    last iteration twice (the step that stops the run flies nothing and returns the same iteration). Its
    block, flown on the short hop scenario."""
    import contextlib
    import pathlib
    import re

    readme = (pathlib.Path(__file__).parent.parent / "docs" / "learning.md").read_text()
    block = next(b for b in re.findall(r"```python\n(.*?)```", readme, re.S) if "solver.step(" in b)
    sc = ja.Scenario.from_file(pathlib.Path(__file__).parent / "data" / "hop.toml")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(block.replace("15)", "6, progress=False)"), {"real": sc.real_system(), "problem": sc.problem()})
    lines = out.getvalue().splitlines()
    iterations = [int(line.split()[0]) for line in lines[:-1]]
    assert iterations == list(range(1, len(iterations) + 1)) and len(iterations) >= 2  # measured: 1, 2, 3
    assert lines[-1] == "budget"


def test_a_learnable_that_picks_a_computed_value_is_refused_up_front():
    """Issue 36, item 9: ``learnable=lambda m: m.params.hover_thrust_N`` (a property, not a stored leaf) was
    accepted and failed in the fit with equinox's "unsupported operand type(s) for *: '_LeafWrapper'"."""
    sc = ja.Scenario.from_file(os.path.join(os.path.dirname(__file__), "data", "hop.toml"))
    p = sc.problem()
    with pytest.raises(TypeError, match=r"learnable leaf 0 \(shape \(\)\) is not stored in the dynamics"):
        ja.ControlProblem(sc.approx, sc.running_cost, sc.terminal_cost, sc.x0, p.us0, sc.lower, sc.upper,
                          learnable=lambda m: m.params.hover_thrust_N)
    with pytest.raises(TypeError, match="learnable leaf 1 "):
        ja.ControlProblem(sc.approx, sc.running_cost, sc.terminal_cost, sc.x0, p.us0, sc.lower, sc.upper,
                          learnable=lambda m: (m.params.mass_kg, 2.0 * m.params.gravity_m_s2))
    ok = ja.ControlProblem(sc.approx, sc.running_cost, sc.terminal_cost, sc.x0, p.us0, sc.lower, sc.upper,
                           learnable=lambda m: (m.params.mass_kg, m.params.gravity_m_s2))
    assert ok.learnable is not None
