"""The swing-ups' second kind of crude model, ``mjx_off``: the dm_control task's own XML through MJX, masses and
lengths 20-30 % off (the XML edited and compiled again, so MuJoCo derives the new inertia), no damping; and
``mjx_true``, the XML as it is. Both are built on first use: the package imports without MuJoCo."""

import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrl_approx.envs import SWINGUPS, LazyModel, mjx_parameters

pytest.importorskip("dm_control")
mujoco = pytest.importorskip("mujoco")
pytest.importorskip("mujoco.mjx")

ROOT = Path(__file__).resolve().parents[1]


def capsule_inertia(mass, radius, length):
    """A capsule's inertia about its centre, (perpendicular, axial), its mass split by volume between the
    cylinder and the two caps (as MuJoCo computes it from the geom)."""
    vc, vs = np.pi * radius ** 2 * length, 4 / 3 * np.pi * radius ** 3
    mc, ms = mass * vc / (vc + vs), mass * vs / (vc + vs)
    perp = mc * (3 * radius ** 2 + length ** 2) / 12 + ms * (2 * radius ** 2 / 5 + length ** 2 / 4
                                                             + 3 * length * radius / 8)
    return perp, mc * radius ** 2 / 2 + ms * 2 * radius ** 2 / 5


def test_the_package_imports_without_mujoco_and_builds_no_mjx_model_until_asked():
    code = ("import sys; sys.modules['mujoco'] = None\n"
            "from jaxrl_approx.envs import SWINGUPS\n"
            "entry = SWINGUPS['cartpole'].models['mjx_off']\n"
            "print(repr(entry), not entry.built)\n"
            "try:\n    SWINGUPS['cartpole'].problem(0, 'mjx_off')\nexcept ImportError as e:\n    print('ERR', e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "cart mass +25 %" in out.stdout and "True" in out.stdout
    assert "ERR" in out.stdout and "pip install 'jaxrl_approx[mujoco]'" in out.stdout


def test_the_cartpole_model_is_the_xml_with_the_stated_errors_and_derived_inertia():
    task = SWINGUPS["cartpole"]
    off, learnable = task.model("mjx_off")
    true, _ = task.model("mjx_true")
    assert task.model("mjx_off")[0] is off  # built once
    assert learnable is mjx_parameters and isinstance(task.models["mjx_off"], LazyModel)
    m, t = off.mj_model, true.mj_model
    cart, pole = (mujoco.mj_name2id(t, mujoco.mjtObj.mjOBJ_BODY, n) for n in ("cart", "pole_1"))
    np.testing.assert_allclose([t.body_mass[cart], t.body_mass[pole]], [1.0, 0.1], rtol=1e-12)
    np.testing.assert_allclose([m.body_mass[cart], m.body_mass[pole]], [1.25, 0.07], rtol=1e-12)
    # the pole is 1.2 m long: its centre at 0.6 m and MuJoCo's inertia that of the longer, lighter capsule
    assert t.body_ipos[pole][2] == pytest.approx(0.5) and m.body_ipos[pole][2] == pytest.approx(0.6)
    for model, mass, length in ((t, 0.1, 1.0), (m, 0.07, 1.2)):
        perp, axial = capsule_inertia(mass, 0.045, length)
        np.testing.assert_allclose(model.body_inertia[pole], [perp, perp, axial], rtol=1e-9)
    assert m.body_inertia[pole][0] / t.body_inertia[pole][0] == pytest.approx(0.987, abs=1e-3)
    # every joint's damping removed (the XML's 5e-4 and 2e-6), nothing else about the joints changed
    np.testing.assert_allclose(t.dof_damping, [5e-4, 2e-6])
    assert np.all(m.dof_damping == 0) and np.all(m.dof_dampingpoly == 0)
    np.testing.assert_array_equal(m.jnt_range, t.jnt_range)
    np.testing.assert_array_equal(m.actuator_gear, t.actuator_gear)
    assert off.dt == task.dt == true.dt == 0.01 and off.frame_skip == 1
    assert m.opt.integrator == t.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert off.labels == ("body_mass[cart,pole_1]", "body_inertia[pole_1]", "body_ipos[pole_1]",
                          "dof_damping[slider,hinge_1]", "actuator_gear[slide]")
    assert true.labels == ()


def test_the_pendulum_model_is_the_xml_with_the_stated_errors_and_no_damping():
    task = SWINGUPS["pendulum"]
    off, _ = task.model("mjx_off")
    true, _ = task.model("mjx_true")
    m, t = off.mj_model, true.mj_model
    np.testing.assert_allclose(m.body_mass[1] / t.body_mass[1], 1.25, rtol=1e-12)
    # the ball moved from 0.5 m to 0.4 m: the centre of mass with it, the inertia about the hinge from
    # 1 * 0.5^2 to 1.25 * 0.4^2 (plus the ball's own 2/5 m r^2)
    np.testing.assert_allclose([t.body_ipos[1][2], m.body_ipos[1][2]], [0.5, 0.4], rtol=1e-12)
    np.testing.assert_allclose(m.body_inertia[1], 0.4 * 1.25 * 0.05 ** 2, rtol=1e-9)
    pivot = lambda mm: mm.body_inertia[1][1] + mm.body_mass[1] * mm.body_ipos[1][2] ** 2  # noqa: E731
    assert pivot(m) / pivot(t) == pytest.approx((0.2 + 0.00125) / (0.25 + 0.001), rel=1e-9)
    assert t.dof_damping[0] == pytest.approx(0.1) and m.dof_damping[0] == 0.0
    assert off.dt == task.dt == 0.02 and off.frame_skip == 1


def test_the_problem_flies_the_mjx_model_and_fits_the_leaves_it_names():
    from jaxrl_approx.learning import ParameterFit

    task = SWINGUPS["pendulum"]
    p = task.problem(0, "mjx_off")
    model, _ = task.model("mjx_off")
    assert p.dynamics is model and p.learnable is mjx_parameters
    np.testing.assert_allclose(p.x0, task.start_state(0))
    assert p.us0.shape == (task.horizon, 1) and float(p.upper[0]) == task.bound
    fitted = ParameterFit().values(model, learnable=p.learnable)
    assert len(fitted) == len(model.labels)
    for leaf, label in zip(fitted, model.labels):
        np.testing.assert_array_equal(leaf, model.values[label])
    with pytest.raises(ValueError, match="model='mjx' is not one of pendulum/swingup's crude models"):
        task.problem(0, "mjx")


def _true_transitions(task, n, seed=0):
    """``n`` transitions of the task's true XML (MuJoCo, native) from random states and controls."""
    from dm_control import suite

    env = suite.load(task.domain, task.task, task_kwargs={"random": 0})
    physics, rng = env.physics, np.random.default_rng(seed)
    nq = physics.model.nq
    xs, us, nxt = [], [], []
    for _ in range(n):
        x, u = rng.uniform(-2, 2, 2 * nq), rng.uniform(-1, 1, 1)
        with physics.reset_context():
            physics.data.qpos[:], physics.data.qvel[:] = x[:nq], x[nq:]
        physics.set_control(u)
        physics.step()
        xs.append(x), us.append(u), nxt.append(np.concatenate([physics.data.qpos, physics.data.qvel]))
    return np.array(xs), np.array(us), np.array(nxt)


@pytest.mark.slow  # 3 min on 2 cores under load (45 s of CPU), most of it compiling MJX's Jacobians
def test_a_fit_on_true_transitions_recovers_what_the_pendulum_s_dynamics_depend_on():
    # only g m l / I, gear / I and damping / I (I about the hinge) shape the pendulum: the fit of the mjx_off
    # leaves to 30 transitions of the true XML must find those three (the truth's 1.95 g, 3.98 and 0.398, the
    # crude model's 2.48 g, 4.97 and 0) to 2 %
    from jaxrl_approx.learning import ParameterFit

    task = SWINGUPS["pendulum"]
    model, learnable = task.model("mjx_off")
    x, u, x_next = _true_transitions(task, 30)
    t = jnp.zeros(len(x), int)
    fitted = ParameterFit().fit_transitions(model, jnp.asarray(x), jnp.asarray(u), t, jnp.asarray(x_next),
                                            jnp.ones(len(x), bool), learnable=learnable).parameters()
    mass, ipos = float(fitted["body_mass[pole]"]), np.asarray(fitted["body_ipos[pole]"])
    inertia = float(np.asarray(fitted["body_inertia[pole]"])[1]) + mass * float(ipos @ ipos)
    got = np.array([mass * ipos[2] / inertia, float(np.asarray(fitted["actuator_gear[torque]"])[0]) / inertia,
                    float(fitted["dof_damping[hinge]"]) / inertia])
    np.testing.assert_allclose(got, [0.5 / 0.251, 1 / 0.251, 0.1 / 0.251], rtol=0.02)
    assert abs(ipos[0]) < 0.01  # the centre stays on the rod (x would tilt the hanging rest angle)


def test_the_acrobot_model_moves_the_elbow_with_the_upper_link_s_length():
    task = SWINGUPS["acrobot"]
    off, _ = task.model("mjx_off")
    true, _ = task.model("mjx_true")
    m, t = off.mj_model, true.mj_model
    upper, lower = (mujoco.mj_name2id(t, mujoco.mjtObj.mjOBJ_BODY, n) for n in ("upper_arm", "lower_arm"))
    np.testing.assert_allclose(m.body_mass[[upper, lower]] / t.body_mass[[upper, lower]], [1.25, 0.75])
    np.testing.assert_allclose(m.body_pos[lower], [0, 0, 1.2], atol=1e-12)  # the elbow at the upper link's end
    np.testing.assert_allclose(m.body_ipos[[upper, lower], 2], [0.6, 0.4], atol=1e-12)
    for model, mass, length, body in ((m, 1.25, 1.2, upper), (m, 0.75, 0.8, lower), (t, 1.0, 1.0, upper)):
        perp, axial = capsule_inertia(mass, 0.05 if body == upper else 0.049, length)
        np.testing.assert_allclose(model.body_inertia[body], [perp, perp, axial], rtol=1e-9)
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip")
    np.testing.assert_allclose(m.site_pos[site], [0, 0, 0.8], atol=1e-12)
    assert np.all(m.dof_damping == 0) and np.all(t.dof_damping == 0.05) and off.dt == task.dt == 0.01


def test_the_euler_variants_are_mjx_off_stepped_by_mujoco_s_euler_and_the_cartpole_s_without_constraints():
    from jaxrl_approx.envs import edited_mjmodel

    for domain in ("cartpole", "acrobot"):
        task = SWINGUPS[domain]
        off, euler = task.model("mjx_off")[0], task.model("mjx_off_euler")[0]
        m, e = off.mj_model, euler.mj_model
        assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
        assert e.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
        assert bool(e.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)  # the acrobot's XML: already off
        for field in ("body_mass", "body_inertia", "body_ipos", "dof_damping", "actuator_gear", "jnt_range"):
            np.testing.assert_array_equal(getattr(e, field), getattr(m, field))
        assert euler.labels == off.labels and euler.dt == off.dt
    cart = SWINGUPS["cartpole"]
    assert not cart.model("mjx_off")[0].mj_model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    # one MJX step of the edited model is one native MuJoCo step of it (MuJoCo's Euler: semi-implicit)
    model = cart.model("mjx_off_euler")[0]
    x, u = jnp.asarray([0.1, 2.0, 0.3, -0.5]), jnp.asarray([0.4])
    data = mujoco.MjData(model.mj_model)
    data.qpos[:], data.qvel[:], data.ctrl[:] = np.asarray(x[:2]), np.asarray(x[2:]), np.asarray(u)
    mujoco.mj_step(model.mj_model, data)
    np.testing.assert_allclose(np.asarray(model(x, u)), np.concatenate([data.qpos, data.qvel]), rtol=0, atol=1e-10)
    from dm_control.suite import cartpole

    with pytest.raises(ValueError, match="integrator must be one of 'Euler', 'RK4'"):
        edited_mjmodel(*cartpole.get_model_and_assets(), integrator="rk4")



def test_the_corrected_mjx_cartpole_is_mjx_off_euler_until_a_fit_moves_its_weights():
    from jaxrl_approx.learning import SecondOrderCorrection

    cart = SWINGUPS["cartpole"]
    corrected, leaves = cart.model("mjx_off_euler_2nd")
    plain, plain_leaves = cart.model("mjx_off_euler")
    assert isinstance(corrected, SecondOrderCorrection) and corrected.c.shape == (4,)
    np.testing.assert_array_equal(corrected.model.mj_model.body_mass, plain.mj_model.body_mass)
    x, u = jnp.asarray([0.1, 2.0, 0.3, -0.5]), jnp.asarray([0.4])
    np.testing.assert_allclose(np.asarray(corrected(x, u, 0)), np.asarray(plain(x, u)), rtol=0, atol=1e-12)
    assert len(leaves(corrected)) == len(plain_leaves(plain)) + 1 and leaves(corrected)[-1] is corrected.c

def test_a_vmapped_mjx_step_calls_no_lapack_and_still_equals_native_mujoco():
    # jaxlib 0.10 splits a batched LAPACK call over XLA:CPU's thread pool and waits for the parts: with every
    # thread of the pool in such a wait the process hangs (the cart-pole's fit did, on 2 cores). MjxModel's MJX
    # copy factorises the mass matrix sparsely, in plain JAX; MJX's own dense default calls LAPACK.
    from mujoco import mjx

    model = SWINGUPS["acrobot"].model("mjx_true")[0]  # two links (nv = 2), no constraints
    rng = np.random.default_rng(1)
    x, u = jnp.asarray(rng.normal(size=(16, 4))), jnp.asarray(rng.uniform(-1, 1, size=(16, 1)))
    assert "lapack" not in jax.jit(jax.vmap(model)).lower(x, u).as_text()
    dense = mjx.put_model(model.mj_model)
    step = jax.vmap(lambda q, v: mjx.step(dense, mjx.make_data(dense).replace(qpos=q, qvel=v)).qvel)
    with jax.numpy_rank_promotion("allow"):  # MJX broadcasts across ranks
        assert "lapack" in jax.jit(step).lower(x[:, :2], x[:, 2:]).as_text()  # what the sparse factorisation avoids
    out = np.asarray(jax.vmap(model)(x, u))
    for i in range(len(x)):
        data = mujoco.MjData(model.mj_model)
        data.qpos[:], data.qvel[:], data.ctrl[:] = np.asarray(x[i, :2]), np.asarray(x[i, 2:]), np.asarray(u[i])
        mujoco.mj_step(model.mj_model, data)
        np.testing.assert_allclose(out[i], np.concatenate([data.qpos, data.qvel]), rtol=1e-12, atol=1e-12)
