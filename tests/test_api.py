"""One way to call each job (docs/jobs.md): the top level's names, the names that moved to their rooms, and the
older call forms, which still run and warn, naming what replaces them."""

import importlib
import subprocess
import sys
import warnings

import jax.numpy as jnp
import numpy as np
import pytest
from test_learn import LQ, US0, X0, model, real, running, terminal

import jaxrl_approx as ja
from jaxrl_approx.systems import JaxSystem

H = 30

# Names that stay at the top level (or in their rooms) without any warning: the README and docs use them.
KEPT = ["ControlProblem", "JaxSystem", "BlackBoxSystem", "GymnasiumSystem", "learn", "LearningResult", "Scenario",
        "compare_pilots", "ddp", "report", "default_config", "evaluate", "fly_autopilot", "sweep", "learn_batch",
        "plan_in_model", "Policy", "Trajectory", "PilotResult", "Comparison", "Pilot", "default_pilots", "envs"]
IN_ROOMS = [("learning", "BiasCorrectedDDP"), ("learning", "learn_receding"), ("systems", "DmControlSystem"),
            ("systems", "MujocoSystem"), ("envs", "MjxModel"), ("pilots", "oracle"), ("pilots", "fly_pilots"),
            ("report", "plotting")]


def test_the_kept_names_resolve_without_a_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for name in KEPT:
            assert getattr(ja, name) is not None, name
        for room, name in IN_ROOMS:
            assert getattr(getattr(ja, room), name) is not None, (room, name)


@pytest.mark.parametrize("name", sorted(ja._MOVED), ids=str)
def test_a_moved_name_resolves_from_its_room_with_a_warning(name):
    room = ja._MOVED[name]
    with pytest.warns(DeprecationWarning, match=rf"^jaxrl_approx\.{name} is deprecated; use {room}\.{name} "):
        value = getattr(ja, name)
    assert value is getattr(importlib.import_module(room), name)


def test_from_import_of_a_moved_name_warns_too():
    with pytest.warns(DeprecationWarning, match=r"jaxrl_approx\.TimeVaryingBias is deprecated; use jaxrl_approx"
                                                r"\.learning\.TimeVaryingBias"):
        from jaxrl_approx import TimeVaryingBias
    assert TimeVaryingBias is ja.learning.TimeVaryingBias


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="has no attribute 'no_such_name'"):
        ja.no_such_name  # noqa: B018
    with pytest.raises(AttributeError, match="has no attribute 'no_such_name'"):
        ja.core.no_such_name  # noqa: B018


def test_the_core_plumbing_resolves_from_its_private_module_with_a_warning():
    from jaxrl_approx.core._files import sha256_hex

    with pytest.warns(DeprecationWarning, match=r"jaxrl_approx\.core\.sha256_hex is deprecated; use "
                                                r"jaxrl_approx\.core\._files\.sha256_hex"):
        value = ja.core.sha256_hex
    assert value is sha256_hex
    assert value(b"") == "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"


def test_the_suite_turns_these_warnings_into_errors():
    # pyproject.toml's filterwarnings: no caller in the repository stays on an older form.
    with pytest.raises(DeprecationWarning, match="is deprecated; use jaxrl_approx.pilots.oracle"):
        ja.oracle  # noqa: B018


def test_a_fresh_import_exports_the_jobs_and_loads_the_heavy_rooms_on_use():
    code = ("import sys, jaxrl_approx as ja; names = [n for n in dir(ja) if not n.startswith('_')]; "
            "assert 'jaxrl_approx.report' not in sys.modules and 'matplotlib' not in sys.modules; "
            "assert len(names) <= 40, names; assert not set(names) & set(ja._MOVED), names; "
            "assert {'envs', 'report'} <= set(names); print(len(names))")
    out = subprocess.run([sys.executable, "-W", "error::DeprecationWarning", "-c", code], check=True,
                         capture_output=True, text=True).stdout
    assert 20 <= int(out) <= 40


def test_the_six_argument_learn_warns_and_learns_as_the_problem_form():
    system = JaxSystem(real, X0, H)
    with pytest.warns(DeprecationWarning, match=r"learn\(approx_dynamics, real_system, running_cost, terminal_cost, "
                                                r"x0, us0, lower=, upper=\) is deprecated; use learn\(ControlProblem"):
        old = ja.learn(model, system, running, terminal, X0, US0, budget=4, progress=False)
    new = ja.learn(LQ, JaxSystem(real, X0, H), budget=4, progress=False)
    assert old.trials_used == new.trials_used == 4
    np.testing.assert_allclose([t.cost for t in old.trials], [t.cost for t in new.trials], rtol=1e-12)


def test_the_box_of_the_six_argument_learn_reaches_the_problem():
    lo, hi = jnp.array([-0.5]), jnp.array([0.5])
    with pytest.warns(DeprecationWarning, match="use learn\\(ControlProblem"):
        res = ja.learn(model, JaxSystem(real, X0, H, lower=lo, upper=hi), running, terminal, X0, US0, budget=2,
                       lower=lo, upper=hi, progress=False)
    assert float(jnp.max(jnp.abs(res.policy.us))) <= 0.5 + 1e-12


def test_learn_without_a_problem_or_its_parts_names_the_problem_form():
    with pytest.raises(TypeError, match=r"learn takes a ControlProblem: learn\(ControlProblem\("):
        ja.learn(model, JaxSystem(real, X0, H), running)
