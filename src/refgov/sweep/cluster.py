"""A sweep on an existing Dask distributed cluster (``refgov sweep --scheduler``).

:class:`DaskBackend` is a ``distributed.Client`` of a scheduler at ``tcp://`` or
``tls://``. It keeps only a few tasks per worker thread on the scheduler, each task
``batch`` cases run by :func:`refgov.sweep.case.run_cases` (the function the local
workers run, case by case). Dask reruns a task whose worker died; a task that killed its
workers ``distributed.scheduler.allowed-failures`` times comes back as ``KilledWorker``:
its cases are sent again one per task, and a single case that still kills its workers is
recorded as that case's error.
"""

from __future__ import annotations

import contextlib
import ipaddress
import os
import time
import uuid
from typing import Any

from refgov.errors import ConfigError
from refgov.sweep.backends import IN_FLIGHT_PER_WORKER, CaseHandle, SweepAbortedError
from refgov.sweep.case import run_cases

LOOPBACK_FLAGS = ("--host", "127.0.0.1", "--dashboard-address", "127.0.0.1:0", "--no-dashboard")
"""``dask scheduler`` and ``dask worker`` flags that bind every listener to 127.0.0.1:
the scheduler or worker (and its nanny) by ``--host``, and their HTTP server, which
serves even with ``--no-dashboard`` and binds every interface unless told otherwise, by
``--dashboard-address``."""


class DaskBackend:
    """A client of an existing Dask distributed scheduler."""

    def __init__(
        self,
        address: str,
        security: Any = None,
        *,
        batch: int = 1,
        connect_timeout_s: float = 20.0,
        worker_timeout_s: float = 60.0,
    ) -> None:
        from distributed import Client, as_completed

        check_scheduler(address, security)
        if batch < 1:
            raise ConfigError(f"--batch {batch}: expected a positive number of cases per task")
        self.address = address
        self.batch = batch
        self._token = uuid.uuid4().hex[:8]
        try:
            self.client = Client(
                address, security=security, timeout=connect_timeout_s, set_as_default=False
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
        self._finished = as_completed(loop=self.client.loop)
        self._tasks: dict[Any, list[CaseHandle]] = {}  # future -> its cases
        self._buffer: list[CaseHandle] = []
        self._threads = 1
        self._threads_checked = 0.0

    def capacity(self) -> int:
        """Cases in flight: a few tasks per worker thread."""
        now = time.monotonic()
        if now - self._threads_checked > 5.0:  # workers may join or leave
            self._threads = max(1, sum(self.client.nthreads().values()))
            self._threads_checked = now
        return IN_FLIGHT_PER_WORKER * self._threads * self.batch

    def submit(self, task: dict[str, Any]) -> CaseHandle:
        handle = CaseHandle(task)
        self._buffer.append(handle)
        if len(self._buffer) >= self.batch:
            self._flush()
        return handle

    def _flush(self, handles: list[CaseHandle] | None = None) -> None:
        handles = self._buffer if handles is None else handles
        if not handles:
            return
        key = f"refgov-cases-{handles[0].task['case']}-{len(handles)}-{self._token}"
        future = self.client.submit(run_cases, [h.task for h in handles], key=key, pure=False)
        self._tasks[future] = list(handles)
        self._finished.add(future)
        if handles is self._buffer:
            self._buffer = []

    def wait(self, handles: list[CaseHandle]) -> set[CaseHandle]:
        """At least one finished case (every submitted one is in ``handles``)."""
        from distributed import KilledWorker

        self._flush()
        done: set[CaseHandle] = set()
        while not done:
            futures = {next(self._finished), *self._finished.next_batch(block=False)}
            for future in futures:
                cases = self._tasks.pop(future)
                try:
                    payloads = future.result()
                except KilledWorker as exc:
                    if len(cases) > 1:  # find the culprit: one case per task
                        for handle in cases:
                            self._flush([handle])
                        continue
                    payloads = [{"error": f"KilledWorker: the case's workers died ({exc})"}]
                except Exception as exc:  # cancelled, scheduler lost: not the cases' fault
                    first = (str(exc).strip().splitlines() or [""])[0]
                    raise SweepAbortedError(
                        f"the Dask cluster lost a task: {type(exc).__name__}: {first} "
                        "(are the workers' refgov and Python packages the same as here?)"
                    ) from None
                for handle, payload in zip(cases, payloads, strict=True):
                    handle.payload = payload
                    done.add(handle)
        return done

    def payload(self, handle: CaseHandle) -> dict[str, Any]:
        assert handle.payload is not None  # wait() returns finished handles only
        return handle.payload

    def close(self, cancel: bool = False) -> None:
        if cancel and self._tasks:
            with contextlib.suppress(Exception):  # closing anyway
                self.client.cancel(list(self._tasks))
        self.client.close()


def _host(address: str) -> str:
    """The host of ``tcp://HOST:PORT`` (``[::1]`` written with brackets: ``::1``)."""
    rest = address.split("://", 1)[1]
    if rest.startswith("["):
        return rest[1:].split("]", 1)[0]
    return rest.rsplit(":", 1)[0] if ":" in rest else rest


def is_loopback(address: str) -> bool:
    """Whether a scheduler address names this machine's loopback: 127.0.0.0/8, ::1 or
    ``localhost`` (a name is not resolved: any other name counts as not loopback)."""
    host = _host(address).strip().lower().rstrip(".")
    if host == "localhost" or host.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def scheduler_warning(address: str) -> str | None:
    """The warning for plain TCP to a scheduler off the loopback, or None."""
    if not address.startswith("tcp://") or is_loopback(address):
        return None
    return (
        f"--scheduler {address} is not on this machine's loopback: over plain TCP the "
        "scheduler runs any client's code on its workers, and anyone who can reach it is a "
        "client; use tls:// with certificates from your own CA (README, Security)"
    )


def check_scheduler(address: str, security: Any) -> None:
    """Refuse, before connecting, an address that is not ``tcp://`` or ``tls://``, and
    ``tls://`` without certificates (neither the ``--tls-*`` files nor Dask's
    ``distributed.comm.tls.*`` configuration); TLS files with ``tcp://``.

    Raises:
        ConfigError: one line naming the address and what is missing.
    """
    if not address.startswith(("tcp://", "tls://")) or not _host(address):
        raise ConfigError(f"--scheduler {address!r}: expected tcp://HOST:PORT or tls://HOST:PORT")
    if address.startswith("tcp://"):
        if security is not None:
            raise ConfigError(
                f"--tls-ca-file/--tls-cert/--tls-key: only with --scheduler tls://... "
                f"(not {address})"
            )
        return
    if security is None:
        from distributed.security import Security

        configured = Security()  # Dask's configuration: distributed.comm.tls.*
        # set by Security.__init__ from the configuration; the class does not declare them
        if not (configured.tls_ca_file and configured.tls_client_cert):  # type: ignore[attr-defined]
            raise ConfigError(
                f"--scheduler {address}: TLS needs --tls-ca-file, --tls-cert and --tls-key "
                "(or distributed.comm.tls.ca-file and distributed.comm.tls.client.cert in "
                "Dask's configuration)"
            )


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
