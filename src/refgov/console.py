"""The ``refgov`` console script: one BLAS thread per process, then :func:`refgov.cli.main`.

NumPy's BLAS reads its thread count once, when numpy is first imported, so it is set here,
before any module that imports numpy. The governor's products are small (tens of rows);
on a loaded 2-core machine a multithreaded BLAS made them wait for a second core (the
Panda's median step 4.4-5.6 ms instead of 2.3-3.0 ms, SLSQP's 63 ms instead of 37 ms:
tools/MEASUREMENTS.md M-075). A value the caller exported is kept.
"""

from __future__ import annotations

import os

BLAS_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
"""The environment variables that set the BLAS thread count (OpenMP, OpenBLAS, MKL)."""


def main() -> int:
    """Entry point of the ``refgov`` console script."""
    for var in BLAS_THREAD_VARIABLES:
        os.environ.setdefault(var, "1")
    from refgov.cli import main as cli_main

    return cli_main()
