"""Problems shared by test files (plain functions; each test file imports what it uses)."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxrl_approx as ja
from jaxrl_approx.systems import RunDirectory


def planar_craft(horizon):
    """The planar thrust+torque tracking problem of ``benchmarks/ddp_throughput.py`` (Euler, 0.05 s)."""
    s = np.arange(horizon + 1) / horizon
    ref = jnp.asarray(np.stack([100.0 * s, 20.0 * np.sin(np.pi * s / 2)], axis=1))

    def f(x, u, t):
        th = x[2]
        return x + 0.05 * jnp.stack([x[3], x[4], x[5], -u[0] * jnp.sin(th), u[0] * jnp.cos(th) - 9.81, u[1] / 0.5])

    def running(x, u, t):
        e, du = x[:2] - ref[t], u - jnp.array([9.81, 0.0])
        return 0.5 * jnp.sum(e**2) + 0.5e-3 * jnp.sum(du**2)

    def terminal(x):
        return 10.0 * (jnp.sum((x[:2] - ref[horizon]) ** 2) + jnp.sum(x[3:5] ** 2))

    return f, running, terminal


# A double integrator driven to GOAL: the crude model of the learning-solver tests (each test file has its own
# real system around it).
DI_A = jnp.array([[1.0, 0.1], [0.0, 1.0]])
DI_B = jnp.array([[0.005], [0.1]])
DI_GOAL = jnp.array([1.0, 0.0])


def di_model(x, u, t):
    return DI_A @ x + DI_B @ u


def di_running(x, u, t):
    return (x - DI_GOAL) @ (x - DI_GOAL) + 0.1 * u @ u


def di_terminal(x):
    return 10.0 * (x - DI_GOAL) @ (x - DI_GOAL)


def killed_then_resumed(monkeypatch, system, run_dir, killed_at: int, **learn):
    """``learn`` on ``system()`` into ``run_dir``, killed (``KeyboardInterrupt``) just after trial ``killed_at`` is
    written, then resumed on a fresh ``system()``: the resumed result."""
    write = RunDirectory.write_trial

    def dying(self, index, arrays, summary):
        write(self, index, arrays, summary)
        if index == killed_at:
            raise KeyboardInterrupt

    monkeypatch.setattr(RunDirectory, "write_trial", dying)
    with pytest.raises(KeyboardInterrupt):
        ja.learn(real_system=system(), progress=False, run_dir=run_dir, **learn)
    monkeypatch.setattr(RunDirectory, "write_trial", write)
    return ja.learn(real_system=system(), progress=False, run_dir=run_dir, resume=True, **learn)
