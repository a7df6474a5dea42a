"""Ray's tasks behind the ``concurrent.futures.Executor`` interface, for ``sweep(..., executor=...)``.

Ray has no ``concurrent.futures.Executor`` of its own (its ``ray.util.multiprocessing.Pool`` is the
``multiprocessing`` interface); each of its task results is an ``ObjectRef`` that ``ObjectRef.future()`` wraps in a
``concurrent.futures.Future``. [`RayExecutor`][jaxrl_approx.pilots.RayExecutor] submits a function as a Ray task and
hands back that future, so every scenario of a sweep is one Ray task, on one machine or on a Ray cluster.
"""

from __future__ import annotations

import concurrent.futures
import threading


def _import_ray():
    try:
        import ray
    except ImportError as e:  # the optional extra
        raise ImportError("RayExecutor needs Ray: pip install 'jaxrl_approx[ray]' (or pip install ray).") from e
    return ray


def _call(fn, /, *args, **kwargs):
    """The one Ray task: ``fn(*args, **kwargs)`` (Ray's ``remote`` takes Python functions only, not a built-in
    or a class, so any callable travels as an argument)."""
    return fn(*args, **kwargs)


class RayExecutor(concurrent.futures.Executor):
    """A ``concurrent.futures.Executor`` whose tasks are Ray tasks.

    ``sweep(scenarios, executor=RayExecutor())`` learns every scenario as one Ray task: on a local Ray instance
    that the executor starts (``ray.init(**init)``) and stops again at ``shutdown()``, or on the Ray instance or
    cluster this process is already connected to (``ray.init(address=...)`` called before; it is left running).

    Args:
        num_cpus: CPUs Ray reserves for each task (default 1: one scenario per core, as a process pool of one
            worker per core). A task of a sweep is a whole learning run in the worker process.
        max_retries: how often Ray runs a task again whose worker died (default 0: the task's future raises, and
            a sweep makes that scenario a row with its error, tried again on the next run). A sweep with ``out``
            resumes a retried scenario from its recorded trials, so ``max_retries=3`` (Ray's own default) loses
            nothing on a cluster whose nodes come and go.
        init: keyword arguments of ``ray.init`` when this executor starts Ray (ignored when Ray is running),
            e.g. ``{"num_cpus": 2}``; by default Ray's own, without its dashboard.

    Raises:
        ImportError: without Ray installed (``pip install 'jaxrl_approx[ray]'``).
        ValueError: for a ``num_cpus`` that is not positive or a ``max_retries`` that is not a count.

    Examples:
        >>> import jaxrl_approx as ja
        >>> from jaxrl_approx.pilots import RayExecutor
        >>> base = ja.Scenario.default()
        >>> with RayExecutor(init={"num_cpus": 2}) as executor:  # doctest: +SKIP
        ...     table = ja.sweep([base.variant(true_craft={"mass_kg": m}, name=f"mass {m}") for m in (1.1, 1.2)],
        ...                      budget=4, executor=executor, out="mass_sweep")
    """

    def __init__(self, *, num_cpus: float = 1, max_retries: int = 0, init: dict | None = None):
        if isinstance(num_cpus, bool) or not isinstance(num_cpus, (int, float)) or not num_cpus > 0:
            raise ValueError(f"num_cpus must be a positive number of CPUs per task, got {num_cpus!r}.")
        if isinstance(max_retries, bool) or not isinstance(max_retries, int) or max_retries < -1:
            raise ValueError(f"max_retries must be a count of retries (0 for none, -1 for no limit, as in Ray), "
                             f"got {max_retries!r}.")
        if init is not None and not isinstance(init, dict):
            raise ValueError(f"init must be a dict of ray.init keyword arguments, got {type(init).__name__}.")
        self._ray = _import_ray()
        self._options = {"num_cpus": num_cpus, "max_retries": max_retries}
        self._started = not self._ray.is_initialized()
        if self._started:
            self._ray.init(**{"include_dashboard": False, **(init or {})})
        self._remote = self._ray.remote(**self._options)(_call)
        self._pending: dict = {}  # future -> ObjectRef, until the future is done
        self._lock = threading.Lock()
        self._closed = False

    def __repr__(self) -> str:
        return f"RayExecutor(num_cpus={self._options['num_cpus']}, max_retries={self._options['max_retries']})"

    def submit(self, fn, /, *args, **kwargs) -> concurrent.futures.Future:
        """Run ``fn(*args, **kwargs)`` as a Ray task; its future (a ``concurrent.futures.Future``)."""
        with self._lock:
            if self._closed:
                raise RuntimeError("cannot submit to a RayExecutor after shutdown(); make a new one.")
            ref = self._remote.remote(fn, *args, **kwargs)
            future = ref.future()
            self._pending[future] = ref
        future.add_done_callback(self._forget)
        return future

    def _forget(self, future) -> None:
        with self._lock:
            self._pending.pop(future, None)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """No new tasks; with ``cancel_futures`` the unfinished ones are cancelled (``ray.cancel``: their futures
        raise Ray's ``TaskCancelledError``); with ``wait`` this returns once every submitted task is done; then
        Ray is stopped if this executor started it (without ``wait``, only when no task is left)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            pending = dict(self._pending)
        if cancel_futures:
            for future, ref in pending.items():
                if not future.done():  # its future then raises ray.exceptions.TaskCancelledError
                    self._ray.cancel(ref, force=True)
        if wait:
            concurrent.futures.wait(list(pending))
        if self._started and (wait or not pending):
            self._ray.shutdown()
