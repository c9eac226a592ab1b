"""Faults from inside the chair: a firmware task or a hardware model that raises, a broken load cell, Ctrl-C.

Whatever raises — the supervisor's own pass, the control task's inference, the telemetry task, the exercise
task, an ADC, the stepper's pulse generator — the contract is the one a controller's fault handler keeps: the
drive's enable line drops at the instant of the fault (not when some harness notices the kernel stopped), one
``internal_fault`` stop names what raised, the rotor makes no step after it even if the kernel is run on, the
summary names the fault in one line, and the session's telemetry is still written to flash.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest

from firmware_sim.config import WheelchairConfig, load_exercise
from firmware_sim.flash import FlashError, RamFlash
from firmware_sim.frames import Node, Phase, StopCause
from firmware_sim.nodes import DriverFault, SensorFault
from firmware_sim.session_record import close_session
from firmware_sim.summary import summarise, text
from firmware_sim.wheelchair import Wheelchair
from rtos import Charge, StopReason

QUICK = WheelchairConfig(exercise=load_exercise("shoulder-flexion-quick"))
IN_FLEXION_US = 1_500_000  # the quick exercise is in its first flexion by then
STARTED = "2026-12-24T09:30:00Z"


class Boom(RuntimeError):
    """The injected bug."""


def _raise_once(obj: Any, attr: str) -> Callable[[], None]:
    """Make ``obj.attr`` raise :class:`Boom` on its next call (then behave again); returns the arming call."""
    orig = getattr(obj, attr)
    armed = [False]

    def wrapper(*a: Any, **k: Any) -> Any:
        if armed[0]:
            armed[0] = False
            raise Boom(f"{attr} broke")
        return orig(*a, **k)

    setattr(obj, attr, wrapper)
    return lambda: armed.__setitem__(0, True)


# what raises → (object holding the call, attribute, the source the kernel names)
FAULTS: dict[str, tuple[Callable[[Wheelchair], Any], str, str]] = {
    "supervisor pass": (lambda w: w.firmware.readings, "take_window", "safety"),
    "inference": (lambda w: w.coproc.device, "start", "control"),
    "telemetry task": (lambda w: w.firmware.telemetry, "task", "telemetry"),
    "exercise task": (lambda w: w.firmware.exercise, "tick", "exercise"),
    "adc": (lambda w: w.plant, "forces", "timer:adc-FORCE_TOP"),
    "pulse generator": (lambda w: w.plant, "on_pulse", "timer:stepper-pulse"),
}


@pytest.mark.parametrize("what", list(FAULTS))
def test_a_fault_anywhere_drops_the_enable_at_its_instant_and_nothing_moves_after_it(what: str) -> None:
    holder, attr, source = FAULTS[what]
    with Wheelchair(QUICK) as w:
        arm = _raise_once(holder(w), attr)
        w.firmware.start()
        w.kernel.run(until_us=IN_FLEXION_US)
        assert w.firmware.exercise.phase is Phase.FLEXION
        arm()
        report = w.kernel.run(until_us=IN_FLEXION_US + 200_000)  # the kernel itself, no session harness
        assert report.reason is StopReason.FAULT
        (fault,) = w.kernel.faults
        assert fault.source == source and fault.exception == "Boom"
        t_fault = fault.time_us
        sup = w.firmware.supervisor
        assert not w.enable.high and w.enable.dropped_at_us == t_fault
        (stop,) = [e for e in sup.events if e.cause is not StopCause.NONE]
        assert stop.cause is StopCause.INTERNAL_FAULT and stop.time_us == t_fault
        assert source.removeprefix("timer:") in stop.detail and "Boom" in stop.detail and "broke" in stop.detail
        w.kernel.run(until_us=t_fault + 500_000)  # a harness that runs the kernel on after the fault
        assert all(t <= t_fault for t in w.stepper.pulse_times), "the rotor moved after the fault"
        assert [e.cause for e in sup.events if e.cause is not StopCause.NONE] == [StopCause.INTERNAL_FAULT]
        summary = summarise(w)
        close_session(w, summary, started=STARTED)
        unsent = w.firmware.telemetry.unsent()
    assert summary["outcome"]["name"] == "fault" and summary["outcome"]["exit_code"] == 5
    assert not summary["safety"]["enable_line_high"]
    assert unsent[-1]["kind"] == "session" and len(unsent) == w.firmware.telemetry.recorded + 1


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
def test_a_load_cell_model_giving_a_non_number_is_a_fault_naming_it_not_an_adc_crash(value: float) -> None:
    with Wheelchair(QUICK) as w:
        forces = w.plant.forces
        armed = [False]
        w.plant.forces = lambda t: (value, forces(t)[1]) if armed[0] else forces(t)  # type: ignore[method-assign]
        w.firmware.start()
        w.kernel.run(until_us=IN_FLEXION_US)
        armed[0] = True
        w.kernel.run(until_us=IN_FLEXION_US + 100_000)
        (fault,) = w.kernel.faults
        (stop,) = [e for e in w.firmware.supervisor.events if e.cause is not StopCause.NONE]
        summary = summarise(w)
    assert fault.source == "timer:adc-FORCE_TOP" and repr(value) in fault.message and "FORCE_TOP" in fault.message
    assert "cannot convert" not in fault.message  # was: "cannot convert float NaN to integer"
    assert stop.cause is StopCause.INTERNAL_FAULT and stop.time_us == fault.time_us and not w.enable.high
    assert summary["outcome"]["exit_code"] == 5 and repr(value) in summary["outcome"]["reason"]


@pytest.mark.parametrize("bias", [float("nan"), float("inf")])
def test_a_non_finite_injected_bias_is_refused_naming_it(bias: float) -> None:
    with Wheelchair(QUICK) as w:
        with pytest.raises(ValueError, match=f"bias_n = {bias!r} N is not a finite force"):
            w.sensors[0].inject(SensorFault.BIAS, bias)
        assert w.sensors[0].bias_n == 0.0


# ---------------------------------------------------------------------------------------------------------------
# a sensor that fails at the worst instant: during the extension (the firmware's own move), and during a stop

IN_EXTENSION_US = 7_500_000  # the quick exercise lowers the arm from 6.86 s to 8.86 s (seed 0)


@pytest.mark.parametrize("fault", [SensorFault.STUCK, SensorFault.SILENT])
@pytest.mark.parametrize("sensor", [0, 1])
def test_a_sensor_lost_during_the_extension_stops_the_move_within_the_sensor_deadline(fault: SensorFault,
                                                                                    sensor: int) -> None:
    with Wheelchair(QUICK) as w:
        w.firmware.start()
        w.kernel.run(until_us=IN_EXTENSION_US)
        assert w.firmware.exercise.phase is Phase.EXTENSION
        node = w.sensors[sensor]
        w.kernel.run(until_us=w.kernel.now + 1)
        node.inject(fault)
        w.kernel.run(until_us=IN_EXTENSION_US + 100_000)
        r = w.firmware.readings
        last_rx = r.force_top_us if node.node is Node.FORCE_TOP else r.force_bottom_us  # its last sample's arrival
        (stop,) = [e for e in w.firmware.supervisor.events if e.cause is not StopCause.NONE]
        fw = w.cfg.firmware
    assert stop.cause is StopCause.SENSOR_DEADLINE and stop.source is node.node
    # the first supervisor pass after the deadline ran out, plus the pass's own CPU time
    assert stop.time_us <= last_rx + fw.sensor_deadline_us + fw.safety_period_us + fw.costs.safety_check_us
    assert all(t <= stop.time_us for t in w.stepper.pulse_times) and not w.enable.high
    assert not w.kernel.faults and w.firmware.exercise.phase is Phase.PROTECTIVE_STOP


@pytest.mark.parametrize("fault", [SensorFault.STUCK, SensorFault.SILENT, SensorFault.BIAS])
def test_a_sensor_that_fails_during_a_stop_trips_again_right_after_the_reset(fault: SensorFault) -> None:
    with Wheelchair(QUICK) as w:
        w.firmware.start()
        w.kernel.run(until_us=IN_FLEXION_US)
        w.sensors[1].inject(SensorFault.BIAS, 250.0)  # the first stop: over-force on the bottom cuff
        w.kernel.run(until_us=IN_FLEXION_US + 20_000)
        sup = w.firmware.supervisor
        assert sup.stopped and sup.cause is StopCause.FORCE_LIMIT
        w.sensors[1].bias_n = 0.0
        w.sensors[0].inject(fault, 250.0)  # the top sensor fails while the chair is stopped
        w.kernel.run(until_us=IN_FLEXION_US + 60_000)
        w.send_reset()
        reset_sent = w.kernel.now
        w.kernel.run(until_us=reset_sent + 100_000)
        stops = [e for e in sup.events if e.cause is not StopCause.NONE and not e.during_stop]
        fw = w.cfg.firmware
        cleared = next(e.time_us for e in sup.events if e.cause is StopCause.NONE)
    assert [e.cause for e in stops][0] is StopCause.FORCE_LIMIT and len(stops) == 2, stops
    again = stops[1]
    want = StopCause.FORCE_LIMIT if fault is SensorFault.BIAS else StopCause.SENSOR_DEADLINE
    assert again.cause is want and again.source is Node.FORCE_TOP
    assert again.time_us <= cleared + fw.sensor_deadline_us + fw.safety_period_us + fw.costs.safety_check_us
    assert all(t <= stops[0].time_us for t in w.stepper.pulse_times)  # no step between the reset and the new stop


# ---------------------------------------------------------------------------------------------------------------
# Ctrl-C: at each phase, and in the middle of a telemetry write

def _ctrl_c() -> None:
    raise KeyboardInterrupt


def _interrupted_session(w: Wheelchair, seconds: float) -> None:
    """What ``neurehab wheelchair`` does: run the session; on Ctrl-C stop the motion (then summary, session record)."""
    try:
        w.run_session(seconds=seconds)
    except KeyboardInterrupt:
        w.interrupt()


@pytest.mark.parametrize("at_us,phase", [(5_000, Phase.HOMING), (IN_FLEXION_US, Phase.FLEXION),
                                         (IN_EXTENSION_US, Phase.EXTENSION), (9_000_000, Phase.IDLE)])
def test_ctrl_c_in_any_phase_stops_the_motion_and_keeps_the_sessions_telemetry(at_us: int, phase: Phase) -> None:
    with Wheelchair(QUICK) as w:
        seen: list[Phase] = []
        w.kernel.call_at(at_us, lambda: (seen.append(w.firmware.exercise.phase), _ctrl_c()))
        _interrupted_session(w, seconds=12.0)
        t_int = w.kernel.now
        summary = summarise(w)
        close_session(w, summary, started=STARTED)
        tel = w.firmware.telemetry
        unsent = tel.unsent()
    assert seen == [phase] and t_int == at_us
    assert summary["outcome"]["exit_code"] == 130 and not summary["safety"]["enable_line_high"]
    assert all(t <= t_int for t in w.stepper.pulse_times)
    assert [r["seq"] for r in unsent] == list(range(1, tel.recorded + 2)) and unsent[-1]["kind"] == "session"


class _InterruptedFlash(RamFlash):
    """A flash whose next append of the log is cut by Ctrl-C: before it writes, half-way, or once it has written."""

    def __init__(self) -> None:
        super().__init__()
        self.cut: str | None = None

    def append(self, name: str, data: bytes) -> None:
        cut, self.cut = self.cut, None
        if cut is None or name != "telemetry.jsonl":
            return super().append(name, data)
        if cut in ("half", "disk full"):
            super().append(name, data[: len(data) // 2])
        elif cut == "after":
            super().append(name, data)
        if cut == "disk full":
            raise FlashError("flash blob 'telemetry.jsonl' cannot be written: No space left on device")
        raise KeyboardInterrupt


@pytest.mark.parametrize("cut", ["before", "half", "after", "disk full"])
def test_ctrl_c_in_the_middle_of_a_telemetry_write_loses_and_repeats_no_record(cut: str) -> None:
    flash = _InterruptedFlash()
    with Wheelchair(QUICK, flash=flash) as w:
        w.kernel.call_at(IN_FLEXION_US - 1, lambda: setattr(flash, "cut", cut))  # the next flush is interrupted
        _interrupted_session(w, seconds=3.0)
        assert w.firmware.supervisor.stopped and (w.interrupted or [f.exception for f in w.kernel.faults] == ["FlashError"])
        close_session(w, summarise(w), started=STARTED)
        tel = w.firmware.telemetry
        unsent = tel.unsent()
    assert [r["seq"] for r in unsent] == list(range(1, tel.recorded + 2)), cut  # each record once, none garbled
    assert tel.skipped == 0 and unsent[-1]["kind"] == "session"


# ---------------------------------------------------------------------------------------------------------------
# a driver that ignores the enable line, at the worst instant; a core hogged until the watchdog fires

def test_a_driver_that_ignores_the_enable_line_during_the_extension_is_caught_moving_and_faulted() -> None:
    with Wheelchair(QUICK) as w:
        commands = []
        w.firmware.start()
        w.kernel.run(until_us=IN_EXTENSION_US)
        assert w.firmware.exercise.phase is Phase.EXTENSION
        w.stepper.inject(DriverFault.RUNAWAY)  # a welded power stage: the line and the stop frame change nothing
        w.sensors[1].inject(SensorFault.BIAS, 250.0)
        w.bus.add_listener(lambda msg: commands.append(w.kernel.now) if msg.arbitration_id == 0x100 else None)
        w.kernel.run(until_us=IN_EXTENSION_US + 500_000)
        sup = w.firmware.supervisor
        (stop,) = [e for e in sup.events if e.cause is not StopCause.NONE and not e.during_stop]
        motion = [e for e in sup.events if e.cause is StopCause.MOTION_WHILE_STOPPED]
        summary = summarise(w)
    assert stop.cause is StopCause.FORCE_LIMIT and len(motion) == 1 and motion[0].during_stop
    moved_after = [t for t in w.stepper.pulse_times if t > stop.time_us]
    assert moved_after and motion[0].time_us <= moved_after[-1] + w.cfg.safety.motion_settle_us + 200_000
    assert not [t for t in commands if t > stop.time_us]  # the firmware sent nothing: the driver moved on its own
    assert w.firmware.exercise.phase is Phase.FAULT and summary["outcome"]["exit_code"] == 5
    assert "motion_while_stopped" in summary["outcome"]["reason"]


def test_a_core_hogged_past_the_watchdogs_window_drops_the_enable_when_it_expires() -> None:
    with Wheelchair(QUICK) as w:
        w.firmware.start()
        w.kernel.run(until_us=IN_FLEXION_US)

        def hog():  # a runaway computation at the highest priority: nothing else runs on the core
            yield Charge(500_000)

        w.kernel.spawn("hog", w.kernel.config.max_priority, hog)
        kick = w.firmware.watchdog.last_kick_us
        w.kernel.run(until_us=IN_FLEXION_US + 700_000)
        (stop,) = [e for e in w.firmware.supervisor.events if e.cause is not StopCause.NONE]
        summary = summarise(w)
    window = w.firmware.watchdog.window_us
    assert stop.cause is StopCause.WATCHDOG and stop.time_us == kick + window and not w.enable.high
    assert "not kicked for 100.0 ms (window 100 ms)" in stop.detail and "host" not in stop.detail  # virtual clock
    assert all(t <= stop.time_us for t in w.stepper.pulse_times)
    assert summary["outcome"]["exit_code"] == 5 and "watchdog from ARM_CTRL" in summary["outcome"]["reason"]


@pytest.mark.parametrize("message,shown", [("first line\n  second line\n", "raised Boom: first line / second line"),
                                           ("", "raised Boom")])
def test_a_faults_reason_is_one_line_whatever_the_exceptions_message(message: str, shown: str) -> None:
    with Wheelchair(QUICK) as w:
        w.firmware.start()
        w.kernel.run(until_us=IN_FLEXION_US)

        def broken(*a: Any) -> Any:
            raise Boom(message)

        w.plant.on_pulse = broken  # type: ignore[method-assign]
        w.kernel.run(until_us=IN_FLEXION_US + 100_000)
        (stop,) = [e for e in w.firmware.supervisor.events if e.cause is not StopCause.NONE]
        summary = summarise(w)
    reason = summary["outcome"]["reason"]
    assert stop.detail.endswith(shown) and "\n" not in stop.detail
    assert reason.endswith(shown) and "\n" not in reason
    assert [line for line in text(summary).splitlines() if "outcome:" in line][0].endswith(shown)
