"""Where a sweep's cases run: worker processes on this machine (here), or a Dask cluster
(:mod:`refgov.sweep.cluster`).

Both offer the same calls to the runner (``capacity``, ``submit``, ``wait``,
``payload``, ``close``) and run the same function, :func:`refgov.sweep.case.run_case`,
so a sweep's results do not depend on where it ran (apart from the measured times).

* :class:`LocalBackend`: ``workers`` processes (``spawn``) fed through pipes: no server
  and no open port. Each worker ignores Ctrl-C (the coordinator handles it) and exits by
  itself when the coordinator dies, even by SIGKILL. A worker that dies is replaced; the
  case it was running is sent again, and recorded as failed after ``MAX_CRASHES``.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import multiprocessing.connection
import os
import signal
import threading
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
class CaseHandle:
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
        self.sent: deque[CaseHandle] = deque()
        self.dead = False

    def wait_ready(self, timeout_s: float) -> None:
        ready = multiprocessing.connection.wait([self.conn, self.proc.sentinel], timeout_s)
        try:
            if self.conn in ready:
                self.conn.recv()
                return
        except (EOFError, OSError):
            pass
        self.stop(kill=True)
        raise SweepAbortedError(
            f"a local worker process did not start (exit code {self.proc.exitcode})"
        )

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
        self._queued: deque[CaseHandle] = deque()
        self._done: list[CaseHandle] = []

    def capacity(self) -> int:
        return IN_FLIGHT_PER_WORKER * len(self._workers)

    def submit(self, task: dict[str, Any]) -> CaseHandle:
        handle = CaseHandle(task)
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

    def wait(self, handles: list[CaseHandle]) -> set[CaseHandle]:
        """At least one finished case (every submitted one is in ``handles``)."""
        while not self._done:
            watched = [w.conn for w in self._workers] + [w.proc.sentinel for w in self._workers]
            multiprocessing.connection.wait(watched)
            for k, worker in enumerate(list(self._workers)):
                try:
                    while worker.sent and worker.conn.poll():
                        payload = worker.conn.recv()  # EOFError if it died: keep its case
                        handle = worker.sent.popleft()
                        handle.payload = payload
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

    def payload(self, handle: CaseHandle) -> dict[str, Any]:
        assert handle.payload is not None  # wait() returns finished handles only
        return handle.payload

    def close(self, cancel: bool = False) -> None:
        for worker in self._workers:
            worker.stop(kill=cancel)
