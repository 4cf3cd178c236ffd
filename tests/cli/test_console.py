"""The ``refgov`` console script (refgov.console): one BLAS thread unless told otherwise,
set before numpy is first imported (numpy reads it then)."""

from __future__ import annotations

import os
import subprocess
import sys

PROBE = """
import os, sys
import refgov.console as console
before = "numpy" in sys.modules
sys.argv = ["refgov", "scenarios"]
code = console.main()
print(before, code, *(os.environ[v] for v in console.BLAS_THREAD_VARIABLES))
"""


def _probe(**env: str) -> list[str]:
    base = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env={**base, **env}, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    return out.stdout.strip().splitlines()[-1].split()


def test_the_console_script_pins_blas_to_one_thread_before_numpy_loads():
    before, code, *threads = _probe()
    assert before == "False"  # nothing imported numpy before the variables were set
    assert code == "0"
    assert threads == ["1", "1", "1"]


def test_a_thread_count_the_caller_exported_is_kept():
    _, _, omp, openblas, mkl = _probe(OPENBLAS_NUM_THREADS="2")
    assert (omp, openblas, mkl) == ("1", "2", "1")
