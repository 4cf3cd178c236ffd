"""The sweep folder's state and its journal, written by the coordinating process only.

``DIR/journal.jsonl`` holds one line per finished case (its table row as JSON), in the
order cases finished. Each line is written with a single ``write`` and flushed, and the
file is fsynced at least once a second and on close. A process killed mid-line (SIGKILL,
power loss) leaves at most one incomplete last line: :meth:`Journal.open` cuts it off,
so every line read back is a whole case. A case already in the journal is never
appended again, so the journal holds each case once even when a cluster ran it twice.

``DIR/sweep.json`` names the spec (its SHA-256) and whether the sweep finished; it and
every other file here are replaced atomically (written beside, fsynced, renamed).
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from refgov.errors import ConfigError, OutputError

STATE_FILE = "sweep.json"
SPEC_FILE = "spec.toml"
JOURNAL_FILE = "journal.jsonl"
RESULTS_FILE = "results.parquet"
SUMMARY_FILE = "summary.md"
FIGURES_DIR = "figures"
RUNS_DIR = "runs"
LOCK_FILE = "sweep.lock"
OWNED = (STATE_FILE, SPEC_FILE, JOURNAL_FILE, RESULTS_FILE, SUMMARY_FILE, FIGURES_DIR, RUNS_DIR)
"""Everything a sweep writes into its folder (and all that ``--overwrite`` removes), but
the lock file."""

FSYNC_INTERVAL_S = 1.0


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_atomic(path: Path, data: bytes) -> None:
    """Replace ``path`` by ``data`` all at once (a reader sees the old or the new file)."""
    tmp = path.with_name(f".{path.name}.partial-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def read_state(out: Path) -> dict[str, Any] | None:
    """``DIR/sweep.json``, or None when there is none."""
    path = out / STATE_FILE
    if not path.is_file():
        return None
    try:
        state = json.loads(path.read_text())
    except (OSError, ValueError):
        raise ConfigError(f"--out {str(out)!r}: {STATE_FILE} is unreadable") from None
    if not isinstance(state, dict):
        raise ConfigError(f"--out {str(out)!r}: {STATE_FILE} is not a sweep state")
    return state


def write_state(out: Path, state: dict[str, Any]) -> None:
    write_atomic(out / STATE_FILE, (json.dumps(state, indent=2) + "\n").encode())


def lock(out: Path) -> int:
    """Hold ``DIR/sweep.lock`` (released when the process ends, however it ends).

    Raises:
        ConfigError: another process is running a sweep in ``out``.
    """
    fd = os.open(out / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise ConfigError(
            f"--out {str(out)!r}: another refgov sweep is running there; wait for it or "
            "choose another --out"
        ) from None
    return fd


def clear(out: Path) -> None:
    """Remove what a sweep wrote into ``out`` (nothing else)."""
    for name in OWNED:
        path = out / name
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()


class Journal:
    """The append-only record of finished cases; see the module docstring."""

    def __init__(self, path: Path, n_cases: int) -> None:
        self.path = path
        self.n_cases = n_cases
        self.offsets = np.full(n_cases, -1, dtype=np.int64)
        self.count = 0
        self.errors = 0
        self._fd: int | None = None
        self._size = 0
        self._last_sync = time.monotonic()

    @classmethod
    def open(cls, path: Path, n_cases: int) -> Journal:
        """Open (creating) the journal; read what it holds and cut an incomplete tail."""
        journal = cls(path, n_cases)
        good_end = 0
        if path.exists():
            with open(path, "rb") as f:
                offset = 0
                bad_at: int | None = None
                for lineno, line in enumerate(f, 1):
                    row = journal._parse(line)
                    if row is None:
                        bad_at = bad_at or lineno
                    elif bad_at is not None:
                        raise ConfigError(
                            f"journal {str(path)!r}: line {bad_at} is damaged but later lines "
                            "are whole; use --overwrite to start the sweep again"
                        )
                    else:
                        journal._note(row, offset)
                        good_end = offset + len(line)
                    offset += len(line)
            if good_end != path.stat().st_size:
                os.truncate(path, good_end)
        try:
            journal._fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        except OSError as exc:
            raise OutputError(f"journal {str(path)!r} is not writable: {exc.strerror}") from exc
        journal._size = good_end
        return journal

    def _parse(self, line: bytes) -> dict[str, Any] | None:
        if not line.endswith(b"\n"):
            return None
        try:
            row = json.loads(line)
        except ValueError:
            return None
        case = row.get("case") if isinstance(row, dict) else None
        if not isinstance(case, int) or not 0 <= case < self.n_cases:
            return None
        return row

    def _note(self, row: dict[str, Any], offset: int) -> None:
        case = row["case"]
        if self.offsets[case] >= 0:
            return  # cannot happen through append(); the first record wins
        self.offsets[case] = offset
        self.count += 1
        self.errors += row.get("status") != "ok"

    def done(self, case: int) -> bool:
        return bool(self.offsets[case] >= 0)

    def append(self, row: dict[str, Any]) -> bool:
        """Record a finished case; False (and nothing written) if it is already there."""
        if self._fd is None:
            raise OutputError(f"journal {str(self.path)!r} is closed")
        if self.done(row["case"]):
            return False
        try:
            line = (json.dumps(row, separators=(",", ":")) + "\n").encode()
        except (TypeError, ValueError) as exc:  # run_case makes rows JSON: not reached
            raise OutputError(
                f"journal {str(self.path)!r}: case {row['case']}'s row is not JSON ({exc}); "
                f"the {self.count} cases before it are kept"
            ) from None
        try:
            written = os.write(self._fd, line)
            while written < len(line):  # a short write (rare): finish the line
                written += os.write(self._fd, line[written:])
        except OSError as exc:
            raise OutputError(
                f"journal {str(self.path)!r} is not writable: {exc.strerror or exc}; "
                f"the {self.count} cases before it are kept: run the same command to resume"
            ) from None
        self._note(row, self._size)
        self._size += len(line)
        now = time.monotonic()
        if now - self._last_sync >= FSYNC_INTERVAL_S:
            os.fsync(self._fd)
            self._last_sync = now
        return True

    def close(self) -> None:
        if self._fd is not None:
            os.fsync(self._fd)
            os.close(self._fd)
            self._fd = None

    def rows(self) -> Iterator[dict[str, Any]]:
        """Every recorded case in case order (one row in memory at a time)."""
        with open(self.path, "rb") as f:
            for case in range(self.n_cases):
                offset = int(self.offsets[case])
                if offset < 0:
                    continue
                f.seek(offset)
                yield json.loads(f.readline())
