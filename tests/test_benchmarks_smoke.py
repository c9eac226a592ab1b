"""Smoke runs of benchmark scripts that no other test runs, at tiny budgets (a script nobody runs rots): they
check that each runs to its JSON through the public and extension API of the code it measures, not its figures."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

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
    assert fig["demo"]["rc"] == 0 and [s["n"] for s in fig["demo"]["stages"]] == list(range(1, 11))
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
    scripts = [p.stem for p in sorted((ROOT / "benchmarks").glob("*.py")) if p.stem not in ("__init__", "record", "browser", "isa")]
    assert len(scripts) > 20
    run = set(SCRIPT_RUNS)
    missing = [s for s in scripts if s not in run and f'"benchmarks/{s}.py"' not in tests
               and f"from benchmarks.{s} import main" not in tests and f"{s}.main(" not in tests]
    assert not missing, f"benchmark scripts no test runs whole: {missing}"
@pytest.fixture(scope="module")
def tiny_week(tmp_path_factory) -> tuple[Path, Path, subprocess.CompletedProcess]:
    """One tiny clinic week (2 chairs, 2 patients, 2 sessions of 1 repetition, 20-step fine-tunes), with its dock
    in chromium (``--view``) where chromium and Playwright are installed: (week folder, results JSON, process)."""
    sys.path.insert(0, str(ROOT))
    from benchmarks.clinic_week_view import missing

    tmp = tmp_path_factory.mktemp("clinic-week")
    out, results = tmp / "week", tmp / "week.json"
    view = [] if missing() else ["--view", str(tmp / "view")]
    proc = subprocess.run([sys.executable, "benchmarks/clinic_week.py", "--chairs", "2", "--patients", "2", "--sessions",
                           "2", "--repetitions", "1", "--finetune-steps", "20", "--out", str(out), *view,
                           "--results", str(results)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    return out, results, proc


def test_clinic_week_runs_at_a_tiny_budget(tiny_week) -> None:
    out, results, proc = tiny_week
    assert proc.returncode == 0, proc.stderr[-2000:]
    fig = json.loads(results.read_text())["figures"]
    assert fig["sessions_stored"] == fig["sessions_with_identity"] == fig["sessions_expected"] == 4
    assert fig["rows_stored"] == fig["rl_steps_run"] > 0 and fig["rows_left_unsent"] == 0 and fig["finetunes"] == 2
    assert sorted(fig["per_patient"]) == ["P-01", "P-02"] and fig["per_patient"]["P-02"]["chair"] == "chair-2"
    for pid in ("P-01", "P-02"):
        progress = json.loads((out / "progress" / pid / "progress.json").read_text())
        assert [s["date"][:10] for s in progress["sessions"]] == ["2026-12-21", "2026-12-22"]
        assert all(s["patient"] == pid for s in progress["sessions"]) and progress["verdict"].startswith(f"Patient {pid}")
    # each patient followed the declared course: a patient YAML per session, the course's first and last value
    first, last = (yaml.safe_load((out / "patients" / f"P-02-day{d}.yaml").read_text()) for d in (1, 2))
    assert (first["kind"], first["resistance_nm"], last["resistance_nm"]) == ("resistance", 8.0, 4.0)
    agree = {pid: p["agreement"] for pid, p in fig["per_patient"].items()}
    assert (agree["P-01"]["parameter"], agree["P-01"]["truth"]) == ("effort_nm", [2.0, 6.0])
    assert (agree["P-02"]["figure"], agree["P-02"]["truth_change"]) == ("resistance_nm", -4.0)
    for a in agree.values():
        assert len(a["reported"]) == 2 and all(isinstance(v, float) for v in a["reported"])
        assert a["reported_change"] == a["reported"][-1] - a["reported"][0] and isinstance(a["sign_agrees"], bool)
        assert a["spearman"] is None  # two sessions: no rank correlation
    gates = [g for c in fig["per_chair"].values() for g in c["gates"]]
    assert len(gates) == 2 and all(isinstance(g["candidate_return"], float) and isinstance(g["difference_pct"], float)
                                   and g["steps"] == 20 and g["episodes"] == 3
                                   and 0 <= g["episodes_candidate_better"] <= 3 for g in gates)
    assert sum(c["queued"] for c in fig["per_chair"].values()) == sum(bool(g["accepted"]) for g in gates)
    from benchmarks.results import render_table

    text = "\n".join(render_table("clinic_week", [json.loads(results.read_text())]))
    assert "`P-01`" in text and "4/4 sessions at the dock with their identity" in text
    assert "| `P-02` | `resistance_nm` 8.00, 4.00 |" in text and "Spearman" in text


def test_clinic_week_in_the_dock_view_in_headless_chromium(tiny_week) -> None:
    """The week's dock through ``neurehab dock serve --http`` in chromium: the fleet page names both chairs, P-01's
    progress page has a dated row per session and its trend figures load, nothing errors; the view script alone
    on the same store says the same."""
    from benchmarks.clinic_week_view import missing

    why = missing()
    if why is not None:
        pytest.skip(why)
    out, results, proc = tiny_week
    assert proc.returncode == 0, proc.stderr[-2000:]
    view = json.loads(results.read_text())["figures"]["view"]
    assert view["ok"] and view["problems"] == [] and view["chairs_named"] == 2
    assert view["session_rows"] == view["session_rows_dated"] == 2 and view["pages"]["patient"]["images"] >= 1
    assert view["screenshots"] == ["fleet.png", "patient-torque.png", "patient.png"]
    again = subprocess.run([sys.executable, "benchmarks/clinic_week_view.py", str(out / "dock.db"), "P-02", "--chairs",
                            "chair-1", "chair-2", "--dates", "2026-12-21", "2026-12-22", "--out", str(out / "view-p02")],
                           cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    assert json.loads(again.stdout)["session_rows_dated"] == 2


def test_the_compiled_wheelchair_benchmark_checks_its_copy_against_the_reference(tmp_path: Path) -> None:
    """benchmarks/wheelchair_compiled.py at a tiny size: two small modules compiled, the copy's fixed-seed sessions
    byte-identical to the committed reference, the compiled modules really loaded from their extensions."""
    pytest.importorskip("Cython", reason="Cython (the test extra) compiles the copy")
    out = tmp_path / "compiled.json"
    proc = subprocess.run([sys.executable, "benchmarks/wheelchair_compiled.py", "--modules",
                           "rtos.stats,firmware_sim.frame_layout", "--repetitions", "1", "--repeats", "1",
                           "--jobs", "1", "--results", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    fig = json.loads(out.read_text())["figures"]
    assert fig["reference_equal"] == {"denv": True, "kenv": True} and fig["same_returns"] is True
    assert fig["compiled"]["compiled_modules"] == ["rtos.stats", "firmware_sim.frame_layout"]
    assert fig["pure"]["compiled_modules"] == []  # the checkout itself runs its sources
    assert fig["pure"]["flexion_us"] > 0 and fig["compiled"]["flexion_us"] > 0
    from benchmarks.results import _wheelchair_compiled

    assert any("byte-identical: denv yes, kenv yes" in line for line in _wheelchair_compiled(fig))


def test_the_compiled_wheelchair_benchmark_names_a_bad_module(tmp_path: Path) -> None:
    pytest.importorskip("Cython", reason="Cython (the test extra) compiles the copy")
    proc = subprocess.run([sys.executable, "benchmarks/wheelchair_compiled.py", "--modules", "rtos.no_such_module",
                           "--results", str(tmp_path / "x.json")], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: --modules: 'rtos.no_such_module' is not a module of this checkout (no rtos/no_such_module.py)"]
