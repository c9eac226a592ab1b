"""The dock's own import graph, read from the source (every ``import`` statement, those inside functions too):
no circle between its modules, runtime or lazy, and a command module is imported only by a dispatcher.

A *command module* is one whose job is to parse a command line and hand it to the library (``dock/cli.py``,
each wing's ``cli.py``); nothing but the dispatchers (``neurehab/cli.py``, ``dock/cli.py``) may import one, so
that the library never depends on how a command is spelled.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DISPATCHERS = {"neurehab.cli", "dock.cli"}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, modules: set[str]) -> set[str]:
    """The project modules ``path`` imports anywhere in it (``from a import b`` counts ``a.b`` when it is a module)."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            targets = [base] + [f"{base}.{alias.name}" for alias in node.names]
        else:
            continue
        for target in targets:
            # the deepest project module the target names (a.b.C → a.b when C is a class)
            while target and target not in modules:
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def _graph(package: str) -> dict[str, set[str]]:
    files = sorted((ROOT / package).rglob("*.py"))
    modules = {_module_name(f) for f in files}
    return {_module_name(f): {m for m in _imports(f, modules) if m.startswith(package + ".")
                              and not _is_package_init(m)} for f in files}


def _is_package_init(module: str) -> bool:
    return (ROOT / Path(*module.split(".")) / "__init__.py").exists()


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component of more than one module (Tarjan), each a list of its modules."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _command_modules() -> set[str]:
    return {_module_name(p) for p in (ROOT / "dock").rglob("cli.py")}


def test_no_import_circle_in_dock() -> None:
    cycles = _cycles(_graph("dock"))
    assert not cycles, f"import circles in dock/ (imports inside functions count too): {cycles}"


def test_command_modules_are_leaves() -> None:
    commands = _command_modules()
    assert {"dock.cli", "dock.spttq.cli", "dock.station.cli", "dock.report.cli", "dock.cluster.cli"} <= commands
    importers: dict[str, set[str]] = {}
    for part in ("dock", "neurehab", "benchmarks", "envs", "firmware_sim", "neuromorphic_coproc", "rehab_link"):
        files = sorted((ROOT / part).rglob("*.py"))
        modules = {_module_name(f) for f in sorted((ROOT / "dock").rglob("*.py"))}
        for f in files:
            for target in _imports(f, modules) & commands:
                importers.setdefault(target, set()).add(_module_name(f))
    wrong = {cmd: sorted(who - DISPATCHERS) for cmd, who in importers.items() if who - DISPATCHERS}
    assert not wrong, f"command modules imported by something other than a dispatcher: {wrong}"


def test_the_wings_library_modules_form_layers() -> None:
    """Between wings (``dock/train``, ``dock/spttq``, …) no circle either, command modules aside (a command may
    reach any wing); the station's library imports no other wing (it is torch-free), train none but progress."""
    commands = _command_modules()
    wings: dict[str, set[str]] = {}
    for module, targets in _graph("dock").items():
        if module in commands:
            continue
        for target in targets:
            a, b = module.split(".")[1], target.split(".")[1]
            if a != b:
                wings.setdefault(a, set()).add(b)
    assert not _cycles(wings), f"circles between the wings of dock/: {_cycles(wings)}"
    assert not wings.get("station"), f"dock.station's library imports {sorted(wings['station'])}"
    assert wings.get("train", set()) <= {"progress"}, f"dock.train imports {sorted(wings['train'])}"


def test_the_graph_is_not_vacuous() -> None:
    """The reader sees imports inside functions and relative imports: a hand-made circle is found."""
    graph = _graph("dock")
    assert "dock.train.sac" in graph and graph["dock.train.sac"], "the reader found no import in dock/train/sac.py"
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


LAZY = "# lazy:"


def _uncommented_lazy_imports(path: Path) -> list[str]:
    """The imports inside functions of ``path`` that say nothing of why they are there: each must carry
    ``# lazy: <why>`` on one of its lines or on the line just above it, or follow, with no other statement
    between, an import that does (a block of lazy imports under one comment)."""
    lines = path.read_text().splitlines()
    wrong: list[str] = []

    def commented(node: ast.stmt) -> bool:
        own = lines[node.lineno - 1:node.end_lineno]
        above = lines[node.lineno - 2] if node.lineno >= 2 else ""
        return any(LAZY in line for line in own) or LAZY in above

    def visit(body: list[ast.stmt], in_function: bool) -> None:
        covered = False  # the previous statement was a commented import (or one of its block)
        for node in body:
            if isinstance(node, (ast.Import, ast.ImportFrom)) and in_function:
                covered = covered or commented(node)
                if not covered:
                    wrong.append(f"{path.name}:{node.lineno}: {lines[node.lineno - 1].strip()}")
            else:
                covered = False
            inner = in_function or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            for field in ("body", "orelse", "finalbody"):
                if isinstance(getattr(node, field, None), list):
                    visit(getattr(node, field), inner)
            for handler in getattr(node, "handlers", []):
                visit(handler.body, inner)
            for case in getattr(node, "cases", []):
                visit(case.body, inner)

    visit(ast.parse("\n".join(lines), filename=str(path)).body, False)
    return wrong


def test_every_import_inside_a_function_says_why_it_is_lazy() -> None:
    """Imports sit at the top of modules; the few left inside functions keep an optional extra (Ray, matplotlib,
    aiohttp, …) or the training stack out of a command that must run without it, each saying so."""
    wrong = [f"{f.parent.relative_to(ROOT)}/{w}" for f in sorted((ROOT / "dock").rglob("*.py"))
             for w in _uncommented_lazy_imports(f)]
    assert not wrong, "imports inside functions without a '# lazy: <why>' comment (move them to the top):\n" + \
        "\n".join(wrong)


def test_the_lazy_import_check_is_not_vacuous(tmp_path: Path) -> None:
    sample = tmp_path / "sample.py"
    sample.write_text("import os\n\n\ndef f():\n    import json\n    # lazy: why\n    import csv\n    import io\n"
                      "    x = 1\n    import re\n    try:  # lazy: why\n        import sys\n    except ImportError:\n"
                      "        import ast\n\n\nclass C:\n    def m(self):\n        import abc  # lazy: why\n")
    found = [w.split(":")[1] for w in _uncommented_lazy_imports(sample)]
    assert found == ["5", "10", "14"]
