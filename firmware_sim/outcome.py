"""How a wheelchair session ended, and the one table of ``neurehab wheelchair``'s exit codes.

=====  ==================  ==================================================================================
code   outcome             when
=====  ==================  ==================================================================================
0      completed           the session ran to its end without a stop or a fault and at least one repetition
                           reached its target
0      time_limit          ``--seconds`` ended the session first, without a stop or a fault (you asked for
                           that much time: the summary says how far it got and which repetition is unfinished)
1      refused_image       the image was refused (signature, hash, version, chip profile) or cannot run on
                           this firmware (an actor whose sizes fit no env mapping); the wheelchair stayed idle
                           — or a candidate (from the dock) was refused at boot and the active image ran
2      usage               a bad option, file or config value (one line on stderr; nothing ran)
3      protective_stop     a protective stop ended the session (the summary names each with its cause)
4      refused_start       the start was refused for another reason (the summary says why)
5      fault               a firmware task or hardware model raised, the watchdog fired, or a fault was seen
                           during a stop (motion while stopped, a stop frame that could not be sent, …)
6      incomplete          the session ran to its end, no stop, no fault, but no repetition reached its target
                           (0 of N: every one timed out)
130    interrupted         Ctrl-C: the session was stopped safely and the summary written
=====  ==================  ==================================================================================

When several apply the most serious wins, in the order interrupted, refused_image, fault, protective_stop,
refused_start, time_limit, incomplete, completed. :func:`outcome` computes it from a session summary
(:func:`firmware_sim.summary.summarise`), so the JSON, the text and the exit code say the same.
"""

from __future__ import annotations

import enum
from typing import Any


class ExitCode(enum.IntEnum):
    """``neurehab wheelchair``'s exit codes (the table in the module docstring)."""

    COMPLETED = 0
    REFUSED_IMAGE = 1
    USAGE = 2
    PROTECTIVE_STOP = 3
    REFUSED_START = 4
    FAULT = 5
    INCOMPLETE = 6
    INTERRUPTED = 130


class SessionEnd(enum.Enum):
    """How a session ended (the table's outcome names); :attr:`exit_code` is its code."""

    COMPLETED = "completed"
    TIME_LIMIT = "time_limit"
    REFUSED_IMAGE = "refused_image"
    PROTECTIVE_STOP = "protective_stop"
    REFUSED_START = "refused_start"
    FAULT = "fault"
    INCOMPLETE = "incomplete"
    INTERRUPTED = "interrupted"

    @property
    def exit_code(self) -> ExitCode:
        return ExitCode.COMPLETED if self is SessionEnd.TIME_LIMIT else ExitCode[self.name]


def outcome(summary: dict[str, Any]) -> tuple[SessionEnd, str]:
    """How the session ended and a one-line reason, from its summary."""
    img, ses = summary["image"], summary["session"]
    if summary.get("interrupted"):
        return SessionEnd.INTERRUPTED, "interrupted (Ctrl-C): the motion was stopped and the summary written"
    if img.get("refused") or img.get("refused_at_boot") or (
            not img.get("runs") and img.get("reason", "").startswith("actor image")):
        return SessionEnd.REFUSED_IMAGE, img.get("refused") or img.get("refused_at_boot") or img["reason"]
    faults = summary.get("faults") or []
    if faults:
        f = faults[0]
        return SessionEnd.FAULT, f"{f['what']}" + (f" (and {len(faults) - 1} more)" if len(faults) > 1 else "")
    stops = summary.get("protective_stops") or []
    if stops:
        e = stops[-1]
        more = f" ({len(stops)} stops in all)" if len(stops) > 1 else ""
        return SessionEnd.PROTECTIVE_STOP, f"{e['cause']} from {e['source']}: {e['detail']}{more}"
    if ses.get("start_refused"):
        return SessionEnd.REFUSED_START, ses["start_refused"]
    done = f"{ses['repetitions_done']} of {ses['repetitions_target']} repetitions reached the target"
    if ses.get("time_limited"):
        open_rep = [r for r in ses["repetitions"] if r["outcome"] == "unfinished"]
        unfinished = (f", repetition {open_rep[-1]['index']} unfinished after {open_rep[-1]['rl_steps']} RL steps"
                      if open_rep else "")
        return SessionEnd.TIME_LIMIT, f"the time limit ended the session first: {done}{unfinished}"
    if ses["repetitions_done"] == 0:
        return SessionEnd.INCOMPLETE, f"{done} (final phase {ses['phase']})"
    return SessionEnd.COMPLETED, done
