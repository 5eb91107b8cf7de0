"""Where sweep jobs run: a local process pool (forkserver, else spawn) or a Dask cluster
(see :mod:`harness.sweep`); both record a dead worker's job as ``failed``."""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import socket
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures import as_completed as futures_completed
from contextlib import contextmanager, suppress
from typing import Any

from harness.errors import HarnessError
from harness.sweep.jobs import failure_done, remove_unfinished, run_job

log = logging.getLogger(__name__)


def _ignore_sigint() -> None:
    """Worker initializer: Ctrl-C is the driver's to handle (it stops the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Ignore SIGINT while processes are started (a no-op outside the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


OnDone = Callable[[dict[str, Any], dict[str, Any]], None]


def _settle(job: dict[str, Any], fut: Any, on_done: OnDone) -> None:
    """Hand a finished future's ``done.json`` to ``on_done`` (a failed one if its worker
    died: the job could not record that itself)."""
    try:
        done = fut.result()
    except Exception as exc:
        done = failure_done(job, exc)
    on_done(job, done)


def _local_context(imports: Sequence[str]) -> multiprocessing.context.BaseContext:
    """A forkserver context preloading ``imports`` (workers start as forks of a fresh,
    single-threaded server: no numba/embree threads inherited, no re-import per worker);
    spawn where forkserver is not available."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["harness.sweep", *imports])  # used when the server starts
    return ctx


def run_local(
    payloads: list[dict[str, Any]], workers: int, on_done: OnDone, imports: Sequence[str]
) -> None:
    pool = ProcessPoolExecutor(
        max_workers=workers, mp_context=_local_context(imports), initializer=_ignore_sigint
    )
    futures: dict[Future, dict[str, Any]] = {}
    try:
        futures = {pool.submit(run_job, p): p for p in payloads}
        for fut in futures_completed(futures):
            _settle(futures[fut], fut, on_done)
    except BaseException:
        # Running jobs are stopped, not waited for, and their partial folders removed
        # (they are redone next time). ProcessPoolExecutor has no public terminate.
        # Futures are not cancelled first: the pool's manager thread then marks them
        # all broken, instead of failing on cancelled ones (InvalidStateError noise).
        procs = list((getattr(pool, "_processes", None) or {}).values())
        for proc in procs:
            proc.terminate()
        for proc in procs:
            proc.join(timeout=30)
        remove_unfinished(payloads)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def silence_dask() -> None:
    """Stop this process's ``distributed`` and ``tornado`` loggers below CRITICAL, for the
    rest of the run.

    Called once a Dask run is interrupted, before its futures are cancelled: the driver's
    own LocalCluster scheduler then logs the cancelled keys it cannot gather ("Couldn't
    gather keys"), its event loop the interrupted ``sync`` call's cancel callback, and the
    user already gets the one-line message.
    """
    roots = ("distributed", "tornado")
    names = [n for n in logging.root.manager.loggerDict if n.split(".", 1)[0] in roots]
    for name in [*roots, *names]:
        logging.getLogger(name).setLevel(logging.CRITICAL)


def _kill_workers(cluster: Any) -> None:
    """SIGKILL a LocalCluster's worker processes: a closing worker waits for its running
    task, and a job must be stopped, not finished, once the run is interrupted."""
    for nanny in list(cluster.workers.values()):
        pid = getattr(nanny, "pid", None)
        if pid:
            with suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


LOCAL_CLUSTER_CONFIG = {
    "distributed.nanny.environ": {"OMP_WAIT_POLICY": "PASSIVE"},
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.worker.profile.enabled": False,
}
"""Dask settings of a LocalCluster (:func:`dask_client`). Its worker processes share the
machine's cores, so their OpenMP threads (numba's parallel loops) wait asleep rather than
spin on a core another worker needs (unless the driver's environment sets
``OMP_WAIT_POLICY``), and the periodic callbacks that only feed the dashboard, the
statistical profiler and the event-loop watchdog run rarely or not at all (no task or
result depends on them)."""


@contextmanager
def _environment_kept() -> Iterator[None]:
    """Start a LocalCluster's workers with this process's environment, and leave it as it was.

    A LocalCluster's nannies run in this process and write Dask's
    ``distributed.nanny.pre-spawn-environ`` (``OMP_NUM_THREADS=1`` among others) into its
    ``os.environ`` before each spawn. Here it is empty, so the workers run as a local run
    does (numba and Embree use their threads), and the driver's environment is restored
    (the nanny still adds ``PYTHONHASHSEED``): an ``OMP_NUM_THREADS=1`` left in the driver
    would make pyarrow, whose thread pool starts later, write the tables on one thread.
    """
    import dask

    before = dict(os.environ)
    try:
        with dask.config.set({"distributed.nanny.pre-spawn-environ": {}}):
            yield
    finally:  # key by key (another thread may be reading it: no moment of an empty one)
        for key in [k for k in os.environ if k not in before]:
            del os.environ[key]
        for key, value in before.items():
            if os.environ.get(key) != value:
                os.environ[key] = value


@contextmanager
def dask_client(
    workers: int = 2, scheduler: str | None = None, quiet: int = logging.ERROR
) -> Iterator[Any]:
    """A client of the scheduler at ``scheduler``, else of a ``LocalCluster`` of ``workers``
    single-threaded worker processes (started and closed here).

    The local cluster's logs stop below level ``quiet`` (INFO with ``-v``), its settings are
    :data:`LOCAL_CLUSTER_CONFIG`, and its workers are started with SIGINT ignored, so Ctrl-C
    reaches the driver alone; when the body raises (Ctrl-C), they are killed before the
    cluster closes.
    """
    import dask
    from distributed import Client, LocalCluster

    cluster = None
    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise HarnessError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    else:
        level = logging.INFO if log.isEnabledFor(logging.INFO) else quiet
        logging.getLogger("distributed").setLevel(level)  # the driver's own scheduler too
        with _sigint_ignored(), _environment_kept(), dask.config.set(LOCAL_CLUSTER_CONFIG):
            cluster = LocalCluster(  # (SIGINT ignored: the workers inherit it)
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=":0",
                silence_logs=level,
            )
        client = Client(cluster)
    try:
        yield client
    except BaseException:
        if cluster is not None:
            _kill_workers(cluster)
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_dask(
    payloads: list[dict[str, Any]], workers: int, scheduler: str | None, on_done: OnDone
) -> None:
    from distributed import as_completed as dask_completed

    # workers log errors only (a cancelled task's warnings after Ctrl-C are noise;
    # failures reach done.json), unless -v
    try:
        with dask_client(workers, scheduler, logging.ERROR) as client:
            futures = []
            try:
                futures = [client.submit(run_job, p, pure=False) for p in payloads]
                by_key = {f.key: p for f, p in zip(futures, payloads, strict=True)}
                for fut in dask_completed(futures):
                    _settle(by_key[fut.key], fut, on_done)
            except BaseException:
                silence_dask()
                if futures:
                    client.cancel(futures)
                raise
    except BaseException:
        remove_unfinished(payloads)  # once the local workers are stopped
        raise


def check_reachable(scheduler: str, timeout: float = 5.0) -> None:
    """Refuse a Dask scheduler address that no server answers (before anything is written)."""
    from urllib.parse import urlsplit

    parts = urlsplit(scheduler if "://" in scheduler else f"tcp://{scheduler}")
    try:
        host, port = parts.hostname, parts.port or 8786
    except ValueError as exc:
        raise HarnessError(f"--scheduler {scheduler}: bad address ({exc})") from None
    if not host:
        raise HarnessError(f"--scheduler {scheduler}: bad address (expected tcp://HOST:PORT)")
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as exc:
        raise HarnessError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
