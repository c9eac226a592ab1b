"""The dock link package's boundary: standard library only (both machines import it), and the two sides of
the link reach each other only through it.

Each check runs in a fresh interpreter, so nothing the test session imported can hide a dependency.
"""

from __future__ import annotations

import ast
import json
import os
import pkgutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINK = ROOT / "rehab_link"
MODULES = sorted(f"rehab_link.{m.name}" for m in pkgutil.iter_modules([str(LINK)]))


def test_rehab_link_imports_only_the_standard_library() -> None:
    code = f"""
import importlib, json, sys
before = set(sys.modules)
for name in ["rehab_link", *{MODULES!r}]:
    importlib.import_module(name)
new = set(sys.modules) - before
print(json.dumps({{"new": sorted(new), "stdlib": sorted(sys.stdlib_module_names)}}))
"""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    new, stdlib = set(result["new"]), set(result["stdlib"])
    assert set(MODULES) <= new and len(MODULES) >= 5  # the imports really happened
    foreign = sorted(m for m in new if m.split(".")[0] not in stdlib and m.split(".")[0] != "rehab_link")
    assert foreign == []


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    found |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module and n.level == 0}
    return found


def test_the_two_link_ends_import_the_link_and_not_each_other() -> None:
    """dock/station/server.py and firmware_sim/link.py (anywhere in them, functions included) share only rehab_link;
    tests/test_boundaries.py checks the whole packages at run time."""
    server, client = _imports(ROOT / "dock" / "station" / "server.py"), _imports(ROOT / "firmware_sim" / "link.py")
    assert "rehab_link" in server and "rehab_link" in client
    assert "firmware_sim" not in server and "dock" not in client
    for path in LINK.glob("*.py"):
        assert not _imports(path) & {"dock", "firmware_sim", "envs", "neuromorphic_coproc", "rtos", "neurehab"}, path
