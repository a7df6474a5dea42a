import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrl_approx.craft import ApproxCraft, CraftParams, TrueCraft, TrueCraftParams

X = jnp.array([3.0, 10.0, 0.3, 2.0, -1.0, 0.4])
U = jnp.array([11.0, 0.2])


def central_jacobian(f, z, eps=None):
    eps = np.sqrt(np.finfo(float).eps) * max(1.0, float(jnp.max(jnp.abs(z)))) if eps is None else eps
    cols = []
    for i in range(z.shape[0]):
        e = jnp.zeros_like(z).at[i].set(eps)
        cols.append((f(z + e) - f(z - e)) / (2 * eps))
    return jnp.stack(cols, axis=-1)


@pytest.mark.parametrize("model", [ApproxCraft(), TrueCraft()], ids=["approx", "true"])
def test_jacobians_match_central_differences(model):
    fx = jax.jacfwd(model, argnums=0)(X, U, 0)
    fu = jax.jacfwd(model, argnums=1)(X, U, 0)
    np.testing.assert_allclose(fx, central_jacobian(lambda x: model(x, U, 0), X), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(fu, central_jacobian(lambda u: model(X, u, 0), U), rtol=1e-6, atol=1e-7)


def test_free_fall_matches_g_t2_over_2():
    true = TrueCraftParams(drag_N_s_m=0.0, rot_drag_N_m_s=0.0, gravity_m_s2=9.81)
    craft = TrueCraft(CraftParams(dt_s=0.05), true)
    x = jnp.array([0.0, 100.0, 0.0, 0.0, 0.0, 0.0])
    steps = 40
    for k in range(steps):
        x = craft(x, jnp.zeros(2), k)
    t = steps * 0.05
    np.testing.assert_allclose(x[1], 100.0 - 9.81 * t**2 / 2, rtol=0, atol=1e-10)
    np.testing.assert_allclose(x[4], -9.81 * t, rtol=0, atol=1e-10)
    np.testing.assert_allclose(x[jnp.array([0, 2, 3, 5])], 0.0, atol=1e-12)


def test_true_gravity_follows_mismatch_knob():
    craft = TrueCraft(CraftParams(gravity_m_s2=9.0), TrueCraftParams(gravity_m_s2=9.8, mismatch=0.25))
    assert float(craft.effective()["gravity_m_s2"]) == pytest.approx(9.2)
    zero = TrueCraft(CraftParams(), TrueCraftParams(mismatch=0.0))
    e = zero.effective()
    assert float(e["drag_N_s_m"]) == 0.0 and float(e["misalignment_m"]) == 0.0
    assert float(e["mass_kg"]) == 1.0 and float(e["thrust_max_N"]) == 25.0


def test_the_model_drags_as_the_true_physics_and_the_true_drag_follows_the_knob_from_the_models():
    x = jnp.array([0.0, 5.0, 0.3, 2.0, -1.0, 0.5])
    u = jnp.array([12.0, 0.1])
    dragging = ApproxCraft(CraftParams(drag_N_s_m=0.2, rot_drag_N_m_s=0.05))
    plain = ApproxCraft()
    # one Euler step: the drag takes drag * v / m * dt off each velocity, rot_drag * omega / I * dt off omega
    np.testing.assert_allclose(dragging(x, u) - plain(x, u), [0, 0, 0, -0.2 * 2.0 * 0.1, 0.2 * 1.0 * 0.1,
                                                              -0.05 * 0.5 / 0.1 * 0.1], atol=1e-12)
    half = TrueCraft(CraftParams(drag_N_s_m=0.1), TrueCraftParams(drag_N_s_m=0.3, mismatch=0.5)).effective()
    assert float(half["drag_N_s_m"]) == pytest.approx(0.2)  # halfway from the model's drag to the true one
    with pytest.raises(ValueError, match="drag_N_s_m"):
        CraftParams(drag_N_s_m=-0.1)
    with pytest.raises(ValueError, match="rot_drag_N_m_s"):
        CraftParams(rot_drag_N_m_s=float("nan"))


def test_hover_holds_altitude_in_the_model():
    params = CraftParams(mass_kg=1.3, gravity_m_s2=9.0)
    model = ApproxCraft(params)
    x = jnp.array([1.0, 20.0, 0.0, 0.0, 0.0, 0.0])
    for k in range(100):
        x = model(x, params.hover_control, k)
    np.testing.assert_allclose(x, [1.0, 20.0, 0.0, 0.0, 0.0, 0.0], atol=1e-12)


def test_zero_mismatch_true_craft_hovers_at_model_hover():
    params = CraftParams()
    craft = TrueCraft(params, TrueCraftParams(mismatch=0.0))
    x = jnp.array([0.0, 5.0, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(craft(x, params.hover_control, 0), x, atol=1e-12)


def test_rk4_is_fourth_order_in_substeps():
    x = jnp.array([0.0, 10.0, 0.5, 3.0, 1.0, 1.5])
    u = jnp.array([14.0, 0.6])
    nominal = CraftParams(dt_s=0.4)

    def step(n):
        return TrueCraft(nominal, TrueCraftParams(substeps=n))(x, u, 0)

    exact = step(256)
    errors = [float(jnp.linalg.norm(step(n) - exact)) for n in (1, 2, 4, 8)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(orders > 3.7) and np.all(orders < 4.4), orders


def test_saturation_clips_thrust_and_torque():
    craft = TrueCraft(CraftParams(thrust_max_N=20.0, torque_max_N_m=1.0),
                      TrueCraftParams(saturation=0.5, misalignment_m=0.0))
    x = jnp.array([0.0, 50.0, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(craft(x, jnp.array([100.0, 5.0]), 0), craft(x, jnp.array([10.0, 0.5]), 0), atol=1e-14)


@pytest.mark.parametrize("model", [ApproxCraft(), TrueCraft()], ids=["approx", "true"])
def test_jit_vmap_grad_agree_with_plain_call(model):
    plain = model(X, U, 0)
    np.testing.assert_allclose(eqx.filter_jit(model)(X, U, 0), plain, rtol=1e-13, atol=1e-13)
    xs = jnp.stack([X, X + 0.1, X - 0.2])
    batched = jax.vmap(model, in_axes=(0, None, None))(xs, U, 0)
    for i in range(3):
        np.testing.assert_allclose(batched[i], model(xs[i], U, 0), rtol=1e-13, atol=1e-13)
    g = jax.grad(lambda u: jnp.sum(model(X, u, 0) ** 2))(U)
    g_jit = jax.jit(jax.grad(lambda u: jnp.sum(model(X, u, 0) ** 2)))(U)
    np.testing.assert_allclose(g, g_jit, rtol=1e-12)
    fd = central_jacobian(lambda u: jnp.sum(model(X, u, 0) ** 2)[None], U)[0]
    np.testing.assert_allclose(g, fd, rtol=1e-6)


def test_no_retrace_when_parameter_values_change():
    @eqx.filter_jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def step(model, x, u):
        return model(x, u, 0)

    for g in (9.81, 9.5, 10.2):
        for mismatch in (0.0, 0.5, 1.0):
            step(TrueCraft(CraftParams(), TrueCraftParams(gravity_m_s2=g, mismatch=mismatch)), X, U)

    @eqx.filter_jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def approx_step(model, x, u):
        return model(x, u, 0)

    for mass in (1.0, 2.0, 3.0):
        approx_step(ApproxCraft(CraftParams(mass_kg=mass, dt_s=0.05 * mass)), X, U)


def test_float32_smoke():
    for model in (ApproxCraft(), TrueCraft()):
        m32 = jax.tree_util.tree_map(lambda a: a.astype(jnp.float32) if eqx.is_inexact_array(a) else a, model)
        out = eqx.filter_jit(m32)(X.astype(jnp.float32), U.astype(jnp.float32), 0)
        assert out.dtype == jnp.float32
        np.testing.assert_allclose(out, model(X, U, 0), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize(
    "kwargs, match",
    [({"dt_s": 0.0}, "dt_s"), ({"dt_s": -0.1}, "dt_s"), ({"mass_kg": -1.0}, "mass_kg"),
     ({"inertia_kg_m2": float("nan")}, "inertia_kg_m2"), ({"mass_kg": "heavy"}, "mass_kg must be a number")],
)
def test_bad_craft_parameters_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CraftParams(**kwargs)


def test_bad_true_parameters_are_named():
    with pytest.raises(ValueError, match="substeps"):
        TrueCraftParams(substeps=0)
    with pytest.raises(ValueError, match="drag_N_s_m"):
        TrueCraftParams(drag_N_s_m=-1.0)
