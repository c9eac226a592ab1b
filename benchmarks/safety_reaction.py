"""Reaction time of the safety chain, per trigger, on the emulated wheelchair (virtual time, exact).

For each trigger (``--triggers``, default all of :data:`TRIGGERS`) a wheelchair with the shipped KENV actor
runs the quick exercise into its first flexion (``--onset-s``, default 1.5 s), the fault is injected through
the interface a bench tool uses (a node's fault hook, :meth:`CanBus.inject`, :meth:`CanBus.receive_external`),
and the run goes on ``--after-s`` (default 0.5 s). Measured, in µs of kernel time:

* ``onset``: when the condition became visible to the controller — the end of the first offending frame on
  the bus (the spike, the stall status, the first flood or spoofed frame), or the moment a deadline expired
  (the last sample + ``sensor_deadline_us`` for a hung sensor; for a NaN action, the control loop's own check:
  the trip itself);
* ``trip``: the supervisor's stop — the instant the drive's enable line drops, so the instant motion ends;
* ``frame``: the end of the ProtectiveStop frame (StopActive 1) on the bus;
* ``pulses_after_trip``: rotor steps after the trip (the goal is 0 whatever is injected).

The goal is ``trip − onset`` ≤ one supervisor period plus two frame times (the longest DBC frame, worst-case
stuffing), and 0 pulses after the trip. The flood and bus-error triggers are judged per window
(``flood_window_us``, 10 ms): a babbling node or a failing bus is known only when it has exceeded its budget, so
their reaction is reported against the window, not that goal.

Usage: ``python benchmarks/safety_reaction.py [--triggers NAME,...] [--results benchmarks/results/safety_reaction.json]``.
Each trigger takes well under a second of CPU.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can  # noqa: E402

from benchmarks.record import add_results_argument, write_result  # noqa: E402
from firmware_sim.bus_timing import Stuffing, bits_to_us, frame_bits  # noqa: E402
from firmware_sim.config import WheelchairConfig, load_exercise  # noqa: E402
from firmware_sim.frames import Frame, StopCause, decode, encode, info  # noqa: E402
from firmware_sim.nodes import CoprocFault, DriverFault, SensorFault  # noqa: E402
from firmware_sim.wheelchair import Wheelchair  # noqa: E402

Inject = Callable[[Wheelchair], None]
#: trigger → (hazard, how it is injected, the frame whose first appearance (with a predicate) is the onset)
TRIGGERS: dict[str, tuple[str, Inject, Callable[[int, Frame, dict], bool] | None]] = {
    "force_limit": ("over-force", lambda w: w.sensors[1].inject(SensorFault.BIAS, 250.0),
                    lambda t, f, s: f is Frame.FORCE_BOTTOM and s["Force"] > 200.0),
    "force_spike": ("over-force (one sample)", lambda w: w.bus.receive_external(
        encode(Frame.FORCE_TOP, {"Force": 250.0, "SampleCounter": 1})),
                    lambda t, f, s: f is Frame.FORCE_TOP and s["Force"] > 200.0),
    "negative_force": ("impossible value", lambda w: w.bus.inject(
        encode(Frame.FORCE_TOP, {"Force": -250.0, "SampleCounter": 1})),
                       lambda t, f, s: f is Frame.FORCE_TOP and s["Force"] < 0.0),
    "out_of_range": ("NaN / garbage signal", lambda w: w.bus.inject(
        can.Message(arbitration_id=Frame.FORCE_TOP.frame_id, data=b"\xff\x7f\x00\x00", is_extended_id=False)),
                     lambda t, f, s: f is Frame.FORCE_TOP and s["Force"] > 300.0),
    "stall": ("runaway / blocked motion", lambda w: w.stepper.inject(DriverFault.STALL),
              lambda t, f, s: f is Frame.STEPPER_STATUS and s["StepperFault"] == 1),
    "missed_step": ("lost steps", lambda w: w.stepper.inject(DriverFault.MISSED_STEPS, 1),
                    lambda t, f, s: f is Frame.STEPPER_STATUS and s["StepperFault"] == 2),
    "nan_action": ("NaN action", lambda w: w.coproc.inject(CoprocFault.NAN_OUTPUT), None),
    "hung_sensor": ("lost sensor", lambda w: w.sensors[1].inject(SensorFault.STUCK), None),
    "spoofed_sensor": ("spoofed sensor", lambda w: w.bus.receive_external(encode(Frame.FORCE_TOP, {
        "Force": 10.0, "SampleCounter": w.firmware.readings.last_counter[Frame.FORCE_TOP]})),
                       lambda t, f, s: f is Frame.FORCE_TOP and s["Force"] == 10.0),
    "spoofed_release": ("spoofed release", lambda w: [w.bus.inject(encode(Frame.PROTECTIVE_STOP, {
        "StopActive": 0, "StopCause": 0, "StopSource": 0, "StopCounter": 0})) for _ in range(3000)],
                        lambda t, f, s: f is Frame.PROTECTIVE_STOP and s["StopActive"] == 0),
    "e2e_reset": ("corrupt frame", lambda w: w.bus.receive_external(
        can.Message(arbitration_id=Frame.RESET_COMMAND.frame_id, data=b"\x01\x05\x00", is_extended_id=False)),
                  lambda t, f, s: f is Frame.RESET_COMMAND),
    "flood_0x001": ("bus flood", lambda w: [w.bus.inject(
        can.Message(arbitration_id=0x001, data=b"\x00" * 8, is_extended_id=False)) for _ in range(3000)], None),
    "error_frames": ("bus errors", lambda w: [w.bus.inject(can.Message(is_error_frame=True)) for _ in range(40)],
                     None),
    "own_bus_off": ("bus-off", lambda w: w.firmware.port.inject_tx_errors(1000), None),
}
#: Triggers judged per monitor window (their onset is the first offending frame: a flood frame, an error frame).
FLOODS = {"flood_0x001", "error_frames", "own_bus_off"}


def _longest_frame_us(bitrate: int) -> int:
    return max(bits_to_us(frame_bits(info(f).frame_id, bytes(info(f).length), Stuffing.WORST_CASE).total, bitrate)
               for f in Frame)


def run_trigger(name: str, onset_s: float, after_s: float) -> dict[str, Any]:
    hazard, inject, first = TRIGGERS[name]
    cfg = WheelchairConfig(exercise=load_exercise("shoulder-flexion-quick"))
    with Wheelchair(cfg) as w:
        log: list[tuple[int, Frame, dict, can.Message]] = []

        def listen(msg: can.Message) -> None:
            try:
                frame, signals = decode(msg, check_range=False)
            except ValueError:
                if msg.arbitration_id == 0x001 or msg.is_error_frame:
                    log.append((round(msg.timestamp * 1e6), None, {}, msg))  # type: ignore[arg-type]
                return
            log.append((round(msg.timestamp * 1e6), frame, signals, msg))

        w.bus.add_listener(listen)
        w.firmware.start()
        t_inject = round(onset_s * 1e6)
        w.kernel.run(until_us=t_inject)
        inject(w)
        # a flood holds the bus: run on until its end, so that the stop frame's own delay is measured too
        w.kernel.run(until_us=t_inject + round((max(after_s, 1.5) if name in FLOODS else after_s) * 1e6))
        stops = [e for e in w.firmware.supervisor.events if e.cause is not StopCause.NONE and not e.during_stop]
        if not stops:
            raise SystemExit(f"trigger {name}: no protective stop within {after_s} s of the injection")
        stop = stops[0]
        if name in FLOODS:
            onset = next(t for t, f, _, m in log if t >= t_inject and f is None)
        elif name == "hung_sensor":  # a deadline: its onset is the expiry, the last sample + sensor_deadline_us
            last = max(t for t, f, _, _ in log if f is Frame.FORCE_BOTTOM)
            onset = last + w.cfg.firmware.sensor_deadline_us
        elif first is None:
            onset = stop.time_us
        else:
            onset = next(t for t, f, s, _ in log if t >= t_inject and f is not None and first(t, f, s))
        frame_t = next((t for t, f, s, _ in log if f is Frame.PROTECTIVE_STOP and t >= stop.time_us
                        and s["StopActive"] == 1), None)
        fw = w.cfg.firmware
        goal = fw.safety_period_us + 2 * _longest_frame_us(w.bus.bitrate)
        reaction = stop.time_us - onset
        return {"trigger": name, "hazard": hazard, "cause": stop.cause.name.lower(),
                "source": None if stop.source is None else stop.source.value, "onset_us": onset,
                "trip_us": stop.time_us, "frame_us": frame_t, "reaction_us": reaction,
                "frame_after_onset_us": None if frame_t is None else frame_t - onset,
                "pulses_after_trip": sum(1 for t in w.stepper.pulse_times if t > stop.time_us),
                "goal_us": goal, "window_us": w.cfg.safety.flood_window_us, "flood": name in FLOODS,
                "meets_goal": reaction <= (w.cfg.safety.flood_window_us + fw.safety_period_us if name in FLOODS
                                           else goal)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--triggers", default=",".join(TRIGGERS), help="comma-separated triggers (default: all)")
    p.add_argument("--onset-s", type=float, default=1.5, help="injection time, s of kernel time (default 1.5)")
    p.add_argument("--after-s", type=float, default=0.5, help="run this long after the injection (default 0.5)")
    add_results_argument(p, "safety_reaction.json")
    args = p.parse_args(argv)
    names = [n.strip() for n in args.triggers.split(",") if n.strip()]
    unknown = [n for n in names if n not in TRIGGERS]
    if unknown:
        p.error(f"unknown trigger {unknown[0]!r}; known: {', '.join(TRIGGERS)}")
    rows = [run_trigger(n, args.onset_s, args.after_s) for n in names]
    for r in rows:
        print(f"{r['trigger']:<16} {r['cause']:<16} reaction {r['reaction_us']:>6} µs  frame +{r['frame_after_onset_us']} µs  "
              f"pulses after trip {r['pulses_after_trip']}  {'ok' if r['meets_goal'] else 'MISSES the goal'}")
    write_result(args.results, "benchmarks/safety_reaction.py", {"triggers": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
