"""The DDP fast path is dependable: it runs only on the jax / jaxlib range it was tested on (pinned in
``pyproject.toml``; this file fails loudly on any other), elsewhere DDP takes its plain path with the
same results, and the line search's side-by-side rollouts are core's ``rollout_policies``, equal to
``rollout_policy`` lane by lane. Speed is measured in ``benchmarks/ddp_throughput.py``, never here."""

import re
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import jaxlib
import numpy as np
import pytest
from _problems import planar_craft

from jaxrl_approx import Policy, ddp, rollout_policy
from jaxrl_approx.core import rollout_policies

ROOT = Path(__file__).resolve().parents[1]
SWITCH = "JAXRL_APPROX_SINGLE_KERNEL"
H = 100


def _what_to_do(info) -> str:
    spec = info.tested_range
    return (f"Install them in that range (python -m pip install 'jax{spec}' 'jaxlib{spec}'), or, to qualify "
            f"this version, run tests/test_fast_path.py and tests/test_ddp_speed_paths.py with {SWITCH}=1 "
            "(the fast path forced on) and, if they pass, widen TESTED_JAX in jaxrl_approx/ddp/_xla.py and the "
            "jax / jaxlib cap in pyproject.toml.")


def test_installed_jax_is_the_range_the_fast_path_was_tested_on():
    info = ddp.fast_path()
    if not info.tested:
        pytest.fail(f"jax {info.jax} / jaxlib {info.jaxlib} is outside {info.tested_range}, the versions the DDP "
                    "fast path (single-kernel scans on XLA:CPU internals, jaxrl_approx/ddp/_xla.py) was tested on: "
                    "DDP runs its plain path there (the same results, 2-3x the time per knot). " + _what_to_do(info))
    assert info.single_kernels or jax.default_backend() != "cpu", info.reason
    if jax.default_backend() == "cpu":
        assert info.compiler_options == {"xla_cpu_use_fusion_emitters": False}, info


def _caps(requirement: str) -> tuple[str, str]:
    found = re.fullmatch(r"\s*(jax|jaxlib)\s*>=\s*([\d.]+)\s*,\s*<\s*([\d.]+)\s*", requirement)
    assert found, f"pyproject.toml: {requirement!r} should read 'NAME>=FLOOR,<CAP'"
    return found.group(2), found.group(3)


def _numbers(text: str) -> tuple[int, ...]:
    return tuple(int(p) for p in re.findall(r"\d+", text)[:3])


def test_pyproject_pins_jax_to_the_tested_range_and_the_installed_jax_obeys_it():
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    pins = {re.match(r"[a-z]+", d).group(0): d for d in deps if re.match(r"jax(lib)?\s*[<>=]", d)}
    assert set(pins) == {"jax", "jaxlib"}, deps
    info = ddp.fast_path()
    for name, installed in (("jax", jax.__version__), ("jaxlib", jaxlib.__version__)):
        floor, cap = _caps(pins[name])
        assert f"<{cap}" in info.tested_range, (
            f"pyproject.toml caps {name} at <{cap} but the fast path was tested on {info.tested_range}: "
            "keep the cap at the first untested minor (jaxrl_approx/ddp/_xla.py, TESTED_JAX)")
        if not _numbers(floor) <= _numbers(installed) < _numbers(cap):
            pytest.fail(f"{name} {installed} is outside {pins[name]}, the range pyproject.toml pins. "
                        + _what_to_do(info))


@pytest.mark.parametrize(("version", "switch", "kernels", "options"), [
    ("0.10.2", None, True, True),
    ("0.10.3.dev20270101", None, True, True),
    ("0.10.1", None, False, False),
    ("0.11.0", None, False, False),
    ("0.11.0", "1", True, True),  # forced on, to qualify a new version
    ("0.10.2", "0", False, True),  # single kernels off; the compile option stays
])  # fmt: skip
def test_the_fast_path_follows_the_version_and_the_switch(monkeypatch, version, switch, kernels, options):
    if jax.default_backend() != "cpu":
        pytest.skip("the fast path is CPU only")
    monkeypatch.setattr(jax, "__version__", version)
    monkeypatch.setattr(jaxlib, "__version__", version)
    if switch is None:
        monkeypatch.delenv(SWITCH, raising=False)
    else:
        monkeypatch.setenv(SWITCH, switch)
    info = ddp.fast_path()
    assert info.tested == ((0, 10, 2) <= _numbers(version) < (0, 11)), info
    assert info.single_kernels is kernels, info
    assert bool(info.compiler_options) is options, info
    if not info.tested and switch is None:
        assert info.tested_range in info.reason and "plain path" in info.reason, info.reason


# ------------------------------------------------------------ outside the range: the plain path



@pytest.fixture
def dumped(tmp_path):
    """The text of the modules JAX compiles while the fixture is active (``jax_dump_ir_to``)."""

    class Dump:
        def text(self):
            return "".join(p.read_text(errors="ignore") for p in tmp_path.rglob("*") if p.is_file())

    jax.config.update("jax_dump_ir_to", str(tmp_path))
    try:
        yield Dump()
    finally:
        jax.config.update("jax_dump_ir_to", "")


def _solve(**kw):
    f, l, lf = planar_craft(H)
    hover = jnp.tile(jnp.array([9.81, 0.0]), (H, 1))
    fresh = [lambda *a, g=g: g(*a) for g in (f, l, lf)]  # new callables: the solve traces again
    return ddp.solve(*fresh, jnp.zeros(6), hover, throw=False, max_iter=200, **kw)


@pytest.mark.parametrize("kw", [dict(method="ilqr"),
                                dict(method="ddp", lower=jnp.array([0.0, -2.0]), upper=jnp.array([12.0, 2.0]))],
                         ids=["ilqr", "ddp-box"])  # fmt: skip
def test_outside_the_tested_range_the_solve_is_the_plain_path(monkeypatch, tmp_path, kw):
    if jax.default_backend() != "cpu":
        pytest.skip("the fast path is CPU only")
    monkeypatch.delenv(SWITCH, raising=False)
    monkeypatch.setattr(jax, "__version__", "0.11.0")
    monkeypatch.setattr(jaxlib, "__version__", "0.11.0")
    jax.config.update("jax_dump_ir_to", str(tmp_path / "untested"))
    try:
        untested = _solve(**kw)
    finally:
        jax.config.update("jax_dump_ir_to", "")
    text = "".join(p.read_text(errors="ignore") for p in (tmp_path / "untested").rglob("*") if p.is_file())
    assert "xla_cpu_small_call" not in text  # (compile options are not in the IR; fast_path() reports them)
    monkeypatch.undo()
    monkeypatch.setenv(SWITCH, "0")  # the plain path on the tested version: single kernels off
    plain = _solve(**kw)
    monkeypatch.setenv(SWITCH, "1")
    fast = _solve(**kw)
    assert plain.result == ddp.RESULTS.successful
    for sol in (untested, fast):
        assert int(sol.iterations) == int(plain.iterations) and bool(sol.result == plain.result)
    # Without the fast path's internals: the plain path's results (the fusion emitters may round otherwise).
    np.testing.assert_allclose(untested.cost, plain.cost, rtol=1e-12)
    np.testing.assert_allclose(untested.us, plain.us, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(untested.K, plain.K, rtol=1e-10, atol=1e-10)
    # With them: the same solution to rounding (products and sums in another order).
    np.testing.assert_allclose(fast.cost, plain.cost, rtol=1e-10)
    np.testing.assert_allclose(fast.us, plain.us, rtol=1e-7, atol=1e-8)


def test_the_fast_path_is_taken_on_the_tested_version(monkeypatch, dumped):
    if not ddp.fast_path().tested or jax.default_backend() != "cpu":
        pytest.skip("outside the tested range (see test_installed_jax_is_the_range_the_fast_path_was_tested_on)")
    monkeypatch.delenv(SWITCH, raising=False)
    sol = _solve(method="ilqr")
    assert sol.result == ddp.RESULTS.successful
    text = dumped.text()
    assert "xla_cpu_small_call" in text
    # Both loops of an iteration are kernels of their own: the backward pass and the line search's rollouts.
    assert len(set(re.findall(r"func\.func private @(kernel\w*)", text))) >= 2


def _reduction_problem(n):
    # no dot anywhere (a dot keeps a scan off the emitter by itself): the backward pass's n x n products are
    # sums of n^3 elements (linalg.mm)
    f = lambda x, u, t: x + 0.05 * jnp.sin(jnp.roll(x, 1)) + 0.1 * jnp.concatenate([u, jnp.zeros(n - 2)])  # noqa: E731
    l = lambda x, u, t: (x - 1.0) @ (x - 1.0) + 0.1 * u @ u  # noqa: E731
    lf = lambda x: 10.0 * (x - 1.0) @ (x - 1.0)  # noqa: E731
    return f, l, lf


def test_a_large_reduction_keeps_its_scan_off_the_single_kernel_emitter(monkeypatch, capfd, dumped):
    # XLA:CPU's single-kernel emitter does not implement the fusion of a reduction of 4096 elements or more
    # ('Fusion kind not implemented on CPU'): the solve was compiled again without it, after XLA's C++ warning
    # 'Compute function stack is not empty' had reached the console (issue 36, item 14; the stacked
    # sample-average problem of a --wind run, n = 6 x samples). The scan now takes the plain path up front.
    if not ddp.fast_path().single_kernels:
        pytest.skip("the single kernels are off here (another jax, another backend or the switch)")
    monkeypatch.delenv(SWITCH, raising=False)
    guess = jnp.zeros((20, 2))
    below = ddp.solve(*_reduction_problem(15), jnp.zeros(15), guess, method="ddp", max_iter=50, throw=False)
    assert bool(below.success) and "xla_cpu_small_call" in dumped.text()  # 3375 products summed: one kernel
    capfd.readouterr()
    sol = ddp.solve(*_reduction_problem(16), jnp.zeros(16), guess, method="ddp", max_iter=50, throw=False)  # 4096
    assert bool(sol.success)
    assert "Compute function stack" not in capfd.readouterr().err  # XLA's C++ log writes to file descriptor 2
    monkeypatch.setenv(SWITCH, "0")
    plain = ddp.solve(*_reduction_problem(16), jnp.zeros(16), guess, method="ddp", max_iter=50, throw=False)
    assert int(sol.iterations) == int(plain.iterations)
    np.testing.assert_allclose(sol.cost, plain.cost, rtol=1e-10)
    np.testing.assert_allclose(sol.us, plain.us, rtol=1e-7, atol=1e-8)


def test_an_unknown_frontend_attribute_is_ignored_by_xla():
    # The premise of the fallback on an XLA that no longer knows ``xla_cpu_small_call``: it compiles
    # such a call as any other (here an attribute no XLA knows), with the same result.
    from jax.experimental.xla_metadata import set_xla_metadata

    def inner(x):
        return jnp.sin(x) * x + 1.0

    def marked(x):
        with set_xla_metadata(xla_cpu_no_such_attribute="true", inlineable="false"):
            return jax.jit(inner, inline=False)(x)

    x = jnp.linspace(0.0, 3.0, 7)
    np.testing.assert_array_equal(jax.jit(marked)(x), jax.jit(inner)(x))


# ------------------------------------------------------------ the one rollout, side by side


def _policies(key, n, m, lanes):
    ks = jax.random.split(key, 4)
    xs = jax.random.normal(ks[0], (H + 1, n))
    K = 0.1 * jax.random.normal(ks[1], (H, m, n))
    us = jax.random.normal(ks[2], (H, m))
    k = jax.random.normal(ks[3], (H, m))
    return [Policy(us=us + a * k, xs=xs, K=K) for a in (1.0, 0.5, 0.25)[:lanes]]


@pytest.mark.parametrize("box", [None, "fixed", "timed"])
def test_rollout_policies_equals_rollout_policy_lane_by_lane(key, box):
    f, _, _ = planar_craft(H)
    policies = _policies(key, 6, 2, 3)
    lower = upper = None
    if box == "fixed":
        lower, upper = jnp.array([8.0, -1.0]), jnp.array([11.0, 1.0])
    elif box == "timed":
        lower = jnp.tile(jnp.array([8.0, -1.0]), (H, 1)) - 0.01 * jnp.arange(H)[:, None]
        upper = lower + 2.5
    x0 = 0.1 * jnp.ones(6)
    lanes = jax.jit(lambda x: rollout_policies(f, x, policies, lower, upper))(x0)
    assert lanes.xs.shape == (3, H + 1, 6) and lanes.us.shape == (3, H, 2)
    for i, p in enumerate(policies):
        one = rollout_policy(f, x0, p, lower, upper)
        np.testing.assert_allclose(lanes.xs[i], one.xs, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(lanes.us[i], one.us, rtol=1e-12, atol=1e-12)
        if box is not None:
            assert np.all(lanes.us[i] >= np.broadcast_to(lower, (H, 2)) - 1e-15)
            assert np.all(lanes.us[i] <= np.broadcast_to(upper, (H, 2)) + 1e-15)
    if box is not None:  # the box binds somewhere, so the clipping is exercised
        assert np.any(np.isclose(lanes.us, np.broadcast_to(lower, (H, 2))[None]))


def test_rollout_policies_rejects_bad_input(key):
    f, _, _ = planar_craft(H)
    policies = _policies(key, 6, 2, 2)
    with pytest.raises(ValueError, match="policies is empty"):
        rollout_policies(f, jnp.zeros(6), [])
    short = Policy(us=policies[0].us[:-1], xs=policies[0].xs[:-1], K=policies[0].K[:-1])
    with pytest.raises(ValueError, match="share their shapes"):
        rollout_policies(f, jnp.zeros(6), [policies[0], short])
    with pytest.raises(ValueError, match="state size"):
        rollout_policies(f, jnp.zeros(5), policies)
    with pytest.raises(ValueError, match="lower must have shape"):
        rollout_policies(f, jnp.zeros(6), policies, lower=jnp.zeros(3))
