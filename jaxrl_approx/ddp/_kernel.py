r"""Scans compiled as one XLA:CPU kernel.

On CPU, XLA runs a ``lax.scan`` as a while loop whose body is a sequence of
small kernels (one per fusion) dispatched by its thunk runtime; each has a
fixed dispatch cost whatever it computes. A DDP backward step is 10–20 such kernels
on ``n, m ≤ 12`` matrices, so dispatch, not arithmetic, set its speed
(``benchmarks/ddp_throughput.py``, section "per-kernel floor"). XLA:CPU can
instead emit a whole loop as one native function: it does so for loops that
read and write under a kilobyte, and for a ``call`` marked as a small call
(``_xla.small_call``; that module holds every undocumented XLA attribute
and option the package relies on, the jax versions they were tested on, and
what happens without them). ``scan`` wraps the scan in such a call.

That emitter does not support every operation (custom calls such as LAPACK
and callbacks, scatter, sort, FFT, collectives, dots, and the fusions XLA
forms for batched bodies), so a scan is one kernel only

- inside a top-level call compiled by ``_jit.filter_jit`` on CPU, which
  marks its tracing with ``allowing`` (under a user's ``jit`` or ``vmap``
  the compile options and the batching are not ours to know), and not under
  the package's own ``vmap`` (``_batch`` traces its lanes with
  ``allowing(False)``);
- when the body's jaxpr holds only primitives of a list of plain array
  operations (``_xla.SUPPORTED_PRIMITIVES``, nested calls and loops included),
  and no reduction of ``_xla.REDUCTION_LIMIT`` elements or more (a loop over
  such work is better multi-threaded anyway);
- with jax and jaxlib in the range the fast path was tested on, unless
  ``JAXRL_APPROX_SINGLE_KERNEL=0`` is in the environment (``=1`` forces it
  on outside that range; ``_xla.single_kernels``).

Otherwise it is the plain ``lax.scan``; and a compile that still fails in the
single-kernel emitter is redone without it (``_xla.emitter_failure``). Both
paths run the same operations; the results agree to rounding.
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend.core import ClosedJaxpr, Jaxpr

from . import _xla

_ALLOWED = contextvars.ContextVar("jaxrl_approx_single_kernel", default=False)


@contextlib.contextmanager
def allowing(flag: bool):
    """Scans traced inside may (``True``) or may not (``False``) become single kernels."""
    token = _ALLOWED.set(flag)
    try:
        yield
    finally:
        _ALLOWED.reset(token)


def enabled() -> bool:
    """Whether a scan traced now may be one kernel: ``allowing``, CPU, and ``_xla.single_kernels``
    (a tested jax, the environment switch)."""
    return _ALLOWED.get() and jax.default_backend() == "cpu" and _xla.single_kernels()


def _sub_jaxprs(eqn):
    for value in eqn.params.values():
        for v in value if isinstance(value, (tuple, list)) else (value,):
            if isinstance(v, ClosedJaxpr):
                yield v.jaxpr
            elif isinstance(v, Jaxpr):
                yield v


def _size(var) -> int:
    return int(np.prod(getattr(var.aval, "shape", ()), dtype=np.int64))


def plain(jaxpr) -> bool:
    """Whether every primitive of ``jaxpr`` (nested ones included) is in the supported list, and every
    reduction is below ``_xla.REDUCTION_LIMIT`` elements."""
    for eqn in jaxpr.eqns:
        if eqn.primitive.name not in _xla.SUPPORTED_PRIMITIVES:
            return False
        if eqn.primitive.name in _xla.REDUCTIONS and any(_size(v) >= _xla.REDUCTION_LIMIT for v in eqn.invars):
            return False
        if not all(plain(sub) for sub in _sub_jaxprs(eqn)):
            return False
    return True


def scan(step: Callable, init, xs, *, reverse: bool = False):
    """``jax.lax.scan(step, init, xs, reverse=reverse)``, as one kernel where it can."""

    def run(init_, xs_):
        return jax.lax.scan(step, init_, xs_, reverse=reverse)

    return single_kernel(run)(init, xs)


def scan_until_failure(step: Callable, init, xs, flag: Callable):
    """A reverse scan that stops working once a step has failed: ``lax.scan(step, init, xs, reverse=True)``
    (one ``scan``) whose steps after the first one with a false ``flag(y)`` skip ``step`` (a ``lax.cond``).

    Returns the ``ys`` of the scan; those of the steps skipped are zeros (``False``). The DDP backward
    pass fails at its first non-positive-definite ``Q̃_uu``, mostly within a few steps of ``t = H``;
    a failed pass (which raises ``μ`` and repeats) then costs those steps and ``H`` skips. The final
    carry is not returned.
    """
    y_shapes = jax.eval_shape(lambda c, x: step(c, x)[1], init, jax.tree_util.tree_map(lambda a: a[0], xs))

    def guarded(c, x):
        carry, alive = c

        def work(_):
            carry_, y = step(carry, x)
            return (carry_, flag(y)), y

        def skip(_):
            return (carry, jnp.array(False)), jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), y_shapes)

        return jax.lax.cond(alive, work, skip, None)

    _, ys = scan(guarded, (init, jnp.array(True)), xs, reverse=True)
    return ys


def _concrete_array(value) -> bool:
    """Whether ``value`` is an array known at trace time (not a tracer of the enclosing computation)."""
    return not isinstance(value, jax.core.Tracer) and jnp.ndim(value) > 0


def single_kernel(fun: Callable, otherwise: Callable | None = None) -> Callable:
    """``fun`` (of arrays) as one XLA:CPU kernel where ``enabled`` and its jaxpr is ``plain``;
    elsewhere ``otherwise`` (the same function written for XLA's usual path; default ``fun``).

    Only for loops over small per-step work: the kernel runs on one thread, so a large batched
    operation inside it would lose XLA's multi-threading.

    Arrays known at trace time (a model's tables, captured or passed) enter the kernel as arguments
    behind an optimisation barrier: XLA would otherwise sink them into the kernel as constants, and
    XLA:CPU's single-kernel emitter aborts the process on some of them (``Check failed:
    slice_to_buffer_table_index_.empty() || has_explicit_index``; a full DDP solve of a model that
    indexes a captured ``(600, 6)`` table did).
    """
    fallback = fun if otherwise is None else otherwise

    def call(*args):
        if not enabled():
            return fallback(*args)
        closed, shapes = jax.make_jaxpr(fun, return_shape=True)(*args)
        if not plain(closed.jaxpr):
            return fallback(*args)
        consts, leaves = ([jax.lax.optimization_barrier(c) if _concrete_array(c) else c for c in values]
                          for values in (closed.consts, jax.tree_util.tree_leaves(args)))
        out_tree = jax.tree_util.tree_structure(shapes)

        def kernel(consts_, *leaves_):
            return jax.tree_util.tree_unflatten(out_tree, jax.core.eval_jaxpr(closed.jaxpr, consts_, *leaves_))

        return _xla.small_call(kernel)(consts, *leaves)

    return call
