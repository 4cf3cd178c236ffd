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

Each entry is anchored on (module, function, old text): ``old`` must occur exactly once
in the source of ``function`` (a qualname such as ``FallbackChain.plan``, or
``<module>`` for the whole file), and it is replaced there only. The score is killed /
(mutants - equivalent). A mutant marked ``equivalent`` changes no behaviour a user can
observe (its reason is given); it is still run, and the check reports it if it is killed
(then the mark is wrong). Exit code: 0 when every non-equivalent mutant is killed, 1 when
one survived, 2 when the unmutated tests fail or the catalogue is stale. ``--check``
verifies in well under a second, without running a test, that every entry applies (its
module and function exist, its text is found once there, the mutated module compiles),
that no id is listed twice and that every listed test exists (a test file, or a test
function or method in one): run it after editing a mutated module or moving a test.
"""

from __future__ import annotations

import argparse
import ast
import os
import re
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CATALOGUE = Path(__file__).with_name("catalogue.toml")
PACKAGE = Path("src") / "refgov"
MODULE = "<module>"
COPY = ("src", "tests", "tools", "models", "pyproject.toml", "README.md")
PYTEST = ["-q", "-p", "no:cacheprovider"]
FAST_SUBSET = [
    "-x",
    "--ignore=tests/test_peers.py",  # the CasADi/SLSQP peers: no mutated module
    "--ignore=tests/test_comparison.py",  # report and figures: no mutated module
]
REQUIRED = ("id", "module", "function", "old", "new", "tests", "what")
OPTIONAL = ("equivalent",)


class CatalogueError(Exception):
    """The catalogue file cannot be read as a list of mutants."""


@dataclass(frozen=True)
class Mutant:
    """One catalogue entry (see the catalogue's header for the fields)."""

    id: str
    module: str  # relative to src/refgov/
    function: str  # qualname of the function or class holding ``old``, or "<module>"
    old: str
    new: str
    tests: tuple[str, ...]  # node ids or files, relative to the repository
    what: str  # the bug, in one line
    equivalent: str = ""  # why the mutant changes no observable behaviour


def load(path: Path = CATALOGUE) -> list[Mutant]:
    """The catalogue's mutants, in file order."""
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise CatalogueError(f"{path}: {exc}") from exc
    entries = data.get("mutant")
    if not isinstance(entries, list) or set(data) != {"mutant"}:
        raise CatalogueError(f"{path}: expected only [[mutant]] tables, found {sorted(data)}")
    out = []
    for i, entry in enumerate(entries):
        name = entry.get("id", f"entry {i + 1}")
        missing = [k for k in REQUIRED if k not in entry]
        unknown = sorted(set(entry) - set(REQUIRED) - set(OPTIONAL))
        if missing or unknown:
            raise CatalogueError(
                f"{path}: mutant {name}: missing {missing}, unknown {unknown}; "
                f"expected the keys {list(REQUIRED)} (and optionally {list(OPTIONAL)})"
            )
        tests = entry["tests"]
        if not isinstance(tests, list) or not all(isinstance(t, str) for t in tests):
            raise CatalogueError(f"{path}: mutant {name}: tests={tests!r}: expected strings")
        texts = {k: entry[k] for k in (*REQUIRED, *OPTIONAL) if k in entry and k != "tests"}
        bad = [k for k, v in texts.items() if not isinstance(v, str)]
        if bad:
            raise CatalogueError(f"{path}: mutant {name}: {bad} must be strings")
        out.append(Mutant(tests=tuple(tests), **texts))
    return out


# ---------------------------------------------------------------------------- anchors
Definition = ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef


def _functions(tree: ast.Module) -> dict[str, Definition]:
    """Every function and class of a module by its qualname (``f.<locals>.g`` nested),
    found through the statement bodies only (no expression holds a definition)."""
    out: dict[str, Definition] = {}
    stack: list[tuple[list[ast.stmt], str]] = [(tree.body, "")]
    while stack:
        body, prefix = stack.pop()
        for node in body:
            if isinstance(node, Definition):
                name = prefix + node.name
                out[name] = node
                inner = "." if isinstance(node, ast.ClassDef) else ".<locals>."
                stack.append((node.body, name + inner))
                continue
            for key in ("body", "orelse", "finalbody"):  # if, for, while, with, try
                block = getattr(node, key, None)
                if isinstance(block, list):
                    stack.append((block, prefix))
            for key in ("handlers", "cases"):  # except clauses, match cases
                stack.extend((part.body, prefix) for part in getattr(node, key, None) or [])
    return out


def region(source: str, functions: dict[str, Definition], function: str) -> tuple[int, int] | None:
    """The character span of ``function``'s source (decorators included) in ``source``
    (``functions``: its module's, from :func:`_functions`), the whole file for
    ``<module>``; None when the module has no such function."""
    if function == MODULE:
        return 0, len(source)
    node = functions.get(function)
    if node is None:
        return None
    first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
    starts = [0]
    for line in source.splitlines(keepends=True):
        starts.append(starts[-1] + len(line))
    last = node.end_lineno or node.lineno
    return starts[first - 1], starts[min(last, len(starts) - 1)]


def enclosing(tree: ast.Module, first_line: int, last_line: int) -> str:
    """The qualname of the innermost function or class holding lines first..last, or
    ``<module>``."""
    best, size = MODULE, None
    for name, node in _functions(tree).items():
        lo, hi = node.lineno, node.end_lineno or node.lineno
        if lo <= first_line and last_line <= hi and (size is None or hi - lo < size):
            best, size = name, hi - lo
    return best


class Sources:
    """The modules under ``root``/src/refgov, read and parsed once each."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self._parsed: dict[str, tuple[str, dict[str, Definition]] | None] = {}

    def get(self, module: str) -> tuple[str, dict[str, Definition]] | None:
        """(the module's text, its functions by qualname), None without the file."""
        if module not in self._parsed:
            path = self.root / PACKAGE / module
            if not path.is_file():
                self._parsed[module] = None
            else:
                text = path.read_text()
                self._parsed[module] = (text, _functions(ast.parse(text, str(path))))
        return self._parsed[module]


def mutated(m: Mutant, sources: Sources) -> tuple[str | None, str]:
    """(the module's source with ``m`` applied, "") or (None, why it does not apply)."""
    parsed = sources.get(m.module)
    if parsed is None:
        return None, f"no file {PACKAGE / m.module}"
    text, functions = parsed
    span = region(text, functions, m.function)
    if span is None:
        return None, f"no function {m.function} in {m.module}"
    lo, hi = span
    count = text.count(m.old, lo, hi)
    if count != 1:
        elsewhere = text.count(m.old)
        where = f" ({elsewhere} in the module)" if elsewhere != count else ""
        return None, f"{m.old!r} found {count} times in {m.module}:{m.function}{where}"
    if m.new == m.old:
        return None, "new text equals old text"
    part = text[lo:hi].replace(m.old, m.new)
    out = text[:lo] + part + text[hi:]
    # the mutated function alone first (fast); the whole module when that fails, as a
    # function may not compile on its own (a nonlocal name, a dedent it cannot undo)
    for candidate in (textwrap.dedent(part), out):
        try:
            compile(candidate, m.module, "exec", dont_inherit=True)
            return out, ""
        except SyntaxError as exc:
            error = exc
    return None, f"the mutated {m.module} does not compile: {error.msg} (line {error.lineno})"


# ---------------------------------------------------------------------------- tests
def test_names(path: Path) -> set[str]:
    """The test functions and ``Class::method`` names a pytest file defines."""
    tree = ast.parse(path.read_text(), str(path))
    names: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.name.startswith(
            "test"
        ):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names.update(
                t.id for t in node.targets if isinstance(t, ast.Name) and t.id.startswith("test")
            )
        elif isinstance(node, ast.ClassDef) and node.name.startswith("Test"):
            for item in node.body:
                if isinstance(item, ast.FunctionDef | ast.AsyncFunctionDef):
                    names.add(f"{node.name}::{item.name}")
    return names


class Tests:
    """The tests under ``root``, by file, parsed when first asked for."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self._names: dict[str, set[str]] = {}

    def missing(self, node_id: str) -> str:
        """Why ``node_id`` (a file or directory, or ``file::name[param]``) names no test;
        "" when it does."""
        file, _, name = node_id.partition("::")
        path = self.root / file
        if not name:
            return "" if path.exists() else f"no file {file}"
        name = re.sub(r"\[.*\]$", "", name)
        if path.is_file():
            if file not in self._names:
                self._names[file] = test_names(path)
            if name in self._names[file]:
                return ""
            why = f"no test {name} in {file}"
        else:
            why = f"no file {file}"
        hint = self.find(name.rsplit("::", 1)[-1])
        return why + (f" (a test {name} is in {', '.join(hint)})" if hint else "")

    def find(self, name: str) -> list[str]:
        """The test files that define a test ``name`` (a hint for a moved test)."""
        found = []
        for path in sorted((self.root / "tests").rglob("test_*.py")):
            rel = path.relative_to(self.root).as_posix()
            if rel not in self._names:
                self._names[rel] = test_names(path)
            if any(n.rsplit("::", 1)[-1] == name for n in self._names[rel]):
                found.append(rel)
        return found


def check(mutants: list[Mutant], catalogue: list[Mutant], root: Path = ROOT) -> int:
    """Print every entry that does not apply, every id listed twice and every listed test
    that does not exist; 0 when there are none, else 2."""
    ids = [m.id for m in catalogue]
    twice = sorted({i for i in ids if ids.count(i) > 1})
    sources, tests = Sources(root), Tests(root)
    problems = 0
    for m in mutants:
        _, why = mutated(m, sources)
        gone = [f"{t}: {w}" for t in m.tests if (w := tests.missing(t))]
        if not m.tests and not m.equivalent:
            gone.append("no test listed")
        for line in ([f"STALE: {why}"] if why else []) + [f"TEST: {g}" for g in gone]:
            print(f"{m.id:4} {line}")
        problems += bool(why or gone)
    for i in twice:
        print(f"{i:4} DUPLICATE id in the catalogue")
    print(f"{len(mutants) - problems} of {len(mutants)} mutants apply, their tests found")
    return 2 if problems or twice else 0


# ---------------------------------------------------------------------------- runs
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
