"""The pendulum model (``jaxrl_approx.envs.Pendulum``): with the environment's constants it is Gymnasium's
Pendulum-v1; and the crude models of ``benchmarks/pendulum.py``."""

import importlib.util
import sys
from pathlib import Path

import gymnasium as gym
import jax.numpy as jnp
import numpy as np

import jaxrl_approx as ja
from jaxrl_approx.envs import Pendulum, pendulum_system

_BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.append(str(_BENCH))  # the script imports _common; appended, so benchmarks/mujoco.py never shadows mujoco
_SPEC = importlib.util.spec_from_file_location("pendulum_benchmark", _BENCH / "pendulum.py")
pb = importlib.util.module_from_spec(_SPEC)
sys.modules[_SPEC.name] = pb  # its equinox modules are dataclasses, which look their module up
_SPEC.loader.exec_module(pb)


def test_the_model_with_the_environments_constants_steps_as_pendulum_v1():
    env = gym.make("Pendulum-v1")
    env.reset(seed=3)
    true = Pendulum(max_speed=8.0)
    rng = np.random.default_rng(0)
    speeds = []
    for start in ((-2.6, -0.5), (0.3, 7.6)):  # a reset's start, and one that reaches the speed clip
        env.unwrapped.state = np.array(start)
        obs = np.array([np.cos(start[0]), np.sin(start[0]), start[1]], np.float32)
        for t in range(40):
            u = rng.uniform(-2.0, 2.0, 1).astype(np.float32) if start[1] < 1 else np.array([2.0], np.float32)
            predicted = np.asarray(true(jnp.asarray(obs, float), jnp.asarray(u, float), t))
            obs, *_ = env.step(u)
            np.testing.assert_allclose(predicted, obs, atol=2e-6)  # the observation is float32
            speeds.append(abs(float(obs[2])))
    assert max(speeds) == 8.0  # the clip was reached and matched


def test_the_crude_model_has_no_clip_and_its_guesses_are_learnable():
    problem = pb.problem(0, *pb.MODELS["heavy"])
    assert float(problem.dynamics.g) == 9.81 and float(problem.dynamics.m) == 1.3
    fast = jnp.array([1.0, 0.0, 7.9])
    assert float(problem.dynamics(fast, jnp.array([2.0]), 0)[2]) > 8.0
    assert len(problem.learnable(problem.dynamics)) == 2


def test_the_pendulum_system_flies_the_environment_from_its_reset_seed():
    system = pendulum_system(3, 10)
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=3)
    policy = ja.Policy.open_loop(jnp.full((10, 1), 0.5), jnp.zeros((11, 3)))
    (out,) = system.run([policy])
    np.testing.assert_allclose(out.xs[0], obs, atol=0)  # the reset's observation, as float64
    for t in range(10):
        obs, *_ = env.step(np.array([0.5], np.float32))
        np.testing.assert_allclose(out.xs[t + 1], obs, atol=0)
