"""``neurehab sweep``: a spec's grid of jobs through :func:`dock.cluster.executor.run_jobs`, then the results.

Results go to ``OUT/sweep.json``::

    {"name", "spec", "executor", "out", "wall_s",
     "counts": {"done", "skipped", "failed"},
     "runs": [the record of each job (dock.cluster.jobs.run_train_job), in grid order]}

A run's record has its key, env, algo, seed, config, overrides, run_dir, log, status (done | skipped | failed),
and for a finished run ``train`` (steps, episodes, steps per second, whether it resumed), ``eval`` (mean/std
return over the spec's episodes, spikes per step) and ``optimize`` (the chosen neuron and τ, or null); a failed
one has ``stage`` and ``error`` instead. When the spec has ``report.seeds``, ``benchmarks/seeds.py`` (the
seeds table of benchmarks/RESULTS.md, with its own parser and evaluation) is run over the finished runs and
writes that JSON; ``python benchmarks/results.py`` then renders it.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from dock.cluster.executor import Executor, Need, Outcome, Task, run_jobs
from dock.cluster.jobs import JobStatus, run_train_job
from dock.train.layout import LOG_FILE
from dock.cluster.spec import SweepSpec

RESULTS_FILE = "sweep.json"
#: benchmarks/seeds.py in a source checkout (the report needs one; an installed package has no benchmarks/)
SEEDS_SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "seeds.py"
PACE_SCRIPT = SEEDS_SCRIPT.with_name("denv_pace.py")


def sweep_tasks(spec: SweepSpec) -> list[Task]:
    """One :class:`Task` per grid point, each reserving ``resources.cpus`` CPUs and ``memory_gb``."""
    need = Need(cpus=spec.resources.cpus, memory_bytes=int(spec.resources.memory_gb * 2**30))
    return [Task(key=j.key, fn=run_train_job, args=(j,), need=need, log=j.run_dir / LOG_FILE) for j in spec.jobs]


def _record(outcome: Outcome, spec: SweepSpec) -> dict[str, Any]:
    """The job's own record, or — when its worker died before returning one — a failed record naming the log."""
    if isinstance(outcome.value, dict):
        return outcome.value
    job = next(j for j in spec.jobs if j.key == outcome.key)
    return {"key": job.key, "env": job.env, "algo": job.algo, "seed": job.seed, "config": job.config,
            "overrides": job.overrides, "run_dir": str(job.run_dir), "log": str(outcome.log), "status": JobStatus.FAILED.value,
            "stage": "worker", "error": outcome.error, "wall_s": outcome.wall_s}


def describe(outcome: Outcome) -> str:
    """The progress line's tail for a finished job: its return and choice (or that it was skipped)."""
    rec = outcome.value if isinstance(outcome.value, dict) else {}
    parts = []
    if rec.get("status") == JobStatus.SKIPPED.value:
        parts.append("skipped (finished before)")
    if rec.get("eval"):
        parts.append(f"return {rec['eval']['mean_return']:.1f}")
    if rec.get("optimize"):
        parts.append(f"{rec['optimize']['neuron']} τ={rec['optimize']['tau']}")
    if rec.get("status") == JobStatus.DONE.value:
        parts.append(f"{rec['wall_s']:.1f} s")  # the job's own time (the outcome's includes Ray's queue)
    return ", ".join(parts)


def summary_table(runs: list[dict[str, Any]]) -> str:
    """A markdown table of the sweep: one row per run; a failed run shows its stage, error and log."""
    lines = ["| run | status | eval return | spikes / step | optimiser choice | wall (s) |",
             "|---|---|---:|---:|---|---:|"]
    for r in runs:
        ev, opt = r.get("eval") or {}, r.get("optimize")
        ret = f"{ev['mean_return']:.1f} ± {ev['std_return']:.1f}" if ev else "—"
        spikes = f"{ev['spikes_per_step']:.0f}" if ev.get("spikes_per_step") is not None else "—"
        choice = f"{opt['neuron']} τ={opt['tau']}" if opt else "—"
        status = r["status"]
        if status == JobStatus.FAILED.value:
            status = f"failed at {r.get('stage')}: {r.get('error')} (log: {r.get('log')})"
        lines.append(f"| {r['key']} | {status} | {ret} | {spikes} | {choice} | {r.get('wall_s', 0.0):.1f} |")
    return "\n".join(lines)


def run_report(spec: SweepSpec, runs: list[dict[str, Any]]) -> int | None:
    """The report's tables over the finished runs — ``benchmarks/seeds.py … --results report.seeds`` and
    ``benchmarks/denv_pace.py DENV_RUNS … --results report.denv_pace`` — the first non-zero exit code, or 0
    (None: no report asked)."""
    rep = spec.report
    if not rep.seeds and not rep.denv_pace:
        return None
    finished = [r["run_dir"] for r in runs if r["status"] != JobStatus.FAILED.value]
    if not finished:
        print("neurehab sweep: no finished runs to report", file=sys.stderr)
        return 1
    commands = []
    if rep.seeds:
        commands.append([str(SEEDS_SCRIPT), *finished, "--episodes", str(rep.episodes), "--figures", "none",
                         "--results", str(Path(rep.seeds).resolve())])
    if rep.denv_pace:
        denv = [r["run_dir"] for r in runs if r["status"] != JobStatus.FAILED.value and r.get("env") == "denv"]
        sb3 = ["--sb3-seeds", *map(str, rep.sb3_seeds), "--sb3-steps", str(rep.sb3_steps)] if rep.sb3_seeds else []
        chosen = [j.select for j in spec.jobs if j.select is not None]
        if sb3 and chosen:  # SB3's models chosen as ours are: an even comparison
            sb3 += ["--sb3-select"] + (["--sb3-select-pace"] if chosen[0].pace else [])
            sb3 += ["--sb3-keep-every", str(chosen[0].every)] if chosen[0].every else []
            sb3 += ["--sb3-select-episodes", str(chosen[0].episodes)]
        commands.append([str(PACE_SCRIPT), *denv, *sb3, "--episodes", str(rep.episodes), "--threads", "1",
                         "--results", str(Path(rep.denv_pace).resolve())])
    for argv in commands:
        if not Path(argv[0]).is_file():
            print(f"neurehab sweep: the report needs a source checkout ({argv[0]} is not there)", file=sys.stderr)
            return 1
        rc = subprocess.run([sys.executable, *argv], check=False).returncode
        if rc != 0:
            return rc
    return 0


def run_sweep(spec: SweepSpec, executor: Executor, *, progress: bool = True) -> dict[str, Any]:
    """Run every grid point on ``executor``; write and return the results document (module docstring)."""
    t0 = time.perf_counter()
    outcomes = run_jobs(sweep_tasks(spec), executor, progress=progress, title=spec.name, describe=describe)
    runs = [_record(o, spec) for o in outcomes]
    counts = {s.value: sum(r["status"] == s.value for r in runs) for s in JobStatus}
    doc = {"name": spec.name, "spec": str(spec.path), "executor": executor.name, "out": str(spec.out),
           "wall_s": time.perf_counter() - t0, "counts": counts, "runs": runs}
    spec.out.mkdir(parents=True, exist_ok=True)
    (spec.out / RESULTS_FILE).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return doc
