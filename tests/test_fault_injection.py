"""Fault injection: kill a learning run at random points and resume it; corrupt a random file of a run.

A learning run in a run directory is a subprocess, killed with SIGKILL at a random moment (after a
random number of trials, plus a random delay: during a flight, a solve, or a write). It is resumed
(and killed again), then resumed to the end. Nothing recorded may be lost, and the end must be the
uninterrupted run's. A corrupted file must be refused by name (``RunDirectoryError``), or, where the
change leaves nothing that matters different (a deleted last record, which is what a kill leaves), the
resumed run must again be the uninterrupted one. The default suite runs two kills and twelve
corruptions; the ``slow`` variants many more.
"""

import hashlib
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jaxrl_approx.systems import RunDirectoryError

PROBLEM = """
import sys, time
import numpy as np
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import jaxrl_approx as ja

H = 20

def model(x, u, t):
    return x + 0.1 * u

def running(x, u, t):
    return (x[0] - 1) ** 2 + 0.1 * u @ u

def terminal(x):
    return 10 * (x[0] - 1) ** 2

def system(say=None, pause=0.0):
    state = {}
    def reset():
        if say is not None:
            say()
        state["x"] = np.zeros(1)
        return state["x"]
    def step(u):
        time.sleep(pause)
        state["x"] = state["x"] + 0.1 * u + 0.05 * np.sin(3 * state["x"]) + 0.03  # what the model misses
        return state["x"]
    return ja.BlackBoxSystem(reset, step, H)

def run(run_dir, resume, real=None):
    problem = ja.ControlProblem(model, running, terminal, jnp.zeros(1), jnp.zeros((H, 1)))
    solver = ja.learning.BiasCorrectedDDP.from_options(min_improvement=0.0, patience=1000, alphas=(1.0, 0.5))
    return ja.learn(problem, real or system(), solver=solver, budget=10, progress=False, run_dir=run_dir,
                    resume=resume)
"""

WORKER = PROBLEM + """
run(sys.argv[1], sys.argv[2] == "1", system(lambda: print("trial", flush=True), pause=0.002))
print("done", flush=True)
"""

NS: dict = {"__name__": "__main__"}  # the functions get the worker's module name: the same setup fingerprint
exec(PROBLEM, NS)


def fingerprint(run_dir: Path) -> dict:
    """What is recorded: each trial's arrays (their bytes) and cost."""
    out = {}
    for p in sorted((run_dir / "trials").glob("*.json")):
        import json

        rec = json.loads(p.read_text())
        out[p.stem] = (hashlib.sha256(p.with_suffix(".npz").read_bytes()).hexdigest(), rec["cost"])
    return out


def same_result(a, b) -> None:
    assert a.trials_used == b.trials_used and a.stop_reason == b.stop_reason
    np.testing.assert_allclose([t.cost for t in a.trials], [t.cost for t in b.trials], rtol=1e-12)
    assert [t.accepted for t in a.trials] == [t.accepted for t in b.trials]
    np.testing.assert_array_equal(np.asarray(a.policy.us), np.asarray(b.policy.us))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    folder = tmp_path_factory.mktemp("reference")
    return folder, NS["run"](folder, False)


def kill_at_random(run_dir: Path, resume: bool, rng: random.Random) -> bool:
    """Start the worker, SIGKILL it after a random number of trials and a random delay; True if it was killed."""
    child = subprocess.Popen([sys.executable, "-c", WORKER, str(run_dir), "1" if resume else "0"],
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    target, seen = rng.randint(1, 6), 0
    try:
        for line in child.stdout:
            if line.strip() == "done":
                return False
            seen += 1
            if seen >= target:
                time.sleep(rng.uniform(0.0, 0.3))
                return True
        return False
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()


def interrupted_then_resumed(tmp_path, reference, seed: int, kills: int) -> None:
    rng = random.Random(seed)
    run_dir = tmp_path / f"run{seed}"
    killed = 0
    for k in range(kills):
        before = fingerprint(run_dir) if run_dir.exists() else {}
        killed += kill_at_random(run_dir, resume=k > 0, rng=rng)
        after = fingerprint(run_dir) if run_dir.exists() else {}
        assert all(after.get(i) == v for i, v in before.items()), "a kill lost or changed a recorded trial"
    assert killed >= 1
    before = fingerprint(run_dir) if run_dir.exists() else {}
    resumed = NS["run"](run_dir, True)
    assert not list(run_dir.rglob(".*.tmp")), "a temporary file survived the resume"
    after = fingerprint(run_dir)
    assert all(after[i] == v for i, v in before.items()), "the resume lost or changed a recorded trial"
    same_result(resumed, reference[1])


def test_killed_at_random_and_resumed_loses_nothing(tmp_path, reference):
    interrupted_then_resumed(tmp_path, reference, seed=1, kills=2)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(2, 8))
def test_killed_at_random_and_resumed_loses_nothing_slow(tmp_path, reference, seed):
    interrupted_then_resumed(tmp_path, reference, seed=seed, kills=3)


CORRUPTIONS = ("truncate", "flip", "list", "append", "delete", "zero")


def corrupt(path: Path, how: str, rng: random.Random) -> None:
    data = path.read_bytes()
    if how == "truncate":
        path.write_bytes(data[: rng.randrange(0, max(len(data), 1))])
    elif how == "flip":
        i = rng.randrange(len(data))
        path.write_bytes(data[:i] + bytes([data[i] ^ (1 << rng.randrange(8))]) + data[i + 1:])
    elif how == "list":
        path.write_text("[1, 2, 3]\n")
    elif how == "append":
        path.write_bytes(data + b"\x00garbage")
    elif how == "delete":
        path.unlink()
    else:
        path.write_bytes(b"\x00" * len(data))


def corruption_case(tmp_path, reference, seed: int) -> str:
    rng = random.Random(seed)
    run_dir = tmp_path / f"corrupt{seed}"
    shutil.copytree(reference[0], run_dir)
    files = sorted(p for p in run_dir.rglob("*") if p.is_file() and p.name != "run.lock")
    target, how = rng.choice(files), rng.choice(CORRUPTIONS)
    corrupt(target, how, rng)
    try:
        resumed = NS["run"](run_dir, True)
    except RunDirectoryError as e:
        named = target.name in str(e) or target.stem in str(e)
        assert named, f"{how} of {target.relative_to(run_dir)} was refused without naming it: {e}"
        return "refused"
    # accepted: only when nothing that matters changed (e.g. the last record deleted, as a kill leaves it)
    same_result(resumed, reference[1])
    return "resumed"


def test_a_corrupted_random_file_is_refused_by_name_or_harmless(tmp_path, reference):
    outcomes = [corruption_case(tmp_path, reference, seed) for seed in range(12)]
    assert outcomes.count("refused") >= 6


@pytest.mark.slow
def test_a_corrupted_random_file_is_refused_by_name_or_harmless_slow(tmp_path, reference):
    outcomes = [corruption_case(tmp_path, reference, seed) for seed in range(12, 72)]
    assert outcomes.count("refused") >= 30
