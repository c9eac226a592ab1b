"""Ray's cost on this machine: start-up of a local Ray, and a 4-run ``smoke`` sweep sequential vs on Ray.

    nice python benchmarks/cluster.py [--repeats 3] [--spec dock/configs/sweeps/smoke.yaml]
        [--results benchmarks/results/cluster.json]

* **Start-up**: ``ray.init(num_cpus=2, include_dashboard=False)``, then one trivial task (the first task also
  starts a worker process), then ``ray.shutdown()``; each timed with ``time.perf_counter`` in a fresh
  interpreter per repeat (a Ray started twice in one process reuses what it cached), median over ``--repeats``.
* **Sweep**: ``neurehab sweep SPEC --local`` and ``neurehab sweep SPEC --num-cpus 2``, each a fresh process
  on a fresh output folder (nothing to skip), alternating, ``--repeats`` times; the wall time of the whole
  command (imports, Ray start-up and shutdown included) and the sweep's own ``wall_s`` from its
  ``sweep.json`` (grid submitted → last run back). Each Ray repeat's actors are compared byte for byte with
  the sequential repeat's (``identical``): same seeds, same results on either executor.

Timings are comparable only on an idle machine: the provenance records the load average at start and end.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.record import ROOT, add_results_argument, write_result
from dock.train.layout import ACTOR_FILE

STARTUP_PROBE = """
import json, time
t0 = time.perf_counter()
import ray
t1 = time.perf_counter()
ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
t2 = time.perf_counter()
ray.get(ray.remote(lambda: 1).remote())
t3 = time.perf_counter()
ray.shutdown()
t4 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "init_s": t2 - t1, "first_task_s": t3 - t2, "shutdown_s": t4 - t3}))
"""


def startup(repeats: int) -> dict:
    rows = []
    for _ in range(repeats):
        out = subprocess.run([sys.executable, "-c", STARTUP_PROBE], capture_output=True, text=True, check=True).stdout
        rows.append(json.loads(out.strip().splitlines()[-1]))
    med = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
    med["ready_s"] = med["init_s"] + med["first_task_s"]
    return {"repeats": rows, "median": med}


def one_sweep(spec_text: str, extra: list[str], work: Path) -> dict:
    out = work / "out"
    spec = work / "spec.yaml"
    spec.write_text(spec_text.replace("__OUT__", str(out)))
    t0 = time.perf_counter()
    # the command runs in the work folder (its relative paths land there); this checkout's packages stay importable
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    proc = subprocess.run([sys.executable, "-m", "neurehab.cli", "sweep", str(spec), "--no-progress", *extra],
                          capture_output=True, text=True, cwd=work, env=env)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"cluster.py: the sweep failed (exit {proc.returncode}): {proc.stderr.strip().splitlines()[-1:]}")
    doc = json.loads((out / "sweep.json").read_text())
    actors = {r["key"]: (Path(r["run_dir"]) / ACTOR_FILE).read_bytes() for r in doc["runs"]}
    return {"command_s": wall, "sweep_s": doc["wall_s"], "runs": len(doc["runs"]),
            "run_s": [r["wall_s"] for r in doc["runs"]], "actors": actors}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--spec", type=Path, default=ROOT / "dock" / "configs" / "sweeps" / "smoke.yaml")
    add_results_argument(ap, "cluster.json")
    args = ap.parse_args()
    if args.repeats < 1:
        ap.error(f"--repeats {args.repeats}: give at least 1")
    import yaml

    doc = yaml.safe_load(args.spec.read_text())
    doc["out"] = "__OUT__"
    spec_text = yaml.safe_dump(doc, sort_keys=False)
    start = startup(args.repeats)
    print(f"local Ray start-up (median of {args.repeats}): init {start['median']['init_s']:.2f} s, first task "
          f"{start['median']['first_task_s']:.2f} s, shutdown {start['median']['shutdown_s']:.2f} s", flush=True)
    seq, par, identical = [], [], []
    for i in range(args.repeats):
        with tempfile.TemporaryDirectory() as a, tempfile.TemporaryDirectory() as b:
            s = one_sweep(spec_text, ["--local"], Path(a))
            r = one_sweep(spec_text, ["--num-cpus", "2"], Path(b))
        identical.append(s.pop("actors") == r.pop("actors"))
        seq.append(s)
        par.append(r)
        print(f"repeat {i + 1}: sequential {s['command_s']:.1f} s (sweep {s['sweep_s']:.1f} s), "
              f"Ray 2 CPUs {r['command_s']:.1f} s (sweep {r['sweep_s']:.1f} s), identical actors: {identical[-1]}", flush=True)
    med = lambda rows, k: statistics.median(x[k] for x in rows)
    figures = {
        "spec": str(args.spec.relative_to(ROOT)) if args.spec.is_relative_to(ROOT) else str(args.spec),
        "runs": seq[0]["runs"], "repeats": args.repeats, "startup": start,
        "sequential": {"repeats": seq, "command_s": med(seq, "command_s"), "sweep_s": med(seq, "sweep_s")},
        "ray_2cpu": {"repeats": par, "command_s": med(par, "command_s"), "sweep_s": med(par, "sweep_s")},
        "identical": all(identical),
    }
    figures["speedup_command"] = figures["sequential"]["command_s"] / figures["ray_2cpu"]["command_s"]
    figures["speedup_sweep"] = figures["sequential"]["sweep_s"] / figures["ray_2cpu"]["sweep_s"]
    write_result(args.results, "benchmarks/cluster.py", figures)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
