"""Run a sweep: hand its cases to a backend, journal each result, write the table.

The coordinating process (the one that calls :func:`sweep`) is the only one that writes
into the sweep folder. It keeps a bounded number of cases in flight, appends each
finished case to the journal as it arrives (results stream: no trajectory and no table
is held), and, once every case is in the journal, writes ``results.parquet``, the
summary and the figures. Running the same spec into the same folder again resumes: the
cases in the journal are not run again.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from refgov.errors import ConfigError, OutputError, RefgovError
from refgov.sweep.backends import LocalBackend, SweepAbortedError, default_workers
from refgov.sweep.journal import (
    JOURNAL_FILE,
    LOCK_FILE,
    RESULTS_FILE,
    RUNS_DIR,
    SPEC_FILE,
    SUMMARY_FILE,
    Journal,
    clear,
    lock,
    read_state,
    write_atomic,
    write_state,
)
from refgov.sweep.results import write_results
from refgov.sweep.spec import Case, SweepSpec

PROGRESS_INTERVAL_S = 2.0


@dataclass
class Outcome:
    """What a call to :func:`sweep` did.

    ``state``: ``finished`` (every case is in the table), ``already`` (it was finished
    before this call: nothing done), ``interrupted`` (Ctrl-C) or ``aborted`` (workers
    lost). ``ran``: cases run by this call. Times in s: ``startup_s`` (starting or
    reaching the workers), ``cases_s`` (running the cases), ``finalize_s`` (table,
    summary, figures).
    """

    state: str
    out: Path
    n_cases: int
    done: int
    errors: int
    ran: int
    message: str
    startup_s: float = 0.0
    cases_s: float = 0.0
    finalize_s: float = 0.0


def _duration(seconds: float) -> str:
    seconds = max(0, round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


class Progress:
    """Lines on stderr: cases done, failed, rate and time left (at most one per interval)."""

    def __init__(self, name: str, total: int, emit: Callable[[str], None]) -> None:
        self.name, self.total, self.emit = name, total, emit
        self.start = time.monotonic()
        self.last = self.start
        self.before: int | None = None
        self.shown: int | None = None

    def update(self, done: int, errors: int, *, force: bool = False) -> None:
        now = time.monotonic()
        if self.before is None:
            self.before = done
        if done == self.shown or (not force and now - self.last < PROGRESS_INTERVAL_S):
            return
        self.last, self.shown = now, done
        ran = done - self.before
        rate = ran / (now - self.start) if now > self.start else 0.0
        left = f", about {_duration((self.total - done) / rate)} left" if rate > 0 else ""
        self.emit(
            f"sweep {self.name}: {done}/{self.total} cases, {errors} failed, "
            f"{rate:.1f} cases/s{left}"
        )


def _task(spec: SweepSpec, case: Case, keep_runs: bool, recording: bool) -> dict[str, Any]:
    return {
        "case": case.index,
        "seed": case.seed,
        "config": case.config,
        "columns": case.columns,
        "keep_run": keep_runs,
        "recording": recording,
    }


def _error_row(spec: SweepSpec, index: int, message: str) -> dict[str, Any]:
    case = spec.case(index)
    row: dict[str, Any] = {"case": index, "seed": case.seed, "status": "error", "error": message}
    row.update(case.columns)
    return row


def run_dir(out: Path, index: int, n_cases: int) -> Path:
    """Where ``--keep-runs`` saves case ``index``'s run directory."""
    return out / RUNS_DIR / f"case-{index:0{max(6, len(str(n_cases - 1)))}d}"


def _save_run(dest: Path, files: dict[str, bytes]) -> None:
    from refgov.rundir import commit, staged

    with staged(dest) as staging:
        for name, data in files.items():
            (staging / name).write_bytes(data)
        commit(staging, dest)


def _prepare(out: Path, spec: SweepSpec, overwrite: bool) -> str:
    """``new``, ``resume`` or ``finished``; refuses a folder that holds something else."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {str(out)!r} exists and is not a directory")
    state = read_state(out) if out.is_dir() else None
    if state is None:
        if out.is_dir() and any(p.name != LOCK_FILE for p in out.iterdir()):
            raise ConfigError(
                f"--out {str(out)!r} is not empty and holds no sweep: choose another folder"
            )
        return "new"
    if overwrite:
        return "new"
    if state.get("spec_sha256") != spec.sha256:
        raise ConfigError(
            f"--out {str(out)!r} holds sweep {state.get('name')!r} of a different spec: "
            "use --overwrite to replace it, or choose another --out"
        )
    if state.get("finished") and (out / RESULTS_FILE).is_file():
        return "finished"
    return "resume"


def _start(out: Path, spec: SweepSpec, status: str) -> int:
    """Create or reopen the folder, hold its lock (returned), write the spec and state."""
    from refgov import __version__

    try:
        out.mkdir(parents=True, exist_ok=True)
        held = lock(out)
    except OSError as exc:
        raise OutputError(f"--out {str(out)!r} is not writable: {exc.strerror or exc}") from exc
    try:
        if status == "new":
            clear(out)
        write_atomic(out / SPEC_FILE, spec.text.encode())
        write_state(out, _state(spec, __version__, finished=False))
    except OSError as exc:
        os.close(held)
        raise OutputError(f"--out {str(out)!r} is not writable: {exc.strerror or exc}") from exc
    return held


def _state(
    spec: SweepSpec, version: str, *, finished: bool, errors: int | None = None
) -> dict[str, Any]:
    return {
        "name": spec.name,
        "spec_sha256": spec.sha256,
        "cases": spec.n_cases,
        "refgov": version,
        "finished": finished,
        "failed": errors,
    }


def _report(out: Path, spec: SweepSpec) -> None:
    """The summary and figures; a failure is one line (the table is complete)."""
    from refgov.sweep.report import write_report

    try:
        write_report(out, spec)
    except RefgovError:
        raise
    except Exception as exc:
        first = (str(exc).strip().splitlines() or [""])[0]
        raise OutputError(
            f"{out / SUMMARY_FILE}: not written ({type(exc).__name__}: {first}); the table "
            f"{out / RESULTS_FILE} is complete, and the same command tries the report again"
        ) from exc


def _pending(spec: SweepSpec, journal: Journal) -> Iterator[Case]:
    return (spec.case(i) for i in range(spec.n_cases) if not journal.done(i))


def sweep(
    spec: SweepSpec,
    out: Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    security: Any = None,
    batch: int = 1,
    keep_runs: bool = False,
    recording: bool = False,
    overwrite: bool = False,
    report: bool = True,
    progress: Callable[[str], None] | None = None,
) -> Outcome:
    """Run (or resume) ``spec`` into the folder ``out``.

    Args:
        workers: local worker processes (default: the cores this process may use);
            ignored with ``scheduler``.
        scheduler: a Dask scheduler address (``tcp://...`` or ``tls://...``).
        security: a ``distributed.security.Security`` for ``tls://`` (None: Dask's
            configuration).
        batch: cases per Dask task (fewer tasks for the scheduler and the client when
            cases are short).
        keep_runs: also save each case's run directory under ``out/runs/``, with the
            rerun recording only if ``recording``.
        overwrite: replace a sweep of another spec (or restart this one) in ``out``.
        report: write ``summary.md`` and the figures at the end.
        progress: called with one line at a time (e.g. print to stderr).

    Raises:
        ConfigError: ``out`` holds another spec's sweep (without ``overwrite``) or
            something that is not a sweep, or the scheduler cannot be reached.
    """
    emit = progress or (lambda _msg: None)
    out = Path(out)
    n = spec.n_cases
    status = _prepare(out, spec, overwrite)
    if status == "finished":
        failed = int((read_state(out) or {}).get("failed") or 0)
        return Outcome(
            "already",
            out,
            n,
            n,
            failed,
            0,
            f"sweep {spec.name} in {out} is already finished ({n} cases, {failed} failed): "
            "nothing to do",
        )
    t0 = time.perf_counter()
    backend: Any = None
    if status == "new" or not (out / JOURNAL_FILE).is_file():
        todo = n
    else:
        peek = Journal.open(out / JOURNAL_FILE, n)
        peek.close()
        todo = n - peek.count
    if todo > 0:
        from refgov.sweep.cluster import DaskBackend

        backend = (
            DaskBackend(scheduler, security, batch=batch)
            if scheduler
            else LocalBackend(min(workers or default_workers(), todo))
        )
    try:
        held = _start(out, spec, status)
    except BaseException:
        if backend is not None:
            backend.close(cancel=True)
        raise
    try:
        return _run(spec, out, backend, (keep_runs, recording, report), status, emit, t0)
    finally:
        os.close(held)


def _run(
    spec: SweepSpec,
    out: Path,
    backend: Any,
    options: tuple[bool, bool, bool],
    status: str,
    emit: Callable[[str], None],
    t0: float,
) -> Outcome:
    """The cases phase and the final table, in a locked folder.

    ``options``: (keep_runs, recording, report), as :func:`sweep` takes them.
    """
    keep_runs, recording, report = options
    n = spec.n_cases
    journal = Journal.open(out / JOURNAL_FILE, n)
    if journal.count and status == "resume":
        emit(f"sweep {spec.name}: resuming, {journal.count} of {n} cases already done")
    t1 = time.perf_counter()
    ran = 0
    pending: dict[Any, int] = {}
    meter = Progress(spec.name, n, emit)
    try:
        if backend is not None:
            cases = _pending(spec, journal)
            exhausted = False
            meter.update(journal.count, journal.errors, force=True)
            while True:
                while not exhausted and len(pending) < backend.capacity():
                    case = next(cases, None)
                    if case is None:
                        exhausted = True
                        break
                    pending[backend.submit(_task(spec, case, keep_runs, recording))] = case.index
                if not pending:
                    break
                for future in backend.wait(list(pending)):
                    index = pending.pop(future)
                    payload = backend.payload(future)
                    row = payload.get("row") or _error_row(spec, index, payload["error"])
                    if payload.get("files") and not journal.done(index):
                        _save_run(run_dir(out, index, n), payload["files"])
                    journal.append(row)  # False for a case already there (a Dask rerun)
                    ran += 1
                    meter.update(journal.count, journal.errors)
            meter.update(journal.count, journal.errors, force=True)
    except KeyboardInterrupt:
        backend.close(cancel=True)
        journal.close()
        return Outcome(
            "interrupted",
            out,
            n,
            journal.count,
            journal.errors,
            ran,
            f"sweep {spec.name} interrupted: {journal.count} of {n} cases are kept in "
            f"{out}; run the same command again to resume",
            t1 - t0,
            time.perf_counter() - t1,
        )
    except SweepAbortedError as exc:
        backend.close(cancel=True)
        journal.close()
        return Outcome(
            "aborted",
            out,
            n,
            journal.count,
            journal.errors,
            ran,
            f"sweep {spec.name} stopped: {exc}; {journal.count} of {n} cases are kept in "
            f"{out}; run the same command again to resume",
            t1 - t0,
            time.perf_counter() - t1,
        )
    except BaseException:  # e.g. a kept run that cannot be written: stop the workers
        if backend is not None:
            backend.close(cancel=True)
        journal.close()
        raise
    if backend is not None:
        backend.close()
    journal.close()
    t2 = time.perf_counter()
    write_results(journal.rows, out / RESULTS_FILE, spec.varied)
    if report:
        _report(out, spec)
    from refgov import __version__

    write_state(out, _state(spec, __version__, finished=True, errors=journal.errors))
    return Outcome(
        "finished",
        out,
        n,
        journal.count,
        journal.errors,
        ran,
        f"sweep {spec.name}: {n} cases ({journal.errors} failed; {ran} run now, "
        f"{n - ran} from the journal) in {out / RESULTS_FILE}",
        t1 - t0,
        t2 - t1,
        time.perf_counter() - t2,
    )
