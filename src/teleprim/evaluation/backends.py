"""Engines that run a sweep's cells: local processes, or a Ray cluster.

A backend runs one picklable, module-level function over a list of tasks and yields
``(index, result)`` as each task finishes, in the order they finish. The function itself
decides everything numeric (:func:`teleprim.evaluation.sweep.run_task`), so every backend
gives the same results; the backends differ only in where the function runs. They are
chosen by name from :data:`BACKENDS`.

Both end their work with the command: an error, Ctrl-C or SIGTERM in the driver cancels what
has not started and stops the workers (local workers also die with their parent on Linux).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Self

from teleprim.errors import TeleprimError
from teleprim.interrupts import worker_signals

#: Lowest Ray release the ``ray`` backend is tested with (the ``teleprim[ray]`` extra).
RAY_MIN_VERSION = "2.60"


def _init_local_worker() -> None:
    worker_signals()


class LocalProcesses:
    """Tasks on this machine: in this process (``workers=1``) or a pool of processes.

    Parameters
    ----------
    workers : int, optional
        Processes (default ``os.cpu_count()``).
    address : None
        Not used (a local backend has no address).
    """

    name = "processes"

    def __init__(self, workers: int | None = None, address: str | None = None) -> None:
        if address is not None:
            raise TeleprimError("the local-processes backend takes no address (use --ray ADDRESS)")
        self.workers = int(workers) if workers is not None else (os.cpu_count() or 1)
        self._pool: ProcessPoolExecutor | None = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            from teleprim.evaluation.study import _end_pool

            _end_pool(self._pool)
            self._pool = None

    def run(self, fn: Callable[[Any], Any], tasks: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """Yield ``(index, fn(tasks[index]))`` as tasks finish."""
        if not tasks:
            return
        if self.workers == 1 or len(tasks) == 1:
            for i, task in enumerate(tasks):
                yield i, fn(task)
            return
        if self._pool is None:
            from teleprim.evaluation.study import preload_before_fork

            preload_before_fork()
            self._pool = ProcessPoolExecutor(max_workers=min(self.workers, len(tasks)),
                                             initializer=_init_local_worker)
        futures = {self._pool.submit(fn, task): i for i, task in enumerate(tasks)}
        try:
            for fut in as_completed(futures):
                yield futures[fut], fut.result()
        except BrokenProcessPool:
            raise TeleprimError("sweep: a worker process died (killed, or out of memory?)") from None


def _check_reachable(address: str | None, timeout: float = 5.0) -> None:
    """Refuse a ``host:port`` nobody listens on at once: Ray itself retries for minutes."""
    import socket

    if address is None or address == "auto" or "://" in address or ":" not in address:
        return
    host, _, port = address.rpartition(":")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise TeleprimError(f"--ray {address}: not an address (host:port, auto or ray://host:port)")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        raise TeleprimError(f"--ray {address}: cannot connect ({exc.strerror or type(exc).__name__})") from None


class RayCluster:
    """Tasks on a Ray cluster: a local instance, or the cluster at ``address``.

    Parameters
    ----------
    workers : int, optional
        CPUs of the local instance started when there is no ``address`` and Ray is not
        initialised yet (default: all of this machine's).
    address : str, optional
        A running cluster (``ray://host:10001``, ``host:6379`` or ``auto``); every node must
        have teleprim installed (the tasks import it).
    """

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None) -> None:
        self.workers = None if workers is None else int(workers)
        self.address = address
        self._started = False
        self._pending: list[Any] = []

    def __enter__(self) -> Self:
        try:
            import ray
        except ImportError:
            raise TeleprimError("--ray needs Ray: pip install 'teleprim[ray]'") from None
        self._ray = ray
        if not ray.is_initialized():
            _check_reachable(self.address)
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                      "logging_level": "ERROR"}
            if self.address is None:
                kwargs["num_cpus"] = self.workers or (os.cpu_count() or 1)
            try:
                ray.init(address=self.address, **kwargs)
            except (ConnectionError, ValueError, RuntimeError) as exc:
                first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
                message = f"--ray {self.address or ''}: cannot connect ({first})"
                raise TeleprimError(message.replace("  ", " ")) from None
            self._started = True
        return self

    def __exit__(self, *exc: object) -> None:
        ray = self._ray
        for ref in self._pending:
            with contextlib.suppress(Exception):  # already finished, or the cluster is gone
                ray.cancel(ref, force=True)
        self._pending = []
        if self._started:
            ray.shutdown()
            self._started = False

    def run(self, fn: Callable[[Any], Any], tasks: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """Yield ``(index, fn(tasks[index]))`` as tasks finish on the cluster."""
        ray = self._ray
        remote = ray.remote(num_cpus=1, max_retries=0)(fn)
        refs = {remote.remote(task): i for i, task in enumerate(tasks)}
        self._pending = list(refs)
        while self._pending:
            # A timeout, so that a signal reaches Python's handler within a second.
            done, self._pending = ray.wait(self._pending, num_returns=1, timeout=1.0)
            for ref in done:
                yield refs[ref], ray.get(ref)


#: The engines, by name: ``teleprim sweep`` picks ``ray`` with ``--ray``, else ``processes``.
BACKENDS: dict[str, type[LocalProcesses | RayCluster]] = {"processes": LocalProcesses, "ray": RayCluster}


def get_backend(name: str, workers: int | None = None, address: str | None = None) -> LocalProcesses | RayCluster:
    """The backend registered as ``name``, configured.

    Raises
    ------
    TeleprimError
        If no backend has that name.
    """
    try:
        cls = BACKENDS[name]
    except (KeyError, TypeError):
        raise TeleprimError(f"backend must be one of {', '.join(BACKENDS)}, got {name!r}") from None
    return cls(workers=workers, address=address)


__all__ = ["BACKENDS", "LocalProcesses", "RayCluster", "get_backend"]
