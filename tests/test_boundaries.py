"""The import rules between the project's parts, each checked in a fresh interpreter by inspecting ``sys.modules``.

A rule names a package, what it must never load, and whether the whole package is imported (every submodule,
found with ``pkgutil.walk_packages``, so the rule keeps holding as the package grows). The rtos rule lives with
the rtos tests.
"""

from __future__ import annotations

import functools
import json
import subprocess
import sys
from dataclasses import dataclass

import pytest

PROJECT_PARTS = ("envs", "dock", "neuromorphic_coproc", "rtos", "firmware_sim", "neurehab", "benchmarks")


@dataclass(frozen=True)
class Rule:
    package: str
    forbidden: tuple[str, ...]
    why: str


RULES = [
    Rule("envs", tuple(p for p in PROJECT_PARTS if p != "envs"),
         "envs is the task: the dock and the firmware import it, it imports no other part"),
    Rule("neuromorphic_coproc", ("torch", "envs", "gymnasium", "dock"),
         "the coprocessor is the chip the firmware links against: no training stack, no task"),
    Rule("firmware_sim", ("dock",), "firmware and dock meet only over the link and the image format"),
    Rule("dock", ("firmware_sim",), "firmware and dock meet only over the link and the image format"),
    Rule("dock.station", ("torch", "gymnasium"),
         "the docking station's link side (server, store, its commands) runs without the training stack"),
    Rule("dock.report", ("torch",),
         "reports of wheelchair files and stores (and the dock view's report pages) run without torch; only the "
         "simulation of a training run's actor loads it, lazily"),
]

# Imports the package and every submodule, then prints which top-level modules were loaded (as JSON).
PROBE = """
import importlib, json, pkgutil, sys
pkg = importlib.import_module(sys.argv[1])
walked = [sys.argv[1]]
for mod in pkgutil.walk_packages(pkg.__path__, prefix=pkg.__name__ + "."):
    if mod.name.rsplit(".", 1)[-1] != "__main__":  # running a package's __main__ would start its command
        importlib.import_module(mod.name)
        walked.append(mod.name)
print(json.dumps({"walked": walked, "loaded": sorted({name.split(".")[0] for name in sys.modules})}))
"""


@functools.lru_cache(maxsize=None)  # one fresh interpreter per package, shared by the tests below
def _import_everything(package: str) -> dict[str, list[str]]:
    proc = subprocess.run([sys.executable, "-c", PROBE, package], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("rule", RULES, ids=[f"{r.package}-imports-no-{'-'.join(r.forbidden)}" for r in RULES])
def test_import_rule(rule: Rule) -> None:
    result = _import_everything(rule.package)
    broken = sorted(set(rule.forbidden) & set(result["loaded"]))
    assert not broken, f"importing {rule.package} (all of {len(result['walked'])} modules) loaded {broken}: {rule.why}"


def test_the_probe_sees_what_it_walks() -> None:
    """The probe is not vacuous: walking dock reaches its submodules and sees torch and envs being loaded."""
    result = _import_everything("dock")
    assert {"dock.train.sac", "dock.image.closed_loop", "dock.train.run_folder"} <= set(result["walked"])
    assert {"torch", "envs", "neuromorphic_coproc"} <= set(result["loaded"])


def test_the_run_folder_layout_is_standard_library_only() -> None:
    """``dock.train.layout`` names a run folder's files for readers that load no network (the report's source
    finder, the shipped artefacts, benchmarks' tables): importing it loads nothing outside the standard library
    and the dock's own packages — no torch."""
    code = ("import json, sys; before = set(sys.modules); import dock.train.layout; "
            "print(json.dumps(sorted({m.split('.')[0] for m in set(sys.modules) - before})))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    loaded = set(json.loads(proc.stdout.strip().splitlines()[-1]))
    assert "dock" in loaded  # the import really happened
    assert loaded - {"dock"} <= set(sys.stdlib_module_names), sorted(loaded - {"dock"} - set(sys.stdlib_module_names))
