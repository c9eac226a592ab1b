"""Where a benchmark's figures go: one JSON file under ``benchmarks/results/``, with how they were made.

Every benchmark and report script ends with :func:`write_result`. The file it writes is a JSON object

* ``"provenance"``: :func:`provenance` — the exact command line (``python benchmarks/x.py ARGS``), the UTC date
  and time, the git commit (and whether the working tree had uncommitted changes), the machine (CPU model,
  cores, OS, Python, numpy / torch / gymnasium / ... versions as installed; the CPU kind is
  :func:`benchmarks.isa.recorded_cpu`'s: ``…-avx2-emulated`` in a run under ``--isa avx2``), the 1-minute load average at the
  start and at the end, and the background training runs (``neurehab train`` processes) seen at the end:
  how many were running and how many were paused (stopped with SIGSTOP) — timings are comparable only when
  none was running;
* ``"figures"``: the script's own measurements, as the script documents them.

``benchmarks/results.py`` renders the tables of ``benchmarks/RESULTS.md`` from these files and reruns nothing.
This module imports only the standard library (``rtos.py`` stays stdlib-only through it).
"""

from __future__ import annotations

import json
import math
import os
import platform
import shlex
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS_DIR = ROOT / "benchmarks" / "results"
#: Distributions whose installed versions a result records (absent ones are left out).
VERSIONED = ("numpy", "torch", "gymnasium", "stable-baselines3", "snntorch")
_LOAD_AT_IMPORT = os.getloadavg()[0] if hasattr(os, "getloadavg") else None


def add_results_argument(parser: Any, default: str) -> None:
    """The ``--results`` option every script shares: where its JSON goes (``none`` to write nothing)."""
    parser.add_argument(
        "--results", default=str(RESULTS_DIR / default), metavar="PATH",
        help=f"write the figures as JSON here (default benchmarks/results/{default}; 'none' writes nothing)",
    )


def pin_blas_threads(argv: list[str] | None = None) -> int:
    """Read ``--threads N`` (default 1) from ``argv`` (default ``sys.argv``) by hand and fix the BLAS / OpenMP
    thread count to it through the environment. Call before numpy (or torch) is imported: OpenBLAS reads the
    variables once, when it loads.

    Why 1 by default: batch-1 actor products are small, and on a loaded machine OpenBLAS's worker threads
    spin for a core they do not get — measured here (2-core AMD EPYC, load ~6) an untrained paper-size int8
    RL step took 1.7–6.5 ms of CPU with the default threads against 0.15–0.17 ms with one."""
    args = sys.argv if argv is None else argv
    n = 1
    for i, a in enumerate(args):
        if a == "--threads" and i + 1 < len(args):
            n = int(args[i + 1])
        elif a.startswith("--threads="):
            n = int(a.split("=", 1)[1])
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(n)
    return n


#: The vector extensions that change how fast numpy, OpenBLAS and torch run the actors (lscpu / cpuinfo names).
VECTOR_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_tile", "amx_bf16", "amx_int8")


def cpu_kind(cpuinfo: str | None = None) -> dict[str, Any]:
    """The CPU's kind: model name, vendor, which of :data:`VECTOR_FLAGS` it has, and a short name for files
    and tables (vendor + family + the widest extension: ``amd-epyc-avx512bf16``, ``intel-xeon-amx``).

    ``cpuinfo`` is the text of /proc/cpuinfo (read when None; on another OS the flags are unknown: empty)."""
    if cpuinfo is None:
        try:
            with open("/proc/cpuinfo") as fh:
                cpuinfo = fh.read()
        except OSError:
            cpuinfo = ""
    model, vendor, flags = "", "", set()
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and not model:
            model = value.strip()
        elif key == "vendor_id" and not vendor:
            vendor = value.strip()
        elif key == "flags" and not flags:
            flags = set(value.split())
    model = model or platform.processor() or platform.machine()
    have = [f for f in VECTOR_FLAGS if f in flags]
    maker = ("amd" if "AMD" in vendor or "AMD" in model else "intel" if "Intel" in vendor or "Intel" in model
             else platform.machine().lower() or "cpu")
    family = next((w for w in ("epyc", "ryzen", "xeon", "core") if w in model.lower()), "")
    widest = ("amx" if any(f.startswith("amx") for f in have) else "avx512bf16" if "avx512_bf16" in have
              else "avx512" if "avx512f" in have else "avx2" if "avx2" in have else "novec")
    return {"model": model, "vendor": vendor, "vector_extensions": have,
            "kind": "-".join(x for x in (maker, family, widest) if x)}


def dist_versions(dists: tuple[str, ...]) -> dict[str, str | None]:
    """The installed version of each distribution in ``dists`` (None: not installed)."""
    out: dict[str, str | None] = {}
    for dist in dists:
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def versions() -> dict[str, str]:
    """Python's and the installed :data:`VERSIONED` distributions' versions (for the provenance)."""
    return {"python": platform.python_version(), **{k: v for k, v in dist_versions(VERSIONED).items() if v is not None}}


def background_training() -> dict[str, int] | None:
    """Count ``neurehab train`` Python processes by state: ``running`` or ``paused`` (stopped, state T).

    Reads ``/proc`` (None where there is none). Wrappers such as ``/usr/bin/time`` are not counted: only
    processes whose program is a Python interpreter.
    """
    proc = Path("/proc")
    if not proc.is_dir():
        return None
    counts = {"running": 0, "paused": 0}
    for entry in proc.iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().decode(errors="replace").split("\0")
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        if not argv or not Path(argv[0]).name.startswith("python") or "train" not in argv:
            continue
        if "neurehab.cli" not in argv and not any(Path(a).name == "neurehab" for a in argv[1:2]):
            continue
        state = stat.rsplit(")", 1)[1].split()[0]  # the field after "(comm)"; comm may hold spaces
        counts["paused" if state in ("T", "t") else "running"] += 1
    return counts


def _git() -> dict[str, Any]:
    def run(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    commit = run("rev-parse", "HEAD")
    status = run("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "uncommitted_changes": bool(status) if status is not None else None}


def provenance(script: str, argv: list[str] | None = None) -> dict[str, Any]:
    """How this run was made; ``script`` is the path from the repository root (``benchmarks/x.py``)."""
    from benchmarks.isa import recorded_cpu  # stdlib only; imported here: it imports this module

    args = sys.argv[1:] if argv is None else argv
    cpu = recorded_cpu()  # cpu_kind(), or its "-avx2-emulated" kind in a run under --isa avx2 (benchmarks/isa.py)
    return {
        "command": " ".join(["python", script, *map(shlex.quote, args)]),
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "git": _git(),
        "machine": {
            "cpu": cpu["model"],
            "cpu_kind": cpu,
            "cores": os.cpu_count(),
            "os": f"{platform.system()} {platform.release()}",
            **versions(),
        },
        "load_average_1min": {"start": _LOAD_AT_IMPORT, "end": os.getloadavg()[0] if hasattr(os, "getloadavg") else None},
        "background_training": background_training(),
    }


def _finite(obj: Any) -> Any:
    """NaN and ±inf become None: the files are strict JSON."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def write_result(path: str | Path, script: str, figures: Any, argv: list[str] | None = None) -> Path | None:
    """Write ``{"provenance": ..., "figures": figures}`` to ``path`` (nothing when ``path`` is ``none``)."""
    if str(path).lower() == "none":
        return None
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"provenance": provenance(script, argv), "figures": _finite(figures)}
    path.write_text(json.dumps(doc, indent=2, ensure_ascii=False, allow_nan=False) + "\n")
    print(f"results: {path}", file=sys.stderr)
    return path
