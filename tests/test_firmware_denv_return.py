"""A DENV session on the wheelchair reports each repetition's return — DENV's own reward of what the chair did,
priced from its recorded RL steps (envs.replay) — and a score against the patient's reference controllers."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from envs.controllers import reference_returns
from envs.dynamic import DynamicConfig
from envs.replay import DynamicPricer
from rehab_link.records import is_session_record

ROOT = Path(__file__).resolve().parents[1]


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "neurehab", *args], capture_output=True, text=True, cwd=ROOT, timeout=300)


@pytest.fixture(scope="module")
def denv_session(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, list[dict]]:
    work = tmp_path_factory.mktemp("denv")
    key = work / "dock.key"
    assert _cli("keygen", "--out", str(key)).returncode == 0
    done = _cli("export", str(ROOT / "dock/artifacts/denv-hsac-rate-s1"), "--out", str(work / "d.img"), "--key", str(key),
                "--neuron", "sleaky", "--tau", "6")
    assert done.returncode == 0, done.stderr
    session = _cli("wheelchair", "--image", str(work / "d.img"), "--trusted-key", f"{key}.pub", "--repetitions", "1",
                   "--quiet", "--summary", str(work / "s.json"), "--state-dir", str(work / "chair"))
    assert session.returncode == 0, session.stderr
    assert "score" in session.stdout and "return" in session.stdout
    rows = [json.loads(line) for line in (work / "chair" / "telemetry.jsonl").read_text().splitlines() if line.strip()]
    rows = [r for r in rows if not is_session_record(r)]  # the RL steps (the last line is the session record)
    return json.loads((work / "s.json").read_text()), rows


def test_the_return_is_denvs_reward_of_the_recorded_steps(denv_session: tuple[dict, list[dict]]) -> None:
    summary, rows = denv_session
    rep = summary["session"]["repetitions"][0]
    assert rep["outcome"] == "target_reached"
    mine = [r for r in rows if r["repetition"] == rep["index"]]
    priced = DynamicPricer().price(np.array([r["obs"] for r in mine]), np.array([r["action"] for r in mine]))
    assert rep["return"] == pytest.approx(sum(p.reward for p in priced))
    assert priced[-1].arrived  # the arrival is priced: the final progress term is in the return
    assert summary["session"]["returns"] == [rep["return"]]


def test_the_score_is_against_the_patients_reference_controllers(denv_session: tuple[dict, list[dict]]) -> None:
    summary, _ = denv_session
    rep = summary["session"]["repetitions"][0]
    ref = reference_returns("constant", DynamicConfig(force_noise_n=0.0))
    assert rep["score"] == pytest.approx((rep["return"] - ref.constant) / (ref.tracking - ref.constant))
    assert summary["session"]["scores"] == [rep["score"]]


def test_a_recorded_step_with_a_successor_ends_nothing() -> None:
    # θ read as θ* by the step counter before the last record: DENV's step would end there; the record after it
    # says the repetition went on, so the step is priced without the terms only an end pays
    from dataclasses import replace

    from envs.dynamic import DynamicEnv
    from envs.replay import TERMINAL_TERMS

    cfg = DynamicConfig()
    obs = np.zeros((2, 7))
    obs[:, 0], obs[:, 2], obs[:, 5] = 1.0, 1.0, 1.0  # sin θ = 1, θ/θ* = 1: at the target
    priced = DynamicPricer(cfg).price(obs, np.full((2, 1), 30.0))
    assert not priced[0].terminated and priced[1].terminated and priced[1].arrived
    env = DynamicEnv(replace(cfg, force_noise_n=0.0), patient={"kind": "constant", "effort_nm": 0.0, "jitter": 0.0})
    env.reset(seed=0)  # the recorded τ_p is 0 (observation entry 3)
    env.set_state(cfg.target_angle_rad, 0.0, 0.0, 0.0, cfg.target_angle_rad)
    _, raw, terminated, _, info = env.step(np.array([30.0], np.float32))
    assert terminated
    assert priced[0].reward == pytest.approx(raw - sum(info[t] for t in TERMINAL_TERMS), rel=1e-9)
