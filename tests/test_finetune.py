"""Fine-tuning's pieces: τ_p reconstruction (exact on noise-free telemetry), the patient fit, the uploaded
transitions' rewards (KENV's own), versions, and the telemetry export to parquet."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from dock.finetune.device import next_version, uploaded_transitions
from dock.finetune.patient_fit import FitError, fit_patient, profile_error, repetitions
from dock.station.store import Store
from envs.kinematic import KinematicConfig, KinematicEnv
from envs.patients import PatientKind, load_patient

CFG = replace(KinematicConfig(), force_noise_n=0.0)


def telemetry(patient: str, reps: int = 2, seed: int = 0):
    """Records as the wheelchair writes them for a noise-free KENV rollout (delays of whole µs), with the env's
    own τ_p behind each record's forces and the rewards of every step."""
    env = KinematicEnv(CFG, patient=load_patient(patient))
    rng = np.random.default_rng(seed)
    rows, taus, rewards = [], [], []
    for rep in range(reps):
        obs, info = env.reset(seed=seed) if rep == 0 else env.reset(options={"new_session": False})
        tau = info["tau_p"]
        for k in range(env.steps):
            d_ms = float(rng.integers(5_000, 15_000)) / 1000.0
            rows.append({"session": 1, "seq": len(rows) + 1, "repetition": rep + 1, "step": k, "obs": obs.tolist(),
                         "action": [d_ms], "command": [1, int(round(d_ms * 1000))], "force_top_n": env.force_top,
                         "force_bottom_n": env.force_bottom, "angle_deg": math.degrees(k * env.step_rad)})
            taus.append(tau)
            obs, r, done, _, info = env.step(np.array([d_ms]))
            tau = info["tau_p"]
            rewards.append(r)
    return rows, np.array(taus), np.array(rewards)


def test_reconstruction_is_exact_on_noise_free_telemetry() -> None:
    rows, taus, _ = telemetry("fatigue")
    reps = repetitions(rows, CFG)
    assert [r.steps for r in reps] == [750, 750]
    np.testing.assert_allclose(np.concatenate([r.tau_p for r in reps]), taus, atol=1e-9)
    assert reps[0].session_s == 0.0 and reps[1].session_s == pytest.approx(reps[0].delay_s.sum())


def test_a_gap_or_a_bad_record_ends_the_repetition_there() -> None:
    rows, _, _ = telemetry("constant", reps=1)
    rows[100]["force_top_n"] = float("nan")
    del rows[200]
    assert [r.steps for r in repetitions(rows, CFG)] == [100]


@pytest.mark.parametrize("patient", ["resistance", "sinusoidal"])
def test_the_fit_recovers_the_profile(patient: str) -> None:
    rows, _, _ = telemetry(patient)
    reps = repetitions(rows, CFG)
    fit = fit_patient(reps)
    true = load_patient(patient)
    assert fit.profile.kind is true.kind and fit.rmse_nm < 0.05
    assert profile_error(fit.profile, true, reps)["relative"] < 0.1
    assert np.mean(fit.scales) == pytest.approx(1.0)


def test_too_little_telemetry_is_refused() -> None:
    rows, _, _ = telemetry("constant", reps=1)
    with pytest.raises(FitError, match="only 5 usable telemetry records"):
        fit_patient(repetitions(rows[:5], CFG))


def test_uploaded_transitions_carry_kenvs_reward() -> None:
    rows, _, rewards = telemetry("resistance", reps=1)
    reps = repetitions(rows, CFG)
    fit = fit_patient(reps, kinds=[PatientKind.RESISTANCE])
    tr = uploaded_transitions(reps, fit, CFG)
    assert len(tr) == 750 and [t[4] for t in tr].count(True) == 1 and tr[-1][4]
    np.testing.assert_allclose([t[3] for t in tr[:-1]], rewards[:-1], atol=1e-9)  # the last: the fitted torque
    assert tr[-1][3] == pytest.approx(rewards[-1], abs=1.0)
    np.testing.assert_array_equal(tr[0][1], np.asarray(rows[1]["obs"], np.float32))


def test_the_next_version_is_one_build_above_what_the_device_has_seen() -> None:
    with Store(":memory:") as s:
        s.add_device("c", b"k" * 32)
        assert next_version(s, "c", None) == "0.0.0+1"
        assert next_version(s, "c", "0.1.0+0") == "0.1.0+1"
        s.add_image("aa" * 32, b"x", "0.2.0+3", "key")
        s.queue_flash("c", "aa" * 32)
        assert next_version(s, "c", "0.1.0+0") == "0.2.0+4"


def test_telemetry_exports_to_parquet(tmp_path, capsys) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    from neurehab.cli import main

    db = str(tmp_path / "dock.db")
    with Store(db) as s:
        s.add_device("chair-01", b"k" * 32)
        rows, _, _ = telemetry("constant", reps=1)
        s.store_telemetry("chair-01", s.begin_docking("chair-01", "p"), rows[:10])
    assert main(["dock", "export-telemetry", "--db", db, "--format", "parquet", "--out", str(tmp_path / "t.parquet")]) == 0
    table = pq.read_table(tmp_path / "t.parquet")
    assert table.num_rows == 10 and table.column("seq").to_pylist() == list(range(1, 11))
    assert table.column("force_top_n").to_pylist()[3] == rows[3]["force_top_n"]


# ------------------------------------------------------------------------------------------------ DENV
def denv_telemetry(patient: str, reps: int = 2, seed: int = 0):
    """Records as the wheelchair writes them for a noise-free DENV rollout of the tracking controller, with the
    env's own τ_p and reward behind each record."""
    from envs.controllers import DynamicTrackingController
    from envs.dynamic import DynamicConfig, DynamicEnv

    env = DynamicEnv(replace(DynamicConfig(), force_noise_n=0.0), patient=load_patient(patient))
    ctl = DynamicTrackingController(env)
    rows, taus, rewards, lengths = [], [], [], []
    for rep in range(reps):
        obs, _ = env.reset(seed=seed) if rep == 0 else env.reset(options={"new_session": False})
        ctl.reset()
        for k in range(env.cfg.max_steps):
            a = ctl(obs)
            rows.append({"session": 1, "seq": len(rows) + 1, "repetition": rep + 1, "step": k, "obs": obs.tolist(),
                         "action": a.tolist(), "command": [0, 0], "force_top_n": env.force_top,
                         "force_bottom_n": env.force_bottom, "angle_deg": math.degrees(env.theta)})
            obs, r, term, trunc, info = env.step(a)
            taus.append(info["tau_p"])
            rewards.append(r)
            if term or trunc:
                break
        lengths.append(k + 1)
    return rows, np.array(taus), np.array(rewards), lengths


def test_denv_reconstruction_reads_the_observation_and_the_fit_finds_the_resisted_arc() -> None:
    from dock.finetune.patient_fit import dynamic_repetitions
    from envs.dynamic import DynamicConfig

    rows, taus, _, lengths = denv_telemetry("resistance")
    reps = dynamic_repetitions(rows, DynamicConfig())
    assert [r.steps for r in reps] == lengths
    assert reps[1].session_s == pytest.approx(lengths[0] * 0.05)
    # τ_p is the firmware's reconstruction in the observation: the env's own torque to float32 precision
    np.testing.assert_allclose(np.concatenate([r.tau_p for r in reps]), taus, atol=0.02)
    fit = fit_patient(reps)
    assert fit.profile.kind is PatientKind.RESISTANCE
    assert fit.profile.resistance_start_rad == pytest.approx(0.6, abs=0.05)
    assert fit.profile.resistance_end_rad == pytest.approx(1.1, abs=0.05)


def test_denv_transitions_carry_denvs_reward_for_what_the_chair_did() -> None:
    from dock.finetune.device import dynamic_transitions
    from dock.finetune.patient_fit import dynamic_repetitions
    from envs.dynamic import DynamicConfig

    rows, _, rewards, lengths = denv_telemetry("fatigue", reps=1)
    reps = dynamic_repetitions(rows, DynamicConfig())
    trans = dynamic_transitions(reps, DynamicConfig())
    got = np.array([t[3] for t in trans])
    # every step with a successor, priced from the recorded (quantised) state: close to what the env paid
    assert len(trans) >= lengths[0] - 1
    err = np.abs(got[: lengths[0] - 1] - rewards[: lengths[0] - 1])
    assert np.median(err) < 0.02 and err.max() < 1.0
    assert not any(t[4] for t in trans[: lengths[0] - 1])  # the repetition went on: no terminal before its end
    np.testing.assert_array_equal(trans[3][1], reps[0].obs[4])  # s′ is the next record's observation


def test_a_row_that_is_not_denvs_ends_the_repetition() -> None:
    from dock.finetune.patient_fit import dynamic_repetitions

    rows, _, _, _ = denv_telemetry("constant", reps=1)
    rows[30]["obs"] = rows[30]["obs"][:5]
    rows[10]["obs"] = list(rows[10]["obs"])
    assert [r.steps for r in dynamic_repetitions(rows)] == [30]
    rows[5]["action"] = [float("nan")]
    assert [r.steps for r in dynamic_repetitions(rows)] == [5]
