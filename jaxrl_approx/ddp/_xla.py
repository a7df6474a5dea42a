r"""Every reliance of :mod:`jaxrl_approx.ddp` on undocumented XLA behaviour, in one place.

The DDP fast path on CPU (fewer µs per knot than XLA's usual path: ``benchmarks/README.md``,
"Measurements behind the defaults") rests on XLA:CPU internals that neither JAX nor XLA document as an
API. Nothing else in the package names them; :mod:`._kernel` and :mod:`._jit` ask this module.

1. The frontend attribute ``xla_cpu_small_call="true"`` (with ``inlineable="false"``, which keeps
   XLA's call inliner from dissolving the call) on a ``call`` (:func:`small_call`: a
   ``jax.jit(..., inline=False)`` traced under :func:`jax.experimental.xla_metadata.set_xla_metadata`,
   itself an experimental JAX API). XLA:CPU then emits the called computation as one native function
   instead of one thunk (one dispatch) per fusion. *Absent* (an XLA that does not know the
   attribute ignores it, as it ignores any frontend attribute it does not read): the call compiles
   as usual, the same operations on the thunk runtime; slower, same results to rounding.
2. ``SUPPORTED_PRIMITIVES``: the JAX primitives whose lowering that emitter was seen to compile.
   A scan whose body holds anything else takes the plain path (never a compile error). So does one
   with a reduction of ``REDUCTION_LIMIT`` (4096) elements or more: XLA:CPU gives that reduce a
   fusion kind the emitter does not implement, whatever the dtype (``Fusion kind not implemented on
   CPU``; a 16×16 ``linalg.mm``, the backward pass of the stacked sample-average problem in wind),
   and its failed attempt logs ``Compute function stack is not empty`` from C++ on the console
   before the call is compiled again.
3. ``emitter_failure``: the texts of the emitter's compile errors ("not implemented on CPU",
   "Failed to materialize symbols"); a call that fails so is compiled again without single kernels
   (:mod:`._jit`). Another text is raised as it is: an error, never a wrong result.
4. The compile option ``xla_cpu_use_fusion_emitters=False`` (:data:`CPU_COMPILER_OPTIONS`): XLA's
   classic emitters instead of the MLIR fusion emitters, which compile a DDP solve faster.
   *Absent* (XLA rejects an option it does not know, ``No such compile option``): it is probed once
   per process (:func:`cpu_compiler_options`) and left out; XLA's default emitters give the same
   results to rounding.

Tested on jax and jaxlib 0.10.2 (:data:`TESTED_JAX`: ``>=0.10.2,<0.11``; the pin in
``pyproject.toml`` caps jax below the next minor, and ``tests/test_fast_path.py`` fails, naming
this range, on any other version). With another jax or jaxlib none of the above is used: DDP runs
its plain path (XLA's usual compile of the same program: correct, slower), unless
``JAXRL_APPROX_SINGLE_KERNEL=1`` forces the fast path on (to test a new version; then widen
:data:`TESTED_JAX`). ``JAXRL_APPROX_SINGLE_KERNEL=0`` turns the single kernels off on any version.
:func:`fast_path` (``jaxrl_approx.ddp.fast_path()``) says what a solve traced now would use, and why.
"""

from __future__ import annotations

import functools
import os
import re
from collections.abc import Callable
from typing import NamedTuple

import jax
import jaxlib

#: Environment variable: ``0`` turns the single-kernel scans off, ``1`` forces the fast path on
#: outside :data:`TESTED_JAX`; unset (or anything else), the fast path is on where it was tested.
ENV_SWITCH = "JAXRL_APPROX_SINGLE_KERNEL"

#: The jax / jaxlib versions the fast path was tested on: lowest tested, first untested (exclusive).
TESTED_JAX = ((0, 10, 2), (0, 11, 0))

#: Frontend attributes that make a non-inlined call one XLA:CPU kernel (item 1 of the module docstring).
SMALL_CALL_ATTRIBUTES = {"xla_cpu_small_call": "true", "inlineable": "false"}

#: XLA:CPU compile options of the package's top-level DDP calls (item 4).
CPU_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False}

#: Primitives that XLA:CPU's whole-computation emitter handles (elementwise, shape, reductions, control
#: flow, gathers); not custom calls (LAPACK, callbacks), scatter, sort, FFT, collectives or dots.
SUPPORTED_PRIMITIVES = frozenset(
    """abs acos acosh add and argmax argmin asin asinh atan atan2 atanh bitcast_convert_type
    broadcast_in_dim cbrt ceil clamp concatenate cond convert_element_type copy copy_p cos cosh
    cumlogsumexp cummax cummin cumprod cumsum div dynamic_slice dynamic_update_slice eq
    erf erf_inv erfc exp exp2 expm1 expand_dims floor ge gt imag integer_pow iota is_finite le lgamma
    log log1p logistic lt max min mul ne neg nextafter not or pad pow real reduce_and reduce_max
    reduce_min reduce_or reduce_precision reduce_prod reduce_sum reduce_xor rem reshape rev round
    rsqrt scan select_n shift_left shift_right_arithmetic shift_right_logical sign sin sinh slice
    sqrt square squeeze stop_gradient sub tan tanh transpose while xor optimization_barrier
    pjit jit closed_call core_call remat checkpoint custom_jvp_call custom_vjp_call
    custom_vjp_call_jaxpr custom_lin split add_any gather stack unstack platform_index""".split()
)

#: Reductions (``REDUCTIONS``) over this many operand elements or more are not for the single-kernel emitter
#: (item 2): 4095 compiled, 4096 did not, in float32 and float64, for sums and maxima over any axes.
REDUCTION_LIMIT = 4096
REDUCTIONS = frozenset("reduce_sum reduce_max reduce_min reduce_prod reduce_and reduce_or reduce_xor".split())

try:
    from jax.experimental.xla_metadata import set_xla_metadata
except ImportError:  # an experimental API: without it no single kernels (the plain path)
    set_xla_metadata = None


def _version(text: str) -> tuple[int, ...]:
    """``"0.10.2"`` (or ``"0.10.2.dev20260101"``, ``"0.11.0rc1"``) as ``(0, 10, 2)``."""
    return tuple(int(p) for p in re.findall(r"\d+", text)[:3])


def tested_range() -> str:
    """The tested jax / jaxlib versions as a pip specifier, ``">=0.10.2,<0.11"``."""
    low, high = TESTED_JAX
    return f">={'.'.join(map(str, low))},<{high[0]}.{high[1]}"


def installed() -> tuple[str, str]:
    """The installed ``(jax, jaxlib)`` versions (read at each call)."""
    return jax.__version__, getattr(jaxlib, "__version__", "0")  # no version: untested


def tested(versions: tuple[str, ...] | None = None) -> bool:
    """Whether every version (default: the installed jax and jaxlib) lies in :data:`TESTED_JAX`."""
    low, high = TESTED_JAX
    return all(low <= _version(v) < high for v in (installed() if versions is None else versions))


def trusted() -> bool:
    """Whether the fast path may be used at all: a tested version, or ``JAXRL_APPROX_SINGLE_KERNEL=1``."""
    return os.environ.get(ENV_SWITCH) == "1" or tested()


def single_kernels() -> bool:
    """Whether scans may become single kernels (before the per-scan checks of :mod:`._kernel`)."""
    return set_xla_metadata is not None and os.environ.get(ENV_SWITCH) != "0" and trusted()


@functools.cache
def _accepted(options: tuple[tuple[str, object], ...], versions: tuple[str, str]) -> tuple:
    """``options`` if XLA compiles a trivial program with them, else ``()`` (probed once per jaxlib)."""
    try:
        jax.jit(lambda x: x + 1, compiler_options=dict(options)).lower(1.0).compile()
    except jax.errors.JaxRuntimeError as err:
        if "No such compile option" not in str(err):
            raise
        return ()
    return options


def cpu_compiler_options() -> dict:
    """The compile options of top-level CPU calls: :data:`CPU_COMPILER_OPTIONS` where :func:`trusted`
    and XLA accepts them, else none."""
    if not trusted():
        return {}
    return dict(_accepted(tuple(sorted(CPU_COMPILER_OPTIONS.items())), installed()))


def emitter_failure(err: Exception) -> bool:
    """Whether a compile error comes from XLA:CPU's single-kernel emitter (then compile without it)."""
    text = str(err)
    return "not implemented on CPU" in text or "Failed to materialize symbols" in text


def small_call(fun: Callable) -> Callable:
    """``fun`` as a non-inlined call that XLA:CPU emits as one kernel (:data:`SMALL_CALL_ATTRIBUTES`).
    Only for callers that checked :func:`single_kernels`."""

    def call(*args):
        with set_xla_metadata(**SMALL_CALL_ATTRIBUTES):
            return jax.jit(fun, inline=False)(*args)

    return call


class FastPath(NamedTuple):
    """What the DDP fast path does in this process (:func:`fast_path`)."""

    single_kernels: bool  # scans of top-level CPU solves may be one XLA:CPU kernel each
    compiler_options: dict  # XLA:CPU options of top-level CPU solves
    jax: str  # installed versions
    jaxlib: str
    tested: bool  # both lie in the range the fast path was tested on
    tested_range: str  # that range (pip specifier)
    reason: str  # why it is on or off


def fast_path() -> FastPath:
    """Whether a DDP solve traced now uses the fast path's XLA:CPU internals, and why.

    Read where a solve is slower than ``benchmarks/README.md`` says: outside the tested jax range the
    fast path is off (the plain path: the same results, more time per knot on CPU).
    """
    jax_v, jaxlib_v = installed()
    switch = os.environ.get(ENV_SWITCH)
    if switch == "0":
        reason = f"{ENV_SWITCH}=0: single kernels off"
    elif switch == "1":
        reason = f"{ENV_SWITCH}=1: forced on"
    elif not tested():
        reason = (f"jax {jax_v} / jaxlib {jaxlib_v} is outside the tested range {tested_range()}: plain path "
                  f"(install jax and jaxlib in that range, or set {ENV_SWITCH}=1 to try it)")
    else:
        reason = f"jax {jax_v} / jaxlib {jaxlib_v} in the tested range {tested_range()}"
    if set_xla_metadata is None and switch != "0":
        reason += "; jax.experimental.xla_metadata.set_xla_metadata is missing: no single kernels"
    if jax.default_backend() != "cpu":
        reason += f"; backend {jax.default_backend()}: XLA's usual path (the fast path is CPU only)"
    cpu = jax.default_backend() == "cpu"
    return FastPath(single_kernels=cpu and single_kernels(), compiler_options=cpu_compiler_options() if cpu else {},
                    jax=jax_v, jaxlib=jaxlib_v, tested=tested(), tested_range=tested_range(), reason=reason)
