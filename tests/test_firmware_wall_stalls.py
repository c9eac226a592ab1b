"""The wheelchair on a wall clock whose host stalls: a jump of 50 ms, of seconds, of an hour, or time going back.

The wall clock is handed a fake time source (``WallClock(time_ns=..., sleep=...)``: its sleeps advance the fake
time, so nothing waits for real) that jumps once, mid-flexion or mid-extension. The contract:

* the stepper gets no command outside the KENV mapping's bounds (one step, d_min ≤ StepDelay ≤ d_max);
* a stall longer than a deadline is one protective stop, recorded in one line, made at the first supervisor pass
  (or watchdog check) after the host came back — never a kernel fault; no step after it;
* the hardware models do not replay the stalled time at once (an hour's stall was 3.6 million samples per
  cuff sensor and 15 s of host CPU at the instant the host came back);
* time going back, or a jump shorter than every deadline, changes nothing: no stop;
* the session's telemetry and its session record are written.
"""

from __future__ import annotations

import re

import pytest

from firmware_sim.config import WheelchairConfig, load_exercise
from firmware_sim.frames import Phase, StopCause
from firmware_sim.session_record import close_session
from firmware_sim.summary import summarise, text
from firmware_sim.wheelchair import OnStop, Wheelchair
from rtos import StopReason, WallClock
from tests.firmware_probes import stepper_commands

QUICK = WheelchairConfig(exercise=load_exercise("shoulder-flexion-quick"))
STARTED = "2026-12-24T09:30:00Z"
TIMING_CAUSES = {StopCause.SENSOR_DEADLINE, StopCause.WATCHDOG, StopCause.HEARTBEAT_LOST, StopCause.COPROC_DEADLINE,
                 StopCause.STEPPER_STALL}


class StallingHost:
    """Fake monotonic nanoseconds: ``sleep`` advances them; once ``at_s`` into the session they jump ``jump_s``."""

    def __init__(self, at_s: float, jump_s: float) -> None:
        self.t = 10**12
        self.start = self.t
        self.at = round(at_s * 1e9)
        self.jump = round(jump_s * 1e9)
        self.jumped_at_ns: int | None = None

    def time_ns(self) -> int:
        if self.jumped_at_ns is None and self.t - self.start >= self.at:
            self.jumped_at_ns = self.t - self.start
            self.t += self.jump
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += max(0, round(seconds * 1e9))


@pytest.mark.parametrize("at_s", [1.5, 7.5], ids=["flexion", "extension"])
@pytest.mark.parametrize("jump_s", [0.05, 2.0, 3600.0, -0.05, -1.0, 0.001, 0.015],
                         ids=["50ms", "2s", "1h", "back50ms", "back1s", "1ms", "15ms"])
def test_a_host_stall_is_one_clean_stop_at_the_hosts_return_or_nothing(at_s: float, jump_s: float) -> None:
    host = StallingHost(at_s, jump_s)
    with Wheelchair(QUICK, clock=WallClock(time_ns=host.time_ns, sleep=host.sleep)) as w:
        cfg = w.cfg.firmware  # with the wall clock's allowance on every deadline
        commands = stepper_commands(w)
        phase_at: list[Phase] = []
        w.kernel.call_at(round(at_s * 1e6) - 1_000, lambda: phase_at.append(w.firmware.exercise.phase))
        report = w.run_session(seconds=at_s + 0.5, on_stop=OnStop.EXIT)
        summary = summarise(w)
        close_session(w, summary, started=STARTED)
        tel = w.firmware.telemetry
        unsent = tel.unsent()
        samples = [s.samples for s in w.sensors]
        stops = [e for e in w.firmware.supervisor.events if e.cause is not StopCause.NONE and not e.during_stop]
        # kernel time when the host came back (the fake time jumped at its first reading past at_s)
        back_us = host.jumped_at_ns // 1000 + max(0, round(jump_s * 1e6)) if host.jumped_at_ns is not None else 0
    assert host.jumped_at_ns is not None and phase_at == [Phase.FLEXION if at_s < 5 else Phase.EXTENSION]
    assert report.reason is StopReason.UNTIL and not w.kernel.faults, report.message
    env = w.plant.cfg
    for _, s, phase in commands:
        if phase is Phase.FLEXION and s["StepCount"]:
            assert s["StepCount"] == 1 and env.delay_min_ms * 1000 <= s["StepDelay"] <= env.delay_max_ms * 1000, s
    # every cuff sample is one the sensor took in time that ran: no replay of the stall
    assert max(samples) <= (at_s + 0.5) * 1e6 / w.cfg.sensors.period_us + 10, samples
    margin = cfg.safety_period_us + w.cfg.sensors.period_us  # the last sample and pass before the stall
    if jump_s * 1e6 < cfg.sensor_deadline_us - margin:  # back in time, or shorter than every deadline: nothing
        assert not stops, stops
    elif jump_s * 1e6 > cfg.sensor_deadline_us + margin:
        (stop,) = stops
        assert stop.cause in TIMING_CAUSES and "\n" not in stop.detail, stop
        # the first pass after the host came back (its lateness is at most one period of the 1 ms supervisor)
        assert back_us - 1 <= stop.time_us <= back_us + 2 * cfg.safety_period_us + cfg.costs.safety_check_us, stop
        assert all(t <= stop.time_us for t in w.stepper.pulse_times) and not w.enable.high
        assert not [t for t, _, _ in commands if t > stop.time_us]
        # the outcome's one line names the stop and how long the chair went unwatched (not the window's length)
        reason = summary["outcome"]["reason"]
        assert stop.cause.name.lower() in reason and stop.detail in reason, reason
        if stop.cause is StopCause.WATCHDOG:
            unkicked = re.search(r"not kicked for ([0-9.]+) ms", stop.detail)
            assert unkicked is not None and float(unkicked.group(1)) >= jump_s * 1000 - 0.1, stop.detail
            assert "host" in stop.detail  # on a wall clock: said to be the host's stall
    assert unsent[-1]["kind"] == "session" and len(unsent) == tel.recorded + 1
    # the firings the stall passed are counted, and said: an hour's stall passes millions of sensor samples
    skipped = summary["time"]["lateness"]["timer_firings_skipped"]
    if jump_s >= 1.0:
        assert skipped >= 2 * jump_s * 1e6 / w.cfg.sensors.period_us - 10, skipped  # two cuff sensors at least
        assert f"{skipped} periodic timer firings skipped" in text(summary)
    elif jump_s <= 0:
        assert skipped == 0


class InterruptedHost(StallingHost):
    """Ctrl-C arrives while the wall clock sleeps, ``at_s`` into the session."""

    def sleep(self, seconds: float) -> None:
        if self.t - self.start >= self.at:
            raise KeyboardInterrupt
        super().sleep(seconds)


@pytest.mark.parametrize("at_s", [0.005, 1.5, 7.5, 8.95], ids=["homing", "flexion", "extension", "idle"])
def test_ctrl_c_while_the_wall_clock_sleeps_stops_the_motion_and_keeps_the_telemetry(at_s: float) -> None:
    host = InterruptedHost(at_s, 0.0)
    with Wheelchair(QUICK, clock=WallClock(time_ns=host.time_ns, sleep=host.sleep)) as w:
        try:
            w.run_session(seconds=12.0, on_stop=OnStop.WAIT)  # the CLI's default on a wall clock
        except KeyboardInterrupt:
            w.interrupt()
        t_int = w.kernel.now
        summary = summarise(w)
        close_session(w, summary, started=STARTED)
        tel = w.firmware.telemetry
        unsent = tel.unsent()
    assert abs(t_int - at_s * 1e6) <= 1_000 and summary["outcome"]["exit_code"] == 130
    assert not summary["safety"]["enable_line_high"] and all(t <= t_int for t in w.stepper.pulse_times)
    assert [r["seq"] for r in unsent] == list(range(1, tel.recorded + 2)) and unsent[-1]["kind"] == "session"
