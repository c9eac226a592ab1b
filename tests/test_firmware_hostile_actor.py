"""A validly signed actor whose network misbehaves, run on the emulated wheelchair.

The images are built with the project's own builder and a throwaway key, with the extremes a broken export or a
diverged training run can produce: weights near float32's largest value (products overflow to ±inf, inf − inf is
NaN), action scale up to 1e38 (a spec refuses one ≤ 0) and bias at ±1e38 or 0, observation scale 0 or 1e38 — on KENV and DENV actors, float32 and
int8. Whatever the network yields, the contract is:

* the stepper never gets a command outside the mapping's bounds (KENV: one step, d_min ≤ StepDelay ≤ d_max;
  DENV: no more steps than the supervisor's speed limit allows in Δt, the move inside Δt − move_guard);
* an action the firmware cannot use is a ``signal_invalid`` stop naming the value, in one line, made before any
  command goes out — never a kernel fault, a traceback or a numpy warning;
* every RL step record holds finite numbers, and the session record is written after them.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import replace
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.observation import MINIMUM_JERK_PEAK
from firmware_sim.config import WheelchairConfig, load_exercise
from firmware_sim.frames import Node, Phase, StopCause
from firmware_sim.plant import EnvKind
from firmware_sim.session_record import close_session
from firmware_sim.summary import summarise
from firmware_sim.wheelchair import OnStop, Wheelchair
from neuromorphic_coproc import NeuronKind, Quantisation, SigningKey, SpikingActorSpec, build_image
from neuromorphic_coproc.network import HiddenLayer
from rehab_link.records import MAX_NAME
from rtos import StopReason
from tests.firmware_probes import stepper_commands

QUICK = WheelchairConfig(exercise=load_exercise("shoulder-flexion-quick"))
KEY = SigningKey.generate()
ENVS = {EnvKind.KINEMATIC: ("NeuRehab/Kinematic-v0", 5), EnvKind.DYNAMIC: ("NeuRehab/Dynamic-v0", 7)}
STARTED = "2026-12-24T09:30:00Z"
HUGE = float(np.finfo(np.float32).max) / 4

extreme = st.sampled_from([0.0, 1e-30, 1.0, -1.0, 30.0, -30.0, 1e5, -1e5, 1e38, -1e38, HUGE, -HUGE])
positive = st.sampled_from([1e-30, 1.0, 30.0, 1e5, 1e38, HUGE])  # a spec refuses an action scale ≤ 0


@st.composite
def hostile_images(draw: st.DrawFn) -> tuple[EnvKind, bytes, dict[str, float]]:
    kind = draw(st.sampled_from(list(EnvKind)))
    env_id, obs_dim = ENVS[kind]
    quant = draw(st.sampled_from([Quantisation.FLOAT32, Quantisation.INT8]))
    spec = SpikingActorSpec.random(obs_dim, 1, (16,), seed=draw(st.integers(0, 3)), neuron=NeuronKind.SLEAKY, T=8,
                                   tau=3).replace(metadata={"env": env_id, "run": "hostile"})
    knobs = {"action_scale": draw(positive), "action_bias": draw(extreme)}
    changes: dict[str, object] = {name: np.full(1, v, np.float32) for name, v in knobs.items()}
    if quant is Quantisation.FLOAT32:  # int8 quantisation refuses weights it cannot represent: float32 carries them
        knobs.update(mean=draw(extreme), weight=draw(extreme), obs_scale=draw(extreme))
        layer = spec.layers[0]
        changes.update(
            mean_weight=np.full((1, 16), knobs["mean"], np.float32),
            obs_scale=np.full(obs_dim, knobs["obs_scale"], np.float32),
            layers=(HiddenLayer(np.full(layer.weight.shape, knobs["weight"], np.float32),
                                np.full(layer.bias.shape, knobs["weight"], np.float32), layer.beta, layer.threshold),))
    spec = spec.replace(**changes)
    calibration = np.zeros((4, obs_dim), np.float32) if quant is Quantisation.INT8 else None
    return kind, build_image(spec, quant, KEY, calibration=calibration), knobs


@settings(max_examples=24, deadline=None)
@given(hostile_images())
def test_a_hostile_actor_never_commands_outside_the_mappings_bounds(case: tuple[EnvKind, bytes, dict]) -> None:
    kind, image, knobs = case
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # a numpy overflow warning would be a traceback under -W error
        with Wheelchair(QUICK, image=image, trusted_keys=[KEY.public_key], profile="reference-fp32") as w:
            assert w.kind is kind and not w.actor_reason, w.actor_reason
            commands = stepper_commands(w)
            report = w.run_session(seconds=1.5)
            summary = summarise(w)
            close_session(w, summary, started=STARTED)
            tel = w.firmware.telemetry
            unsent = tel.unsent()
    assert report.reason is not StopReason.FAULT and not w.kernel.faults, (knobs, report.message)
    env = w.plant.cfg
    fw = w.cfg.firmware
    flexion = [(t, s) for t, s, phase in commands if s["StepCount"] and phase is Phase.FLEXION]  # the actor's moves
    if kind is EnvKind.KINEMATIC:
        for _, s in flexion:
            assert s["StepCount"] == 1 and env.delay_min_ms * 1000 <= s["StepDelay"] <= env.delay_max_ms * 1000, (knobs, s)
    else:
        most = math.floor(w.cfg.safety.speed_limit * MINIMUM_JERK_PEAK * env.target_angle_rad / env.exercise_duration_s
                          * env.dt_s / env.stepper.step_rad)
        for _, s in flexion:
            assert s["StepCount"] <= most and s["StepCount"] * s["StepDelay"] <= round(env.dt_s * 1e6) - fw.move_guard_us
    stops = [e for e in w.firmware.supervisor.events if e.cause is not StopCause.NONE and not e.during_stop]
    assert len(stops) <= 1 and all("\n" not in e.detail for e in stops)
    for e in stops:
        if e.cause is StopCause.SIGNAL_INVALID:  # the action: named, and no command went out after it
            assert "action" in e.detail and not [t for t, _, _ in commands if t > e.time_us]
    for r in tel.steps:
        assert all(math.isfinite(x) for x in (*r.obs, *r.action, r.latency_us, r.energy_uj)), r
    assert unsent[-1]["kind"] == "session" and len(unsent) == tel.recorded + 1


# ---------------------------------------------------------------------------------------------------------------
# a coprocessor slower than its budget, and a reset while its inference still runs

def _slow_chip(tmp_path: Path, sync_ns: float) -> str:
    """Loihi with a barrier synchronisation of ``sync_ns`` per time step: an inference of T steps takes T·sync."""
    text = (resources.files("neuromorphic_coproc") / "profiles" / "loihi.yaml").read_text(encoding="utf-8")
    assert "time_step_sync: 465.0" in text
    path = tmp_path / "slow.yaml"
    path.write_text(text.replace("name: loihi", "name: slow").replace("time_step_sync: 465.0", f"time_step_sync: {sync_ns}"))
    return str(path)


def _kenv_int8() -> bytes:
    spec = SpikingActorSpec.random(5, 1, (16,), seed=0, neuron=NeuronKind.SLEAKY, T=8, tau=3, action_scale=24.0,
                                   action_bias=26.0).replace(metadata={"env": "NeuRehab/Kinematic-v0", "run": "slow"})
    return build_image(spec, Quantisation.INT8, KEY, calibration=np.zeros((4, 5), np.float32))


def test_a_coprocessor_slower_than_its_deadline_stops_at_the_deadline_and_a_reset_mid_inference_is_no_fault(
        tmp_path: Path) -> None:
    profile = _slow_chip(tmp_path, 5e6)  # 5 ms a time step: 40 ms for T = 8, 15 ms for τ = 3, deadline 5 ms
    with Wheelchair(QUICK, image=_kenv_int8(), trusted_keys=[KEY.public_key], profile=profile) as w:
        commands = stepper_commands(w)
        starts: list[int] = []
        device = w.coproc.device
        orig_start = device.start

        def start(now_us: int) -> int:
            starts.append(now_us)
            return orig_start(now_us)

        device.start = start  # type: ignore[method-assign]
        resets: list[int] = []

        def tick(wc: Wheelchair) -> None:  # the operator resets at once, while the abandoned inference still runs
            if wc.firmware.supervisor.stopped and len(resets) < 3 and (not resets or wc.kernel.now > resets[-1] + 2_000):
                assert device.state(wc.kernel.now).value == "busy" or resets, "the reset is meant to come mid-inference"
                resets.append(wc.kernel.now)
                wc.send_reset()

        w.run_session(seconds=1.0, on_stop=OnStop.WAIT, on_tick=tick, tick_us=1_000)
        summary = summarise(w)
        close_session(w, summary, started=STARTED)
        stops = [e for e in w.firmware.supervisor.events if e.cause is not StopCause.NONE]
    assert not w.kernel.faults and len(resets) == 3 and len(stops) >= 3
    deadline = w.cfg.firmware.coproc_deadline_us
    first = stops[0]
    assert first.cause is StopCause.COPROC_DEADLINE and first.time_us == starts[0] + deadline
    for e in stops:  # each attempt: the same clear cause, never a refused reset or a fault
        assert e.cause is StopCause.COPROC_DEADLINE, e
    assert not commands and w.stepper.counters.pulses == 0
    assert summary["outcome"]["exit_code"] == 3


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_an_observation_that_slipped_through_non_finite_is_a_signal_invalid_stop_before_any_command(
        monkeypatch: pytest.MonkeyPatch, bad: float) -> None:
    import firmware_sim.tasks.control as control

    build = control.kinematic_observation
    armed = [False]

    def slipped(*a: object, **k: object) -> np.ndarray:
        obs = build(*a, **k)
        if armed[0]:
            obs = obs.copy()
            obs[0] = bad
        return obs

    monkeypatch.setattr(control, "kinematic_observation", slipped)
    with Wheelchair(QUICK) as w:
        commands = stepper_commands(w)
        w.firmware.start()
        w.kernel.run(until_us=1_500_000)
        before = len(commands)
        armed[0] = True
        w.kernel.run(until_us=1_700_000)
        (stop,) = [e for e in w.firmware.supervisor.events if e.cause is not StopCause.NONE]
    assert stop.cause is StopCause.SIGNAL_INVALID and stop.source is Node.COPROC
    assert "observation refused" in stop.detail and "NaN or infinite entries at indices [0]" in stop.detail
    assert len(commands) == before or all(t <= stop.time_us for t, _, _ in commands)
    assert not w.kernel.faults and all(t <= stop.time_us for t in w.stepper.pulse_times)


def test_an_inference_the_device_refuses_is_one_internal_fault_stop_naming_the_refusal() -> None:
    from neuromorphic_coproc import CommandError

    with Wheelchair(QUICK) as w:
        w.firmware.start()
        w.kernel.run(until_us=1_500_000)
        device = w.coproc.device

        def refuse(now_us: int) -> int:
            raise CommandError("start is not allowed in state busy (allowed: ready)")

        device.start = refuse  # type: ignore[method-assign]
        w.kernel.run(until_us=1_600_000)
        (stop,) = [e for e in w.firmware.supervisor.events if e.cause is not StopCause.NONE]
    assert stop.cause is StopCause.INTERNAL_FAULT and stop.source is Node.COPROC
    assert stop.detail == "coprocessor refused the inference: start is not allowed in state busy (allowed: ready)"
    assert not w.kernel.faults and all(t <= stop.time_us for t in w.stepper.pulse_times)


# ---------------------------------------------------------------------------------------------------------------
# what a validly signed image says about itself reaches the session record

_SHORT = replace(QUICK, exercise=replace(QUICK.exercise, repetitions=1))


@settings(max_examples=12, deadline=None)
@given(st.text(max_size=300))
def test_any_actor_name_in_a_signed_image_leaves_a_valid_session_record_after_the_steps(run: str) -> None:
    spec = SpikingActorSpec.random(5, 1, (16,), seed=0, neuron=NeuronKind.SLEAKY, T=8, tau=3, action_scale=24.0,
                                   action_bias=26.0).replace(metadata={"env": "NeuRehab/Kinematic-v0", "run": run})
    image = build_image(spec, Quantisation.INT8, KEY, calibration=np.zeros((4, 5), np.float32))
    with Wheelchair(_SHORT, image=image, trusted_keys=[KEY.public_key]) as w:
        w.run_session(seconds=0.3)
        info = close_session(w, summarise(w), started=STARTED)  # raised ValueError for a name with a newline
        tel = w.firmware.telemetry
        unsent = tel.unsent()
    assert unsent[-1]["kind"] == "session" and len(unsent) == tel.recorded + 1 and not tel.ram
    actor = info.get("actor")
    assert actor is None or (0 < len(actor) <= MAX_NAME and actor.isprintable())
    if run and run.isprintable() and len(run) <= MAX_NAME:
        assert actor == run  # a name that fits is kept as it is


def test_a_session_record_the_chair_cannot_send_still_leaves_the_steps_in_flash(monkeypatch: pytest.MonkeyPatch) -> None:
    import firmware_sim.session_record as session_record

    real = session_record.session_info
    monkeypatch.setattr(session_record, "session_info", lambda *a, **k: {**real(*a, **k), "repetitions": -1})
    with Wheelchair(QUICK) as w:
        w.run_session(seconds=1.55)  # the last 50 ms of steps are still in RAM when the session ends
        tel = w.firmware.telemetry
        assert tel.ram
        with pytest.raises(ValueError, match="field repetitions must be an integer"):
            session_record.close_session(w, summarise(w), started=STARTED)
        unsent = tel.unsent()
    assert not tel.ram and len(unsent) == tel.recorded and unsent[-1]["seq"] == tel.seq
