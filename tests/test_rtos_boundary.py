"""The rtos package's boundary: standard library only, and no import circle among its modules.

Each import check runs in a fresh interpreter (``sys.executable``), so nothing imported by the test session
(numpy, torch, gymnasium...) can hide or fake a dependency. Importing in every order shows the modules load;
the static check of the import graph is the one that pins the circle down, since an import inside a function
(as ``Kernel.queue`` once imported ``rtos.sync``) closes a circle that no import order trips over.
"""

from __future__ import annotations

import ast
import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RTOS = ROOT / "rtos"
MODULES = sorted(f"rtos.{p.stem}" for p in RTOS.glob("*.py") if p.stem != "__init__")


def _python(code: str) -> str:
    """Run ``code`` in a fresh interpreter at the repository root; return its stdout (fail on any error)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_importing_rtos_pulls_in_the_standard_library_only() -> None:
    code = f"""
import importlib, json, sys
before = set(sys.modules)
import rtos
for name in {MODULES!r}:
    importlib.import_module(name)
new = set(sys.modules) - before
print(json.dumps({{"new": sorted(new), "stdlib": sorted(sys.stdlib_module_names)}}))
"""
    result = json.loads(_python(code))
    new, stdlib = set(result["new"]), set(result["stdlib"])
    assert set(MODULES) | {"rtos"} <= new  # the imports really happened in this interpreter
    foreign = sorted(m for m in new if m.split(".")[0] not in stdlib and m.split(".")[0] != "rtos")
    assert foreign == []


# Without running rtos/__init__.py (which imports everything in one fixed order), a bare package object lets
# the submodules be imported in exactly the order given, so a circle among them cannot hide behind it.
_BARE = """
import importlib, sys, types
package = types.ModuleType("rtos")
package.__path__ = [{path!r}]
sys.modules["rtos"] = package
for name in {order!r}:
    importlib.import_module(name)
print("ok")
"""


@pytest.mark.parametrize("order", list(itertools.permutations(["rtos.sync", "rtos.kernel", "rtos.syscalls"])))
def test_sync_kernel_syscalls_import_in_any_order(order: tuple[str, ...]) -> None:
    assert _python(_BARE.format(path=str(RTOS), order=list(order))).strip() == "ok"


def test_every_submodule_imports_first_on_its_own() -> None:
    code = """
import importlib, sys, types
for name in {modules!r}:
    for key in [k for k in sys.modules if k == "rtos" or k.startswith("rtos.")]:
        del sys.modules[key]
    package = types.ModuleType("rtos")
    package.__path__ = [{path!r}]
    sys.modules["rtos"] = package
    importlib.import_module(name)
print("ok")
""".format(modules=MODULES, path=str(RTOS))
    assert _python(code).strip() == "ok"


def _runtime_imports(path: Path) -> set[str]:
    """The rtos modules ``path`` imports when run (anywhere in it), leaving out ``if TYPE_CHECKING:`` blocks."""
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                for other in child.orelse:
                    visit(other)
                continue
            if isinstance(child, ast.ImportFrom) and child.module and child.level == 0:
                found.add(child.module)
            elif isinstance(child, ast.Import):
                found.update(alias.name for alias in child.names)
            visit(child)

    visit(ast.parse(path.read_text(encoding="utf-8")))
    return {m for m in found if m == "rtos" or m.startswith("rtos.")}


def test_no_module_imports_one_that_imports_it_back() -> None:
    graph = {f"rtos.{p.stem}": _runtime_imports(p) for p in RTOS.glob("*.py") if p.stem != "__init__"}
    assert all("rtos" not in deps for deps in graph.values())  # no submodule imports the package itself
    # Depth-first search for a cycle; report it as a path.
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def cycle_from(node: str, path: list[str]) -> list[str] | None:
        state[node] = 1
        for dep in sorted(graph.get(node, ())):
            if state.get(dep) == 1:
                return path + [node, dep]
            if dep not in state:
                found = cycle_from(dep, path + [node])
                if found:
                    return found
        state[node] = 2
        return None

    cycles = [c for n in sorted(graph) if n not in state for c in [cycle_from(n, [])] if c]
    assert cycles == []


@pytest.mark.parametrize("module", ["sync.py", "syscalls.py"])
def test_sync_objects_and_requests_reach_the_kernel_only_through_the_wait_queue_api(module: str) -> None:
    path = RTOS / module
    allowed = {"sync.py": {"rtos.errors", "rtos.syscalls", "rtos.waitlist"}, "syscalls.py": {"rtos.errors"}}
    assert _runtime_imports(path) == allowed[module]
    # No private name of another rtos module is imported, and no private attribute of the wait-queue API (the
    # kernel) or of a task is touched: the objects and the requests (WaitNotify too) use the API's public
    # methods and the tasks' public fields. No cast to the kernel class either.
    tree = ast.parse(path.read_text(encoding="utf-8"))
    casts = [ast.unparse(n.args[0]) for n in ast.walk(tree) if isinstance(n, ast.Call)
             and isinstance(n.func, ast.Name) and n.func.id == "cast" and n.args]
    assert not [c for c in casts if "Kernel" in c or "Scheduler" in c], casts
    private_imports = [a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                       for a in n.names if a.name.startswith("_")]
    assert private_imports == []
    kernel_or_task = {"kernel", "sched", "api", "task", "owner", "nxt", "holder", "w", "putter"}
    touched = sorted({f"{n.value.id}.{n.attr}" for n in ast.walk(tree)
                      if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name)
                      and n.value.id in kernel_or_task and n.attr.startswith("_")})
    assert touched == []
    via_self_kernel = sorted({n.attr for n in ast.walk(tree)
                              if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Attribute)
                              and n.value.attr == "kernel" and n.attr.startswith("_")})
    assert via_self_kernel == []


def test_the_old_port_names_are_gone() -> None:
    # the API was renamed for what it is (a port is FreeRTOS's CPU layer); no alias keeps the old names alive
    import rtos

    assert not (RTOS / "port.py").exists()
    assert not hasattr(rtos, "KernelPort")
    for path in RTOS.glob("*.py"):
        text = path.read_text(encoding="utf-8")
        assert "KernelPort" not in text and "_port_" not in text and "rtos.port" not in text, path.name


def test_a_timer_keeps_no_kernel_reference() -> None:
    from rtos import Kernel, VirtualClock

    timer = Kernel(VirtualClock()).call_at(10, lambda: None, name="t")
    assert not hasattr(timer, "kernel")
