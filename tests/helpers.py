"""Helpers shared by the test modules (imported as ``helpers``; pytest puts tests/ on the path)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from refgov.cli import main


def call(argv, capsys):
    """Run ``main(argv)``; return (exit code, stdout, stderr). argparse errors exit."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def rerun_exe() -> Path | None:
    """The ``rerun`` CLI of this environment, if installed."""
    beside = Path(sys.executable).parent / "rerun"
    if beside.is_file() and os.access(beside, os.X_OK):
        return beside
    found = shutil.which("rerun")
    return Path(found) if found else None


def run_rerun(*args: str) -> subprocess.CompletedProcess[str]:
    """Run the rerun CLI (skips the test when it is missing)."""
    exe = rerun_exe()
    if exe is None:
        pytest.skip("rerun CLI not found next to sys.executable nor on PATH")
    # The rerun CLI records usage analytics unless `CI` is set; set it for the child only.
    env = dict(os.environ)
    env.setdefault("CI", "1")
    return subprocess.run(
        [str(exe), *args], capture_output=True, text=True, timeout=120, env=env, check=False
    )
