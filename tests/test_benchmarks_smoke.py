"""Smoke runs of benchmark scripts that no other test runs, at tiny budgets (a script nobody runs rots): they
check that each runs to its JSON through the public and extension API of the code it measures, not its figures."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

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


def test_env_step_runs_at_a_tiny_budget(tmp_path: Path) -> None:
    out = tmp_path / "env_step.json"
    proc = subprocess.run([sys.executable, "benchmarks/env_step.py", "--steps", "20", "--repeats", "1", "--results", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(out.read_text())["figures"]


def test_train_report_runs_on_a_shipped_run(tmp_path: Path) -> None:
    out = tmp_path / "train_report.json"
    proc = subprocess.run([sys.executable, "benchmarks/train_report.py", "dock/artifacts/kenv-hsac-s1", "--episodes", "1",
                           "--figures", "none", "--results", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (row,) = json.loads(out.read_text())["figures"]["runs"]
    assert row["env"] == "kenv" and row["algo"] == "hsac"


def test_demo_run_runs_at_a_tiny_budget(tmp_path: Path) -> None:
    out = tmp_path / "demo_run.json"
    proc = subprocess.run([sys.executable, "benchmarks/demo_run.py", "--out", str(tmp_path / "demo"), "--episodes", "1",
                           "--finetune-steps", "300", "--results", str(out)], cwd=ROOT, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    fig = json.loads(out.read_text())["figures"]
    assert fig["demo"]["rc"] == 0 and [s["n"] for s in fig["demo"]["stages"]] == list(range(1, 10))
    assert {b["actor"] for b in fig["worst_case"]} == {"kenv-hsac-s1", "kenv-hsac-paper-s1"}


def test_cluster_runs_a_one_run_sweep_on_both_executors(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    spec = tmp_path / "one.yaml"
    spec.write_text("version: 1\nname: one\nout: runs/x\ngrid: {env: [kenv], algo: [hsac], seed: [1], config: [smoke]}\n"
                    "train: {total_steps: 120, checkpoint_every: 120}\nevaluate: {episodes: 1}\nresources: {cpus: 1}\n")
    out = tmp_path / "cluster.json"
    proc = subprocess.run([sys.executable, "benchmarks/cluster.py", "--repeats", "1", "--spec", str(spec), "--results", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    fig = json.loads(out.read_text())["figures"]
    assert fig["runs"] == 1 and fig["identical"] is True


# Scripts whose functions other tests exercise, run here whole as a user runs them (tiny sizes; "{tmp}" is the
# test's folder). The shipped runs stand in for trained ones where the script reads a run folder.
SCRIPT_RUNS = {
    "reference_returns": ["--seeds", "1"],
    "link_reliability": ["--trials", "2", "--cuts", "1"],
    "power_cut": ["--cuts", "5", "--records", "5"],
    "rtos": ["--seconds", "0.5", "--switches", "1000", "--tasks", "2", "--repeats", "1"],
    "seeds": ["dock/artifacts/kenv-hsac-s1", "--episodes", "1", "--figures", "none"],
    "mujoco_tasks": ["dock/artifacts/pendulum-hsac-s1", "--episodes", "1", "--figures", "none"],
    "finetune": ["--seeds", "1", "--steps", "100", "--episodes", "1", "--repetitions", "1", "--set", "gate_episodes=1"],
    "table2": ["--env", "kenv", "--pairs", "shipped", "--episodes", "1", "--tune-episodes", "1", "--figures", "none",
               "--no-progress"],
}


@pytest.mark.parametrize("script", sorted(SCRIPT_RUNS))
def test_benchmark_script_runs_whole_at_a_tiny_size(script: str, tmp_path: Path) -> None:
    out = tmp_path / f"{script}.json"
    proc = subprocess.run([sys.executable, f"benchmarks/{script}.py", *SCRIPT_RUNS[script], "--results", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(out.read_text())
    assert doc["figures"] and doc["provenance"]["command"].startswith(f"python benchmarks/{script}.py")


def test_denv_pace_runs_on_a_fresh_run(tmp_path: Path) -> None:
    """benchmarks/denv_pace.py reads a run's kept actors (the shipped runs keep none): a smoke run trained here."""
    run = tmp_path / "run"
    assert subprocess.run([sys.executable, "-m", "neurehab.cli", "train", "--env", "denv", "--algo", "hsac", "--config",
                           "smoke", "--seed", "1", "--out", str(run)], cwd=ROOT, capture_output=True, timeout=600).returncode == 0
    out = tmp_path / "denv_pace.json"
    proc = subprocess.run([sys.executable, "benchmarks/denv_pace.py", str(run), "--episodes", "1", "--results", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(out.read_text())["figures"]


def test_every_benchmark_script_is_run_by_a_test() -> None:
    """A benchmark script that no test runs rots: each one is run whole by some test (``benchmarks/NAME.py`` in a
    command line, or its ``main`` called), besides any test of its functions."""
    tests = "\n".join(p.read_text(encoding="utf-8") for p in (ROOT / "tests").glob("*.py"))
    scripts = [p.stem for p in sorted((ROOT / "benchmarks").glob("*.py")) if p.stem not in ("__init__", "record")]
    assert len(scripts) > 20
    run = set(SCRIPT_RUNS)
    missing = [s for s in scripts if s not in run and f'"benchmarks/{s}.py"' not in tests
               and f"from benchmarks.{s} import main" not in tests and f"{s}.main(" not in tests]
    assert not missing, f"benchmark scripts no test runs whole: {missing}"
