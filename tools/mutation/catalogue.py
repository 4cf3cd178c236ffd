"""The mutation check's catalogue (``catalogue.toml``): its entries, how each applies to
the sources, and its check (``python tools/mutation_check.py --check``).

An entry is anchored on (module, function, old text): ``old`` must occur exactly once in
the source of ``function`` (a qualname such as ``FallbackChain.plan``, or ``<module>``
for the whole file), and it is replaced there only. :func:`check` verifies, without
running a test, that every entry applies (its module and function exist, its text is
found once there, the mutated module compiles), that no id is listed twice and that
every listed test exists (a test file, or a test function or method in one).
"""

from __future__ import annotations

import ast
import re
import textwrap
import tomllib
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CATALOGUE = Path(__file__).with_name("catalogue.toml")
PACKAGE = Path("src") / "refgov"
MODULE = "<module>"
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
