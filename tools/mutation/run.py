"""Mutation check: does the test suite catch the bugs users would hit?

Applies a curated catalogue of realistic mutants (``catalogue.toml`` beside this file: one
small change each, in ``src/refgov/``), one at a time, to a private copy of the
repository, and runs the tests each is expected to kill. A mutant is *killed* when a test
fails (or the run times out), *survived* when every test passes. A mutant that survives
its listed tests is run on the suite's fast subset too (``-x``): killed there, it is
reported with the test that killed it (add that test to its entry). The working tree is
never modified.

    python tools/mutation_check.py              # every mutant, prints the score
    python tools/mutation_check.py --list       # the catalogue
    python tools/mutation_check.py --check      # every entry still applies (no tests run)
    python tools/mutation_check.py --only S5 G1 # some of them
    python tools/mutation_check.py --only T1 --listed   # its listed tests only

Each entry is anchored on (module, function, old text), and ``--check`` verifies the
catalogue without running a test (:mod:`mutation.catalogue`): run it after editing a
mutated module or moving a test. The score is killed / (mutants - equivalent). A mutant
marked ``equivalent`` changes no behaviour a user can observe (its reason is given); it
is still run, and the check reports it if it is killed (then the mark is wrong). Exit
code: 0 when every non-equivalent mutant is killed, 1 when one survived, 2 when the
unmutated tests fail or the catalogue is stale.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: tools/ on the path for the package
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mutation.catalogue import (
    CATALOGUE,
    PACKAGE,
    ROOT,
    CatalogueError,
    Mutant,
    Sources,
    check,
    load,
    mutated,
)

COPY = ("src", "tests", "tools", "models", ".ci", "pyproject.toml", "README.md")
# the slow group too (pyproject's addopts leave it out of a plain run, listed tests included)
PYTEST = ["-q", "-p", "no:cacheprovider", "-m", ""]
FAST_SUBSET = [
    "-x",
    "--ignore=tests/peers/test_peers.py",  # the CasADi/SLSQP peers: no mutated module
    "--ignore=tests/test_comparison.py",  # report and figures: no mutated module
]


def _copy_repo(dest: Path) -> None:
    for name in COPY:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=shutil.ignore_patterns("__pycache__", ".venv"))
        else:
            shutil.copy2(src, dest / name)


def _pytest(copy: Path, args: list[str], timeout_s: float) -> tuple[str, str, float]:
    """Run pytest with ``args`` in ``copy``; returns (outcome, first failing test, s)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(copy / "src")  # ahead of the editable install's path
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    env.setdefault("MPLBACKEND", "Agg")
    cmd = [sys.executable, "-m", "pytest", *PYTEST, *args]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(
            cmd, cwd=copy, env=env, capture_output=True, text=True, timeout=timeout_s
        )
    except subprocess.TimeoutExpired:
        return "timeout", f"(timeout after {timeout_s:.0f} s)", time.perf_counter() - t0
    seconds = time.perf_counter() - t0
    if proc.returncode == 0:
        return "passed", "", seconds
    found = re.search(r"^(?:FAILED|ERROR) (\S+)", proc.stdout, re.MULTILINE)
    first = found.group(1) if found else " ".join(proc.stdout.strip().splitlines()[-1:])
    return "failed", first, seconds


def _check_imports_copy(copy: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(copy / "src"))
    out = subprocess.run(
        [sys.executable, "-c", "import refgov; print(refgov.__file__)"],
        cwd=copy,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    if not Path(out).is_relative_to(copy):
        raise SystemExit(f"refgov imports from {out}, not from the copy {copy}")


class Runner:
    """Runs mutants in a copy of the repository; the unmutated tests pass first."""

    def __init__(self, copy: Path, extra: list[str]) -> None:
        self.copy = copy
        self.extra = extra
        self.subset_timeout_s: float | None = None  # set once the unmutated subset passed

    def baseline(self, args: list[str], what: str) -> float:
        """Run the unmutated ``args``; their timeout for a mutant, s (exit 2 on failure)."""
        outcome, first, seconds = _pytest(self.copy, [*args, *self.extra], timeout_s=3600)
        print(f"unmutated {what}: {outcome} in {seconds:.1f} s", flush=True)
        if outcome != "passed":
            raise SystemExit(f"the unmutated tests must pass first ({first})")
        return max(60.0, 4 * seconds)

    def subset(self) -> tuple[str, str, float]:
        if self.subset_timeout_s is None:
            self.subset_timeout_s = self.baseline(FAST_SUBSET, "fast subset")
        return _pytest(self.copy, [*FAST_SUBSET, *self.extra], self.subset_timeout_s)


def run(mutants: list[Mutant], extra: list[str], listed_only: bool) -> int:
    """Run ``mutants`` and print the score; the exit code (see the module docstring)."""
    results: list[tuple[Mutant, str]] = []
    stale = []
    with tempfile.TemporaryDirectory(prefix="refgov-mutants-") as tmp:
        copy = Path(tmp)
        _copy_repo(copy)
        _check_imports_copy(copy)
        runner = Runner(copy, extra)
        listed = sorted({t for m in mutants for t in m.tests})
        listed_timeout_s = runner.baseline(["-x", *listed], "listed tests") if listed else 0.0
        sources = Sources(copy)
        for m in mutants:
            text, why = mutated(m, sources)
            if text is None:
                stale.append(m)
                print(f"{m.id:4} STALE ({why})", flush=True)
                continue
            target = copy / PACKAGE / m.module
            original = target.read_text()
            target.write_text(text)
            try:
                outcome, first, seconds, by = "passed", "", 0.0, ""
                if m.tests:
                    outcome, first, seconds = _pytest(
                        copy, ["-x", *m.tests, *extra], listed_timeout_s
                    )
                if outcome == "passed" and not listed_only:
                    outcome, first, more = runner.subset()
                    seconds += more
                    by = "  [the fast subset, not its listed tests]" if outcome != "passed" else ""
            finally:
                target.write_text(original)
            status = "survived" if outcome == "passed" else "killed"
            note = " (marked equivalent)" if m.equivalent else ""
            print(f"{m.id:4} {status:8} {seconds:6.1f} s  {m.what}{note}  {first}{by}", flush=True)
            results.append((m, status))

    killed = [m for m, s in results if s == "killed"]
    survived = [m for m, s in results if s == "survived"]
    equivalent = [m for m in survived if m.equivalent]
    real = [m for m in survived if not m.equivalent]
    wrong_marks = [m for m in killed if m.equivalent]
    scored = len(results) - len(equivalent)
    print()
    print(
        f"score: {len(killed)} killed of {scored} non-equivalent mutants"
        + (f" = {100 * len(killed) / scored:.0f} %" if scored else "")
        + f" ({len(equivalent)} equivalent survivors, {len(stale)} stale)"
        + (" on their listed tests only" if listed_only else "")
    )
    for m in equivalent:
        print(f"  equivalent {m.id}: {m.what}: {m.equivalent}")
    for m in real:
        print(f"  SURVIVED {m.id}: {m.module}:{m.function}: {m.what}")
    for m in wrong_marks:
        print(f"  {m.id} is marked equivalent but was killed: check the mark")
    if stale:
        return 2
    return 1 if real else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--list", action="store_true", help="print the catalogue and exit")
    parser.add_argument(
        "--check",
        action="store_true",
        help="only check the catalogue: every entry applies, ids unique, listed tests exist",
    )
    parser.add_argument("--only", nargs="+", metavar="ID", help="run these mutants only")
    parser.add_argument(
        "--listed",
        action="store_true",
        help="run each mutant's listed tests only (no fast subset for a survivor)",
    )
    parser.add_argument(
        "--pytest-args", default="", help="extra pytest arguments (e.g. a -k selection)"
    )
    parser.add_argument("--catalogue", type=Path, default=CATALOGUE, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    try:
        catalogue = load(args.catalogue)
    except CatalogueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    mutants = catalogue
    if args.only:
        unknown = set(args.only) - {m.id for m in catalogue}
        if unknown:
            parser.error(f"unknown mutant ids {sorted(unknown)}")
        mutants = [m for m in catalogue if m.id in args.only]
    if args.list:
        for m in mutants:
            mark = f"  [equivalent: {m.equivalent}]" if m.equivalent else ""
            print(f"{m.id:4} {m.module + ':' + m.function:52} {m.what}{mark}")
        return 0
    if args.check:
        return check(mutants, catalogue)
    return run(mutants, args.pytest_args.split(), args.listed)


if __name__ == "__main__":
    raise SystemExit(main())
