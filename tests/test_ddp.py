"""DDP / iLQR: Riccati on LQ, derivatives vs finite differences, nonlinear
convergence, control limits, regularisation, failures, vmap and recompilation."""

import equinox as eqx
import hypothesis.strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings

from jaxrl_approx import Policy, Trajectory, ddp, rollout, rollout_policy
from jaxrl_approx.ddp import dynamics_curvature, linearise

# ---------------------------------------------------------------- problems


class Linear(eqx.Module):
    A: jax.Array
    B: jax.Array

    def __call__(self, x, u, t):
        return self.A @ x + self.B @ u


class Quadratic(eqx.Module):
    Q: jax.Array
    R: jax.Array

    def __call__(self, x, u, t):
        return 0.5 * (x @ self.Q @ x + u @ self.R @ u)


class TerminalQuadratic(eqx.Module):
    Qf: jax.Array

    def __call__(self, x):
        return 0.5 * x @ self.Qf @ x


class Pendulum(eqx.Module):
    """θ'' = -g sin θ - b ω + u, explicit Euler, step dt_s."""

    dt_s: jax.Array = eqx.field(converter=jnp.asarray, default=0.05)
    damping: jax.Array = eqx.field(converter=jnp.asarray, default=0.1)

    def __call__(self, x, u, t):
        th, om = x
        acc = -9.81 * jnp.sin(th) - self.damping * om + u[0]
        return jnp.stack([th + self.dt_s * om, om + self.dt_s * acc])


def pendulum_cost(x, u, t):
    return 0.5 * 0.05 * (0.1 * u[0] ** 2 + 0.1 * (x[0] - jnp.pi) ** 2)


def pendulum_terminal(x):
    return 50.0 * ((x[0] - jnp.pi) ** 2 + 0.1 * x[1] ** 2)


def cartpole(x, u, t):
    """Cart-pole (cart mass 1, pole mass 0.1, half-length 0.5), Euler 0.05 s."""
    _, th, v, om = x
    mc, mp, ell, g = 1.0, 0.1, 0.5, 9.81
    s, c = jnp.sin(th), jnp.cos(th)
    temp = (u[0] + mp * ell * om**2 * s) / (mc + mp)
    alpha = (g * s - c * temp) / (ell * (4.0 / 3.0 - mp * c**2 / (mc + mp)))
    acc = temp - mp * ell * alpha * c / (mc + mp)
    return x + 0.05 * jnp.stack([v, om, acc, alpha])


def cartpole_cost(x, u, t):
    return 0.1 * x @ x + jnp.cos(x[1]) * u[0] ** 2 + 0.01 * t * jnp.sin(x[0] * u[0])


def cartpole_terminal(x):
    return jnp.sum(x**2) + jnp.cos(x[1]) ** 3


PEND_H = 60
PEND_KW = dict(max_iter=200, rtol=1e-14, gtol=1e-12)

# ------------------------------------------------------------ LQ and Riccati


def random_lq(seed, n=4, m=2):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, n))
    a *= 1.15 / np.max(np.abs(np.linalg.eigvals(a)))  # open-loop unstable
    b = rng.normal(size=(n, m))
    mq, mr = rng.normal(size=(n, n)), rng.normal(size=(m, m))
    q = mq @ mq.T / n + 0.1 * np.eye(n)
    r = mr @ mr.T / m + 0.1 * np.eye(m)
    return a, b, q, r, 5.0 * q, rng.normal(size=n)


def riccati(a, b, q, r, qf, x0, horizon):
    """Discrete-time finite-horizon LQR in numpy: gains, controls, states, cost."""
    p = qf
    gains = []
    for _ in range(horizon):
        gain = -np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        p = q + a.T @ p @ a + a.T @ p @ b @ gain
        p = 0.5 * (p + p.T)
        gains.append(gain)
    gains = np.array(gains[::-1])
    xs, us = [x0], []
    for t in range(horizon):
        us.append(gains[t] @ xs[-1])
        xs.append(a @ xs[-1] + b @ us[-1])
    return gains, np.array(us), np.array(xs), 0.5 * x0 @ p @ x0


def lq_problem(a, b, q, r, qf, dtype=jnp.float64):
    c = lambda z: jnp.asarray(z, dtype)  # noqa: E731
    return Linear(c(a), c(b)), Quadratic(c(q), c(r)), TerminalQuadratic(c(qf))


@pytest.mark.parametrize("method", ["ddp", "ilqr"])
@settings(max_examples=4, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_lq_one_iteration_to_riccati(method, seed):
    horizon = 25
    a, b, q, r, qf, x0 = random_lq(seed)
    gains, us_ref, xs_ref, cost_ref = riccati(a, b, q, r, qf, x0, horizon)
    us0 = np.random.default_rng(seed + 1).normal(size=(horizon, 2))
    sol = ddp.solve(*lq_problem(a, b, q, r, qf), x0, us0, method=method)
    assert sol.result == ddp.RESULTS.successful
    assert int(sol.iterations) == 1
    np.testing.assert_allclose(sol.us, us_ref, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(sol.K, gains, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(sol.xs, xs_ref, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(sol.cost, cost_ref, rtol=1e-10)
    np.testing.assert_allclose(sol.k, 0, atol=1e-8)
    assert float(sol.history.alpha[0]) == 1.0


def test_lq_expected_reduction_is_exact():
    a, b, q, r, qf, x0 = random_lq(3)
    f, l, lf = lq_problem(a, b, q, r, qf)
    us0 = jnp.asarray(np.random.default_rng(4).normal(size=(20, 2)))
    traj = eqx.filter_jit(rollout)(f, x0, us0)
    closed_loop_cost = eqx.filter_jit(
        lambda policy: ddp.total_cost(l, lf, rollout_policy(f, x0, policy))
    )
    cost0 = closed_loop_cost(Policy.open_loop(traj.us, traj.xs))
    d = ddp.improvement(f, l, lf, traj, method="ilqr")
    assert bool(d.success)
    for alpha in (1.0, 0.5, 0.125):
        actual = cost0 - closed_loop_cost(d.policy(traj, alpha))
        np.testing.assert_allclose(actual, d.expected_reduction(alpha), rtol=1e-9)


def test_improvement_around_a_trajectory_that_is_not_a_rollout():
    """A bias-corrected model reproduces a 'real' trajectory; the direction is
    the model's (derivatives along the real trajectory), as in the learning loop."""
    a, b, q, r, qf, x0 = random_lq(5)
    model, l, lf = lq_problem(a, b, q, r, qf)
    real = Linear(model.A * 1.05, model.B * 0.9)
    us = jnp.asarray(np.random.default_rng(6).normal(size=(15, 2)))
    s = rollout(real, x0, us)
    bias = s.xs[1:] - jax.vmap(model)(s.xs[:-1], s.us, jnp.arange(15))

    class Corrected(eqx.Module):
        model: Linear
        bias: jax.Array

        def __call__(self, x, u, t):
            return self.model(x, u, t) + self.bias[t]

    corrected = Corrected(model, bias)
    np.testing.assert_allclose(rollout(corrected, x0, us).xs, s.xs, rtol=1e-12, atol=1e-12)
    d1 = ddp.improvement(corrected, l, lf, s, method="ddp")
    d2 = ddp.improvement(model, l, lf, (s.xs, s.us), method="ddp")
    assert bool(d1.success)
    np.testing.assert_allclose(d1.k, d2.k, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(d1.K, d2.K, rtol=1e-10, atol=1e-12)


# ------------------------------------------------- derivatives vs finite diff

EPS = np.sqrt(np.finfo(np.float64).eps)


def central_diff(fun, z):
    """d fun / d z by central differences, ε = √eps · max(1, |z_i|); shape out + (len z,)."""
    z = np.asarray(z, np.float64)
    cols = []
    for i in range(z.size):
        h = EPS * max(1.0, abs(z[i]))
        e = np.zeros_like(z)
        e[i] = h
        cols.append((np.asarray(fun(z + e)) - np.asarray(fun(z - e))) / (2 * h))
    return np.stack(cols, axis=-1)


def test_derivatives_match_finite_differences():
    rng = np.random.default_rng(0)
    horizon, n = 4, 4
    xs = jnp.asarray(rng.normal(size=(horizon + 1, n)))
    us = jnp.asarray(rng.normal(size=(horizon, 1)))
    d = jax.jit(linearise, static_argnums=(0, 1, 2))(cartpole, cartpole_cost, cartpole_terminal, xs, us)
    tol = dict(rtol=1e-6, atol=1e-7)
    f, l, lf = jax.jit(cartpole), jax.jit(cartpole_cost), jax.jit(cartpole_terminal)
    gx = jax.jit(jax.grad(cartpole_cost, argnums=0))
    gu = jax.jit(jax.grad(cartpole_cost, argnums=1))
    jx = jax.jit(jax.jacfwd(cartpole, argnums=0))
    ju = jax.jit(jax.jacfwd(cartpole, argnums=1))
    curvature = jax.jit(dynamics_curvature, static_argnums=0)
    for t in range(horizon):
        x, u = np.asarray(xs[t]), np.asarray(us[t])
        np.testing.assert_allclose(d.fx[t], central_diff(lambda z: f(z, u, t), x), **tol)
        np.testing.assert_allclose(d.fu[t], central_diff(lambda z: f(x, z, t), u), **tol)
        np.testing.assert_allclose(d.lx[t], central_diff(lambda z: l(z, u, t), x), **tol)
        np.testing.assert_allclose(d.lu[t], central_diff(lambda z: l(x, z, t), u), **tol)
        np.testing.assert_allclose(d.lxx[t], central_diff(lambda z: gx(z, u, t), x), **tol)
        np.testing.assert_allclose(d.luu[t], central_diff(lambda z: gu(x, z, t), u), **tol)
        np.testing.assert_allclose(d.lux[t], central_diff(lambda z: gu(z, u, t), x), **tol)
        # Second-order dynamics term: Hessian of V_x·f vs differences of V_xᵀ f_z.
        vx = jnp.asarray(rng.normal(size=n))
        hxx, huu, hux = curvature(cartpole, vx, xs[t], us[t], t)
        np.testing.assert_allclose(hxx, central_diff(lambda z: vx @ jx(z, u, t), x), **tol)
        np.testing.assert_allclose(huu, central_diff(lambda z: vx @ ju(x, z, t), u), **tol)
        np.testing.assert_allclose(hux, central_diff(lambda z: vx @ ju(z, u, t), x), **tol)
    xf = np.asarray(xs[-1])
    np.testing.assert_allclose(d.vx, central_diff(lf, xf), **tol)
    np.testing.assert_allclose(d.vxx, central_diff(jax.jit(jax.grad(cartpole_terminal)), xf), **tol)


# ------------------------------------------------------ nonlinear convergence


@pytest.fixture(scope="module")
def pendulum_solutions():
    x0, us0 = jnp.zeros(2), jnp.zeros((PEND_H, 1))
    return {
        m: ddp.solve(Pendulum(), pendulum_cost, pendulum_terminal, x0, us0, method=m, **PEND_KW)
        for m in ("ddp", "ilqr")
    }


def test_ddp_and_ilqr_agree_ddp_converges_superlinearly(pendulum_solutions):
    full, gn = pendulum_solutions["ddp"], pendulum_solutions["ilqr"]
    assert full.result == ddp.RESULTS.successful and gn.result == ddp.RESULTS.successful
    np.testing.assert_allclose(full.cost, gn.cost, rtol=1e-9)
    np.testing.assert_allclose(full.us, gn.us, rtol=1e-4, atol=1e-4)
    assert float(full.xs[-1, 0]) == pytest.approx(np.pi, abs=0.05)  # swung up
    assert int(full.iterations) < int(gn.iterations) / 2
    # Cost gaps to the optimum: DDP's ratio of successive gaps falls towards 0
    # (super-linear); iLQR's stays near a constant (linear).
    best = float(full.cost)
    gaps = full.history.as_dict()["cost"] - best
    gaps = gaps[gaps > 1e-9 * abs(best)]
    ratios = gaps[1:] / gaps[:-1]
    assert ratios[-1] < 0.05
    assert np.all(np.diff(ratios[-3:]) < 0)
    gn_gaps = gn.history.as_dict()["cost"] - float(gn.cost)
    gn_gaps = gn_gaps[gn_gaps > 1e-9 * abs(best)]
    assert np.median(gn_gaps[-10:][1:] / gn_gaps[-10:][:-1]) > 0.3


def test_history_and_policy(pendulum_solutions):
    sol = pendulum_solutions["ddp"]
    h = sol.history.as_dict()
    n = int(sol.iterations)
    assert set(h) == {"cost", "grad_norm", "alpha", "mu", "expected_reduction", "actual_reduction", "initial_cost"}
    assert all(v.shape == (n,) for k, v in h.items() if k != "initial_cost")
    assert all(isinstance(v, np.ndarray) for v in h.values())
    assert np.all(np.isnan(np.asarray(sol.history.cost)[n:]))  # padding
    assert sol.history.cost.shape == (PEND_KW["max_iter"],)
    assert np.all(np.diff(np.concatenate([[h["initial_cost"]], h["cost"]])) <= 0)
    assert np.all((h["alpha"] >= 0) & (h["alpha"] <= 1))
    assert float(h["cost"][-1]) == float(sol.cost)
    trimmed = sol.history.trim()
    assert trimmed.cost.shape == (n,)
    # The policy reproduces the solution from x0, and its gains are the last pass's.
    traj = rollout_policy(Pendulum(), jnp.zeros(2), sol.policy)
    np.testing.assert_allclose(traj.xs, sol.xs, rtol=1e-12, atol=1e-12)
    assert isinstance(sol.policy, Policy)
    assert float(jnp.abs(sol.k).max()) < 1e-6


def test_warm_start(pendulum_solutions):
    sol = pendulum_solutions["ddp"]
    again = ddp.solve(Pendulum(), pendulum_cost, pendulum_terminal, jnp.zeros(2), sol, **PEND_KW)
    assert int(again.iterations) == 0 and again.result == ddp.RESULTS.successful
    np.testing.assert_allclose(again.us, sol.us, rtol=1e-12, atol=1e-12)
    x1 = jnp.array([0.05, -0.1])
    cold = ddp.solve(Pendulum(), pendulum_cost, pendulum_terminal, x1, jnp.zeros((PEND_H, 1)), **PEND_KW)
    warm = ddp.solve(Pendulum(), pendulum_cost, pendulum_terminal, x1, sol.policy, **PEND_KW)
    assert int(warm.iterations) < int(cold.iterations)
    np.testing.assert_allclose(warm.cost, cold.cost, rtol=1e-8)


# ------------------------------------------------------------ control limits


def test_box_bounds_exact_and_kkt_on_shooting_objective():
    horizon = 40
    x0, us0 = jnp.zeros(2), jnp.full((horizon, 1), 5.0)  # infeasible start: clipped
    lower = np.full((horizon, 1), -6.0)  # time-varying (H, m) lower, (m,) upper
    lower[-10:] = -1.0
    upper = np.full((1,), 6.0)
    sol = ddp.solve(
        Pendulum(), pendulum_cost, pendulum_terminal, x0, us0, lower=lower, upper=upper,
        max_iter=200, rtol=1e-14, gtol=1e-10,
    )  # fmt: skip
    assert sol.result == ddp.RESULTS.successful
    us = np.asarray(sol.us)
    assert np.all(us >= lower) and np.all(us <= upper)  # exactly
    at_lower, at_upper = us == lower, us == upper
    assert at_lower.any() and at_upper.any() and (~(at_lower | at_upper)).sum() >= 3
    assert np.all(np.asarray(sol.K)[at_lower[:, 0] | at_upper[:, 0]] == 0)

    def shooting(u):
        return ddp.total_cost(pendulum_cost, pendulum_terminal, rollout(Pendulum(), x0, u))

    g = np.asarray(jax.grad(shooting)(sol.us))
    scale = np.abs(g).max()
    free = ~(at_lower | at_upper)
    assert np.all(np.abs(g[free]) < 1e-6 * scale)
    assert np.all(g[at_lower] >= -1e-6 * scale) and np.all(g[at_upper] <= 1e-6 * scale)


def double_integrator(x, u, t):
    return jnp.stack([x[0] + 0.1 * x[1], x[1] + 0.1 * u[0]])


def di_cost(x, u, t):
    return 0.5 * (x[0] ** 2 + 0.1 * x[1] ** 2 + 0.1 * u[0] ** 2)


def di_terminal(x):
    return 10.0 * (x[0] ** 2 + x[1] ** 2)


def test_box_solve_matches_projected_gradient():
    horizon, lo, hi = 20, -0.5, 0.5
    x0 = jnp.array([2.0, 0.0])

    def shooting(u):
        return ddp.total_cost(di_cost, di_terminal, rollout(double_integrator, x0, u))

    u0 = jnp.zeros((horizon, 1))
    hess = jax.hessian(lambda v: shooting(v.reshape(horizon, 1)))(u0.ravel())
    step = 1.0 / float(np.linalg.eigvalsh(np.asarray(hess)).max())

    @jax.jit
    def projected_gradient(u):
        body = lambda _, v: jnp.clip(v - step * jax.grad(shooting)(v), lo, hi)  # noqa: E731
        return jax.lax.fori_loop(0, 4000, body, u)

    u_ref = projected_gradient(u0)
    sol = ddp.solve(double_integrator, di_cost, di_terminal, x0, u0, method="ilqr",
                    lower=jnp.array([lo]), upper=jnp.array([hi]))  # fmt: skip
    assert sol.result == ddp.RESULTS.successful
    assert np.any(np.asarray(sol.us) == lo)
    np.testing.assert_allclose(sol.us, u_ref, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(sol.cost, shooting(u_ref), rtol=1e-10)


# ------------------------------------------------------ regularisation, failure


def integrator(x, u, t):
    return x + u


def nonconvex_cost(x, u, t):
    return 0.05 * x[0] ** 2 + 0.25 * u[0] ** 4 - 0.5 * u[0] ** 2  # l_uu = -1 at u = 0


def small_terminal(x):
    return 0.05 * x[0] ** 2


def test_regularisation_rescues_indefinite_quu():
    x0, us0 = jnp.array([1.0]), jnp.zeros((10, 1))
    traj = rollout(integrator, x0, us0)
    bare = ddp.improvement(integrator, nonconvex_cost, small_terminal, traj, mu=0.0)
    assert not bool(bare.success)  # Q_uu = -1 + 0.1 < 0 at the last step
    helped = ddp.improvement(integrator, nonconvex_cost, small_terminal, traj, mu=10.0)
    assert bool(helped.success)
    sol = ddp.solve(integrator, nonconvex_cost, small_terminal, x0, us0)
    assert sol.result == ddp.RESULTS.successful
    h = sol.history.as_dict()
    assert h["mu"][0] > 0.9  # μ had to be raised before the first step
    assert float(sol.cost) < float(h["initial_cost"]) - 1.0
    np.testing.assert_allclose(np.abs(sol.us), 1.0, atol=0.1)  # the wells of u⁴/4 - u²/2
    final = ddp.improvement(integrator, nonconvex_cost, small_terminal, sol.trajectory, mu=0.0)
    assert bool(final.success) and float(final.grad_norm) < 1e-7


def unactuated(x, u, t):
    return x + 0.0 * u  # f_u = 0: μ f_uᵀ f_u cannot repair an indefinite l_uu


def test_regularisation_exhausted_status_and_error():
    x0, us0 = jnp.array([1.0]), jnp.zeros((5, 1))
    sol = ddp.solve(unactuated, nonconvex_cost, small_terminal, x0, us0, throw=False)
    assert sol.result == ddp.RESULTS.regularisation_exhausted
    assert int(sol.iterations) == 0 and float(sol.mu) > 0
    with pytest.raises(eqx.EquinoxRuntimeError, match="regularisation mu exceeded mu_max"):
        ddp.solve(unactuated, nonconvex_cost, small_terminal, x0, us0)


def exploding(x, u, t):
    return 10.0 * x**3 + u


def test_blow_up_is_nonfinite_status_and_error():
    # Without the feasibility phase a start whose rollout blows up is reported as such ...
    x0, us0 = jnp.array([1.0]), jnp.zeros((20, 1))
    sol = ddp.solve(exploding, di_cost_1d, small_terminal, x0, us0, throw=False, feasibility_phase=False)
    assert sol.result == ddp.RESULTS.nonfinite
    assert int(sol.iterations) == 0
    with pytest.raises(eqx.EquinoxRuntimeError, match="non-finite"):
        ddp.solve(exploding, di_cost_1d, small_terminal, x0, us0, feasibility_phase=False)
    # ... and with it (the default) the same start is made feasible first and then solved.
    rescued = ddp.solve(exploding, di_cost_1d, small_terminal, x0, us0, throw=False)
    assert rescued.result == ddp.RESULTS.successful and bool(jnp.isfinite(rescued.cost))


def di_cost_1d(x, u, t):
    return 0.5 * (x[0] ** 2 + u[0] ** 2)


# -------------------------------------------------------- vmap, no recompiles


def test_vmap_equals_separate_solves():
    us0 = jnp.zeros((PEND_H, 1))
    x0s = jnp.array([[0.0, 0.0], [0.1, 0.0], [-0.1, 0.3], [jnp.nan, 0.0]])

    def one(x0):
        return ddp.solve(Pendulum(), pendulum_cost, pendulum_terminal, x0, us0, throw=False, **PEND_KW)

    batch = jax.vmap(one)(x0s)
    nonfinite = np.asarray(batch.result == ddp.RESULTS.nonfinite)
    np.testing.assert_array_equal(nonfinite, [False, False, False, True])  # a bad lane reports
    np.testing.assert_array_equal(np.asarray(batch.success), [True, True, True, False])
    for i in range(3):
        single = one(x0s[i])
        assert int(batch.iterations[i]) == int(single.iterations)
        np.testing.assert_allclose(batch.us[i], single.us, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(batch.cost[i], single.cost, rtol=1e-12)
        np.testing.assert_allclose(batch.K[i], single.K, rtol=1e-8, atol=1e-8)


def test_changing_module_arrays_does_not_recompile():
    x0, us0 = jnp.zeros(2), jnp.zeros((PEND_H, 1))
    run = lambda p: ddp.solve(p, pendulum_cost, pendulum_terminal, x0, us0, throw=False, **PEND_KW)  # noqa: E731
    first = run(Pendulum(damping=0.1))
    compiles = []

    def listener(event, duration, **_):
        if "backend_compile" in event:
            compiles.append(event)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        second = run(Pendulum(damping=0.4, dt_s=0.06))
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert compiles == []
    assert float(second.cost) != float(first.cost)

    @eqx.filter_jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def jitted(p):
        return run(p)

    jitted(Pendulum(damping=0.2))
    jitted(Pendulum(damping=0.3, dt_s=0.04))


# ------------------------------------------------------- float32, bad input


def test_float32_smoke():
    a, b, q, r, qf, x0 = random_lq(11)
    _, _, _, cost_ref = riccati(a, b, q, r, qf, x0, 25)
    problem = lq_problem(a, b, q, r, qf, jnp.float32)
    sol = ddp.solve(*problem, jnp.asarray(x0, jnp.float32), jnp.zeros((25, 2), jnp.float32), method="ilqr")
    assert sol.result == ddp.RESULTS.successful
    assert sol.us.dtype == jnp.float32 and sol.K.dtype == jnp.float32
    assert np.all(np.isfinite(np.asarray(sol.xs)))
    np.testing.assert_allclose(float(sol.cost), cost_ref, rtol=1e-4)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(x0=jnp.zeros((2, 1))), "x0 must have shape"),
        (dict(x0=jnp.array([jnp.nan, 0.0])), "x0 must be finite"),
        (dict(us0=jnp.zeros(5)), "us0 must have shape"),
        (dict(lower=jnp.array([1.0]), upper=jnp.array([0.0])), "lower > upper"),
        (dict(lower=jnp.zeros((3, 1))), "lower must have shape"),
        (dict(upper=jnp.zeros(2)), "upper must have shape"),
        (dict(method="newton"), "method must be"),
        (dict(max_iter=0), "max_iter must be"),
        (dict(alphas=()), "alphas must be"),
    ],
)
def test_bad_input_names_the_argument(kwargs, match):
    args = dict(x0=jnp.zeros(2), us0=jnp.zeros((5, 1)))
    args.update(kwargs)
    x0, us0 = args.pop("x0"), args.pop("us0")
    with pytest.raises(ValueError, match=match):
        ddp.solve(Pendulum(), pendulum_cost, pendulum_terminal, x0, us0, **args)


def test_trajectory_argument_checks():
    with pytest.raises(ValueError, match="trajectory xs"):
        ddp.improvement(integrator, di_cost_1d, small_terminal, (jnp.zeros((3, 1)), jnp.zeros((3, 1))))
    traj = Trajectory(xs=jnp.zeros((4, 1)), us=jnp.zeros((3, 1)))
    assert ddp.improvement(integrator, di_cost_1d, small_terminal, traj).k.shape == (3, 1)


# ------------------------------------------------ solver objects and options


PEND_BOX = dict(lower=jnp.array([-2.0]), upper=jnp.array([2.0]))


@pytest.mark.parametrize(
    "solver, keywords",
    [
        (ddp.ILQR(max_iter=200), dict(method="ilqr", max_iter=200)),
        (
            ddp.DDP(max_iter=200, rtol=1e-14, gtol=1e-12, min_ratio=0.01, alpha_batch=None,
                    regularisation=ddp.Regularisation(mu0=0.5, factor=3.0)),  # fmt: skip
            dict(method="ddp", max_iter=200, rtol=1e-14, gtol=1e-12, min_ratio=0.01, alpha_batch=None, mu0=0.5,
                 mu_factor=3.0),  # fmt: skip
        ),
    ],
    ids=["ilqr", "ddp"],
)
def test_solver_object_equals_keywords(solver, keywords):
    assert ddp.options(**keywords) == solver
    x0, us0 = jnp.array([0.1, 0.0]), jnp.zeros((PEND_H, 1))
    by_object = ddp.solve(Pendulum(), pendulum_cost, pendulum_terminal, x0, us0, solver, throw=False, **PEND_BOX)
    by_keywords = ddp.solve(Pendulum(), pendulum_cost, pendulum_terminal, x0, us0, throw=False, **PEND_BOX,
                            **keywords)  # fmt: skip
    assert by_object.result == ddp.RESULTS.successful
    assert int(by_object.iterations) == int(by_keywords.iterations) > 1
    assert float(by_object.cost) == float(by_keywords.cost)
    np.testing.assert_array_equal(by_object.us, by_keywords.us)
    np.testing.assert_array_equal(by_object.history.as_dict()["mu"], by_keywords.history.as_dict()["mu"])


def test_default_solver_is_ddp_and_improvement_takes_a_solver():
    assert ddp.options() == ddp.DDP() and ddp.options(method="ilqr") == ddp.ILQR()
    assert ddp.DDP().second_order and not ddp.ILQR().second_order
    assert (ddp.DDP().method, ddp.ILQR().method) == ("ddp", "ilqr")
    assert isinstance(ddp.DDP(), ddp.AbstractDDPSolver) and isinstance(ddp.ILQR(), ddp.AbstractDDPSolver)
    traj = rollout(Pendulum(), jnp.array([0.3, 0.0]), 0.1 * jnp.ones((PEND_H, 1)))
    args = (Pendulum(), pendulum_cost, pendulum_terminal, traj)
    for name, solver in (("ddp", ddp.DDP()), ("ilqr", ddp.ILQR(max_iter=3))):
        by_method = ddp.improvement(*args, method=name, mu=0.1, **PEND_BOX)
        by_solver = ddp.improvement(*args, solver=solver, mu=0.1, **PEND_BOX)
        assert eqx.tree_equal(by_method, by_solver)
    full, gauss_newton = ddp.improvement(*args), ddp.improvement(*args, method="ilqr")
    assert eqx.tree_equal(full, ddp.improvement(*args, method="ddp"))
    assert not np.allclose(full.K, gauss_newton.K)  # the default is DDP's second-order pass
    with pytest.raises(ValueError, match="not both"):
        ddp.improvement(*args, method="ilqr", solver=ddp.ILQR())
    with pytest.raises(TypeError, match="solver must be"):
        ddp.improvement(*args, solver="ilqr")


def test_unknown_keyword_and_solver_with_keywords_raise():
    with pytest.raises(TypeError, match=r"'tol' is not a DDP option.*max_iter.*alpha_batch"):
        ddp.options(tol=1e-3)
    x0, us0 = jnp.zeros(2), jnp.zeros((5, 1))
    args = (Pendulum(), pendulum_cost, pendulum_terminal, x0, us0)
    with pytest.raises(TypeError, match="'mu_init' is not a DDP option"):
        ddp.solve(*args, mu_init=1.0)
    with pytest.raises(ValueError, match="not both.*max_iter"):
        ddp.solve(*args, ddp.ILQR(), max_iter=3)
    with pytest.raises(ValueError, match="not both"):
        ddp.solve(*args, solver=ddp.DDP(), method="ddp")
    with pytest.raises(TypeError, match="solver must be ddp.DDP"):
        ddp.solve(*args, "ilqr")


@pytest.mark.parametrize(
    "keywords, name",
    [
        (dict(mu_factor=1.0), "mu_factor"),
        (dict(mu_factor=0.5), "mu_factor"),
        (dict(mu0=-1.0), "mu0"),
        (dict(mu_min=0.0), "mu_min"),
        (dict(mu_max=float("nan")), "mu_max"),
        (dict(rtol=float("nan")), "rtol"),
        (dict(rtol=float("inf")), "rtol"),
        (dict(gtol=float("nan")), "gtol"),
        (dict(min_ratio=float("nan")), "min_ratio"),
        (dict(alphas=(1.0, 0.0)), "alphas"),
        (dict(alphas=(1.0, float("nan"))), "alphas"),
        (dict(alphas=()), "alphas"),
        (dict(alphas="large"), "alphas"),
        (dict(max_iter=0), "max_iter"),
        (dict(max_iter=2.5), "max_iter"),
        (dict(alpha_batch=True), "alpha_batch"),
        (dict(alpha_batch=0), "alpha_batch"),
        (dict(method="newton"), "method"),
    ],
)
def test_invalid_option_values_name_the_argument(keywords, name):
    with pytest.raises(ValueError, match=f"^{name}"):
        ddp.options(**keywords)
    with pytest.raises(ValueError, match=f"^{name}"):
        ddp.solve(Pendulum(), pendulum_cost, pendulum_terminal, jnp.zeros(2), jnp.zeros((5, 1)), **keywords)


def test_invalid_solver_fields_name_the_argument():
    with pytest.raises(ValueError, match="^max_iter"):
        ddp.ILQR(max_iter=-1)
    with pytest.raises(ValueError, match="^alphas"):
        ddp.DDP(alphas=(0.5, -0.5))
    with pytest.raises(ValueError, match="^mu_factor"):
        ddp.Regularisation(factor=1.0)
    with pytest.raises(ValueError, match="^regularisation must be a ddp.Regularisation"):
        ddp.DDP(regularisation=1.0)
    assert ddp.ILQR(alphas=[1, 0.5]).alphas == (1.0, 0.5)  # a list becomes a (hashable) tuple of floats


@pytest.mark.parametrize("wrap", [float, jnp.asarray], ids=["float", "array"])
def test_regularisation_schedule(wrap):
    fast = ddp.Regularisation(mu_min=1e-6, mu_max=1e8, factor=4.0)
    slow = ddp.Regularisation(mu_min=1e-6, mu_max=1e8, factor=4.0, accelerate=False)

    def check(result, expected):
        assert all(isinstance(v, float) if wrap is float else isinstance(v, jax.Array) for v in result)
        np.testing.assert_allclose([float(v) for v in result], expected, rtol=1e-15)

    mu, delta = wrap(0.0), wrap(1.0)
    check(fast.increase(mu, delta), (1e-6, 4.0))  # from 0 to the floor
    check(fast.increase(wrap(1e-6), wrap(4.0)), (1.6e-5, 16.0))  # the factor compounds
    check(fast.decrease(wrap(1.6e-5), wrap(16.0)), (4e-6, 0.25))  # the memory resets to 1/factor
    check(fast.decrease(wrap(4e-6), wrap(0.25)), (0.0, 0.0625))  # below the floor: zero
    check(slow.increase(wrap(1e-6), wrap(16.0)), (4e-6, 4.0))  # no acceleration: one factor a time
    check(slow.decrease(wrap(4e-6), wrap(0.0625)), (1e-6, 0.25))
    check(slow.decrease(wrap(1e-6), wrap(0.25)), (0.0, 0.25))
    assert bool(fast.exhausted(wrap(1e9))) and not bool(fast.exhausted(wrap(1e8)))
    if wrap is jnp.asarray:  # the same rule under jit (how the solve loop uses it)
        up = jax.jit(fast.increase)(jnp.asarray(1e-6), jnp.asarray(4.0))
        np.testing.assert_allclose([float(v) for v in up], (1.6e-5, 16.0), rtol=1e-15)


def test_changing_solver_numbers_does_not_recompile():
    x0, us0 = jnp.zeros(2), jnp.zeros((PEND_H, 1))
    run = lambda solver, x: ddp.solve(Pendulum(), pendulum_cost, pendulum_terminal, x, us0, solver,  # noqa: E731
                                      throw=False, **PEND_BOX)  # fmt: skip
    first = run(ddp.DDP(max_iter=80, rtol=1e-12), x0)
    shifted = x0 + 0.05
    compiles = []

    def listener(event, duration, **_):
        if "backend_compile" in event:
            compiles.append(event)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        other = ddp.DDP(max_iter=80, rtol=1e-8, gtol=1e-5, min_ratio=0.1,
                        regularisation=ddp.Regularisation(mu0=1.0, mu_min=1e-5, mu_max=1e9, factor=3.0))  # fmt: skip
        second = run(other, shifted)
        third = run(ddp.DDP(max_iter=80, rtol=1e-12), x0)
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert compiles == []
    assert second.result == ddp.RESULTS.successful and float(second.cost) != float(first.cost)
    assert float(second.history.as_dict()["mu"][0]) == 1.0  # mu0 of the new schedule
    assert float(third.cost) == float(first.cost)


def test_a_solver_is_a_pytree_that_jit_can_trace():
    x0, us0 = jnp.array([1.0]), jnp.zeros((10, 1))
    solve = lambda s: ddp.solve(integrator, di_cost_1d, small_terminal, x0, us0, s, throw=False)  # noqa: E731
    solver = ddp.ILQR(rtol=jnp.asarray(1e-10), regularisation=ddp.Regularisation(mu0=jnp.asarray(0.1)))
    traced = eqx.filter_jit(solve)(solver)  # rtol and mu0 are tracers inside
    direct = solve(ddp.ILQR(rtol=1e-10, regularisation=ddp.Regularisation(mu0=0.1)))
    assert int(traced.iterations) == int(direct.iterations)
    np.testing.assert_allclose(traced.us, direct.us, rtol=1e-12, atol=1e-14)


def _loop_dynamics(x, u, t):
    """x + 0.1 * (sin(x) + u) after a while_loop with a dynamic trip count (as MJX's constraint solver):
    reverse mode cannot pass it."""
    def body(carry):
        i, y = carry
        return i + 1, y + 0.1 / 3 * (jnp.sin(x) + u)

    return jax.lax.while_loop(lambda c: c[0] < 3, body, (0, x))[1]


def test_dynamics_curvature_falls_back_to_forward_over_forward_where_reverse_mode_fails():
    x, u, vx = jnp.array([0.3, -0.7]), jnp.array([0.5, 0.2]), jnp.array([2.0, -1.0])
    with pytest.raises(ValueError, match="Reverse-mode differentiation"):
        jax.hessian(lambda z: vx @ _loop_dynamics(z[:2], z[2:], 0))(jnp.concatenate([x, u]))
    hxx, huu, hux = ddp.dynamics_curvature(_loop_dynamics, vx, x, u, 0)
    np.testing.assert_allclose(hxx, jnp.diag(-0.1 * vx * jnp.sin(x)), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(huu, jnp.zeros((2, 2)), atol=1e-15)
    np.testing.assert_allclose(hux, jnp.zeros((2, 2)), atol=1e-15)
    # full DDP through it solves (the backward pass takes the same path inside the scan)
    sol = ddp.solve(_loop_dynamics, lambda x, u, t: x @ x + u @ u, lambda x: 10 * x @ x, x, jnp.zeros((10, 2)),
                    ddp.DDP(max_iter=50))
    ref = ddp.solve(lambda x, u, t: x + 0.1 * (jnp.sin(x) + u), lambda x, u, t: x @ x + u @ u,
                    lambda x: 10 * x @ x, x, jnp.zeros((10, 2)), ddp.DDP(max_iter=50))
    np.testing.assert_allclose(sol.us, ref.us, rtol=1e-10, atol=1e-12)


def test_solves_that_differ_only_in_max_iter_share_one_compiled_program():
    # the plan (200 iterations) and the re-plan (100) were two programs of the same solve, each compiled on a first
    # run (about 10 s each on the craft): max_iter is now traced, the history compiled with history_rows rows
    lowered = []

    def listen(event, duration, **kwargs):
        if event == "/jax/core/compile/jaxpr_to_mlir_module_duration":
            lowered.append(str(kwargs.get("fun_name")))

    def pushed(x, u, t):  # a model no other test solves: its program is compiled here
        return x + 0.1 * jnp.tanh(u) + 0.01

    x0, us0 = jnp.array([1.0]), jnp.zeros((12, 1))
    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        few = ddp.solve(pushed, di_cost_1d, small_terminal, x0, us0, ddp.DDP(max_iter=1), throw=False)
        first = lowered.count("jit(combined)")
        many = ddp.solve(pushed, di_cost_1d, small_terminal, x0, us0, ddp.DDP(max_iter=200), throw=False)
        again = lowered.count("jit(combined)")
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert first >= 1 and again == first  # the second cap ran the first one's program
    assert few.history.cost.shape == (1,) and many.history.cost.shape == (200,)  # cut back to max_iter rows
    assert int(few.iterations) == 1 and few.result == ddp.RESULTS.max_iterations  # the cap still stops the loop
    assert int(many.iterations) < 200 and bool(many.success)
    np.testing.assert_array_equal(many.history.as_dict()["cost"][:1], few.history.as_dict()["cost"])
    sols = ddp.solve_batch(pushed, di_cost_1d, small_terminal, jnp.ones((3, 1)), us0, ddp.ILQR(max_iter=30))
    assert sols.history.cost.shape == (3, 30)
