"""The import contract: dependencies run one way, reading -> planning -> compensation -> output.

Every module of ``gcode_fbs`` is parsed with :mod:`ast` (nothing is imported), relative
imports are resolved, and imports inside functions count as much as those at the top,
as do the ``"module:function"`` strings the compensation and batch tables import by
name.  Each module belongs to one layer of ``LAYER_OF`` (the longest matching key wins);
a module may import only its own layer or a lower one.
"""

from __future__ import annotations

import ast
import pathlib
import re
import subprocess
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = REPO / "gcode_fbs"

#: The layers, bottom first.  machines < dynamics < profiles is one tier of the design split
#: in three so the old cycle (dynamics -> machines -> profiles -> dynamics) cannot come back.
LAYERS = (
    "base",          # errors, limits, the package's __version__
    "reading",       # G-code in: the event model and the reader
    "planning",      # look-ahead, S-curves, sampling
    "machines",      # kinematics
    "dynamics",      # plant models
    "profiles",      # TOML -> Profile: all profile parsing
    "compensation",  # FBS, input shapers, the compensation table, the safety bounds
    "output",        # timed G-code, step tables, samples, atomic writes
    "analysis",      # firmware models and checks, metrics, identification
    "pipeline",      # process_file(), batches
    "interfaces",    # command line, OctoPrint, slicer plug-ins
)

#: Module name (relative to ``gcode_fbs``; a package covers its submodules) -> layer.
#: One dict, keyed by module name, so moving a module is a one-line edit here.
LAYER_OF = {
    "": "base",  # gcode_fbs/__init__.py: __version__ only
    "errors": "base",
    "limits": "base",
    "gcode": "reading",
    "planning": "planning",
    "paths": "planning",  # sampled test paths built with the S-curves
    "machines": "machines",
    "dynamics": "dynamics",
    "profiles": "profiles",
    "fbs": "compensation",
    "shapers": "compensation",
    "compensation": "compensation",
    "safety": "compensation",  # fbs windows read its gain bound
    "output": "output",  # timed G-code, G1 text, decimation, step rules, step tables, atomic files
    "firmware": "analysis",
    "cancellation": "analysis",  # the firmware's object cancellation
    "metrics": "analysis",
    "metrics_delta": "analysis",
    "identify": "analysis",
    "pipeline": "pipeline",  # (its samples writer belongs to output: it moves with the output modules)
    "pipeline_stages": "pipeline",  # the event conditioning and the realigner process_file runs
    "batch": "pipeline",
    "simulation": "pipeline",  # simulate: runs process_file() and the plants
    "cli": "interfaces",
    "__main__": "interfaces",
    "octoprint_plugin": "interfaces",
    "integrations": "interfaces",
}

#: Today's violations (importer, imported), in files other issues own.  The list must
#: shrink: the test fails if an entry here is no longer a violation.
KNOWN: set[tuple[str, str]] = set()

#: The numerical core: numpy in, numpy out.
CORE = ("planning", "machines", "dynamics", "fbs", "shapers", "metrics")
#: Edges that need a terminal, a parser or files.
CORE_FORBIDDEN = ("click", "gcodeparser", "tomllib", "octoprint")
#: Calls that read or write files.
FILE_CALLS = {"open", "read_text", "write_text", "read_bytes", "write_bytes", "loadtxt", "savetxt",
              "genfromtxt", "fromfile", "tofile", "load", "save", "savez"}

_BY_NAME = re.compile(r"^gcode_fbs(?:\.\w+)+:\w+$")


def _modules() -> dict[str, tuple[pathlib.Path, bool]]:
    """Dotted name relative to gcode_fbs ('' for the package) -> (file, is a package)."""
    out = {}
    for f in sorted(PACKAGE.rglob("*.py")):
        parts = list(f.relative_to(PACKAGE).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts.pop()
        out[".".join(parts)] = (f, is_pkg)
    return out


MODULES = _modules()


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    """ids of the import nodes under ``if TYPE_CHECKING:`` (they never run)."""
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            ids.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    return ids


def _edges(name: str) -> list[tuple[str, str, int, bool]]:
    """(imported module relative to gcode_fbs, or an absolute third-party name prefixed with '!',
    the kind 'import'/'by-name', line, under TYPE_CHECKING) for every import in ``name``."""
    path, is_pkg = MODULES[name]
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    here = (["gcode_fbs"] + name.split(".")) if name else ["gcode_fbs"]
    pkg = here if is_pkg else here[:-1]
    typing_only = _type_checking_nodes(tree)
    out = []

    def add(absolute: str, line: int, kind: str, tc: bool) -> None:
        if absolute == "gcode_fbs" or absolute.startswith("gcode_fbs."):
            rel = absolute[len("gcode_fbs."):] if absolute != "gcode_fbs" else ""
            while rel and rel not in MODULES:  # a name inside a module -> the module
                rel = rel.rpartition(".")[0]
            out.append((rel, kind, line, tc))
        else:
            out.append(("!" + absolute, kind, line, tc))

    for node in ast.walk(tree):
        tc = id(node) in typing_only
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name, node.lineno, "import", tc)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[:len(pkg) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            for alias in node.names:
                add(f"{module}.{alias.name}", node.lineno, "import", tc)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and _BY_NAME.match(node.value):
            add(node.value.partition(":")[0], node.lineno, "by-name", False)
    return out


EDGES = {name: _edges(name) for name in MODULES}


def layer_of(name: str) -> str:
    parts = name.split(".") if name else []
    for n in range(len(parts), -1, -1):
        key = ".".join(parts[:n])
        if key in LAYER_OF:
            return LAYER_OF[key]
    raise KeyError(name)


def _rank(name: str) -> int:
    return LAYERS.index(layer_of(name))


def violations() -> dict[tuple[str, str], list[int]]:
    """(importer, imported) -> lines, for every import of a higher layer."""
    out: dict[tuple[str, str], list[int]] = {}
    for name, edges in EDGES.items():
        for target, _kind, line, _tc in edges:
            if not target.startswith("!") and _rank(target) > _rank(name):
                out.setdefault((name, target), []).append(line)
    return out


def test_the_table_is_true():
    assert set(LAYER_OF.values()) <= set(LAYERS)
    stale = sorted(k for k in LAYER_OF if k not in MODULES)
    assert not stale, f"LAYER_OF names modules that do not exist: {stale}"
    for name in MODULES:
        layer_of(name)  # every module has a layer (the root key covers new top-level modules)


def test_resolution_of_relative_and_lazy_imports():
    """The parser sees what Python would import: relative levels, names inside modules,
    imports inside functions and the tables' "module:function" strings."""
    def targets(name):
        return {t for t, *_ in EDGES[name]}

    assert {"errors", "machines.delta", "dynamics.lti", "dynamics.delta.param",
            "dynamics.delta.parts"} <= targets("dynamics.delta.model")
    assert {"fbs.builders", "shapers.compensators"} <= targets("compensation")  # by name
    lazy = [(t, line) for t, kind, line, _ in EDGES["simulation.firmware_check"] if t == "pipeline" and kind == "import"]
    assert lazy, "the import of process_file inside run_through_firmware is missed"
    assert "" in targets("output.steps")  # from .. import __version__
    assert layer_of("gcode.reader") == "reading" and layer_of("output.writer") == "output"
    assert layer_of("fbs.delta.lpv") == "compensation" and layer_of("") == "base"


def test_dependencies_run_one_way():
    found = violations()
    new = {k: v for k, v in found.items() if k not in KNOWN}
    assert not new, "imports of a higher layer:\n" + "\n".join(
        f"  gcode_fbs.{a} ({layer_of(a)}) imports gcode_fbs.{b} ({layer_of(b)}) at line(s) {lines}"
        for (a, b), lines in sorted(new.items()))
    fixed = sorted(KNOWN - set(found))
    assert not fixed, f"no longer violations, delete them from KNOWN: {fixed}"


def test_no_import_cycles():
    """No cycle among modules (imports that run: TYPE_CHECKING ones aside), lazy ones included."""
    graph = {n: {t for t, _k, _l, tc in EDGES[n] if not tc and not t.startswith("!") and t != n}
             for n in MODULES}
    # Tarjan's strongly connected components
    index, low, stack, on, comps = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert not comps, f"import cycles: {comps}"


def test_profile_parsing_lives_in_profiles():
    """Only profiles/ reads profile tables (its schema getters), lazily or not."""
    users = sorted({name for name, edges in EDGES.items() for t, *_ in edges
                    if t == "profiles.schema" and not name.startswith("profiles")})
    assert not users, f"profile tables parsed outside profiles/: {users}"


#: The reading folder beside the clone, by name (spelled in pieces so that this file, which holds
#: the pattern, does not itself read as a path into it).
_BESIDE = "sha" + "red"
_SHARED = re.compile(r"\.\./" + _BESIDE + r"""|/\s*["']""" + _BESIDE + r"""["']""")


def test_tests_and_benchmarks_stand_alone():
    """A fresh clone has nothing beside it: no test or benchmark builds a path into the reading folder beside it."""
    bad = [f"{f.relative_to(REPO)}:{n}" for folder in ("tests", "benchmarks") for f in sorted((REPO / folder).rglob("*.py"))
           for n, line in enumerate(f.read_text(encoding="utf-8").splitlines(), 1) if _SHARED.search(line)]
    assert not bad, bad


def _closure(start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        n = todo.pop()
        if n in seen:
            continue
        seen.add(n)
        todo.extend(t for t, *_ in EDGES.get(n, ()) if not t.startswith("!"))
    return seen


def _core_modules() -> list[str]:
    return [n for n in MODULES if n.split(".")[0] in CORE]


def test_core_imports_no_terminal_parser_or_files():
    """planning, machines, dynamics, fbs, shapers, metrics: no click, gcodeparser, tomllib, even
    through the package's other modules, lazily or not."""
    bad = []
    for name in _core_modules():
        for mod in _closure(name):
            for target, _kind, line, _tc in EDGES[mod]:
                if target.startswith("!") and target[1:].split(".")[0] in CORE_FORBIDDEN:
                    bad.append(f"gcode_fbs.{name} -> gcode_fbs.{mod}:{line} imports {target[1:]}")
    assert not bad, "\n".join(sorted(set(bad)))


def test_core_opens_no_files():
    bad = []
    for name in _core_modules():
        path, _ = MODULES[name]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Call):
                f = node.func
                called = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None
                if called in FILE_CALLS and not (called in ("load", "save") and not _is_numpy(f)):
                    bad.append(f"gcode_fbs.{name}:{node.lineno} calls {ast.unparse(f)}()")
    assert not bad, "\n".join(bad)


def _is_numpy(func: ast.AST) -> bool:
    return isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name) and func.value.id in ("np", "numpy")


def test_the_checks_catch_what_they_forbid(tmp_path, monkeypatch):
    """The checks on a planted module: a lazy import of a higher layer, a cycle, a file read."""
    planted = {
        "planning.planted": "def f():\n    from ..pipeline import process_file\n    return open('x')\n",
        "dynamics.planted_a": "from . import planted_b\n",
        "dynamics.planted_b": "from .planted_a import X\n",
    }
    for name, text in planted.items():
        p = tmp_path / (name.replace(".", "_") + ".py")
        p.write_text(text)
        MODULES[name] = (p, False)
    try:
        for name in planted:
            EDGES[name] = _edges(name)
        assert ("planning.planted", "pipeline") in violations()
        with pytest.raises(AssertionError, match="planted_a"):
            test_no_import_cycles()
        with pytest.raises(AssertionError, match=r"planning\.planted:3 calls open"):
            test_core_opens_no_files()
    finally:
        for name in planted:
            MODULES.pop(name)
            EDGES.pop(name)


def test_core_loads_without_the_edges():
    """Importing every core module loads neither click nor gcodeparser (a fresh interpreter)."""
    names = sorted("gcode_fbs." + n if n else "gcode_fbs" for n in _core_modules())
    code = ("import sys\n" + "".join(f"import {n}\n" for n in names)
            + "print(' '.join(sorted(m for m in ('click', 'gcodeparser', 'tomllib') if m in sys.modules)))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""



def test_ruff_is_clean():
    """``ruff check`` with pyproject.toml's [tool.ruff] finds nothing in the repository."""
    try:
        import ruff  # noqa: F401  (the PyPI package that ships the binary)
    except ImportError:
        pytest.skip("ruff is not installed (pip install -e '.[test]' brings it)")
    res = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "--output-format", "concise", str(REPO)],
                         capture_output=True, text=True, cwd=REPO)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]
