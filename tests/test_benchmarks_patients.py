"""Smoke runs of the patient benchmarks at tiny budgets (benchmarks that nobody runs rot): population.py's table
figures against the tracking controller, personalise.py's three arms through a real wheelchair session and a DENV
fine-tune. They check the plumbing and the arithmetic of the figures, not what training achieves."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_population_benchmark_compares_with_the_tracking_controller(tmp_path: Path) -> None:
    from benchmarks.population import main

    out = tmp_path / "population.json"
    assert main([str(ROOT / "dock/artifacts/denv-hsac-rate-s1"), str(ROOT / "dock/artifacts/kenv-hsac-s1"),
                 "--draws", "2", "--episodes", "1", "--results", str(out)]) == 0
    fig = json.loads(out.read_text())["figures"]
    denv, kenv = fig["envs"]["NeuRehab/Dynamic-v0"], fig["envs"]["NeuRehab/Kinematic-v0"]
    assert denv[0]["algo"] == "tracking" and kenv[0]["algo"] == "tracking"
    # the tracking controller holds wherever it holds, and scores 1 against itself
    for g in denv[0]["groups"].values():
        assert g["held_fraction"] in (None, 1.0)
    for g in kenv[0]["groups"].values():
        assert g["score"] == pytest.approx(1.0)
    actor = denv[1]["groups"]["population"]
    assert actor["episodes"] == 2 and sum(c["episodes"] for c in actor["by_kind"].values()) == 2
    assert 0 <= actor["held_where_tracking_holds"] <= actor["tracking_at_pace"] <= 2


def test_personalise_benchmark_runs_the_three_arms_on_denv(tmp_path: Path) -> None:
    from benchmarks.personalise import main

    out = tmp_path / "personalise.json"
    assert main(["--generic", str(ROOT / "dock/artifacts/denv-hsac-rate-s1"), "--patients", "resistance", "--draws", "0",
                 "--seeds", "1", "--steps", "40", "--episodes", "1", "--repetitions", "1", "--results", str(out)]) == 0
    fig = json.loads(out.read_text())["figures"]
    run = fig["runs"][0]
    assert run["rows"] > 0 and run["fit"]["kind"] in ("constant", "sinusoidal", "fatigue", "resistance")
    assert set(run["arms"]) == {"generic", "continued", "finetuned"}
    assert run["gain"] == pytest.approx(run["arms"]["finetuned"]["return"] - run["arms"]["continued"]["return"])
    assert fig["patients"][0]["gain_std"] == 0.0 and fig["patients"][0]["seeds"] == 1


def test_feedback_benchmark_measures_the_tracking_laws_gains(tmp_path: Path) -> None:
    from benchmarks.feedback import main

    out = tmp_path / "feedback.json"
    assert main([str(ROOT / "dock/artifacts/denv-hsac-rate-s1"), "--episodes", "1", "--results", str(out)]) == 0
    rows = json.loads(out.read_text())["figures"]["runs"]
    # the tracking law is exactly feedback: one N·m more for each N·m the patient resists, K_p − m·g·l·cos θ per rad
    assert rows[0]["patient_gain"] == pytest.approx(1.0, abs=1e-3)
    assert 35.0 < rows[0]["lag_gain"] < 60.0
    assert rows[1]["states"] > 0 and rows[1]["algo"] == "hsac"
