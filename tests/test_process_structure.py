"""The package's shape (issue 18): no function over 100 lines; the output side's own directions.

Read from the source with ``ast`` (nothing is imported), so these run in milliseconds
and name the offender.  The layer contract as a whole is ``tests/test_architecture.py``.
"""

from __future__ import annotations

import ast
import pathlib

import gcode_fbs

PACKAGE = pathlib.Path(gcode_fbs.__file__).parent
MAX_FUNCTION_LINES = 100

#: Functions over the limit that other work items split; each names its issue.
#: Remove an entry when its function is split (the test fails on a stale entry too).
ALLOWED_LONG: set[str] = set()

#: The output package's modules.
OUTPUT_MODULES = {n for n in ("gcode_fbs.output." + p.stem for p in (PACKAGE / "output").glob("*.py"))
                  if not n.endswith("__init__")}


def _modules() -> dict[str, tuple[ast.Module, bool]]:
    """Module name -> (its syntax tree, whether it is a package's ``__init__``)."""
    out = {}
    for p in sorted(PACKAGE.rglob("*.py")):
        parts = list(p.relative_to(PACKAGE.parent).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts.pop()
        out[".".join(parts)] = (ast.parse(p.read_text(encoding="utf-8"), filename=str(p)), is_pkg)
    return out


def function_lengths(tree: ast.Module) -> list[tuple[str, int]]:
    """(qualified name, lines from ``def`` to its last line) of every function, nested ones included."""
    found = []

    def walk(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                found.append((prefix + child.name, child.end_lineno - child.lineno + 1))
                walk(child, prefix + child.name + ".")
            elif isinstance(child, ast.ClassDef):
                walk(child, prefix + child.name + ".")
            else:
                walk(child, prefix)

    walk(tree, "")
    return found


def test_function_lengths_are_measured_from_def_to_last_line():
    src = "def a():\n    x = 1\n\n    return x\n\nclass C:\n    def m(self):\n        def inner():\n            pass\n        return inner\n"
    assert function_lengths(ast.parse(src)) == [("a", 4), ("C.m", 4), ("C.m.inner", 2)]


def test_no_function_over_100_lines():
    long = {}
    for name, (tree, is_pkg) in _modules().items():
        path = name.removeprefix("gcode_fbs").lstrip(".").replace(".", "/") + ("/__init__.py" if is_pkg else ".py")
        for fn, n in function_lengths(tree):
            if n > MAX_FUNCTION_LINES:
                long[f"{path.lstrip('/')}:{fn}"] = n
    over = {k: v for k, v in long.items() if k not in ALLOWED_LONG}
    assert not over, f"functions over {MAX_FUNCTION_LINES} lines: {over}"
    stale = ALLOWED_LONG - set(long)
    assert not stale, f"allowed long functions that are no longer long (drop them from ALLOWED_LONG): {stale}"


def _imports(name: str, mods: dict) -> set[str]:
    """Every gcode_fbs module ``name`` imports, absolute (``from .x import y`` counts ``y`` when it is a module)."""
    tree, is_pkg = mods[name]
    pkg = name if is_pkg else name.rsplit(".", 1)[0]
    got = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            got.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            got.add(mod)
            got.update(f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in mods)
    return {m for m in got if m.startswith("gcode_fbs")}


def test_atomic_file_imports_no_writer():
    """atomic.py is the output side's base: the writers import it, never the other way round."""
    mods = _modules()
    assert _imports("gcode_fbs.output.atomic", mods) == {"gcode_fbs.errors"}
    assert "gcode_fbs.output.atomic" in _imports("gcode_fbs.output.writer", mods)


def test_output_side_imports_planning_only_through_its_public_names():
    """The writers take the planner's public types (``gcode_fbs.planning``), not its private modules."""
    mods = _modules()
    bad = {}
    for name in OUTPUT_MODULES:
        hit = {m for m in _imports(name, mods) if m.startswith("gcode_fbs.planning.")}
        if hit:
            bad[name] = sorted(hit)
    assert not bad, bad


def test_the_import_reader_sees_relative_imports():
    """The checks above would pass vacuously if relative imports were missed."""
    mods = _modules()
    got = _imports("gcode_fbs.output.writer", mods)
    assert {"gcode_fbs.output.atomic", "gcode_fbs.planning", "gcode_fbs.output.decimate",
            "gcode_fbs.output.firmware_lines", "gcode_fbs.gcode.model"} <= got
    assert "gcode_fbs.output.chunk_writer" in OUTPUT_MODULES
    assert "gcode_fbs.compensation" in _imports("gcode_fbs.pipeline", mods)  # `from . import compensation as ...`
