"""Smoke runs of benchmark scripts that no other test runs, at tiny budgets (a script nobody runs rots): they
check that each runs to its JSON through the public and extension API of the code it measures, not its figures."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_train_throughput_runs_at_a_tiny_budget(tmp_path: Path) -> None:
    out = tmp_path / "tt.json"
    proc = subprocess.run([sys.executable, "benchmarks/train_throughput.py", "--warmup", "260", "--steps", "2",
                           "--snn-steps", "2", "--repeats", "1", "--threads", "1", "--no-bf16", "--results", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    fig = json.loads(out.read_text())["figures"]
    assert fig["ours_asac_fp32"] > 0 and fig["sb3_sac"] > 0 and fig["ours_hsac_fp32"] > 0
    assert fig["asac_fp32_over_sb3"] == fig["ours_asac_fp32"] / fig["sb3_sac"]


def test_link_fleet_runs_at_a_tiny_budget(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "benchmarks/link_fleet.py", "--wheelchairs", "2", "--records", "5",
                           "--results", str(tmp_path / "fleet.json")], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    fig = json.loads((tmp_path / "fleet.json").read_text())["figures"]
    assert fig["dockings_completed"] == 2 and fig["dockings_failed"] == 0
    assert fig["rows_stored"] == fig["rows_distinct"] == fig["rows_expected"] == 10 and fig["rows_left_unsent"] == 0
    assert fig["images_installed"] == 2
