"""The main job as a user runs it, and the timing bound of the images it can flash.

    python benchmarks/demo_run.py [--out DIR] [--episodes N] [--finetune-steps N] [--results benchmarks/results/demo_run.json]

(``--episodes``/``--finetune-steps`` go to ``neurehab demo``: the test suite's smoke run uses tiny ones.)

1. ``neurehab demo --out DIR`` in a child process, timed end to end (the install before it is not: it
   depends on pip's cache); the time each numbered stage began, from the demo's own ``== N. title [T s]``
   headings; the exit code; and from the files it keeps, the first session's timing analysis (control's
   bound against its deadline, the inference suspension the bound allows, the verdict), the acceptance
   gate's verdict and the telemetry rows the dock stored.
2. The worst-case modelled latency of one inference (:func:`neuromorphic_coproc.worst_case_latency_us`:
   every neuron spiking at every time step of the first RL step's T) of the shipped HSAC KENV actors exported
   as int8 images — the 128-128 one the demo flashes and the paper-size one — against the firmware's
   inference timeout and the RL step's deadline (``firmware_sim.config``).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.record import add_results_argument, write_result  # noqa: E402
from dock.train.layout import FINETUNE_FILE  # noqa: E402

STAGE = re.compile(r"^== (\d+)\. (.*?)\s+\[(\d+) s\]$")
ACTORS = ("kenv-hsac-s1", "kenv-hsac-paper-s1")


def run_demo(out: Path, demo_args: list[str] = ()) -> dict:
    """``neurehab demo --out OUT [DEMO_ARGS]`` in a fresh process: its wall time, stages and what it measured."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "neurehab", "demo", "--out", str(out), *demo_args],
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    stages = [{"n": int(m[1]), "title": m[2], "start_s": int(m[3])}
              for m in (STAGE.match(line) for line in proc.stdout.splitlines()) if m]
    doc: dict = {"rc": proc.returncode, "wall_s": wall, "stages": stages}
    if proc.returncode != 0:
        doc["stderr_tail"] = proc.stderr.strip().splitlines()[-3:]
        return doc
    analysis = json.loads((out / "session-1.json").read_text())["analysis"]
    doc["analysis"] = {k: analysis.get(k) for k in ("schedulable", "cpu_schedulable", "control_bound_us",
                                                    "control_deadline_us", "inference_bound_us")}
    finetune = json.loads((out / "finetune" / FINETUNE_FILE).read_text())
    doc["gate"] = {k: finetune["gate"][k] for k in ("accepted", "candidate_return", "current_return", "episodes")}
    rows = re.search(r"telemetry rows stored at the dock: (\d+)", proc.stdout)
    doc["rows_stored"] = int(rows[1]) if rows else None
    return doc


def worst_cases(tmp: Path) -> list[dict]:
    from dock.image.export import export_run
    from dock.shipped import shipped_run
    from firmware_sim.config import FirmwareConfig
    from neuromorphic_coproc import load_image, load_public_key, worst_case_latency_us
    from neuromorphic_coproc.keys import generate_keypair, save_keypair

    key = tmp / "bench.key"
    save_keypair(key, generate_keypair()[0])
    fw = FirmwareConfig()
    rows = []
    for name in ACTORS:
        image = tmp / f"{name}.img"
        export_run(shipped_run(name), image, key, neuron="leaky")  # Leaky at the trained T, no early exit
        loaded = load_image(image.read_bytes(), [load_public_key(Path(f"{key}.pub"))])
        rows.append({"actor": name, "hidden": list(loaded.shape.hidden),
                     "worst_case_latency_us": worst_case_latency_us(loaded),
                     "coproc_deadline_us": fw.coproc_deadline_us, "control_deadline_us": fw.control_deadline_us})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=None, help="the demo's folder (default: a temporary one)")
    ap.add_argument("--episodes", type=int, default=None, help="the demo's --episodes (default: the demo's own)")
    ap.add_argument("--finetune-steps", type=int, default=None, help="the demo's --finetune-steps (default: the demo's own)")
    add_results_argument(ap, "demo_run.json")
    args = ap.parse_args()
    demo_args = [*(["--episodes", str(args.episodes)] if args.episodes is not None else []),
                 *(["--finetune-steps", str(args.finetune_steps)] if args.finetune_steps is not None else [])]
    with tempfile.TemporaryDirectory() as tmp:
        demo = run_demo(args.out or Path(tmp) / "demo-out", demo_args)
        bounds = worst_cases(Path(tmp))
    write_result(args.results, "benchmarks/demo_run.py", {"demo": demo, "worst_case": bounds})
    print(json.dumps({"demo_wall_s": round(demo["wall_s"], 1), "rc": demo["rc"], "analysis": demo.get("analysis"),
                      "worst_case": [(b["actor"], round(b["worst_case_latency_us"])) for b in bounds]}, indent=1))
    if demo["rc"] != 0:
        raise SystemExit(demo["rc"])


if __name__ == "__main__":
    main()
