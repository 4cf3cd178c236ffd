"""A run directory appears complete or not at all: a failure while its files are being
written (disk full in the middle of metrics.json, trajectory.npz or recording.rrd, an
interrupt, bad recording data) leaves no hidden staging folder, no half-written run
and no parent folder behind, and an older run at the same place intact."""

from __future__ import annotations

import errno
import json
from pathlib import Path

import numpy as np
import pytest

import refgov.recording
from helpers.cli import call
from refgov.recording import RecordingError
from refgov.rundir import save
from refgov.simulation import RunConfig, run

FILES = {"metrics.json", "config.json", "trajectory.npz", "recording.rrd"}


@pytest.fixture(scope="module")
def result():
    return run(RunConfig("governor-constrained", duration_s=0.2))


def _inject(monkeypatch, where: str, exc: BaseException) -> None:
    """Make the write of ``where`` fail with ``exc`` after it has written some bytes."""

    def partial_then_raise(path: Path) -> None:
        Path(path).write_bytes(b"half a file")
        raise exc

    if where == "metrics":
        original = Path.write_text

        def write_text(self: Path, text: str, *args, **kwargs):
            if self.name == "metrics.json":
                partial_then_raise(self)
            return original(self, text, *args, **kwargs)

        monkeypatch.setattr(Path, "write_text", write_text)
    elif where == "trajectory":

        def savez(file, *args, **kwargs):
            partial_then_raise(Path(file))

        monkeypatch.setattr(np, "savez_compressed", savez)
    elif where == "recording":

        def write_recording(path, data, **kwargs):
            partial_then_raise(Path(path))

        monkeypatch.setattr(refgov.recording, "write_recording", write_recording)
    else:  # pragma: no cover - the parametrisation names the three files
        raise AssertionError(where)


WHERE = ["metrics", "trajectory", "recording"]
ERRORS = {
    "disk-full": OSError(errno.ENOSPC, "No space left on device (injected)"),
    "interrupt": KeyboardInterrupt(),
}


@pytest.mark.parametrize("error", list(ERRORS))
@pytest.mark.parametrize("where", WHERE)
def test_failure_while_writing_leaves_nothing(tmp_path, monkeypatch, result, where, error):
    out = tmp_path / "new" / "deeper" / "run"
    _inject(monkeypatch, where, ERRORS[error])
    with pytest.raises(type(ERRORS[error])):
        save(result, out)
    # neither the run, nor a .partial-* staging folder, nor the parents save created
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("where", WHERE)
def test_failure_while_overwriting_keeps_the_older_run(tmp_path, monkeypatch, result, where):
    out = tmp_path / "run"
    save(result, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert set(before) == FILES
    _inject(monkeypatch, where, ERRORS["disk-full"])
    with pytest.raises(OSError, match="injected"):
        save(result, out)
    assert [p.name for p in tmp_path.iterdir()] == ["run"]
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_save_writes_the_result(tmp_path, result):
    """The counterpart of the failures above: without one, every file is in place."""
    out = save(result, tmp_path / "a" / "run")
    assert out == tmp_path / "a" / "run"
    assert {p.name for p in out.iterdir()} == FILES
    assert [p.name for p in (tmp_path / "a").iterdir()] == ["run"]
    assert json.loads((out / "metrics.json").read_text()) == json.loads(json.dumps(result.metrics))
    with np.load(out / "trajectory.npz") as npz:
        np.testing.assert_array_equal(npz["q"], result.q)


@pytest.mark.parametrize("where", WHERE)
def test_cli_failure_while_writing_leaves_nothing(tmp_path, monkeypatch, capsys, where):
    out = tmp_path / "nested" / "run"
    _inject(monkeypatch, where, ERRORS["disk-full"])
    argv = ["run", "governor-constrained", "--duration", "0.2", "--out", out]
    try:
        code, stdout, err = call(argv, capsys)
    except OSError as exc:  # today the OSError propagates (a traceback, exit 1)
        assert "injected" in str(exc)
    else:  # or it is reported as a project error: then exit 2 with one line
        assert code == 2 and stdout == "" and len(err.splitlines()) == 1, (code, err)
    assert list(tmp_path.iterdir()) == []


def test_cli_bad_recording_data_exits_2_and_leaves_nothing(tmp_path, monkeypatch, capsys):
    """Invalid recording data is found after metrics.json and trajectory.npz are staged."""

    def invalid(path, data, **kwargs):
        raise RecordingError("q_rad (shape (200, 2)) contains NaN (injected)")

    monkeypatch.setattr(refgov.recording, "write_recording", invalid)
    out = tmp_path / "nested" / "run"
    code, stdout, err = call(["run", "pd-saturated", "--duration", "0.2", "--out", out], capsys)
    assert code == 2
    assert stdout == ""
    assert err.splitlines() == ["refgov: error: q_rad (shape (200, 2)) contains NaN (injected)"]
    assert list(tmp_path.iterdir()) == []


def test_recorder_failure_leaves_no_temporary_file(tmp_path, monkeypatch, result):
    """A failure inside the recorder, after it opened its temporary file, leaves neither
    that file nor a recording behind."""
    import rerun as rr

    from refgov.rundir import recording_data

    calls = {"n": 0}
    original = rr.send_columns

    def send_columns(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 5:
            raise OSError(errno.ENOSPC, "No space left on device (injected)")
        return original(*args, **kwargs)

    monkeypatch.setattr(rr, "send_columns", send_columns)
    out = tmp_path / "run.rrd"
    with pytest.raises(OSError, match="injected"):
        refgov.recording.write_recording(out, recording_data(result))
    assert calls["n"] == 5
    assert list(tmp_path.iterdir()) == []
