"""Safety, independent of the learned policy: each trigger stops the motion within one control period.

Every test runs the emulated wheelchair (shipped KENV actor, virtual time) into its first flexion, injects one
fault, and checks the same contract: the stop is recorded with its cause and source, the ProtectiveStop
frame is on the bus within one control period (KENV's shortest RL step, d_min = 2 ms) of the moment the
condition became visible to the firmware, the stepper issues no pulse after that frame and holds, the control
loop sends no further command, the exercise is in ``protective_stop``, and only an explicit reset leaves it.
"""

from __future__ import annotations

from dataclasses import replace

import can
import pytest

from envs.kinematic import KinematicConfig
from firmware_sim.config import ExerciseConfig, WheelchairConfig, load_exercise
from firmware_sim.frames import Frame, Node, Phase, StepperState, StopCause, decode, encode
from firmware_sim.nodes import CoprocFault, DriverFault, SensorFault
from firmware_sim.tasks.exercise import Outcome
from firmware_sim.wheelchair import Wheelchair

CONTROL_PERIOD_US = round(KinematicConfig().delay_min_ms * 1000)  # KENV's shortest RL step


class Watched:
    """A wheelchair in its first flexion plus a log of every frame on its bus (µs, frame, signals)."""

    def __init__(self, cfg: WheelchairConfig | None = None, run_to_us: int = 1_500_000) -> None:
        cfg = cfg or WheelchairConfig(exercise=load_exercise("shoulder-flexion-quick"))
        self.w = Wheelchair(cfg, seed=0)
        self.frames: list[tuple[int, Frame, dict]] = []
        self.w.bus.add_listener(self._log)
        self.w.firmware.start()
        self.run(run_to_us)
        assert self.w.firmware.exercise.phase is Phase.FLEXION

    def _log(self, msg: can.Message) -> None:
        try:
            frame, signals = decode(msg, check_range=False)
        except ValueError:
            return
        self.frames.append((round(msg.timestamp * 1e6), frame, signals))

    def run(self, until_us: int) -> None:
        self.w.kernel.run(until_us=until_us)

    def first(self, frame: Frame, after_us: int, pred=lambda s: True) -> int:
        return next(t for t, f, s in self.frames if f is frame and t >= after_us and pred(s))

    def close(self) -> None:
        self.w.close()


@pytest.fixture
def watched():
    made: list[Watched] = []

    def make(**kw) -> Watched:
        made.append(Watched(**kw))
        return made[-1]

    yield make
    for m in made:
        m.close()


def assert_protective_stop(m: Watched, cause: StopCause, source: Node, onset_us: int) -> None:
    w = m.w
    events = [e for e in w.firmware.supervisor.events if e.cause is not StopCause.NONE]
    assert len(events) == 1, events
    event = events[0]
    assert (event.cause, event.source) == (cause, source), event
    assert event.time_us >= onset_us
    t_stop = m.first(Frame.PROTECTIVE_STOP, onset_us, lambda s: s["StopActive"] == 1 and s["StopCause"] == cause)
    assert t_stop - onset_us <= CONTROL_PERIOD_US, (onset_us, event.time_us, t_stop)
    m.run(t_stop + 200_000)
    assert all(t <= t_stop for t in w.stepper.pulse_times), "the rotor moved after the stop frame"
    assert not [t for t, f, _ in m.frames if f is Frame.STEPPER_COMMAND and t > t_stop]
    assert w.stepper.state in (StepperState.STOPPED, StepperState.FAULT)
    ex = w.firmware.exercise
    assert ex.phase is Phase.PROTECTIVE_STOP
    assert ex.s.repetitions[-1].outcome is Outcome.PROTECTIVE_STOP and cause.name.lower() in ex.s.repetitions[-1].cause
    state = [s for t, f, s in m.frames if f is Frame.CONTROLLER_STATE and t > t_stop]
    assert state and state[-1]["Phase"] == Phase.PROTECTIVE_STOP and state[-1]["StopCause"] == cause


def test_force_above_the_limit(watched) -> None:
    m = watched()
    t0 = m.w.kernel.now
    m.w.sensors[1].inject(SensorFault.BIAS, bias_n=250.0)
    m.run(t0 + 20_000)
    onset = m.first(Frame.FORCE_BOTTOM, t0, lambda s: s["Force"] > 200.0)
    assert_protective_stop(m, StopCause.FORCE_LIMIT, Node.FORCE_BOTTOM, onset)


def test_stepper_stall(watched) -> None:
    m = watched()
    t0 = m.w.kernel.now
    m.w.stepper.inject(DriverFault.STALL)
    m.run(t0 + 100_000)
    onset = m.first(Frame.STEPPER_STATUS, t0, lambda s: s["StepperFault"] == 1)
    assert_protective_stop(m, StopCause.STEPPER_STALL, Node.STEPPER, onset)


def test_missed_step(watched) -> None:
    m = watched()
    t0 = m.w.kernel.now
    m.w.stepper.inject(DriverFault.MISSED_STEPS, count=1)
    m.run(t0 + 100_000)
    onset = m.first(Frame.STEPPER_STATUS, t0, lambda s: s["StepperFault"] == 2)
    assert_protective_stop(m, StopCause.MISSED_STEP, Node.STEPPER, onset)


def test_missed_sensor_deadline(watched) -> None:
    m = watched()
    t0 = m.w.kernel.now
    m.w.sensors[0].inject(SensorFault.STUCK)  # the ADC hangs; its heartbeat goes on
    m.run(t0 + 100_000)
    fw = m.w.cfg.firmware
    (event,) = m.w.firmware.supervisor.events
    # The deadline runs from the step the control loop waits on: at most one RL step (≤ d_max) after the fault.
    assert event.time_us - t0 <= 50_000 + fw.sample_settle_us + fw.sensor_deadline_us
    assert_protective_stop(m, StopCause.SENSOR_DEADLINE, Node.FORCE_TOP, event.time_us)


def test_missed_coprocessor_deadline(watched) -> None:
    m = watched()
    t0 = m.w.kernel.now
    m.w.coproc.inject(CoprocFault.HANG)
    m.run(t0 + 100_000)
    (event,) = m.w.firmware.supervisor.events
    assert f"within {m.w.cfg.firmware.coproc_deadline_us} µs" in event.detail
    assert_protective_stop(m, StopCause.COPROC_DEADLINE, Node.COPROC, event.time_us)


def test_nan_action(watched) -> None:
    m = watched()
    t0 = m.w.kernel.now
    m.w.coproc.inject(CoprocFault.NAN_OUTPUT)
    m.run(t0 + 100_000)
    (event,) = m.w.firmware.supervisor.events
    assert "nan" in event.detail
    assert_protective_stop(m, StopCause.SIGNAL_INVALID, Node.COPROC, event.time_us)


def test_out_of_range_signal(watched) -> None:
    m = watched()
    t0 = m.w.kernel.now
    bad = encode(Frame.FORCE_TOP, {"Force": 0.0, "SampleCounter": 0})
    bad.data = bytearray(b"\xff\x7f\x00\x00")  # Force raw 32767 → 327.67 N, outside the DBC's −300…300
    m.w.bus.inject(bad)
    m.run(t0 + 20_000)
    onset = m.first(Frame.FORCE_TOP, t0, lambda s: s["Force"] > 300.0)
    assert m.w.bus.counters.out_of_range == 1
    assert_protective_stop(m, StopCause.SIGNAL_INVALID, Node.FORCE_TOP, onset)


def test_lost_heartbeat(watched) -> None:
    m = watched()
    t0 = m.w.kernel.now
    m.w.coproc.inject(CoprocFault.SILENT)
    m.run(t0 + 600_000)
    last = max(t for t, f, _ in m.frames if f is Frame.HEARTBEAT_COPROC)
    onset = last + m.w.cfg.firmware.heartbeat_timeout_us
    assert_protective_stop(m, StopCause.HEARTBEAT_LOST, Node.COPROC, onset)


def test_recovery_only_by_an_explicit_reset(watched) -> None:
    m = watched()
    w = m.w
    w.sensors[0].inject(SensorFault.BIAS, bias_n=250.0)
    m.run(w.kernel.now + 300_000)
    assert w.firmware.exercise.phase is Phase.PROTECTIVE_STOP
    w.sensors[0].bias_n = 0.0  # the cause is gone, but the stop stays until the operator resets
    w.firmware.start()
    m.run(w.kernel.now + 500_000)
    assert w.firmware.exercise.phase is Phase.PROTECTIVE_STOP and w.firmware.supervisor.stopped
    pulses = len(w.stepper.pulse_times)
    t_reset = w.kernel.now
    w.send_reset()
    m.run(t_reset + 50_000)
    assert not w.firmware.supervisor.stopped and w.firmware.exercise.phase is Phase.IDLE
    assert m.first(Frame.PROTECTIVE_STOP, t_reset, lambda s: s["StopActive"] == 0)
    assert w.stepper.state is StepperState.IDLE and len(w.stepper.pulse_times) == pulses
    w.firmware.start()  # a new start homes the arm, then flexes again
    m.run(w.kernel.now + 3_000_000)
    assert [t.new for t in w.firmware.exercise.s.transitions][-2:] == [Phase.HOMING, Phase.FLEXION]
    assert w.stepper.pulse_times[-1] > t_reset


def test_malformed_and_unknown_frames_are_counted_and_survived(watched) -> None:
    m = watched()
    w = m.w
    junk = [
        can.Message(arbitration_id=0x7F0, data=b"\x01\x02", is_extended_id=False),  # not in the DBC
        can.Message(arbitration_id=Frame.FORCE_TOP.frame_id, data=b"\x01\x02\x03", is_extended_id=False),  # too short
        can.Message(arbitration_id=0x18FF0001, data=b"\x00" * 8, is_extended_id=True),  # extended id
        can.Message(arbitration_id=Frame.STEPPER_COMMAND.frame_id, is_remote_frame=True, dlc=7, is_extended_id=False),
    ]
    t0 = w.kernel.now
    for i in range(5):  # spread out (one every 5 ms): strays, not a flood (a burst stops: test_bus_flood_*)
        for j, msg in enumerate(junk):
            w.kernel.call_at(t0 + 5_000 * (4 * i + j), w.bus.inject, msg)
    position = w.firmware.readings.position
    m.run(w.kernel.now + 1_000_000)
    c = w.bus.counters
    assert (c.unknown_id, c.bad_length, c.bad_format) == (5, 5, 10)  # extended-id and remote frames: bad format
    assert not w.firmware.supervisor.events and not w.kernel.faults
    assert w.firmware.exercise.phase is Phase.FLEXION and w.firmware.readings.position > position


def test_a_repetition_that_misses_its_target_time_holds_then_lowers_under_control() -> None:
    ex = replace(load_exercise("shoulder-flexion-quick"), repetition_timeout_s=1.0, hold_s=0.5, lower_s=1.0)
    m = Watched(WheelchairConfig(exercise=ex), run_to_us=500_000)
    w = m.w
    try:
        m.run(1_600_000)
        (rep,) = w.firmware.exercise.s.repetitions
        assert rep.outcome is Outcome.TIMEOUT and "not reached within 1 s" in rep.cause
        assert 0 < rep.position < w.firmware.target_steps
        assert w.firmware.exercise.phase is Phase.EXTENSION
        m.run(4_000_000)
        hold_end = rep.end_us + 500_000
        assert not [t for t in w.stepper.pulse_times if rep.end_us + 1000 < t < hold_end]  # holds
        assert w.plant.position == 0 and w.firmware.exercise.s.session_complete  # then lowered to rest
        assert not w.firmware.supervisor.events  # ended safely, not by a protective stop
        assert w.plant.pulses == 2 * rep.position  # every step back down, none lost
    finally:
        m.close()


def test_stop_frame_is_the_highest_priority_frame() -> None:
    assert Frame.PROTECTIVE_STOP.frame_id == min(f.frame_id for f in Frame)
    assert ExerciseConfig().repetitions >= 1
