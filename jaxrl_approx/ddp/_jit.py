"""``eqx.filter_jit`` with XLA:CPU compile options for top-level calls.

On CPU, XLA's MLIR fusion emitters spend most of a DDP solve's compile time
setting up one MLIR context per fused kernel; the classic emitters compile the
same program about twice as fast, and the scan bodies of DDP (many tiny
kernels) run as fast or faster (``benchmarks/README.md``). JAX accepts
compile options only on an outermost ``jit``, so a call with traced arguments
(under a user's ``jit`` or ``vmap``) takes the plain ``eqx.filter_jit`` path.

The top-level path also lets the package's scans run as single kernels
(:mod:`._kernel`); should XLA fail to compile one, that call is compiled again
without them, and so are later calls with the same static arguments.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax

from . import _kernel

CPU_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False}


def filter_jit(fun):
    """Like ``eqx.filter_jit(fun)`` (positional arguments only, array outputs)."""
    plain = eqx.filter_jit(fun)

    def traced(single_kernel):
        def combined(dynamic, static):
            leaves, treedef = static
            with _kernel.allowing(single_kernel):
                return fun(*eqx.combine(dynamic, jax.tree_util.tree_unflatten(treedef, leaves)))

        return jax.jit(combined, static_argnums=1, compiler_options=CPU_COMPILER_OPTIONS)

    tuned, tuned_plain = traced(True), traced(False)
    failed = set()  # static arguments whose single-kernel compile failed

    @functools.wraps(fun)
    def call(*args):
        leaves = jax.tree_util.tree_leaves(args)
        if jax.default_backend() != "cpu" or any(isinstance(a, jax.core.Tracer) for a in leaves):
            return plain(*args)
        dynamic, static = eqx.partition(args, eqx.is_array)
        key = (tuple(jax.tree_util.tree_leaves(static)), jax.tree_util.tree_structure(static))  # as eqx.filter_jit
        if key not in failed:
            try:
                return tuned(dynamic, key)
            except jax.errors.JaxRuntimeError as err:
                if not _kernel.emitter_failure(err):
                    raise
                failed.add(key)
        return tuned_plain(dynamic, key)

    return call
