"""``eqx.filter_jit`` with XLA:CPU compile options for top-level calls.

On CPU, XLA's MLIR fusion emitters spend most of a DDP solve's compile time
setting up one MLIR context per fused kernel; the classic emitters compile the
same program faster, and the scan bodies of DDP (many tiny
kernels) run as fast or faster (``benchmarks/README.md``). JAX accepts
compile options only on an outermost ``jit``, so a call with traced arguments
(under a user's ``jit`` or ``vmap``) takes the plain ``eqx.filter_jit`` path.

The top-level path also lets the package's scans run as single kernels
(:mod:`._kernel`); should XLA fail to compile one, that call is compiled again
without them, and so are later calls with the same static arguments. The
options are :func:`._xla.cpu_compiler_options` (none outside the jax versions
they were tested on, or where XLA rejects them), read at each call.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax

from . import _kernel, _xla


def filter_jit(fun):
    """Like ``eqx.filter_jit(fun)`` (positional arguments only, array outputs)."""
    plain = eqx.filter_jit(fun)

    @functools.cache
    def traced(single_kernel: bool, options: tuple):
        def combined(dynamic, static):
            leaves, treedef = static
            with _kernel.allowing(single_kernel):
                return fun(*eqx.combine(dynamic, jax.tree_util.tree_unflatten(treedef, leaves)))

        extra = {"compiler_options": dict(options)} if options else {}  # none: jax's plain jit
        return jax.jit(combined, static_argnums=1, **extra)

    failed = set()  # static arguments whose single-kernel compile failed

    @functools.wraps(fun)
    def call(*args):
        leaves = jax.tree_util.tree_leaves(args)
        if jax.default_backend() != "cpu" or any(isinstance(a, jax.core.Tracer) for a in leaves):
            return plain(*args)
        dynamic, static = eqx.partition(args, eqx.is_array)
        key = (tuple(jax.tree_util.tree_leaves(static)), jax.tree_util.tree_structure(static))  # as eqx.filter_jit
        options = tuple(sorted(_xla.cpu_compiler_options().items()))
        if key not in failed:
            try:
                return traced(True, options)(dynamic, key)
            except jax.errors.JaxRuntimeError as err:
                if not _xla.emitter_failure(err):
                    raise
                failed.add(key)
        return traced(False, options)(dynamic, key)

    return call
