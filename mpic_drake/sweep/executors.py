"""Where a sweep's trials run: in this process, in a local process pool, or as Ray tasks.

Every executor has ``run(fn, items, on_error)``, which calls ``fn(item)`` for each item and
yields the results as they finish (in any order); ``on_error(item, exception)`` makes the
result of an item whose worker was lost (a crashed process, a dead Ray worker). ``cancel()``
stops what is pending or running (Ctrl-C) and ``close()`` frees the executor. The sweep hands
them :func:`~mpic_drake.sweep.trial.guarded_trial`, which never raises for a failing trial.

Ray (https://docs.ray.io) is optional: importing this module does not import it, and
:func:`make_executor` raises :class:`RayMissing` when ``ray`` is asked for and not installed.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

EXECUTORS = ("sequential", "processes", "ray")
RAY_INSTALL = 'pip install ".[sweep]"'


class RayMissing(RuntimeError):
    """``--executor ray`` without Ray installed."""


def ray_available() -> bool:
    """Whether ``import ray`` would work (without importing it)."""
    import importlib.util

    return importlib.util.find_spec("ray") is not None


def default_executor() -> str:
    """``ray`` if it is installed, else ``processes``."""
    return "ray" if ray_available() else "processes"


def default_jobs() -> int:
    """The number of CPU cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


class SequentialExecutor:
    """Runs the items one after the other in this process (the tests' executor)."""

    name = "sequential"

    def run(self, fn: Callable, items: Iterable, on_error: Callable) -> Iterator:
        for item in items:
            yield fn(item)

    def cancel(self) -> None:
        """Nothing runs outside the caller's own loop."""

    def close(self) -> None:
        """Nothing to free."""


def _ignore_sigint() -> None:
    """A worker's initializer: Ctrl-C is the sweep's (its process stops the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class ProcessExecutor:
    """Runs the items in a pool of ``jobs`` local worker processes (started fresh, ``spawn``:
    no state of this process, Drake's included, is inherited). The workers ignore Ctrl-C;
    :meth:`cancel` ends them.

    Args:
        jobs: the number of worker processes (default: the CPU cores).
    """

    name = "processes"

    def __init__(self, jobs: int | None = None):
        self.jobs = int(jobs or default_jobs())
        self._pool = ProcessPoolExecutor(max_workers=self.jobs,
                                         mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_ignore_sigint)

    def run(self, fn: Callable, items: Iterable, on_error: Callable) -> Iterator:
        pending = {self._pool.submit(fn, item): item for item in items}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                item = pending.pop(future)
                try:
                    yield future.result()
                except Exception as e:  # noqa: BLE001 - a lost worker: the item's error
                    yield on_error(item, e)

    def cancel(self) -> None:
        """Drops the pending items and ends the workers (those running a trial too)."""
        terminate = getattr(self._pool, "terminate_workers", None)  # Python >= 3.14
        if terminate is not None:
            terminate()
            return
        # Before 3.14 the pool has no public way to end a busy worker: its processes are
        # taken before shutdown() forgets them.
        processes = list((getattr(self._pool, "_processes", None) or {}).values())
        self._pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.terminate()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def _apply(fn: Callable, item):
    """``fn(item)``: the Ray task (``fn`` may be a ``functools.partial``)."""
    return fn(item)


class RayExecutor:
    """Runs each item as a Ray task (one CPU each).

    Connects to the cluster at ``address`` if given, else starts Ray on this machine
    (``ray.init()``; with ``jobs``, that many CPUs). The workers must be able to import
    ``mpic_drake`` (on a cluster: installed on every node); the items carry everything else.

    Args:
        address: the address of an existing Ray cluster (``ray.init(address=...)``), or None.
        jobs: CPUs of a Ray started here (default: Ray's own count), ignored with an address.

    Raises:
        RayMissing: Ray is not installed.
    """

    name = "ray"

    def __init__(self, address: str | None = None, jobs: int | None = None):
        try:
            import ray
        except ImportError:
            raise RayMissing(f"--executor ray needs Ray: {RAY_INSTALL}") from None
        self._ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            kw = {"address": address} if address else (
                {"num_cpus": int(jobs)} if jobs else {})
            ray.init(include_dashboard=False, logging_level="WARNING", **kw)
        self._pending: list = []

    def run(self, fn: Callable, items: Iterable, on_error: Callable) -> Iterator:
        ray = self._ray
        remote = ray.remote(num_cpus=1, max_retries=0)(_apply)  # Ray wants a plain function
        refs = {remote.remote(fn, item): item for item in items}
        self._pending = list(refs)
        while self._pending:
            done, self._pending = ray.wait(self._pending, num_returns=1)
            for ref in done:
                try:
                    yield ray.get(ref)
                except Exception as e:  # noqa: BLE001 - a lost worker or task: its error
                    yield on_error(refs[ref], e)

    def cancel(self) -> None:
        """Cancels the pending and running tasks."""
        for ref in self._pending:
            self._ray.cancel(ref, force=True)
        self._pending = []

    def close(self) -> None:
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()


def make_executor(name: str | None = None, jobs: int | None = None,
                  address: str | None = None):
    """The executor ``name`` (:data:`EXECUTORS`; None: :func:`default_executor`).

    Raises:
        ValueError: an unknown name.
        RayMissing: ``ray`` without Ray installed.
    """
    name = name or default_executor()
    if name == "sequential":
        return SequentialExecutor()
    if name == "processes":
        return ProcessExecutor(jobs)
    if name == "ray":
        return RayExecutor(address, jobs)
    raise ValueError(f"unknown executor '{name}', valid: {', '.join(EXECUTORS)}")
