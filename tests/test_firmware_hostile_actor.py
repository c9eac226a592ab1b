"""A validly signed actor whose network misbehaves, run on the emulated wheelchair.

The images are built with the project's own builder and a throwaway key, with the extremes a broken export or a
diverged training run can produce: weights near float32's largest value (products overflow to ±inf, inf − inf is
NaN), action scale and bias at ±1e38 or 0, observation scale 0 or 1e38 — on KENV and DENV actors, float32 and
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

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.observation import MINIMUM_JERK_PEAK
from firmware_sim.config import WheelchairConfig, load_exercise
from firmware_sim.frames import Frame, Phase, StopCause, decode
from firmware_sim.plant import EnvKind
from firmware_sim.session_record import close_session
from firmware_sim.summary import summarise
from firmware_sim.wheelchair import Wheelchair
from neuromorphic_coproc import NeuronKind, Quantisation, SigningKey, SpikingActorSpec, build_image
from neuromorphic_coproc.network import HiddenLayer
from rtos import StopReason

QUICK = WheelchairConfig(exercise=load_exercise("shoulder-flexion-quick"))
KEY = SigningKey.generate()
ENVS = {EnvKind.KINEMATIC: ("NeuRehab/Kinematic-v0", 5), EnvKind.DYNAMIC: ("NeuRehab/Dynamic-v0", 7)}
STARTED = "2026-12-24T09:30:00Z"
HUGE = float(np.finfo(np.float32).max) / 4

extreme = st.sampled_from([0.0, 1e-30, 1.0, -1.0, 30.0, -30.0, 1e5, -1e5, 1e38, -1e38, HUGE, -HUGE])


@st.composite
def hostile_images(draw: st.DrawFn) -> tuple[EnvKind, bytes, dict[str, float]]:
    kind = draw(st.sampled_from(list(EnvKind)))
    env_id, obs_dim = ENVS[kind]
    quant = draw(st.sampled_from([Quantisation.FLOAT32, Quantisation.INT8]))
    spec = SpikingActorSpec.random(obs_dim, 1, (16,), seed=draw(st.integers(0, 3)), neuron=NeuronKind.SLEAKY, T=8,
                                   tau=3).replace(metadata={"env": env_id, "run": "hostile"})
    knobs = {"action_scale": draw(extreme), "action_bias": draw(extreme)}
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


def _commands(w: Wheelchair) -> list[tuple[int, dict, Phase]]:
    """Every StepperCommand on the bus: (µs, signals, the exercise's phase when it ended)."""
    seen: list[tuple[int, dict, Phase]] = []

    def log(msg) -> None:
        try:
            frame, signals = decode(msg, check_range=False)
        except ValueError:
            return
        if frame is Frame.STEPPER_COMMAND:
            seen.append((round(msg.timestamp * 1e6), signals, w.firmware.exercise.phase))

    w.bus.add_listener(log)
    return seen


@settings(max_examples=24, deadline=None)
@given(hostile_images())
def test_a_hostile_actor_never_commands_outside_the_mappings_bounds(case: tuple[EnvKind, bytes, dict]) -> None:
    kind, image, knobs = case
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # a numpy overflow warning would be a traceback under -W error
        with Wheelchair(QUICK, image=image, trusted_keys=[KEY.public_key], profile="reference-fp32") as w:
            assert w.kind is kind and not w.actor_reason, w.actor_reason
            commands = _commands(w)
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
