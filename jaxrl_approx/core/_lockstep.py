r"""Lockstep batching of independent host-side loops at their jitted calls.

The learning loop decides on the host (which step sizes to fly, whether to
re-plan, when to stop) and computes in a handful of jitted functions (the DDP
solve, the backward pass, the rollouts of trials, the parameter fit). Many
learning problems are batched without a second copy of that loop: each runs
the one loop as a worker (a `greenlet <https://greenlet.readthedocs.io>`_, a
coroutine with its own stack), and every jitted function marked
:func:`batchable` is a rendezvous (:class:`Lockstep`): the worker hands its
call over and is suspended. When every live worker waits at one, the calls that
share a function, static arguments and array shapes run as **one**
``jax.vmap`` of it (optionally sharded over a device mesh), and each worker
resumes with its own slice. Every group of two or more is padded to one lane
count per batch, the power of two at or above the number of workers, so each
function compiles once per batch-size bucket (not again for every smaller
group as workers finish), and a later batch of that bucket compiles nothing. A worker's results are
those of its own single run up to floating-point rounding (a batched ``dot``
may sum in another order); calls of different shapes or functions run in
separate groups of the same round.

Workers are coroutines in one OS thread, not threads: they never run JAX
computations at the same time (Python threads running XLA:CPU programs at once
can hang in XLA's multi-threaded Eigen pool: ``benchmarks/README.md``,
"Measurements behind the defaults"). The order of
work is fixed, so a batch is reproducible.

Outside a lockstep a batchable function is just the function: single runs are
untouched. Inside a traced function (tracer arguments) the rendezvous is
bypassed, so nesting is safe.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence

import equinox as eqx
import greenlet
import jax
import jax.numpy as jnp
import numpy as np

_WORKERS: dict = {}  # worker greenlet -> its Lockstep


def current() -> "Lockstep | None":
    """The lockstep the running code is a worker of (``None`` outside one)."""
    return _WORKERS.get(greenlet.getcurrent())


def batchable(fn: Callable) -> Callable:
    """Mark a jitted function (positional arguments, pytree of arrays out) as a rendezvous point.

    Called by a worker of a :class:`Lockstep` with concrete arguments, the call waits for the
    round and runs vmapped with the others' calls; otherwise it is ``fn`` itself.
    """

    @functools.wraps(fn)
    def call(*args):
        lock = current()
        if lock is None or any(isinstance(a, jax.core.Tracer) for a in jax.tree_util.tree_leaves(args)):
            return fn(*args)
        return lock.submit(fn, args)

    call.__wrapped_batchable__ = fn
    return call


class _Request:
    __slots__ = ("fn", "args", "result", "error")

    def __init__(self, fn, args):
        self.fn, self.args, self.result, self.error = fn, args, None, None


def _static_key(args):
    dynamic, static = eqx.partition(args, eqx.is_array)
    key = (tuple(jax.tree_util.tree_leaves(static)), jax.tree_util.tree_structure(static))
    return dynamic, key


@functools.lru_cache(maxsize=None)
def _stacker(count: int):
    return jax.jit(lambda *trees: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *trees))


@functools.lru_cache(maxsize=None)
def _unstacker(count: int):
    return jax.jit(lambda tree: [jax.tree_util.tree_map(lambda a, i=i: a[i], tree) for i in range(count)])


def _lanes(count: int, multiple: int) -> int:
    """The padded batch size: the next power of two (so few sizes compile), a multiple of the device count."""
    size = 1 << max(count - 1, 0).bit_length()
    return -(-size // multiple) * multiple


class _Done:
    __slots__ = ("value", "error")

    def __init__(self, value=None, error=None):
        self.value, self.error = value, error


class Lockstep:
    """The rendezvous of a set of workers; :meth:`run` runs them and serves their rounds.

    Args:
        devices: the devices a batch is sharded over (``None``: the default device only). With more
            than one, each group is padded to a multiple of their number and placed with a
            :class:`jax.sharding.NamedSharding` over a one-axis :class:`jax.sharding.Mesh` ``("batch",)``.
    """

    def __init__(self, devices: Sequence | None = None):
        self._unbatchable: set = set()
        self._pad = 1  # the lane count of this batch's groups (set by run)
        self.lane_counts: set = set()  #: the lane counts the groups ran with (one per batch bucket)
        devices = list(devices) if devices is not None else []
        self.devices = devices
        if len(devices) > 1:
            self._mesh = jax.sharding.Mesh(np.asarray(devices), ("batch",))
            self._sharding = jax.sharding.NamedSharding(self._mesh, jax.sharding.PartitionSpec("batch"))
        else:
            self._mesh = self._sharding = None
        self.rounds = 0  #: rendezvous rounds served
        self.batched_calls = 0  #: calls that ran inside a vmapped group of two or more
        self.single_calls = 0  #: calls that ran alone (a group of one, or not batchable)
        self.sharded_calls = 0  #: calls whose group was sharded over more than one device

    def submit(self, fn, args):
        """A worker's call: suspend the worker until its round has run; its result (or its exception)."""
        req = _Request(fn, args)
        greenlet.getcurrent().parent.switch(req)
        if req.error is not None:
            raise req.error
        return req.result

    def run(self, tasks: Sequence[Callable[[], object]]) -> list:
        """Run every task as a worker to the end; each task's return value, or its exception as a ``_Done``."""
        done: list = [None] * len(tasks)
        self._pad = _lanes(len(tasks), max(len(self.devices), 1))

        def body(task):
            try:
                return _Done(value=task())
            except BaseException as e:  # noqa: BLE001 - handed to the caller of run
                return _Done(error=e)

        workers = [greenlet.greenlet(functools.partial(body, t)) for t in tasks]
        for g in workers:
            _WORKERS[g] = self
        try:
            waiting = {}
            for i, g in enumerate(workers):  # each worker runs to its first call (or to its end)
                self._arrived(i, g.switch(), waiting, done)
            while waiting:
                self.rounds += 1
                batch = list(waiting.items())
                self._serve([req for _, req in batch])
                waiting = {}
                for i, _ in batch:  # resume in task order: the round's work is the same every time
                    self._arrived(i, workers[i].switch(), waiting, done)
        finally:
            for g in workers:
                _WORKERS.pop(g, None)
        return done

    @staticmethod
    def _arrived(i, what, waiting, done):
        if isinstance(what, _Done):
            done[i] = what
        else:
            waiting[i] = what

    def _serve(self, batch) -> None:
        groups: dict = {}
        for req in batch:
            try:
                dynamic, key = _static_key(req.args)
                hash(key)
                shapes = tuple((a.shape, a.dtype) for a in jax.tree_util.tree_leaves(dynamic))
                gkey = (req.fn, key, jax.tree_util.tree_structure(dynamic), shapes)
            except TypeError:  # static arguments that cannot be hashed: run alone
                gkey = (req,)
                dynamic = key = None
            groups.setdefault(gkey, []).append((req, dynamic, key))
        for gkey, members in groups.items():
            self._run_group(gkey, members)

    def _run_alone(self, members) -> None:
        for req, _, _ in members:
            self.single_calls += 1
            try:
                req.result = req.fn(*req.args)
            except Exception as e:  # delivered to the worker that made the call
                req.error = e

    def _run_group(self, gkey, members) -> None:
        if len(members) == 1 or len(gkey) == 1 or gkey in self._unbatchable:
            return self._run_alone(members)
        fn, key = members[0][0].fn, members[0][2]
        lanes = max(_lanes(len(members), max(len(self.devices), 1)), self._pad)
        self.lane_counts.add(lanes)
        dynamics = [d for _, d, _ in members]
        dynamics += [dynamics[-1]] * (lanes - len(dynamics))  # padding lanes repeat the last call
        try:
            stacked = _stacker(lanes)(*dynamics)
            if self._sharding is None:
                outs = _unstacker(lanes)(vmapped(fn)(stacked, key))
            else:
                stacked = jax.device_put(stacked, self._sharding)
                outs = _unstacker(lanes)(vmapped(fn, self._mesh)(stacked, key))
        except Exception:  # not vmappable (a callback, a host check): these calls run one by one from now on
            self._unbatchable.add(gkey)
            return self._run_alone(members)
        for (req, _, _), out in zip(members, outs):
            req.result = out
        self.batched_calls += len(members)
        if self._sharding is not None:
            self.sharded_calls += len(members)


@functools.lru_cache(maxsize=None)
def vmapped(fn, mesh: jax.sharding.Mesh | None = None):
    """The program a lockstep runs a group of ``fn``'s calls with: ``jit(vmap(fn))`` over the array
    arguments, the rest static; one per function (and mesh), kept across lockstep batches (so a second
    batch with new values does not compile again).

    With a ``mesh`` (one axis, ``"batch"``) the lanes are split over its devices with
    :func:`jax.shard_map`: each device runs the vmapped calls of its own lanes, its loops to its own
    lanes' end, and nothing crosses devices (a partitioned ``vmap`` of a ``while_loop`` would agree on
    every step across devices, and hung on two host CPU devices here)."""

    def lanes(dynamic, static_key):
        leaves, treedef = static_key
        static = jax.tree_util.tree_unflatten(treedef, leaves)

        def local(d):
            return jax.vmap(lambda one: fn(*eqx.combine(one, static)))(d)

        if mesh is None:
            return local(dynamic)
        spec = jax.sharding.PartitionSpec("batch")
        return jax.shard_map(local, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)(dynamic)

    return jax.jit(lanes, static_argnums=1)


def run_workers(tasks: Sequence[Callable[[], object]], *, devices=None,
                return_exceptions: bool = False) -> tuple[list, Lockstep]:
    """Run ``tasks`` (callables of no argument) in lockstep; ``(results, lockstep)``.

    A task's exception is re-raised after every task has finished (the first, in task order), or
    returned in its place with ``return_exceptions``.
    """
    lock = Lockstep(devices)
    done = lock.run(tasks)
    results = []
    for d in done:
        if d.error is not None and not (return_exceptions and isinstance(d.error, Exception)):
            raise d.error
        results.append(d.error if d.error is not None else d.value)
    return results, lock
