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


def test_clinic_week_runs_at_a_tiny_budget(tmp_path: Path) -> None:
    out = tmp_path / "week"
    proc = subprocess.run([sys.executable, "benchmarks/clinic_week.py", "--chairs", "2", "--patients", "2", "--sessions",
                           "2", "--repetitions", "1", "--finetune-steps", "20", "--out", str(out),
                           "--results", str(tmp_path / "week.json")], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    fig = json.loads((tmp_path / "week.json").read_text())["figures"]
    assert fig["sessions_stored"] == fig["sessions_with_identity"] == fig["sessions_expected"] == 4
    assert fig["rows_stored"] == fig["rl_steps_run"] > 0 and fig["rows_left_unsent"] == 0 and fig["finetunes"] == 2
    assert sorted(fig["per_patient"]) == ["P-01", "P-02"] and fig["per_patient"]["P-02"]["chair"] == "chair-2"
    for pid in ("P-01", "P-02"):
        progress = json.loads((out / "progress" / pid / "progress.json").read_text())
        assert [s["date"][:10] for s in progress["sessions"]] == ["2026-12-21", "2026-12-22"]
        assert all(s["patient"] == pid for s in progress["sessions"]) and progress["verdict"].startswith(f"Patient {pid}")
    sys.path.insert(0, str(ROOT))
    from benchmarks.results import render_table

    lines = render_table("clinic_week", [json.loads((tmp_path / "week.json").read_text())])
    assert any("`P-01`" in ln for ln in lines) and "4/4 sessions at the dock with their identity" in "\n".join(lines)
