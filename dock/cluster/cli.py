"""``neurehab sweep SPEC.yaml`` and ``neurehab tune SPEC.yaml``; and :func:`make_executor`, which other fan-out
commands (``neurehab dock finetune --all --ray-address``) share.

Exit codes: 0 every run finished (or was found finished); 1 some run failed (each named with its log); 2 a
usage error — a bad spec key or value, or Ray missing (one line saying which extra to install).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dock.cli_args import positive_int
from dock.cluster.executor import LocalExecutor
from dock.cluster.ray_backend import RayExecutor, RayMissing, require_ray
from dock.cluster.spec import load_sweep_spec, load_tune_spec
from dock.cluster.sweep import RESULTS_FILE as SWEEP_RESULTS_FILE, run_report, run_sweep, summary_table
from dock.cluster.tune import RESULTS_FILE as TUNE_RESULTS_FILE, run_tune, trials_table
from envs.config import ConfigError

ADDRESS_HELP = "a Ray cluster to run on (default: $RAY_ADDRESS, else a local Ray on this machine's cores)"


def make_executor(prog: str, local: bool, address: str | None, num_cpus: int | None = None):
    """:class:`~dock.cluster.executor.LocalExecutor` for ``--local``, else a
    :class:`~dock.cluster.ray_backend.RayExecutor` (raises :class:`~dock.cluster.ray_backend.RayMissing`)."""
    if local:
        return LocalExecutor()
    require_ray(prog, local_hint="--local runs the same jobs here, one after another, without Ray")
    return RayExecutor(address, num_cpus, prog)


def _error(prog: str, msg: object, code: int = 2) -> int:
    print(f"{prog}: error: {msg}", file=sys.stderr)
    return code


def sweep_main(argv: list[str]) -> int:
    prog = "neurehab sweep"
    ap = argparse.ArgumentParser(prog=prog, description="Train, evaluate and optimise a grid of runs (env × algo × "
                                 "seed × config), each in its own run folder; on Ray, or here with --local.",
                                 epilog="Spec format: dock/cluster/spec.py; examples: dock/configs/sweeps/. Re-running "
                                 "skips finished runs and resumes interrupted ones. Exit codes: 0 ok, 1 a run failed, 2 usage.")
    ap.add_argument("spec", type=Path, help="sweep spec (YAML)")
    ap.add_argument("--ray-address", default=None, metavar="ADDR", help=ADDRESS_HELP)
    ap.add_argument("--local", action="store_true", help="run the grid here, one run after another, without Ray")
    ap.add_argument("--num-cpus", type=positive_int, default=None, help="CPUs of a local Ray (default: this machine's)")
    ap.add_argument("--dry-run", action="store_true", help="list the runs and their folders; run nothing")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar (one line per finished run still)")
    args = ap.parse_args(argv)
    if args.local and (args.ray_address or args.num_cpus):
        ap.error("--local runs without Ray: it takes neither --ray-address nor --num-cpus")
    try:
        spec = load_sweep_spec(args.spec)
    except ConfigError as exc:
        return _error(prog, exc)
    if args.dry_run:
        for j in spec.jobs:
            print(f"{j.key}\t{j.run_dir}")
        print(f"{len(spec.jobs)} runs, {spec.resources.cpus} CPU(s) each", file=sys.stderr)
        return 0
    try:
        executor = make_executor(prog, args.local, args.ray_address, args.num_cpus)
    except RayMissing as exc:
        return _error(prog, exc)
    try:
        doc = run_sweep(spec, executor, progress=not args.no_progress)
    except ValueError as exc:  # resources no node has
        return _error(prog, exc)
    finally:
        executor.close()
    print(summary_table(doc["runs"]))
    c = doc["counts"]
    print(f"{c['done']} done, {c['skipped']} skipped (finished before), {c['failed']} failed in {doc['wall_s']:.1f} s "
          f"on {doc['executor']}; results: {spec.out / SWEEP_RESULTS_FILE}")
    rc = run_report(spec, doc["runs"])
    if rc:
        return _error(prog, f"the report (benchmarks/seeds.py or benchmarks/denv_pace.py) exited {rc}", 1)
    return 1 if c["failed"] else 0


def tune_main(argv: list[str]) -> int:
    prog = "neurehab tune"
    ap = argparse.ArgumentParser(prog=prog, description="Search training-config fields or the env's reward weights "
                                 "with Ray Tune and ASHA; report the best trial and its config.",
                                 epilog="Spec format: dock/cluster/spec.py; example: dock/configs/sweeps/tune-smoke.yaml. "
                                 "Exit codes: 0 ok, 1 no trial reported, 2 usage.")
    ap.add_argument("spec", type=Path, help="search spec (YAML)")
    ap.add_argument("--ray-address", default=None, metavar="ADDR", help=ADDRESS_HELP)
    ap.add_argument("--num-cpus", type=positive_int, default=None, help="CPUs of a local Ray (default: this machine's)")
    ap.add_argument("--json", action="store_true", help="print the results document instead of the table")
    ap.add_argument("--no-progress", action="store_true", help="quiet Tune's own progress table")
    args = ap.parse_args(argv)
    try:
        spec = load_tune_spec(args.spec)
        require_ray(prog)
        import ray.tune  # noqa: F401  # lazy: Ray is an optional extra; the extra brings ray.tune, a bare 'ray' lacks it
    except ConfigError as exc:
        return _error(prog, exc)
    except (RayMissing, ImportError) as exc:
        msg = exc if isinstance(exc, RayMissing) else f"{prog} needs Ray Tune: pip install 'neurehab[cluster]'"
        return _error(prog, msg)
    try:
        doc = run_tune(spec, address=args.ray_address, num_cpus=args.num_cpus, progress=not args.no_progress)
    except ValueError as exc:
        return _error(prog, exc)
    if args.json:
        print(json.dumps(doc, indent=2, default=str))
    else:
        print(trials_table(doc))
        best = doc["best"]
        if best is not None:
            print(f"best: trial {best['trial_id']}, eval return {best['eval_return']:.1f} after {best['global_step']} steps, "
                  f"config {json.dumps(best['config'])}; run folder {best['run_dir']}")
        print(f"results: {spec.out / TUNE_RESULTS_FILE}")
    return 0 if doc["best"] is not None else 1
