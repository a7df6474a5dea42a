"""The envs room: its models need neither Gymnasium nor Box2D until an environment is made."""

import subprocess
import sys

import pytest


def test_the_room_imports_without_gymnasium():
    code = ("import sys, jaxrl_approx, jaxrl_approx.envs as e; e.Lander(); e.Pendulum(); "
            "print(sorted(m for m in ('gymnasium', 'Box2D') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def test_the_event_wrapper_loads_on_first_use():
    pytest.importorskip("gymnasium")
    import gymnasium as gym

    from jaxrl_approx import envs

    assert issubclass(envs.LanderEvents, gym.Wrapper)
    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        envs.Nope  # noqa: B018
