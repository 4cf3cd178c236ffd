"""Where a sweep's cases run: worker processes on this machine, or a Dask cluster.

Both offer the same four calls to the runner (``submit``, ``wait``, ``payload``,
``close``) and run the same function, :func:`refgov.sweep.case.run_case`, so a sweep's
results do not depend on where it ran (apart from the measured times).

* :class:`LocalBackend`: ``workers`` processes (``spawn``) fed through pipes: no server
  and no open port. Each worker ignores Ctrl-C (the coordinator handles it) and exits by
  itself when the coordinator dies, even by SIGKILL. A worker that dies is replaced; the
  case it was running is sent again, and recorded as failed after ``MAX_CRASHES``.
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
from collections import deque
from dataclasses import dataclass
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


MAX_CRASHES = 3
"""A case whose worker process dies this many times is recorded as failed (like Dask's
``allowed-failures``); the cases queued behind it are sent again."""

START_TIMEOUT_S = 300.0


def _watch_parent() -> None:
    parent = mp.parent_process()
    if parent is None:
        return
    multiprocessing.connection.wait([parent.sentinel])
    os._exit(0)  # the coordinator is gone: nobody will read this worker's results


def _worker_main(conn: Any) -> None:
    """A local worker: run each task received on ``conn``, send back its payload."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the coordinator's to handle
    threading.Thread(target=_watch_parent, name="refgov-watch-parent", daemon=True).start()
    import refgov.rundir
    import refgov.simulation  # noqa: F401  (the heavy imports, once, before any case)

    conn.send(os.getpid())
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        conn.send(run_case(task))


@dataclass(eq=False)
class _Handle:
    """A submitted case: its task, and its payload once it is back."""

    task: dict[str, Any]
    payload: dict[str, Any] | None = None
    crashes: int = 0


class _Worker:
    """One worker process and the cases sent to it (answered in order)."""

    def __init__(self, ctx: Any) -> None:
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_worker_main, args=(child,), name="refgov-sweep-worker", daemon=True
        )
        main = threading.current_thread() is threading.main_thread()
        old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
        try:  # the child starts with Ctrl-C ignored, even during its imports
            self.proc.start()
        finally:
            if main:
                signal.signal(signal.SIGINT, old)
        child.close()
        self.sent: deque[_Handle] = deque()
        self.dead = False

    def wait_ready(self, timeout_s: float) -> None:
        ready = multiprocessing.connection.wait([self.conn, self.proc.sentinel], timeout_s)
        if self.conn not in ready:
            self.stop(kill=True)
            raise SweepAbortedError(
                f"a local worker process did not start (exit code {self.proc.exitcode})"
            )
        self.conn.recv()

    def stop(self, *, kill: bool) -> None:
        if kill:
            self.proc.terminate()
        else:
            with contextlib.suppress(OSError):
                self.conn.send(None)
        self.proc.join(timeout=10)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout=10)
        self.conn.close()


class LocalBackend:
    """``workers`` processes on this machine, fed through pipes (no server, no port)."""

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ConfigError(f"--workers {workers}: expected a positive number of processes")
        self._ctx = mp.get_context("spawn")
        self._workers: list[_Worker] = []
        try:
            self._workers = [_Worker(self._ctx) for _ in range(workers)]
            for worker in self._workers:
                worker.wait_ready(START_TIMEOUT_S)
        except BaseException:
            self.close(cancel=True)
            raise
        self._queued: deque[_Handle] = deque()
        self._done: list[_Handle] = []

    def capacity(self) -> int:
        return IN_FLIGHT_PER_WORKER * len(self._workers)

    def submit(self, task: dict[str, Any]) -> _Handle:
        handle = _Handle(task)
        self._queued.append(handle)
        self._dispatch()
        return handle

    def _dispatch(self) -> None:
        while self._queued:
            alive = [w for w in self._workers if not w.dead]
            worker = min(alive, key=lambda w: len(w.sent), default=None)
            if worker is None or len(worker.sent) >= IN_FLIGHT_PER_WORKER:
                return
            handle = self._queued.popleft()
            try:
                worker.conn.send(handle.task)
            except OSError:  # it died: wait() finds out and replaces it
                worker.dead = True
                self._queued.appendleft(handle)
                continue
            worker.sent.append(handle)

    def wait(self, handles: list[_Handle]) -> set[_Handle]:
        """At least one finished case (every submitted one is in ``handles``)."""
        while not self._done:
            watched = [w.conn for w in self._workers] + [w.proc.sentinel for w in self._workers]
            multiprocessing.connection.wait(watched)
            for k, worker in enumerate(list(self._workers)):
                try:
                    while worker.sent and worker.conn.poll():
                        handle = worker.sent.popleft()
                        handle.payload = worker.conn.recv()
                        self._done.append(handle)
                except (EOFError, OSError):
                    worker.dead = True
                if worker.dead or not worker.proc.is_alive():
                    self._workers[k] = self._replace(worker)
            self._dispatch()
        done, self._done = set(self._done), []
        return done

    def _replace(self, worker: _Worker) -> _Worker:
        """A worker died: its running case counts a crash, the rest are queued again."""
        worker.stop(kill=True)
        code = worker.proc.exitcode
        if worker.sent:
            running = worker.sent.popleft()
            running.crashes += 1
            if running.crashes >= MAX_CRASHES:
                running.payload = {
                    "error": f"WorkerDied: the worker process died {MAX_CRASHES} times while "
                    f"running this case (last exit code {code})"
                }
                self._done.append(running)
            else:
                worker.sent.appendleft(running)
        self._queued.extendleft(reversed(worker.sent))
        fresh = _Worker(self._ctx)
        fresh.wait_ready(START_TIMEOUT_S)
        return fresh

    def payload(self, handle: _Handle) -> dict[str, Any]:
        assert handle.payload is not None  # wait() returns finished handles only
        return handle.payload

    def close(self, cancel: bool = False) -> None:
        for worker in self._workers:
            worker.stop(kill=cancel)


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
        self._outstanding: set[Any] = set()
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
        self._outstanding.add(future)
        return future

    def wait(self, futures: list[Any]) -> set[Any]:
        """At least one finished future (every submitted one is in ``futures``)."""
        done = {next(self._finished)}
        done.update(self._finished.next_batch(block=False))
        self._outstanding -= done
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

    def close(self, cancel: bool = False) -> None:
        if cancel and self._outstanding:
            with contextlib.suppress(Exception):  # closing anyway
                self.client.cancel(list(self._outstanding))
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
