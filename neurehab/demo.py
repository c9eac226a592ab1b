"""``neurehab demo [--out DIR]`` — the end-to-end run on embedded defaults.

Stages, each numbered once and each the command a user would type (the first that fails ends the demo with
its exit code):

1. both shoulder environments with their reference controllers (random, tracking);
2. for each shipped spiking actor (``dock/artifacts``): the trained torch actor, then signed int8 images —
   Leaky over all T time steps (the baseline) and SLeaky at the paper's cut-off τ = 6 — each run closed-loop
   on the emulated coprocessor;
3. the emulated wheelchair: a fresh emulated flash is test-booted with the SLeaky KENV image, runs one
   exercise with the simulated patient on the virtual CAN bus, and confirms nothing it has not checked.

Every file — the key pair, the images, each run's JSON report, the wheelchair's CAN log, summary and flash —
stays in ``--out`` (default ``./demo-out``). At the end the demo says where everything went and sets the
SLeaky figures beside the 16-step Leaky baseline.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import shutil
import time
from pathlib import Path


class Stages:
    """Numbered stage headings, each number used once, with the elapsed time."""

    def __init__(self) -> None:
        self.n = 0
        self.t0 = time.perf_counter()

    def __call__(self, title: str) -> None:
        self.n += 1
        print(f"\n== {self.n}. {title}   [{time.perf_counter() - self.t0:.0f} s]", flush=True)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="neurehab demo", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=2, help="episodes per environment and image (default 2)")
    ap.add_argument("--out", type=Path, default=Path("demo-out"), help="folder for every file the demo writes (default ./demo-out)")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes must be at least 1, got {args.episodes}")
    out: Path = args.out
    if out.exists() and not out.is_dir():
        ap.error(f"--out {out} exists and is not a folder; choose another")
    shutil.rmtree(out, ignore_errors=True)  # a fresh run: no file from an earlier demo is mistaken for this one's
    out.mkdir(parents=True)
    from envs import ALIASES
    from envs import cli as env_cli

    stage = Stages()
    stage("shoulder environments with their reference controllers (random, tracking)")
    for env_name in ALIASES:  # kenv, denv
        for ctrl in ("random", "tracking"):
            rc = env_cli.main(["--env", env_name, "--controller", ctrl, "--episodes", str(args.episodes)])
            if rc != 0:
                return rc
    if importlib.util.find_spec("dock.demo") is None:
        return 0
    from dock import demo as dock_demo

    dock = dock_demo.run(args, out, stage)
    if dock.rc != 0:
        return dock.rc
    summary = None
    kenv = next((n for n, e in dock.envs.items() if e == "kenv" and "sleaky" in dock.images.get(n, {})), None)
    if kenv is not None and importlib.util.find_spec("firmware_sim.cli") is not None:
        from firmware_sim import cli as wheelchair_cli

        stage(f"the emulated wheelchair: test-boot {dock.images[kenv]['sleaky'].name}, one exercise on the virtual CAN bus")
        summary = out / "wheelchair-summary.json"
        rc = wheelchair_cli.main(["--image", str(dock.images[kenv]["sleaky"]), "--trusted-key", f"{dock.key}.pub",
                                  "--exercise", "shoulder-flexion-quick", "--state-dir", str(out / "wheelchair-flash"),
                                  "--can-log", str(out / "wheelchair-can.log"), "--summary", str(summary), "--quiet"])
        if rc != 0:
            return rc
    _final(out, dock, summary)
    return 0


def _final(out: Path, dock, summary: Path | None) -> None:
    print(f"\n== done: every file is in {out}/")
    for name, reports in dock.reports.items():
        if {"leaky", "sleaky"} <= reports.keys():
            base, fast = (json.loads(reports[k].read_text()) for k in ("leaky", "sleaky"))
            b, f = base["per_rl_step"], fast["per_rl_step"]

            def pct(key: str) -> str:
                return f"{100 * (f[key]['mean'] / b[key]['mean'] - 1):+.1f} %"

            print(f"  {name}: SLeaky τ = 6 against the 16-step Leaky baseline — return {fast['return']['mean']:.1f} vs "
                  f"{base['return']['mean']:.1f}; spikes per RL step {pct('spikes')}, time steps {pct('time_steps')}, "
                  f"latency {pct('latency_us')}, energy per inference {pct('energy_uj')}")
    if summary is not None and summary.is_file():
        s = json.loads(summary.read_text())
        stops = s.get("protective_stops", [])
        session = s.get("session", {})
        returns = ", ".join(f"{r:.1f}" for r in session.get("returns", []))
        print(f"  wheelchair: {session.get('repetitions_done', 0)} of {session.get('repetitions_target', 0)} repetition(s) done "
              f"(return {returns or '—'}), {len(stops)} protective stop(s); "
              f"summary {summary}, CAN log {out / 'wheelchair-can.log'} (decode: python -m cantools decode "
              "firmware_sim/neurehab.dbc < that file)")
