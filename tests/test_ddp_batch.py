"""Batched DDP with lane refill: the same answers as ``jax.vmap(solve)``, lane by lane."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_ddp import PEND_H, PEND_KW, Pendulum, pendulum_cost, pendulum_terminal

from jaxrl_approx import ddp

X0S = jnp.array([[0.0, 0.0], [0.3, -0.2], [-0.1, 0.3], [jnp.nan, 0.0], [0.5, 0.5], [1.0, -1.0], [0.2, 0.0]])
US0 = jnp.zeros((PEND_H, 1))
KW = dict(max_iter=150, rtol=1e-12, gtol=1e-10, method="ddp", lower=jnp.array([-4.0]), upper=jnp.array([4.0]))


@pytest.fixture(scope="module")
def reference():
    def one(x0):
        return ddp.solve(Pendulum(), pendulum_cost, pendulum_terminal, x0, US0, throw=False, **KW)

    return jax.vmap(one)(X0S)


@pytest.mark.parametrize("lanes, chunk", [(3, 4), (7, 1000), (1, 7)])
def test_refill_matches_vmap(reference, lanes, chunk):
    batch = ddp.solve_batch(Pendulum(), pendulum_cost, pendulum_terminal, X0S, US0, lanes=lanes, chunk=chunk, **KW)
    np.testing.assert_array_equal(np.asarray(batch.iterations), np.asarray(reference.iterations))
    np.testing.assert_array_equal(np.asarray(batch.result._value), np.asarray(reference.result._value))
    assert np.asarray(batch.success).tolist() == [True, True, True, False, True, True, True]
    good = np.asarray(reference.success)
    np.testing.assert_allclose(np.asarray(batch.us)[good], np.asarray(reference.us)[good], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.asarray(batch.cost)[good], np.asarray(reference.cost)[good], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(batch.K)[good], np.asarray(reference.K)[good], rtol=1e-8, atol=1e-8)
    lane = batch.history[1].as_dict()
    np.testing.assert_allclose(lane["cost"], reference.history[1].as_dict()["cost"], rtol=1e-12)
    assert batch.us.shape == (X0S.shape[0], PEND_H, 1)


def test_per_problem_initial_controls_and_no_recompile():
    x0s = X0S[:3]
    us0 = jnp.stack([US0, US0 + 0.1, US0 - 0.1])
    first = ddp.solve_batch(Pendulum(), pendulum_cost, pendulum_terminal, x0s, us0, lanes=2, chunk=5, **PEND_KW)
    single = ddp.solve(Pendulum(), pendulum_cost, pendulum_terminal, x0s[1], us0[1], **PEND_KW)
    np.testing.assert_allclose(first.us[1], single.us, rtol=1e-9, atol=1e-9)
    shifted = x0s + 0.01
    compiles = []

    def listener(event, duration, **_):
        if "backend_compile" in event:
            compiles.append(event)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        again = ddp.solve_batch(Pendulum(damping=0.2), pendulum_cost, pendulum_terminal, shifted, us0,
                                lanes=2, chunk=3, **PEND_KW)  # fmt: skip
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert compiles == []
    assert np.all(np.asarray(again.success))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(x0s=jnp.zeros(2)), "x0s must have shape"),
        (dict(us0=jnp.zeros((2, PEND_H, 1))), "us0 must have shape"),
        (dict(lanes=0), "lanes must be"),
        (dict(chunk=0), "chunk must be"),
        (dict(method="newton"), "method must be"),
    ],
)
def test_bad_input(kwargs, match):
    args = dict(x0s=X0S[:3], us0=US0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        ddp.solve_batch(Pendulum(), pendulum_cost, pendulum_terminal, args.pop("x0s"), args.pop("us0"), **args)


@pytest.mark.parametrize("method, solver", [("ddp", ddp.DDP), ("ilqr", ddp.ILQR)])
def test_solver_object_equals_keywords(method, solver):
    box = dict(lower=KW["lower"], upper=KW["upper"])
    by_object = ddp.solve_batch(Pendulum(), pendulum_cost, pendulum_terminal, X0S[:4], US0,
                                solver(max_iter=150, rtol=1e-12, gtol=1e-10), lanes=3, chunk=4, **box)  # fmt: skip
    by_keywords = ddp.solve_batch(Pendulum(), pendulum_cost, pendulum_terminal, X0S[:4], US0, lanes=3, chunk=4,
                                  **{**KW, "method": method})  # fmt: skip
    np.testing.assert_array_equal(np.asarray(by_object.iterations), np.asarray(by_keywords.iterations))
    np.testing.assert_array_equal(np.asarray(by_object.cost), np.asarray(by_keywords.cost))
    np.testing.assert_array_equal(np.asarray(by_object.us), np.asarray(by_keywords.us))
    assert np.asarray(by_object.success).tolist() == [True, True, True, False]


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(lanes=True), ValueError, "lanes must be an integer"),
        (dict(chunk=2.5), ValueError, "chunk must be an integer"),
        (dict(max_iter=0), ValueError, "max_iter must be"),
        (dict(throw=False), TypeError, "'throw' is not a DDP option"),
        (dict(solver=ddp.ILQR(), method="ilqr"), ValueError, "not both"),
    ],
)
def test_bad_options(kwargs, error, match):
    with pytest.raises(error, match=match):
        ddp.solve_batch(Pendulum(), pendulum_cost, pendulum_terminal, X0S[:3], US0, **kwargs)
