"""Patients at the edges of their profiles' ranges, given through the public API (a ``PatientProfile`` object).

Every parameter at its documented low or high end (efforts of ±30 N·m, resistance 30 N·m over the narrowest arc,
a 20 Hz sinusoid, a 0.1 s fatigue, ω_max 0.01 rad/s, jitter 0.9), for the KENV and the DENV plant. The plant's
forces must stay numbers; what they do to the session is the safety chain's to judge: a stop is one of the
force-side causes, in one line, with no step after it, never a kernel fault; the stepper's commands stay in the
mapping's bounds. A profile outside its ranges (NaN among them) is refused naming the key, before anything runs,
and leaves no CAN bus open.
"""

from __future__ import annotations

import gc
import logging
import math
from dataclasses import fields, replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.config import ConfigError
from envs.observation import DYNAMIC_OBS_HIGH, DYNAMIC_OBS_LOW
from envs.patients import PatientKind, PatientProfile
from firmware_sim.config import WheelchairConfig, load_exercise
from firmware_sim.frames import StopCause
from firmware_sim.plant import EnvKind
from firmware_sim.session_record import close_session
from firmware_sim.summary import summarise
from firmware_sim.wheelchair import Wheelchair
from neuromorphic_coproc import NeuronKind, Quantisation, SigningKey, SpikingActorSpec, build_image
from rtos import StopReason

QUICK = WheelchairConfig(exercise=load_exercise("shoulder-flexion-quick"))
KEY = SigningKey.generate()
FORCE_SIDE = {StopCause.FORCE_LIMIT, StopCause.SIGNAL_INVALID, StopCause.SENSOR_DEADLINE, StopCause.STEPPER_STALL}
NUMERIC = [f for f in fields(PatientProfile) if f.name != "kind"]


def _denv_image() -> bytes:
    spec = SpikingActorSpec.random(7, 1, (16,), seed=4, neuron=NeuronKind.SLEAKY, T=8, tau=3, action_scale=15.0,
                                   action_bias=15.0)
    low, high = DYNAMIC_OBS_LOW.astype(np.float64), DYNAMIC_OBS_HIGH.astype(np.float64)
    spec = spec.replace(obs_offset=((high + low) / 2).astype(np.float32), obs_scale=(2 / (high - low)).astype(np.float32),
                        metadata={"env": "NeuRehab/Dynamic-v0", "run": "untrained"})
    return build_image(spec, Quantisation.INT8, KEY, calibration=np.zeros((4, 7), np.float32))


DENV_IMAGE = _denv_image()


@st.composite
def edge_profiles(draw: st.DrawFn) -> PatientProfile:
    values = {}
    for f in NUMERIC:
        low, high = f.metadata["low"], f.metadata["high"]
        values[f.name] = draw(st.sampled_from([low, high, f.default]))
    if values["resistance_end_rad"] <= values["resistance_start_rad"]:  # the narrowest arc the profile allows
        values["resistance_start_rad"] = min(values["resistance_start_rad"], math.pi - 0.01)
        values["resistance_end_rad"] = values["resistance_start_rad"] + 0.01
    return PatientProfile(kind=draw(st.sampled_from(list(PatientKind))), **values)


@settings(max_examples=10, deadline=None)
@given(edge_profiles(), st.sampled_from(list(EnvKind)))
def test_a_patient_at_the_edges_of_the_ranges_is_judged_by_the_safety_chain_never_a_fault(
        profile: PatientProfile, kind: EnvKind) -> None:
    image = DENV_IMAGE if kind is EnvKind.DYNAMIC else None
    with Wheelchair(replace(QUICK, patient=profile), image=image, trusted_keys=[KEY.public_key]) as w:
        assert w.kind is kind
        report = w.run_session(seconds=2.0)
        summary = summarise(w)
        close_session(w, summary, started="2026-12-24T09:30:00Z")
        stops = [e for e in w.firmware.supervisor.events if e.cause is not StopCause.NONE and not e.during_stop]
        records = w.firmware.telemetry.steps
    assert report.reason is StopReason.UNTIL and not w.kernel.faults, report.message
    for e in stops:
        assert e.cause in FORCE_SIDE and "\n" not in e.detail, e
        assert all(t <= e.time_us for t in w.stepper.pulse_times)
    for r in records:
        assert math.isfinite(r.force_top_n) and math.isfinite(r.force_bottom_n)
        if kind is EnvKind.KINEMATIC:
            assert r.command[0] == 1 and 2_000 <= r.command[1] <= 50_000


@pytest.mark.parametrize("change,key", [({"effort_nm": float("nan")}, "effort_nm"), ({"effort_nm": 31.0}, "effort_nm"),
                                        ({"omega_max_rad_s": 0.0}, "omega_max_rad_s"),
                                        ({"fatigue_time_s": float("inf")}, "fatigue_time_s")])
def test_a_profile_outside_its_ranges_is_refused_naming_the_key_and_leaves_no_bus_open(
        change: dict, key: str, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="can"):
        with pytest.raises(ConfigError, match=f"config key '{key}'"):
            Wheelchair(replace(QUICK, patient=PatientProfile(**change)))
        gc.collect()
    assert "not properly shut down" not in caplog.text
