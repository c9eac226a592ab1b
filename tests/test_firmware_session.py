"""Whole sessions on the emulated wheelchair: a logged exercise, determinism, fidelity to the env, refused
images, the DENV mapping, the emulated flash, wall-clock pacing."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from envs.kinematic import KinematicConfig, KinematicEnv
from envs.observation import DYNAMIC_OBS_HIGH, DYNAMIC_OBS_LOW, dynamic_reference_angle, kinematic_observation
from firmware_sim.bus import BusConfig
from firmware_sim.canlog import cantools_decode_log
from firmware_sim.config import SensorConfig, WheelchairConfig, load_exercise
from firmware_sim.flash import DirectoryFlash
from firmware_sim.frames import Frame, Phase
from firmware_sim.plant import EnvKind
from firmware_sim.summary import summarise
from firmware_sim.tasks.exercise import Outcome
from firmware_sim.wheelchair import DEFAULT_IMAGE, SHIPPED_KEY, Wheelchair
from neuromorphic_coproc import (
    Coprocessor,
    NeuronKind,
    Quantisation,
    SigningKey,
    SpikingActorSpec,
    build_image,
    load_profile,
    load_public_key,
)
from rtos import WallClock

QUICK = WheelchairConfig(exercise=load_exercise("shoulder-flexion-quick"))
QUIET = replace(QUICK, sensors=replace(SensorConfig(), noise_std_n=0.0))


def test_a_whole_exercise_on_virtual_with_a_log_that_cantools_decodes(tmp_path: Path) -> None:
    log = tmp_path / "session.log"
    with Wheelchair(QUICK, image=DEFAULT_IMAGE.read_bytes(), bus=BusConfig(log_file=str(log)), seed=1) as w:
        w.run_session()
        frames = w.bus.counters.frames
        summary = summarise(w)
    ses = summary["session"]
    assert ses["complete"] and ses["phase"] == "idle" and ses["repetitions_done"] == 1
    (rep,) = ses["repetitions"]
    assert rep["outcome"] == Outcome.TARGET_REACHED.value and rep["rl_steps"] == 750 and rep["return"] > 3000
    assert summary["image"]["test_boot"] and summary["image"]["confirmed"]  # the self-check confirmed the image
    assert summary["protective_stops"] == [] and summary["control"]["deadline_misses"] == 0
    assert summary["coprocessor"]["inferences"] == 750 and summary["telemetry"]["recorded"] == 750
    decoded = list(cantools_decode_log(log))
    assert len(decoded) == frames
    names = {name for _, name, _ in decoded}
    assert {f.value for f in Frame} - names == {"ProtectiveStop", "ResetCommand"}
    commands = [s for _, name, s in decoded if name == "StepperCommand"]
    assert sum(s["StepCount"] for s in commands if s["StepDirection"] == 0) == 750  # every flexion step, logged
    json.dumps(summary)  # the --summary file is plain JSON


def test_two_runs_give_byte_identical_logs(tmp_path: Path) -> None:
    outs = []
    for i in range(2):
        log = tmp_path / f"run{i}.log"
        with Wheelchair(QUICK, bus=BusConfig(log_file=str(log)), seed=5) as w:
            w.run_session(seconds=1.5)
            outs.append((log.read_bytes(), [r.obs + r.action for r in w.firmware.telemetry.steps]))
    assert outs[0][0] == outs[1][0] and len(outs[0][0]) > 10_000
    assert outs[0][1] == outs[1][1]
    with Wheelchair(QUICK, bus=BusConfig(log_file=str(tmp_path / "other.log")), seed=6) as w:
        w.run_session(seconds=1.5)
    assert (tmp_path / "other.log").read_bytes() != outs[0][0]  # the seed matters (patient, sensor noise)


def test_noise_off_the_wheelchair_and_the_env_give_the_same_return() -> None:
    """Exactly, once the env's actor sees the forces as the ADC (12 bit over 300 N) and the frame (0.01 N)
    quantise them and its delays are rounded to the µs the StepperCommand carries; nothing else differs: the
    plant is the env, stepped at the driver's pulses with the delays the actor chose."""
    seed = 3
    with Wheelchair(QUIET, seed=seed) as w:
        w.run_session()
        (rep,) = w.firmware.exercise.s.repetitions
        adc = w.sensors[0]
        records = w.firmware.telemetry.steps
    env = KinematicEnv(replace(KinematicConfig(), force_noise_n=0.0))
    device = Coprocessor([load_public_key(SHIPPED_KEY)], load_profile("loihi"))
    device.load_image(DEFAULT_IMAGE.read_bytes(), 0)
    env.reset(seed=seed)
    device.reset_state(0)
    now, total, last_delay, k = 0, 0.0, env.cfg.delay_max_ms, 0
    kw = dict(arm=env.cfg.arm, stepper=env.cfg.stepper, delay_min_ms=env.cfg.delay_min_ms, delay_max_ms=env.cfg.delay_max_ms)
    while True:
        obs = kinematic_observation(round(adc.convert(env.force_top), 2), round(adc.convert(env.force_bottom), 2),
                                    env.step_count, last_delay, **kw)
        assert np.array_equal(obs, np.asarray(records[k].obs, np.float32)), k
        device.write_observation(obs, now)
        now = device.start(now)
        delay = min(max(float(device.read_action(now)[0]), 2.0), 50.0)
        last_delay = round(delay * 1000) / 1000.0
        _, reward, terminated, _, _ = env.step(np.array([last_delay]))
        total += reward
        k += 1
        if terminated:
            break
    assert rep.env_return == total and rep.rl_steps == k == 750


def test_a_refused_image_leaves_the_wheelchair_idle_and_safe() -> None:
    bad = bytearray(DEFAULT_IMAGE.read_bytes())
    bad[200] ^= 0x01
    with Wheelchair(QUICK, image=bytes(bad)) as w:
        w.run_session(seconds=1.0)
        summary = summarise(w)
        assert w.firmware.exercise.phase is Phase.IDLE
        assert w.refused.startswith("image refused: hash check failed")
        assert w.firmware.exercise.s.start_refused == w.refused
        assert w.stepper.counters.pulses == 0 and w.stepper.counters.commands == 0
        assert w.coproc.summary is None and not w.firmware.supervisor.stopped
    assert summary["image"]["runs"] is False and summary["session"]["repetitions_done"] == 0


def _denv_image(key: SigningKey) -> bytes:
    spec = SpikingActorSpec.random(7, 1, (32, 32), seed=4, neuron=NeuronKind.SLEAKY, T=8, tau=3,
                                   action_scale=15.0, action_bias=15.0)
    low, high = DYNAMIC_OBS_LOW.astype(np.float64), DYNAMIC_OBS_HIGH.astype(np.float64)
    spec = spec.replace(obs_offset=((high + low) / 2).astype(np.float32), obs_scale=(2 / (high - low)).astype(np.float32),
                        metadata={"env": "NeuRehab/Dynamic-v0", "run": "untrained"})
    calib = np.random.default_rng(0).uniform(low, high, size=(256, 7)).astype(np.float32)
    return build_image(spec, Quantisation.INT8, key, calibration=calib)


def test_a_denv_actor_runs_through_its_own_mapping() -> None:
    key = SigningKey.generate()
    with Wheelchair(QUICK, image=_denv_image(key), trusted_keys=[key.public_key]) as w:
        assert w.kind is EnvKind.DYNAMIC and not w.actor_reason
        w.run_session(seconds=1.0)
        records = w.firmware.telemetry.steps
        cfg = w.plant.cfg
    assert len(records) >= 5  # this untrained actor pushes hard (the supervisor's speed limit slows it)
    assert {b.t_us - a.t_us for a, b in zip(records, records[1:])} == {50_000}  # one RL step per Δt
    for k, r in enumerate(records):
        assert len(r.obs) == 7
        ref = dynamic_reference_angle(k * cfg.dt_s, 0.0, cfg.target_angle_rad, cfg.exercise_duration_s)
        assert r.obs[5] == pytest.approx(ref / cfg.target_angle_rad, abs=1e-6)
        assert r.command[0] == 0 or r.command[1] * abs(r.command[0]) <= 50_000 - w.cfg.firmware.move_guard_us


def test_the_supervisor_holds_a_denv_actor_to_the_paces_speed_limit() -> None:
    from envs.observation import MINIMUM_JERK_PEAK

    key = SigningKey.generate()
    image = _denv_image(key)
    moved = {}
    for limit in (1.2, 0.0):
        cfg = replace(QUICK, safety=replace(QUICK.safety, speed_limit=limit))
        with Wheelchair(cfg, image=image, trusted_keys=[key.public_key]) as w:
            w.run_session(seconds=1.0)
            moved[limit] = [abs(r.command[0]) for r in w.firmware.telemetry.steps]
            limited = summarise(w)["control"]["speed_limited"]
            env = w.plant.cfg
        if limit:
            # 1.2 × ω_peak (90° in 7.5 s from rest: 0.393 rad/s) × 50 ms in steps of 0.12°: 11.25, so 11 steps at most
            most = int(limit * MINIMUM_JERK_PEAK * env.target_angle_rad / env.exercise_duration_s * env.dt_s / env.stepper.step_rad)
            assert most == 11 and max(moved[limit]) == most and limited == sum(m == most for m in moved[limit]) > 0
        else:
            assert limited == 0
    assert max(moved[0.0]) > 11  # unlimited, this actor commands faster moves than the pace allows


def test_an_image_for_another_observation_size_is_not_run() -> None:
    key = SigningKey.generate()
    spec = SpikingActorSpec.random(5, 1, (16,), seed=0, neuron=NeuronKind.SLEAKY, T=8, tau=3).replace(
        metadata={"env": "NeuRehab/Dynamic-v0"})
    data = build_image(spec, Quantisation.INT8, key, calibration=np.zeros((8, 5), np.float32))
    with Wheelchair(QUICK, image=data, trusted_keys=[key.public_key]) as w:
        w.run_session(seconds=0.2)
        assert "expects observation (5,)" in w.actor_reason and w.stepper.counters.commands == 0


def test_flash_keeps_slots_and_unsent_telemetry_across_a_restart(tmp_path: Path) -> None:
    with Wheelchair(QUICK, flash=DirectoryFlash(tmp_path)) as w:
        w.run_session(seconds=1.0)
        made = w.firmware.telemetry.recorded
        unsent = w.firmware.telemetry.unsent()
    assert made > 20 and [r["seq"] for r in unsent] == list(range(1, len(unsent) + 1))
    assert 0 < len(unsent) and made - len(unsent) <= 100_000 // 2_000  # only the last 100 ms may still be in RAM
    with Wheelchair(QUICK, flash=DirectoryFlash(tmp_path)) as w:
        assert w.boot.slot.value == "active" and w.boot.data == DEFAULT_IMAGE.read_bytes()
        tel = w.firmware.telemetry
        assert [r["seq"] for r in tel.unsent()] == [r["seq"] for r in unsent]
        w.run_session(seconds=0.5)
        later = tel.unsent()
        assert later[len(unsent)]["seq"] == unsent[-1]["seq"] + 1  # numbering continues, nothing reused
        assert tel.acknowledge(unsent[-1]["seq"]) == len(unsent)
        assert tel.unsent() == later[len(unsent):]


def test_wall_clock_mode_paces_and_reports_lateness() -> None:
    with Wheelchair(QUICK, clock=WallClock()) as w:
        w.run_session(seconds=0.3)
        summary = summarise(w)
    t = summary["time"]
    assert t["clock"] == "wall" and t["lateness"]["count"] > 100
    assert 0.3 <= t["wall_s"] and summary["control"]["rl_steps"] > 0
