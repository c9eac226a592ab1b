"""The emulated wheelchair with its event core and firmware model compiled from the same source: how far compiling goes.

Issue 28 asks the whole wheelchair to cost at most 2× the bare closed-loop run per RL step. The wheelchair's
per-event cost is the Python work each timer callback and task body does (``benchmarks/wheelchair.py``'s event
floor: the kernel's bare mechanics are a few µs per RL step of the ~470), so the question is what compiling that
Python buys without writing a second implementation of it. This script answers it by measurement:

1. **A compiled copy.** The files of this checkout (tracked, or new and not ignored) are copied to a temporary directory, and the modules
   named by ``--modules`` (default :data:`HOT_MODULES`: the kernel, the bus, the frames, the sensor nodes, the
   safety, reception and control tasks and the plant — the ones the wheelchair's profile spends its time in)
   are compiled there by Cython 3 in pure-Python mode (``-3``, ``annotation_typing=False``: the annotations stay
   hints, as in CPython), the same source unchanged, one C extension per module beside its ``.py``.
2. **Same behaviour.** In the compiled copy the fixed-seed sessions of ``tests/reference_outputs.py`` (CAN logs
   in two formats, telemetry, summary; KENV and DENV) are recorded and compared with the committed reference
   digests, and the child reports which of the modules were loaded from their extension.
3. **Side by side.** ``--repeats`` times, alternately in this checkout and in the compiled copy (so both see the
   same neighbours), a child process runs ``benchmarks.wheelchair.virtual_session`` and ``bare_run`` with the
   shipped actor for ``--repetitions`` repetitions; the best CPU µs per RL step of each tree is kept. Figures:
   flexion µs per RL step in each, the compiled / pure speed-up, and flexion / bare in each (the issue's ratio).

Needs Cython (``pip install cython``) and the C compiler that builds Python extensions. Usage:
``python benchmarks/wheelchair_compiled.py [--repetitions N] [--repeats R] [--modules a.b,c.d] [--jobs J]
[--results FILE]``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.record import add_results_argument, cpu_kind, write_result  # noqa: E402

#: The modules the wheelchair's profile (``benchmarks/wheelchair.py``, section 3) spends its own time in.
HOT_MODULES = (
    "rtos.scheduler", "rtos.periodic", "rtos.kernel", "rtos.sync", "rtos.waitapi", "rtos.stats", "rtos.clock",
    "firmware_sim.bus", "firmware_sim.bus_timing", "firmware_sim.bus_monitor", "firmware_sim.frames",
    "firmware_sim.frame_layout", "firmware_sim.tasks.safety", "firmware_sim.tasks.reception",
    "firmware_sim.tasks.control", "firmware_sim.nodes.force", "firmware_sim.plant",
)


class CompileError(RuntimeError):
    """The compiled copy could not be made (no Cython, no compiler, or a module Cython refused)."""


def copy_tree(dest: Path) -> None:
    """The files of this checkout git would commit (tracked or not ignored), as they are now, into ``dest``."""
    out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT, capture_output=True, check=True).stdout
    for rel in filter(None, out.decode().split("\0")):
        src = ROOT / rel
        if src.is_file():
            target = dest / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target)


def compile_modules(tree: Path, modules: tuple[str, ...], jobs: int) -> None:
    """Compile ``modules`` (dotted names) in ``tree`` in place with Cython's pure-Python mode."""
    try:
        import Cython  # noqa: F401  # lazy: an optional tool, only this benchmark needs it
    except ImportError as exc:
        raise CompileError("Cython is not installed: pip install cython") from exc
    files = []
    for name in modules:
        path = tree / (name.replace(".", "/") + ".py")
        if not path.is_file():
            raise CompileError(f"--modules: {name!r} is not a module of this checkout (no {path.relative_to(tree)})")
        files.append(str(path.relative_to(tree)))
    cmd = [sys.executable, "-m", "Cython.Build.Cythonize", "-i", "-3", "-q", "-j", str(jobs),
           "-X", "annotation_typing=False", *files]
    proc = subprocess.run(cmd, cwd=tree, capture_output=True, text=True)
    if proc.returncode != 0:
        raise CompileError("Cython failed: " + (proc.stderr.strip().splitlines() or ["(no message)"])[-1])


def child(modules: tuple[str, ...], repetitions: int, check: bool) -> dict[str, Any]:
    """In the tree this process runs from: which modules are compiled, the reference check, the timed session."""
    import importlib

    from benchmarks.wheelchair import bare_run, virtual_session
    from firmware_sim.wheelchair import DEFAULT_IMAGE, SHIPPED_KEY
    from neuromorphic_coproc import load_public_key

    compiled = [m for m in modules if not str(importlib.import_module(m).__file__).endswith(".py")]
    out: dict[str, Any] = {"compiled_modules": compiled}
    if check:
        from tests.reference_outputs import REFERENCE, SESSIONS, digest, record

        ref = json.loads(REFERENCE.read_text())["sessions"]
        out["reference_equal"] = {name: digest(record(name)) == ref[name] for name in sorted(SESSIONS)}
    image, keys = DEFAULT_IMAGE.read_bytes(), [load_public_key(SHIPPED_KEY)]
    session = virtual_session(image, keys, repetitions)
    bare = bare_run(image, keys, repetitions)
    out.update(flexion_us=session["flexion_cpu_us_per_rl_step"], bare_us=bare["cpu_us_per_rl_step"],
               rtf_cpu=session["rtf_cpu"], returns=session["returns"])
    return out


def run_child(tree: Path, modules: tuple[str, ...], repetitions: int, check: bool) -> dict[str, Any]:
    cmd = [sys.executable, "benchmarks/wheelchair_compiled.py", "--child", "--repetitions", str(repetitions),
           "--modules", ",".join(modules)]
    if check:
        cmd.append("--check")
    env = dict(os.environ, PYTHONPATH=str(tree))  # the tree's packages before an editable install's
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise CompileError(f"the child in {tree} failed: {tail}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def modules_arg(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise argparse.ArgumentTypeError(f"--modules {text!r}: give dotted module names separated by commas")
    return names


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repetitions", type=int, default=3, help="repetitions of each timed session")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs of each tree, alternating (best kept)")
    ap.add_argument("--modules", type=modules_arg, default=HOT_MODULES, help="dotted names of the modules to compile")
    ap.add_argument("--jobs", type=int, default=2, help="parallel Cython / C compile jobs")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--check", action="store_true", help=argparse.SUPPRESS)
    add_results_argument(ap, f"wheelchair_compiled-{cpu_kind()['kind']}.json")
    ns = ap.parse_args(argv)
    if ns.child:
        print(json.dumps(child(ns.modules, ns.repetitions, ns.check)))
        return 0
    with tempfile.TemporaryDirectory(prefix="neurehab-compiled-") as tmp:
        tree = Path(tmp)
        try:
            copy_tree(tree)
            compile_modules(tree, ns.modules, ns.jobs)
            checked = run_child(tree, ns.modules, 1, check=True)
            missing = sorted(set(ns.modules) - set(checked["compiled_modules"]))
            if missing:
                raise CompileError(f"the compiled copy still loads these from source: {', '.join(missing)}")
            pure_runs, compiled_runs = [], []
            for _ in range(ns.repeats):
                pure_runs.append(run_child(ROOT, ns.modules, ns.repetitions, check=False))
                compiled_runs.append(run_child(tree, ns.modules, ns.repetitions, check=False))
        except CompileError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    pure = min(pure_runs, key=lambda r: r["flexion_us"])
    comp = min(compiled_runs, key=lambda r: r["flexion_us"])
    figures = {
        "cpu": cpu_kind(), "repetitions": ns.repetitions, "repeats": ns.repeats, "modules": list(ns.modules),
        "reference_equal": checked["reference_equal"], "same_returns": pure["returns"] == comp["returns"],
        "pure": pure, "compiled": comp, "speedup": pure["flexion_us"] / comp["flexion_us"],
        "pure_over_bare": pure["flexion_us"] / pure["bare_us"], "compiled_over_bare": comp["flexion_us"] / comp["bare_us"],
    }
    same = all(checked["reference_equal"].values()) and figures["same_returns"]
    print(f"{len(ns.modules)} modules compiled; reference sessions byte-identical: "
          f"{', '.join(f'{k} {v}' for k, v in checked['reference_equal'].items())}; same returns: {figures['same_returns']}")
    print(f"flexion CPU µs per RL step: pure {pure['flexion_us']:.0f}, compiled {comp['flexion_us']:.0f} "
          f"({figures['speedup']:.2f}x); flexion / bare: pure {figures['pure_over_bare']:.1f}x, compiled "
          f"{figures['compiled_over_bare']:.1f}x (goal <= 2x)")
    write_result(ns.results, "benchmarks/wheelchair_compiled.py", figures, argv)
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
