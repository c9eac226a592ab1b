"""Probes the firmware tests attach to a wheelchair's bus (one recorder, used by every test that needs it)."""

from __future__ import annotations

from firmware_sim.frames import Frame, Phase, decode
from firmware_sim.wheelchair import Wheelchair


def stepper_commands(w: Wheelchair) -> list[tuple[int, dict, Phase]]:
    """Every StepperCommand on ``w``'s bus from now on: (µs, signals, the exercise's phase when it ended).

    Decoded without the range check, so a command outside the DBC's range is recorded as it was sent."""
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
