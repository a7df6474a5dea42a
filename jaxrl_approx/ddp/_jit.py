"""``eqx.filter_jit`` with XLA:CPU compile options for top-level calls.

On CPU, XLA's MLIR fusion emitters spend most of a DDP solve's compile time
setting up one MLIR context per fused kernel; the classic emitters compile the
same program about twice as fast, and the scan bodies of DDP (many tiny
kernels) run as fast or faster (``benchmarks/README.md``). JAX accepts
compile options only on an outermost ``jit``, so a call with traced arguments
(under a user's ``jit`` or ``vmap``) takes the plain ``eqx.filter_jit`` path.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax

CPU_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False}


def filter_jit(fun):
    """Like ``eqx.filter_jit(fun)`` (positional arguments only, array outputs)."""
    plain = eqx.filter_jit(fun)

    def combined(dynamic, static):
        leaves, treedef = static
        return fun(*eqx.combine(dynamic, jax.tree_util.tree_unflatten(treedef, leaves)))

    tuned = jax.jit(combined, static_argnums=1, compiler_options=CPU_COMPILER_OPTIONS)

    @functools.wraps(fun)
    def call(*args):
        leaves = jax.tree_util.tree_leaves(args)
        if jax.default_backend() != "cpu" or any(isinstance(a, jax.core.Tracer) for a in leaves):
            return plain(*args)
        dynamic, static = eqx.partition(args, eqx.is_array)
        leaves, treedef = jax.tree_util.tree_flatten(static)  # hashable, as in eqx.filter_jit
        return tuned(dynamic, (tuple(leaves), treedef))

    return call
