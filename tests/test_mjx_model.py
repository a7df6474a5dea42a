"""Approximate models from an MJCF XML through MJX (jaxrl_approx.envs.MjxModel): the step equals native MuJoCo,
its derivatives agree with native MuJoCo's finite differences, a learnable field is recovered by the parameter
fit, DDP through it equals a hand-written pendulum, and bad input gets a clear error.

The XML is tests/data/mjx_pendulum.xml (one hinge, RK4, no contacts, no constraints): small, so each compiled
program takes seconds. The same pendulum with a slack joint limit (a constraint row, so MJX runs its constraint
solver and reverse mode fails) is the slow case of full DDP, whose second derivatives are then forward over
forward."""

import re
import subprocess
import sys
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrl_approx as ja
from jaxrl_approx import ddp
from jaxrl_approx.envs import MjxModel, mjx_parameters
from jaxrl_approx.learning import ParameterFit
from jaxrl_approx.systems import JaxSystem, TrialRecorder

mujoco = pytest.importorskip("mujoco")
pytest.importorskip("mujoco.mjx")

ROOT = Path(__file__).resolve().parents[1]
XML = ROOT / "tests" / "data" / "mjx_pendulum.xml"
LIMITED = XML.read_text().replace('damping="0.05"/>', 'damping="0.05" limited="true" range="-100 100"/>')
H = 25


def pendulum(x, u, t):
    """The XML's pendulum by hand: I th'' = -m g l sin(th) - b th' + u, I = 0.01 + m l^2, RK4 at 0.02 s."""
    inertia, mgl, b, h = 0.01 + 1.0 * 0.5**2, 1.0 * 9.81 * 0.5, 0.05, 0.02

    def acc(s):
        return jnp.array([s[1], (-mgl * jnp.sin(s[0]) - b * s[1] + u[0]) / inertia])

    k1 = acc(x)
    k2 = acc(x + h / 2 * k1)
    k3 = acc(x + h / 2 * k2)
    k4 = acc(x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def running(x, u, t):
    return 0.1 * (x[0] - 1.0) ** 2 + 0.01 * x[1] ** 2 + 0.01 * u @ u


def terminal(x):
    return 10.0 * ((x[0] - 1.0) ** 2 + 0.1 * x[1] ** 2)


@eqx.filter_jit
def _flight(model, x0, us):
    def step(x, u):
        x_next = model(x, u, 0)
        return x_next, x_next

    return jnp.concatenate([x0[None], jax.lax.scan(step, x0, us)[1]])


def _native_flight(mj_model, x0, us, frame_skip):
    data = mujoco.MjData(mj_model)
    data.qpos[:], data.qvel[:] = x0[:1], x0[1:]
    xs = [np.array(x0)]
    for u in us:
        data.ctrl[:] = u
        for _ in range(frame_skip):
            mujoco.mj_step(mj_model, data)
        xs.append(np.concatenate([data.qpos, data.qvel]))
    return np.array(xs)


def _native_step(mj_model, x, u, frame_skip):
    return _native_flight(mj_model, np.asarray(x), np.asarray(u)[None], frame_skip)[1]


US = 1.5 * np.sin(np.linspace(0.0, 6.0, H))[:, None]
X0 = np.array([0.3, -0.2])


def test_the_step_equals_native_mj_step_with_a_learnable_field_changed():
    model = MjxModel.from_xml(XML, frame_skip=2, learnable=[("body_mass", "pole"), ("dof_damping", "hinge")])
    changed = model.replace(**{"body_mass[pole]": 1.3, "dof_damping[hinge]": 0.08})
    native = mujoco.MjModel.from_xml_path(str(XML))
    np.testing.assert_allclose(_flight(model, jnp.asarray(X0), jnp.asarray(US)),
                               _native_flight(native, X0, US, 2), rtol=0, atol=1e-10)
    native.body_mass[1], native.dof_damping[0] = 1.3, 0.08
    # the same compiled program (the values are leaves), the native model with the fields changed
    np.testing.assert_allclose(_flight(changed, jnp.asarray(X0), jnp.asarray(US)),
                               _native_flight(native, X0, US, 2), rtol=0, atol=1e-10)
    assert model.dt == pytest.approx(0.04) and model.state_size == 2 and model.nu == 1


def test_derivatives_agree_with_central_differences_of_native_mujoco():
    # d(x_next)/d(x, u, body mass, damping) through MJX (jax.jacfwd) against central differences of mj_step with
    # step 1e-6 (truncation ~1e-12, rounding ~1e-10): agreement to 1e-7 absolute, 1e-6 relative
    model = MjxModel.from_xml(XML, frame_skip=2, learnable=[("body_mass", "pole"), ("dof_damping", "hinge")])
    x, u = jnp.array([0.7, 1.3]), jnp.array([0.4])

    @eqx.filter_jit
    def jacobian(model, w):  # w = (x, u, mass, damping): one program, five tangents
        return jax.jacfwd(lambda w: model.replace(**{"body_mass[pole]": w[3], "dof_damping[hinge]": w[4]})(
            w[:2], w[2:3], 0))(w)

    jw = jacobian(model, jnp.concatenate([x, u, jnp.array([1.0, 0.05])]))
    jz, jp = jw[:, :3], jw[:, 3:]
    native = mujoco.MjModel.from_xml_path(str(XML))
    eps, z = 1e-6, np.concatenate([x, u])
    fd_z = np.stack([(_native_step(native, (z + eps * e)[:2], (z + eps * e)[2:], 2)
                      - _native_step(native, (z - eps * e)[:2], (z - eps * e)[2:], 2)) / (2 * eps)
                     for e in np.eye(3)], axis=1)

    def at(mass, damping):
        native.body_mass[1], native.dof_damping[0] = mass, damping
        return _native_step(native, x, u, 2)

    fd_p = np.stack([(at(1 + eps, 0.05) - at(1 - eps, 0.05)) / (2 * eps),
                     (at(1, 0.05 + eps) - at(1, 0.05 - eps)) / (2 * eps)], axis=1)
    np.testing.assert_allclose(jz, fd_z, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(jp, fd_p, rtol=1e-6, atol=1e-7)
    assert np.min(np.abs(jp)) > 1e-4  # both fields move the state: the test compares something


@pytest.mark.slow  # 75 s on 2 quiet cores, most of it compiling MJX's Jacobians for the fit
def test_a_learnable_field_is_recovered_to_two_percent_from_three_trials():
    # the real system is the XML with the pole's mass 1.25 kg and the hinge's damping 0.08 (the model's: 1.0
    # and 0.05); the learning loop's ParameterFit, on three recorded trials, finds both
    model = MjxModel.from_xml(XML, learnable=[("body_mass", "pole"), ("dof_damping", "hinge")])
    true = model.replace(**{"body_mass[pole]": 1.25, "dof_damping[hinge]": 0.08})
    problem = model.problem(running, terminal, jnp.asarray(X0), jnp.zeros((H, 1)))
    assert problem.learnable is mjx_parameters
    recorder = TrialRecorder(JaxSystem(true, X0, H, *model.bounds()),
                             ja.learning.real_cost_function(running, terminal), 3, progress=False)
    xs = jnp.zeros((H + 1, 2))
    recorder.run([ja.Policy.open_loop(a * US, xs) for a in (1.0, -0.6, 1.3)])
    fitted = ParameterFit().fit(model, recorder.trials, learnable=problem.learnable)
    got = fitted.parameters()
    np.testing.assert_allclose(got["body_mass[pole]"], 1.25, rtol=0.02)
    np.testing.assert_allclose(got["dof_damping[hinge]"], 0.08, rtol=0.02)
    assert model.nominal() == {"body_mass[pole]": 1.0, "dof_damping[hinge]": 0.05}


@pytest.mark.slow
def test_ilqr_through_mjx_equals_the_hand_written_pendulum():
    # (53-150 s, mostly compile, on the shared 2-core machine) the same solver, the same problem: the state trajectory
    # to 1e-8 and the cost to 1e-9 (relative)
    model = MjxModel.from_xml(XML)
    lower, upper = model.bounds()
    solver = ddp.ILQR(max_iter=100)
    ref = ddp.solve(pendulum, running, terminal, jnp.zeros(2), jnp.zeros((H, 1)), solver, lower=lower, upper=upper)
    sol = ddp.solve(model, running, terminal, jnp.zeros(2), jnp.zeros((H, 1)), solver, lower=lower, upper=upper)
    assert bool(sol.success) and bool(ref.success)
    np.testing.assert_allclose(sol.xs, ref.xs, rtol=0, atol=1e-8)
    np.testing.assert_allclose(sol.cost, ref.cost, rtol=1e-9)
    assert float(jnp.max(jnp.abs(sol.xs[:, 0]))) > 0.5  # it moved the pendulum


@pytest.mark.slow
def test_full_ddp_through_mjx_with_its_constraint_solver_equals_the_hand_written_pendulum():
    # a slack joint limit makes mjx.step run its constraint solver (a while_loop): reverse mode fails there,
    # and DDP's second derivatives of the dynamics are taken forward over forward (875 s on a loaded 2-core machine,
    # almost all of it compiling)
    model = MjxModel.from_xml(LIMITED)
    lower, upper = model.bounds()
    x, u, vx = jnp.array([0.7, 1.3]), jnp.array([0.4]), jnp.array([0.3, -2.0])
    with pytest.raises(ValueError, match="Reverse-mode differentiation"):
        jax.hessian(lambda z: vx @ model(z[:2], z[2:], 0))(jnp.concatenate([x, u]))
    for got, want in zip(ddp.dynamics_curvature(model, vx, x, u, 0), ddp.dynamics_curvature(pendulum, vx, x, u, 0)):
        np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-12)
    solver = ddp.DDP(max_iter=100)
    ref = ddp.solve(pendulum, running, terminal, jnp.zeros(2), jnp.zeros((H, 1)), solver, lower=lower, upper=upper)
    sol = ddp.solve(model, running, terminal, jnp.zeros(2), jnp.zeros((H, 1)), solver, lower=lower, upper=upper)
    assert bool(ref.success)
    np.testing.assert_allclose(sol.xs, ref.xs, rtol=0, atol=1e-6)
    np.testing.assert_allclose(sol.cost, ref.cost, rtol=1e-8)


# -- bad input -------------------------------------------------------------------------------------------------
def test_a_field_the_model_lacks_names_the_argument_and_a_near_name():
    with pytest.raises(ValueError, match=r"learnable\[0\].*no array field 'body_mas'.*'body_mass'"):
        MjxModel.from_xml(XML, learnable=["body_mas"])


def test_a_non_float_field_is_refused():
    with pytest.raises(TypeError, match=r"learnable\[1\]: jnt_type holds int.*only floating-point fields"):
        MjxModel.from_xml(XML, learnable=["body_mass", "jnt_type"])


def test_a_name_the_xml_lacks_lists_the_names_it_has():
    with pytest.raises(ValueError, match=r"no body named 'pendulum'.*'pole'"):
        MjxModel.from_xml(XML, learnable=[("body_mass", "pendulum")])
    with pytest.raises(IndexError, match="body_mass has 2 row"):
        MjxModel.from_xml(XML, learnable=[("body_mass", 5)])
    with pytest.raises(TypeError, match="learnable must be a list"):
        MjxModel.from_xml(XML, learnable="body_mass")


def test_an_actuator_count_that_disagrees_with_the_bounds_is_refused():
    model = MjxModel.from_xml(XML)
    with pytest.raises(ValueError, match=r"lower has shape \(2,\), but the XML has 1 actuator"):
        model.problem(running, terminal, jnp.zeros(2), jnp.zeros((H, 1)), lower=-jnp.ones(2), upper=jnp.ones(2))
    with pytest.raises(ValueError, match=r"u must have shape \(1,\): the XML has 1 actuator.*give us0"):
        ja.ControlProblem(model, running, terminal, jnp.zeros(2), jnp.zeros((H, 2)))
    with pytest.raises(ValueError, match=r"x must be \(qpos, qvel\) of shape \(2,\)"):
        ja.ControlProblem(model, running, terminal, jnp.zeros(3), jnp.zeros((H, 1)))


def test_bad_xml_and_frame_skip_are_named():
    with pytest.raises(FileNotFoundError, match="xml: no MJCF file"):
        MjxModel.from_xml(ROOT / "tests" / "data" / "missing.xml")
    with pytest.raises(ValueError, match="frame_skip must be a positive int"):
        MjxModel.from_xml(XML, frame_skip=0)


def test_the_energy_flag_is_cleared_on_a_copy():
    energy = XML.read_text().replace('gravity="0 0 -9.81"/>', 'gravity="0 0 -9.81"><flag energy="enable"/></option>')
    native = mujoco.MjModel.from_xml_string(energy)
    bit = int(mujoco.mjtEnableBit.mjENBL_ENERGY)
    assert native.opt.enableflags & bit
    model = MjxModel.from_mjmodel(native)  # mjx.put_model refuses the flag; the model clears it on its copy
    assert not model.mj_model.opt.enableflags & bit and native.opt.enableflags & bit


def test_the_package_imports_without_mujoco_and_the_model_says_how_to_install_it():
    code = ("import sys; sys.modules['mujoco'] = None\n"
            "import jaxrl_approx, jaxrl_approx.envs as envs\n"
            "try:\n    envs.MjxModel.from_xml('<mujoco/>')\nexcept ImportError as e:\n    print('ERR', e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "ERR" in out.stdout and "pip install 'jaxrl_approx[mujoco]'" in out.stdout


def test_the_docs_snippet_runs():
    page = (ROOT / "docs" / "mujoco.md").read_text()
    section = page.split("## Models from your XML (MJX)", 1)[1].split("\n## ", 1)[0]
    (snippet,) = re.findall(r"```python\n(.*?)```", section, flags=re.S)[:1]
    scope: dict = {}
    exec(compile(snippet, "docs/mujoco.md", "exec"), scope)  # noqa: S102 - the page's own example
    assert "model" in scope
