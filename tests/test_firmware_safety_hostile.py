"""Safety against a hostile bus: short spikes, impossible values, spoofed releases, runaway drivers, floods.

Each test names its hazard (docs/safety.md's table). Frames are injected through the interfaces a bench tool
uses: :meth:`CanBus.inject` (a node on this bus: it arbitrates) and :meth:`CanBus.receive_external` (a frame
read from the wire, as from another process on a ``remote`` or ``socketcan`` bus).
"""

from __future__ import annotations

import math
from dataclasses import replace

import can
import pytest

from firmware_sim.config import WheelchairConfig, load_exercise
from firmware_sim.frames import Frame, Node, Phase, StepperState, StopCause, encode
from firmware_sim.nodes import DriverFault, SensorFault
from tests.test_firmware_safety import CONTROL_PERIOD_US, Watched, watched  # noqa: F401  (fixture)


def _stops(m: Watched) -> list:
    return [e for e in m.w.firmware.supervisor.events if e.cause is not StopCause.NONE and not e.during_stop]


def _recorded(m: Watched) -> dict[StopCause, object]:
    return {e.cause: e for e in m.w.firmware.supervisor.events if e.during_stop}


def _force(frame: Frame, value: float, counter: int = 0) -> can.Message:
    return encode(frame, {"Force": value, "SampleCounter": counter})


def _no_pulse_after(m: Watched, t_us: int) -> None:
    assert all(t <= t_us for t in m.w.stepper.pulse_times), "the rotor moved after the trip"


# ------------------------------------------------------------------------------------------- force samples

def test_hazard_over_force_a_spike_overwritten_before_the_next_pass_still_stops(watched) -> None:
    """One 250 N sample from the wire, overwritten by the genuine sensor before the supervisor's next pass."""
    m = watched()
    w = m.w
    t0 = w.kernel.now
    m.run(t0 + 10_000)
    # the next genuine ForceTop arrival, and a spike read from the wire just before it
    genuine = [t for t, f, _ in m.frames if f is Frame.FORCE_TOP and t > t0]
    t_next = genuine[-1] + w.cfg.sensors.period_us
    w.kernel.call_at(t_next - 40, w.bus.receive_external, _force(Frame.FORCE_TOP, 250.0, 7))
    m.run(t_next + 5_000)
    (stop,) = _stops(m)
    assert (stop.cause, stop.source) == (StopCause.FORCE_LIMIT, Node.FORCE_TOP)
    assert "250.00 N > limit 200 N" in stop.detail
    top_at_stop = [s["Force"] for t, f, s in m.frames if f is Frame.FORCE_TOP and t_next - 40 < t <= stop.time_us]
    assert top_at_stop and all(v < 200.0 for v in top_at_stop), "the spike was overwritten before the pass"
    assert stop.time_us - (t_next - 40) <= w.cfg.firmware.safety_period_us + 100
    _no_pulse_after(m, stop.time_us)


def test_hazard_over_force_three_injected_spikes_are_stopped_on_the_remote_path(watched) -> None:
    m = watched()
    w = m.w
    t0 = w.kernel.now
    for i in range(3):
        w.bus.receive_external(_force(Frame.FORCE_TOP, 250.0, i))
    m.run(t0 + 20_000)
    (stop,) = _stops(m)
    assert stop.cause is StopCause.FORCE_LIMIT and "250.00" in stop.detail
    assert stop.time_us - t0 <= w.cfg.firmware.safety_period_us + 100  # the next pass, after the RX task
    _no_pulse_after(m, stop.time_us)
    assert w.firmware.exercise.phase is Phase.PROTECTIVE_STOP


@pytest.mark.parametrize("value, words", [(-250.0, "-250.00 N is physically impossible"),
                                          (-0.5, "-0.50 N is physically impossible")])
def test_hazard_nan_or_impossible_force_a_negative_cuff_force_stops_naming_the_value(watched, value, words) -> None:
    m = watched()
    w = m.w
    t0 = w.kernel.now
    w.bus.inject(_force(Frame.FORCE_BOTTOM, value, 3))
    m.run(t0 + 20_000)
    (stop,) = _stops(m)
    assert (stop.cause, stop.source) == (StopCause.SIGNAL_INVALID, Node.FORCE_BOTTOM)
    assert words in stop.detail and "check the FORCE_BOTTOM sensor" in stop.detail
    _no_pulse_after(m, stop.time_us)


def test_hazard_nan_or_impossible_force_above_the_sensors_full_scale(watched) -> None:
    cfg = WheelchairConfig(exercise=load_exercise("shoulder-flexion-quick"))
    cfg = replace(cfg, sensors=replace(cfg.sensors, full_scale_n=250.0))
    m = watched(cfg=cfg)
    t0 = m.w.kernel.now
    m.w.bus.inject(_force(Frame.FORCE_TOP, 280.0, 3))
    m.run(t0 + 20_000)
    (stop,) = _stops(m)
    assert stop.cause is StopCause.SIGNAL_INVALID and "280.00 N is above the sensor's full scale" in stop.detail


def test_hazard_nan_or_impossible_force_a_nan_sample_stops_naming_it(watched) -> None:
    """A NaN cannot travel in the DBC's integer Force signal; a reading that is one anyway is judged too."""
    m = watched()
    w = m.w
    w.firmware.readings.force_windows[Node.FORCE_TOP].add(math.nan, w.kernel.now)
    m.run(w.kernel.now + 5_000)
    (stop,) = _stops(m)
    assert stop.cause is StopCause.SIGNAL_INVALID and "nan" in stop.detail


def test_hazard_spoofed_sensor_a_repeated_sample_counter_is_a_second_sender(watched) -> None:
    m = watched()
    w = m.w
    last = w.firmware.readings.last_counter[Frame.FORCE_TOP]
    w.bus.receive_external(_force(Frame.FORCE_TOP, 10.0, last))  # plausible value, but the counter repeats
    m.run(w.kernel.now + 5_000)
    (stop,) = _stops(m)
    assert (stop.cause, stop.source) == (StopCause.SPOOFED_FRAME, Node.FORCE_TOP)
    assert f"SampleCounter {last} after {last}" in stop.detail


def test_hazard_lost_sensor_a_hung_adc_stops_the_chair_outside_flexion_too(watched) -> None:
    """A hung ADC (heartbeat goes on) during the extension, a firmware trajectory that waits for no sample."""
    m = watched()
    w = m.w
    for _ in range(300):  # bounded: the quick exercise's flexion takes about 8 s
        if w.firmware.exercise.phase is Phase.EXTENSION:
            break
        m.run(w.kernel.now + 100_000)
    assert w.firmware.exercise.phase is Phase.EXTENSION
    w.sensors[1].inject(SensorFault.STUCK)
    m.run(w.kernel.now + 50_000)
    (stop,) = _stops(m)
    assert (stop.cause, stop.source) == (StopCause.SENSOR_DEADLINE, Node.FORCE_BOTTOM) and stop.phase is Phase.EXTENSION
    last = max(t for t, f, _ in m.frames if f is Frame.FORCE_BOTTOM)
    assert stop.time_us - last <= w.cfg.firmware.sensor_deadline_us + w.cfg.firmware.safety_period_us
    _no_pulse_after(m, stop.time_us)


# ------------------------------------------------------------------------------------ the latch and motion

def test_hazard_spoofed_release_stop_active_0_and_a_command_move_nothing(watched) -> None:
    """The issue's attack: after a 250 N trip, ProtectiveStop{StopActive 0} then StepperCommand{50 steps}."""
    m = watched()
    w = m.w
    w.sensors[0].inject(SensorFault.BIAS, bias_n=250.0)
    m.run(w.kernel.now + 20_000)
    (stop,) = _stops(m)
    w.sensors[0].bias_n = 0.0
    pulses = len(w.stepper.pulse_times)
    w.bus.inject(encode(Frame.PROTECTIVE_STOP, {"StopActive": 0, "StopCause": 0, "StopSource": 0, "StopCounter": 9}))
    w.bus.inject(encode(Frame.STEPPER_COMMAND, {"StepDelay": 2000, "StepCount": 50, "StepDirection": 0,
                                                "CommandCounter": 77}))
    m.run(w.kernel.now + 300_000)
    assert len(w.stepper.pulse_times) == pulses and w.stepper.state is StepperState.STOPPED
    assert w.firmware.supervisor.stopped and not w.enable.high
    assert StopCause.SPOOFED_FRAME in _recorded(m)  # frames on the controller's own identifiers, from elsewhere
    # the documented way out still works: reset, then start
    t_reset = w.kernel.now
    w.send_reset()
    m.run(t_reset + 50_000)
    assert not w.firmware.supervisor.stopped and w.enable.high and w.firmware.exercise.phase is Phase.IDLE
    w.firmware.start()
    m.run(w.kernel.now + 3_000_000)
    assert w.stepper.pulse_times[-1] > t_reset


def test_hazard_runaway_motion_a_driver_that_moves_during_a_stop_is_a_recorded_fault(watched) -> None:
    m = watched()
    w = m.w
    w.stepper.inject(DriverFault.RUNAWAY)  # ignores the stop frame and the enable line
    w.sensors[1].inject(SensorFault.BIAS, bias_n=250.0)
    m.run(w.kernel.now + 20_000)
    (stop,) = _stops(m)
    m.run(stop.time_us + 100_000)
    # The KENV step in flight at the trip is made 16 ms after it, the enable line low: motion while stopped,
    # recorded as soon as the driver reports the new position (this test once called it "standing still").
    (late,) = [t for t in w.stepper.pulse_times if t > stop.time_us]
    motion = _recorded(m)[StopCause.MOTION_WHILE_STOPPED]
    assert motion.source is Node.STEPPER and "without ever reporting a standstill" in motion.detail
    assert late < motion.time_us <= late + 2 * w.cfg.firmware.safety_period_us
    assert w.firmware.exercise.phase is Phase.FAULT
    w.bus.inject(encode(Frame.STEPPER_COMMAND, {"StepDelay": 2000, "StepCount": 50, "StepDirection": 0,
                                                "CommandCounter": 78}))
    m.run(w.kernel.now + 300_000)
    assert len(w.stepper.pulse_times) > 60 and _recorded(m)[StopCause.MOTION_WHILE_STOPPED] is motion  # once
    assert w.firmware.exercise.phase is Phase.FAULT


def test_hazard_spoofed_release_a_reset_that_fails_its_e2e_check_resets_nothing(watched) -> None:
    m = watched()
    w = m.w
    w.sensors[0].inject(SensorFault.BIAS, bias_n=250.0)
    m.run(w.kernel.now + 20_000)
    (stop,) = _stops(m)
    w.sensors[0].bias_n = 0.0
    forged = can.Message(arbitration_id=Frame.RESET_COMMAND.frame_id, data=b"\x01\x01\x00", is_extended_id=False)
    w.bus.inject(forged)  # clear_stop, but the CRC byte is wrong
    m.run(w.kernel.now + 100_000)
    assert w.firmware.supervisor.stopped and not w.enable.high and w.stepper.state is StepperState.STOPPED
    e2e = _recorded(m)[StopCause.E2E_ERROR]
    assert e2e.source is Node.OPERATOR and "fails its end-to-end check" in e2e.detail
    assert w.bus.counters.e2e_errors == 1
    w.send_reset()  # the operator's own reset carries its CRC
    m.run(w.kernel.now + 50_000)
    assert not w.firmware.supervisor.stopped and w.enable.high


def test_hazard_corrupt_frame_a_reset_with_a_bad_crc_while_running_is_a_stop(watched) -> None:
    m = watched()
    w = m.w
    w.bus.receive_external(can.Message(arbitration_id=Frame.RESET_COMMAND.frame_id, data=b"\x02\x05\xff",
                                       is_extended_id=False))
    m.run(w.kernel.now + 5_000)
    (stop,) = _stops(m)
    assert stop.cause is StopCause.E2E_ERROR and "ResetCommand (0x020) fails its end-to-end check" in stop.detail
    _no_pulse_after(m, stop.time_us)


def test_hazard_spoofed_release_a_replayed_reset_is_not_applied(watched) -> None:
    """The reset's alive counter: a repeat of the last accepted ResetCounter (a recorded and replayed frame)."""
    m = watched()
    w = m.w
    reset = encode(Frame.RESET_COMMAND, {"ResetAction": 1, "ResetCounter": 40})
    w.sensors[0].inject(SensorFault.BIAS, bias_n=250.0)
    m.run(w.kernel.now + 20_000)
    w.sensors[0].bias_n = 0.0
    w.bus.receive_external(reset)
    m.run(w.kernel.now + 20_000)
    assert not w.firmware.supervisor.stopped  # the genuine reset
    w.sensors[0].bias_n = 250.0
    m.run(w.kernel.now + 20_000)
    assert w.firmware.supervisor.stopped
    w.sensors[0].bias_n = 0.0
    w.bus.receive_external(encode(Frame.RESET_COMMAND, {"ResetAction": 1, "ResetCounter": 40}))  # the replay
    m.run(w.kernel.now + 50_000)
    assert w.firmware.supervisor.stopped and not w.enable.high
    spoof = _recorded(m)[StopCause.SPOOFED_FRAME]
    assert "ResetCounter 40 after 40: a replayed reset" in spoof.detail
    w.bus.receive_external(encode(Frame.RESET_COMMAND, {"ResetAction": 1, "ResetCounter": 3}))  # any other counter
    m.run(w.kernel.now + 20_000)
    assert not w.firmware.supervisor.stopped


# ----------------------------------------------------------------------------------------------- the bus

def test_hazard_bus_flood_at_0x001_the_motor_stops_locally_and_the_flood_is_named(watched) -> None:
    """A flood below 0x010 wins every arbitration, as on real CAN: the line stops the motor, the monitor names it."""
    m = watched()
    w = m.w
    t0 = w.kernel.now
    flood = can.Message(arbitration_id=0x001, data=b"\x00" * 8, is_extended_id=False)
    for _ in range(3000):
        w.bus.inject(flood)
    m.run(t0 + 100_000)
    (stop,) = _stops(m)
    assert stop.cause is StopCause.BUS_FLOOD and "0x1" in stop.detail and "babbling" in stop.detail
    window = w.cfg.safety.flood_window_us
    assert stop.time_us - t0 <= window + w.cfg.firmware.safety_period_us
    assert not w.enable.high
    _no_pulse_after(m, stop.time_us)
    assert StopCause.STOP_NOT_SENT in _recorded(m)  # the frame waits for the flood: the line did the stopping
    m.run(t0 + 1_500_000)
    t_frame = m.first(Frame.PROTECTIVE_STOP, stop.time_us, lambda s: s["StopActive"] == 1)
    assert t_frame > t0 + 3000 * 100  # only after the flood (≥ 100 µs a frame)
    _no_pulse_after(m, stop.time_us)


def test_hazard_spoofed_release_a_flood_of_stop_active_0_frames_does_not_delay_the_stop(watched) -> None:
    m = watched()
    w = m.w
    t0 = w.kernel.now
    spoof = encode(Frame.PROTECTIVE_STOP, {"StopActive": 0, "StopCause": 0, "StopSource": 0, "StopCounter": 0})
    for _ in range(3000):
        w.bus.inject(spoof)
    m.run(t0 + 50_000)
    (stop,) = _stops(m)
    assert stop.cause is StopCause.SPOOFED_FRAME and "ARM_CTRL did not send" in stop.detail
    # one sender's backlog delays another node's equal-identifier frame by at most one of its frames
    t_frame = m.first(Frame.PROTECTIVE_STOP, stop.time_us, lambda s: s["StopActive"] == 1)
    assert t_frame - stop.time_us <= CONTROL_PERIOD_US
    _no_pulse_after(m, stop.time_us)


def test_hazard_bus_flood_a_burst_of_unknown_identifiers(watched) -> None:
    m = watched()
    w = m.w
    t0 = w.kernel.now
    for i in range(40):
        w.bus.inject(can.Message(arbitration_id=0x7E0 + (i % 8), data=b"\x01", is_extended_id=False))
    m.run(t0 + 30_000)
    (stop,) = _stops(m)
    assert stop.cause is StopCause.BUS_FLOOD and "identifiers the DBC does not define" in stop.detail
    _no_pulse_after(m, stop.time_us)


def test_hazard_fuzz_10000_hostile_frames_no_crash_and_no_motion_while_stopped(watched) -> None:
    """10 000 frames — fuzz on every identifier, a flood at 0x001, spoofed releases and commands, some read from
    the wire — with the operator resetting and restarting every 0.5 s: no task or hardware model raises, and
    the rotor never moves while the supervisor is stopped (each pulse is checked the instant it happens)."""
    m = watched()
    w = m.w
    rng = __import__("random").Random(24)
    sup = w.firmware.supervisor
    moved_while_stopped: list[int] = []
    pulse = w.plant.on_pulse

    def watched_pulse(direction: int, t_us: int, interval_us: int) -> None:
        if sup.stopped or not w.enable.high:
            moved_while_stopped.append(t_us)
        pulse(direction, t_us, interval_us)

    w.plant.on_pulse = watched_pulse  # type: ignore[method-assign]
    t0 = w.kernel.now
    sent = [0]

    def send(how, msg: can.Message) -> None:
        sent[0] += 1
        how(msg)

    def fuzz() -> can.Message:
        fid = rng.choice([rng.randrange(0x800), *(f.frame_id for f in Frame)])
        return can.Message(arbitration_id=fid, data=bytes(rng.randrange(256) for _ in range(rng.randrange(9))),
                           is_extended_id=False)

    for i in range(5000):  # fuzz, spread over 5 s
        w.kernel.call_at(t0 + 1000 * i, send, w.bus.inject, fuzz())
    for i in range(1000):  # fuzz read from the wire (another process)
        w.kernel.call_at(t0 + 4000 * i + 500, send, w.bus.receive_external, fuzz())
    flood = can.Message(arbitration_id=0x001, data=b"\xff" * 8, is_extended_id=False)
    w.kernel.call_at(t0 + 1_200_000, lambda: [send(w.bus.inject, flood) for _ in range(3000)])
    release = encode(Frame.PROTECTIVE_STOP, {"StopActive": 0, "StopCause": 0, "StopSource": 0, "StopCounter": 1})
    move = encode(Frame.STEPPER_COMMAND, {"StepDelay": 1000, "StepCount": 200, "StepDirection": 0, "CommandCounter": 5})
    for i in range(1000):
        w.kernel.call_at(t0 + 2_500_000 + 1000 * i, send, w.bus.inject, release if i % 2 else move)
    for k in range(10):  # the operator: reset and start again, every 0.5 s
        w.kernel.call_at(t0 + 500_000 * (k + 1), w.send_reset)
        w.kernel.call_at(t0 + 500_000 * (k + 1) + 50_000, w.firmware.start)
    m.run(t0 + 6_000_000)
    assert sent[0] >= 10_000
    assert not w.kernel.faults, w.kernel.faults
    assert not moved_while_stopped, moved_while_stopped[:5]
    resets = [e.time_us for e in sup.events if e.cause is StopCause.NONE]
    assert resets and any(t > resets[0] for t in w.stepper.pulse_times)  # it did move between the stops
    causes = {e.cause for e in sup.events}
    assert {StopCause.BUS_FLOOD, StopCause.SPOOFED_FRAME} <= causes  # the hostile traffic was noticed


def test_the_reaction_time_benchmark_runs_on_a_tiny_budget(capsys) -> None:
    from benchmarks.safety_reaction import main as bench

    assert bench(["--triggers", "force_spike,spoofed_release", "--after-s", "0.05", "--results", "none"]) == 0
    out = capsys.readouterr().out
    assert "force_spike      force_limit" in out and "pulses after trip 0  ok" in out and "MISSES" not in out
