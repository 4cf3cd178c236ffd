"""Where a sweep's cases run: worker processes on this machine, or a Dask cluster.

Both offer the same four calls to the runner (``submit``, ``wait``, ``payload``,
``close``) and run the same function, :func:`refgov.sweep.case.run_case`, so a sweep's
results do not depend on where it ran (apart from the measured times).

* :class:`LocalBackend`: ``workers`` processes (``spawn``), no server and no open port.
  Each worker ignores Ctrl-C (the coordinator handles it) and exits by itself when the
  coordinator dies, even by SIGKILL.
* :class:`DaskBackend`: a ``distributed.Client`` connected to an existing scheduler
  (``tcp://`` or ``tls://``). Dask reruns a task whose worker died; a task that killed
  its workers ``distributed.scheduler.allowed-failures`` times comes back as
  ``KilledWorker`` and is recorded as that case's error.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import multiprocessing.connection
import os
import signal
import threading
import time
import uuid
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor
from concurrent.futures import wait as wait_futures
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from refgov.errors import ConfigError, RefgovError
from refgov.sweep.case import run_case

IN_FLIGHT_PER_WORKER = 2
"""Cases submitted ahead per worker thread: enough to keep it busy, few enough that the
scheduler and the coordinator hold only a handful of cases at any time."""


class SweepAbortedError(RefgovError):
    """The workers were lost (not a case's fault); the journal keeps every finished case."""


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


_BARRIER: Any = None


def _watch_parent() -> None:
    parent = mp.parent_process()
    if parent is None:
        return
    multiprocessing.connection.wait([parent.sentinel])
    os._exit(0)  # the coordinator is gone: nobody will read this worker's results


def _init_local_worker(barrier: Any) -> None:
    global _BARRIER
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, name="refgov-watch-parent", daemon=True).start()
    import refgov.rundir
    import refgov.simulation  # noqa: F401  (import the heavy modules once, here)

    _BARRIER = barrier


def _warm(_: int) -> int:
    """Returns once every worker is up (each holds one warm task at the barrier)."""
    _BARRIER.wait(timeout=300)
    return os.getpid()


class LocalBackend:
    """``workers`` processes on this machine."""

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ConfigError(f"--workers {workers}: expected a positive number of processes")
        ctx = mp.get_context("spawn")
        barrier = ctx.Barrier(workers)
        self.workers = workers
        self.pool = ProcessPoolExecutor(
            workers, mp_context=ctx, initializer=_init_local_worker, initargs=(barrier,)
        )
        try:
            list(self.pool.map(_warm, range(workers)))
        except BaseException:
            self.pool.shutdown(wait=False, cancel_futures=True)
            raise

    def capacity(self) -> int:
        return IN_FLIGHT_PER_WORKER * self.workers

    def submit(self, task: dict[str, Any]) -> Any:
        try:
            return self.pool.submit(run_case, task)
        except BrokenProcessPool as exc:
            raise SweepAbortedError(f"a local worker process died ({exc})") from None

    def wait(self, futures: list[Any]) -> set[Any]:
        return wait_futures(futures, return_when=FIRST_COMPLETED).done

    def payload(self, future: Any) -> dict[str, Any]:
        try:
            return future.result()
        except BrokenProcessPool as exc:
            raise SweepAbortedError(f"a local worker process died ({exc})") from None

    def close(self, cancel: bool = False) -> None:
        self.pool.shutdown(wait=not cancel, cancel_futures=cancel)


class DaskBackend:
    """A client of an existing Dask distributed scheduler."""

    def __init__(
        self,
        address: str,
        security: Any = None,
        *,
        connect_timeout_s: float = 20.0,
        worker_timeout_s: float = 60.0,
    ) -> None:
        from distributed import Client

        if not address.startswith(("tcp://", "tls://")):
            raise ConfigError(
                f"--scheduler {address!r}: expected tcp://HOST:PORT or tls://HOST:PORT"
            )
        self.address = address
        self._token = uuid.uuid4().hex[:8]
        try:
            self.client = Client(
                address,
                security=security,
                timeout=connect_timeout_s,
                set_as_default=False,
            )
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise ConfigError(f"--scheduler {address!r}: cannot connect: {exc}") from None
        try:
            self.client.wait_for_workers(1, timeout=worker_timeout_s)
        except (OSError, TimeoutError) as exc:
            self.client.close()
            raise ConfigError(
                f"--scheduler {address!r}: no worker joined within {worker_timeout_s:g} s ({exc})"
            ) from None
        from distributed import as_completed

        self._finished = as_completed(loop=self.client.loop)
        self._threads = 1
        self._threads_checked = 0.0

    def capacity(self) -> int:
        now = time.monotonic()
        if now - self._threads_checked > 5.0:  # workers may join or leave
            self._threads = max(1, sum(self.client.nthreads().values()))
            self._threads_checked = now
        return IN_FLIGHT_PER_WORKER * self._threads

    def submit(self, task: dict[str, Any]) -> Any:
        key = f"refgov-case-{task['case']}-{self._token}"
        future = self.client.submit(run_case, task, key=key, pure=False)
        self._finished.add(future)
        return future

    def wait(self, futures: list[Any]) -> set[Any]:
        """At least one finished future (every submitted one is in ``futures``)."""
        done = {next(self._finished)}
        done.update(self._finished.next_batch(block=False))
        return done

    def payload(self, future: Any) -> dict[str, Any]:
        from distributed import KilledWorker

        try:
            return future.result()
        except KilledWorker as exc:
            return {"error": f"KilledWorker: the case's workers died ({exc})"}
        except Exception as exc:  # cancelled, scheduler lost: not the case's fault
            raise SweepAbortedError(
                f"the Dask cluster lost the case: {type(exc).__name__}: {exc}"
            ) from None

    def close(self, cancel: bool = False, futures: list[Any] | None = None) -> None:
        if cancel and futures:
            with contextlib.suppress(Exception):  # closing anyway
                self.client.cancel(futures)
        self.client.close()


def dask_security(ca_file: str | None, cert: str | None, key: str | None) -> Any:
    """``distributed.security.Security`` for the TLS options, or None (Dask's config)."""
    given = {"--tls-ca-file": ca_file, "--tls-cert": cert, "--tls-key": key}
    if not any(given.values()):
        return None
    missing = [flag for flag, value in given.items() if not value]
    if missing:
        raise ConfigError(
            f"{missing[0]} is missing: TLS needs --tls-ca-file, --tls-cert and --tls-key"
        )
    for flag, value in given.items():
        if not os.path.isfile(str(value)):
            raise ConfigError(f"{flag} {value!r}: no such file")
    from distributed.security import Security

    return Security(
        tls_ca_file=ca_file,
        tls_client_cert=cert,
        tls_client_key=key,
        require_encryption=True,
    )
