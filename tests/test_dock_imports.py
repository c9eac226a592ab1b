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
