"""benchmarks/RESULTS.md is generated from benchmarks/results/*.json: the check, the generator, the recorder.

Nothing here reruns a benchmark: the generator only formats the JSON files the scripts wrote.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks import record, results
from benchmarks.seeds import aggregate

ROOT = Path(__file__).resolve().parents[1]


def test_results_md_is_up_to_date() -> None:
    out = subprocess.run([sys.executable, "benchmarks/results.py", "--check"], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr + "\n(run python benchmarks/results.py and commit RESULTS.md)"


def test_every_result_file_comes_from_a_script_and_feeds_a_table() -> None:
    used = {s for spec in results.TABLES.values() for s in spec.sources}
    files = sorted(results.RESULTS_DIR.glob("*.json"))
    assert files, "benchmarks/results/ holds no JSON"
    for path in files:
        doc = json.loads(path.read_text())
        command = doc["provenance"]["command"]
        script = command.split()[1]
        assert command.startswith("python benchmarks/") and (ROOT / script).is_file(), (path.name, command)
        assert {"cpu", "cores", "python"} <= set(doc["provenance"]["machine"]), path.name
        assert path.name in used, f"{path.name} is rendered by no registered table"


def _copy(tmp_path: Path) -> Path:
    md = tmp_path / "RESULTS.md"
    md.write_text(results.RESULTS_MD.read_text())
    return md


def test_stale_table_is_found_and_regenerated(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    md = _copy(tmp_path)
    original = md.read_text()
    start = original.index("<!-- table:reference_returns -->\n") + len("<!-- table:reference_returns -->\n")
    md.write_text(original[:start] + "| stale | row |\n" + original[start:])
    assert results.main(["--check", "--file", str(md)]) == 1
    assert "reference_returns" in capsys.readouterr().err
    assert results.main(["--file", str(md)]) == 0
    assert md.read_text() == original
    assert results.main(["--check", "--file", str(md)]) == 0


def test_prose_outside_markers_is_kept(tmp_path: Path) -> None:
    md = tmp_path / "R.md"
    md.write_text("# Title\nhand-written\n<!-- table:reference_returns -->\nold\n<!-- /table:reference_returns -->\nafter\n")
    assert results.main(["--file", str(md)]) == 0
    text = md.read_text()
    assert text.startswith("# Title\nhand-written\n<!-- table:reference_returns -->\n| env | controller |")
    assert text.endswith("<!-- /table:reference_returns -->\nafter\n") and "\nold\n" not in text


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ("<!-- table:no_such_table -->\n<!-- /table:no_such_table -->\n", "no_such_table is not registered"),
        ("<!-- table:rtos -->\n", "never closed"),
        ("<!-- table:rtos -->\n<!-- /table:env_step -->\n", "closes table:rtos"),
        ("<!-- table:rtos -->\n<!-- table:env_step -->\n", "opens inside table:rtos"),
    ],
)
def test_broken_markers_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str], body: str, needle: str) -> None:
    md = tmp_path / "R.md"
    md.write_text(body)
    assert results.main(["--check", "--file", str(md)]) == 1
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1


def test_missing_source_names_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    md = tmp_path / "R.md"
    md.write_text("<!-- table:rtos -->\n<!-- /table:rtos -->\n")
    assert results.main(["--check", "--file", str(md), "--results-dir", str(tmp_path)]) == 1
    assert str(tmp_path / "rtos.json") in capsys.readouterr().err


def test_table_lines_are_exact() -> None:
    assert results.Table(["a", "b|c"], [["x", "1"]]).lines() == ["| a | b\\|c |", "|---|---:|", "| x | 1 |"]
    with pytest.raises(results.ResultsError):
        results.Table(["a", "b"], [["only one"]]).lines()


def test_a_registered_table_renders_with_its_provenance() -> None:
    doc = {"provenance": {"command": "python benchmarks/x.py --n 3", "date": "D", "machine": {"cpu": "C", "cores": 2, "python": "3"},
                          "git": {"commit": "0123456789", "uncommitted_changes": False},
                          "background_training": {"running": 0, "paused": 2}, "load_average_1min": {"end": 0.5}},
           "figures": {"groups": [{"env": "kenv", "algo": "hsac", "ann_matmul": "bfloat16", "policy_lr": 1e-4, "q_lr": 3e-4, "seeds": [1, 2],
                                   "final_returns": [10.0, 20.0], "mean": 15.0, "std": 5.0, "median": 15.0,
                                   "last10_train_mean": None}]}}
    lines = results.render_table("seeds", [doc])
    assert lines[2] == "| kenv | hsac | bfloat16 | 0.0001 / 0.0003 | 1, 2 | 10.0, 20.0 | 15.0 ± 5.0 | 15.0 | — |"
    assert lines[-1] == ("Figures: `python benchmarks/x.py --n 3` → `benchmarks/results/seeds.json`; D, C (2 cores), python 3, "
                         "commit 0123456; 2 background training run(s) paused, load 0.5.")


def test_seed_aggregate_is_exact() -> None:
    def run(seed: int, ret: float, last: float, algo: str = "hsac", matmul: str = "float32") -> dict:
        return {"env": "kenv", "algo": algo, "ann_matmul": matmul, "policy_lr": 1e-4, "q_lr": 3e-4, "steps_trained": 30000,
                "seed": seed, "path": f"runs/{algo}-s{seed}", "eval_mean_return": ret, "last10_train_return": last}

    groups = aggregate([run(3, 4.0, 1.0), run(1, 1.0, 2.0), run(2, 2.0, 6.0), run(1, 9.0, 0.0, "asac"),
                        run(1, 5.0, 0.0, "hsac", "bfloat16")])
    assert [(g["algo"], g["ann_matmul"]) for g in groups] == [("hsac", "float32"), ("asac", "float32"), ("hsac", "bfloat16")]
    assert groups[2]["final_returns"] == [5.0]  # the precision is its own configuration
    g = groups[0]
    assert g["seeds"] == [1, 2, 3] and g["final_returns"] == [1.0, 2.0, 4.0]
    assert g["mean"] == pytest.approx(7 / 3, abs=1e-12)
    assert g["std"] == pytest.approx(math.sqrt(((1 - 7 / 3) ** 2 + (2 - 7 / 3) ** 2 + (4 - 7 / 3) ** 2) / 3), abs=1e-12)
    assert g["median"] == 2.0 and g["last10_train_mean"] == 3.0
    assert groups[1]["std"] == 0.0 and groups[1]["runs"] == ["runs/asac-s1"]


def test_write_result_records_provenance_and_strict_json(tmp_path: Path) -> None:
    path = record.write_result(tmp_path / "x.json", "benchmarks/x.py", {"a": [1.0, float("nan")], "b": float("inf")},
                               argv=["--steps", "two words"])
    doc = json.loads(path.read_text())
    assert doc["figures"] == {"a": [1.0, None], "b": None}
    assert doc["provenance"]["command"] == "python benchmarks/x.py --steps 'two words'"
    assert doc["provenance"]["machine"]["cores"] >= 1
    bg = doc["provenance"]["background_training"]
    assert bg is None or (set(bg) == {"running", "paused"} and min(bg.values()) >= 0)
    assert record.write_result("none", "benchmarks/x.py", {}) is None


def test_mujoco_groups_a_rate_readout_apart_and_checks_it_against_asac_at_the_same_steps() -> None:
    from benchmarks.mujoco_tasks import relative_goals, summarise, variant

    def row(algo: str, seed: int, ret: float, readout: str | None) -> dict:
        r = {"env": "HalfCheetah-v5", "algo": algo, "seed": seed, "eval_mean_return": ret, "total_steps": 100_000,
             "steps_trained": 100_000, "wall_s": 100.0, "readout": readout}
        return {**r, "variant": variant(r)}

    rows = [row("asac", 1, 6000.0, None), row("asac", 2, 8000.0, None), row("hsac", 1, 4000.0, "last"),
            row("hsac", 2, 5000.0, "last"), row("hsac", 1, 6500.0, "rate"), row("hsac", 2, 5500.0, "rate")]
    groups = summarise(rows)
    assert [g["variant"] for g in groups] == ["asac", "hsac", "hsac (rate readout)"]
    assert groups[2]["mean"] == 6000.0 and groups[2]["algo"] == "hsac"
    goals = {g["algo"]: g for g in relative_goals(groups)}
    assert goals["hsac"]["ratio"] == 4500.0 / 7000.0 and not goals["hsac"]["met"]
    assert goals["hsac (rate readout)"]["ratio"] == 6000.0 / 7000.0 and goals["hsac (rate readout)"]["met"]


def test_a_seed_is_at_the_pace_only_when_every_episode_is() -> None:
    from benchmarks.denv_pace import summarise

    def ep(at_pace: bool, peak: float = 1.1) -> dict:
        return {"return": -10.0, "arrived": True, "length": 150, "time_over_duration": 1.0, "peak_over_min_jerk": peak,
                "device_peak_over_min_jerk": peak, "torque_jump_max": 0.1, "at_pace": at_pace}

    assert summarise("r", "hsac", [ep(True), ep(True)])["at_pace"]
    row = summarise("r", "hsac", [ep(True), ep(False, 1.3)])
    assert not row["at_pace"] and not row["peak_within_limit"] and row["all_arrived"]
