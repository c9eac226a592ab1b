"""The exercise state machine: phases, events, and the one transition table.

Phases are the DBC's (:class:`firmware_sim.frames.Phase`, sent in ControllerState): ``idle``, ``homing``,
``flexion``, ``extension``, ``rest``, ``protective_stop``, ``fault``. Every change of phase goes through
:data:`TRANSITIONS`; an event the table has no entry for in the current phase is ignored and counted.

A session of N repetitions::

    idle ──start──▶ homing ──homed──▶ flexion ──target_reached──▶ extension ──lowered──▶ rest ──rested──▶ flexion …
                                         │                            ▲   └──session_complete──▶ idle
                                         └──repetition_timeout────────┘   (the extension then begins with a hold)
    any phase ──protective_stop──▶ protective_stop ──reset──▶ idle
    any phase ──fault──▶ fault ──reset──▶ idle

**Task ``exercise``** (periodic, ``exercise_period_us``, ``exercise_tick_us`` of CPU a tick) raises the
events from what it sees: the control loop's job finished (homing done, flexion at the target, extension at
rest), a repetition running longer than ``repetition_timeout_s`` (the flexion then ends safely: the stepper
holds ``hold_s``, then lowers the arm under control; the cause is recorded in the repetition's record), the
rest time over, the supervisor's stop, an operator reset. On entering a phase it hands the control loop its
job: homing and extension are firmware trajectories (constant speed to rest; a minimum-jerk descent over
``lower_s``), flexion is the actor. ``start`` is refused (with the reason kept) while no actor image runs.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass, field

from firmware_sim.config import ExerciseConfig
from firmware_sim.frames import Phase
from rtos import Kernel


class Event(enum.Enum):
    """What makes the exercise change phase."""

    START = "start"
    HOMED = "homed"
    TARGET_REACHED = "target_reached"
    REPETITION_TIMEOUT = "repetition_timeout"
    LOWERED = "lowered"
    SESSION_COMPLETE = "session_complete"
    RESTED = "rested"
    PROTECTIVE_STOP = "protective_stop"
    FAULT = "fault"
    RESET = "reset"


_MOTION = (Phase.IDLE, Phase.HOMING, Phase.FLEXION, Phase.EXTENSION, Phase.REST)

#: The one table of the state machine: (phase, event) → next phase.
TRANSITIONS: dict[tuple[Phase, Event], Phase] = {
    (Phase.IDLE, Event.START): Phase.HOMING,
    (Phase.HOMING, Event.HOMED): Phase.FLEXION,
    (Phase.FLEXION, Event.TARGET_REACHED): Phase.EXTENSION,
    (Phase.FLEXION, Event.REPETITION_TIMEOUT): Phase.EXTENSION,
    (Phase.EXTENSION, Event.LOWERED): Phase.REST,
    (Phase.EXTENSION, Event.SESSION_COMPLETE): Phase.IDLE,
    (Phase.REST, Event.RESTED): Phase.FLEXION,
    **{(p, Event.PROTECTIVE_STOP): Phase.PROTECTIVE_STOP for p in _MOTION},
    (Phase.PROTECTIVE_STOP, Event.RESET): Phase.IDLE,
    **{(p, Event.FAULT): Phase.FAULT for p in (*_MOTION, Phase.PROTECTIVE_STOP)},
    (Phase.FAULT, Event.RESET): Phase.IDLE,
}


class Outcome(enum.Enum):
    """How a repetition's flexion ended."""

    TARGET_REACHED = "target_reached"
    TIMEOUT = "timeout"
    PROTECTIVE_STOP = "protective_stop"
    UNFINISHED = "unfinished"


@dataclass
class Repetition:
    """One repetition: when its flexion ran, how it ended, and what the actor did."""

    index: int
    start_us: int
    end_us: int | None = None
    outcome: Outcome = Outcome.UNFINISHED
    rl_steps: int = 0
    position: int = 0
    cause: str = ""
    env_return: float | None = None
    env_score: float | None = None  # DENV: the return normalised by the patient's constant (0) and tracking (1) controllers

    def as_dict(self) -> dict[str, object]:
        return {"index": self.index, "start_us": self.start_us, "end_us": self.end_us, "outcome": self.outcome.value,
                "rl_steps": self.rl_steps, "position": self.position, "cause": self.cause,
                "return": self.env_return, "score": self.env_score}


@dataclass(frozen=True)
class Transition:
    """A phase change that happened."""

    time_us: int
    old: Phase
    event: Event
    new: Phase


@dataclass
class ExerciseState:
    """What the state machine knows; the firmware assembles it with the control loop's callbacks."""

    cfg: ExerciseConfig
    phase: Phase = Phase.IDLE
    repetition: int = 0
    phase_since_us: int = 0
    repetitions: list[Repetition] = field(default_factory=list)
    transitions: list[Transition] = field(default_factory=list)
    ignored: list[tuple[int, Phase, Event]] = field(default_factory=list)
    start_requested: bool = False
    start_refused: str = ""
    session_complete: bool = False
    timed_out: bool = False


class Exercise:
    """The state machine over :data:`TRANSITIONS`; ``actions`` are the firmware's on-enter hooks.

    ``can_start()`` returns ``""`` or the reason a start is refused; ``job_done()`` whether the control loop
    finished its job; ``enter[phase](exercise)`` runs on entering a phase (it gives the control loop its
    job); ``listeners`` are called with every :class:`Transition` (the harness uses them to bracket the
    plant's repetitions).
    """

    def __init__(self, kernel: Kernel, cfg: ExerciseConfig, *, can_start: Callable[[], str], job_done: Callable[[], bool],
                 reached_target: Callable[[], bool], stopped: Callable[[], bool],
                 enter: dict[Phase, Callable[[Exercise], None]]) -> None:
        self.kernel = kernel
        self.s = ExerciseState(cfg, phase_since_us=kernel.now)
        self.can_start = can_start
        self.job_done = job_done
        self.reached_target = reached_target
        self.stopped = stopped
        self.enter = enter
        self.listeners: list[Callable[[Transition], None]] = []
        self.reset_requested = False

    @property
    def phase(self) -> Phase:
        return self.s.phase

    def fire(self, event: Event) -> bool:
        """Apply ``event``: change phase per :data:`TRANSITIONS` (run the on-enter hook) or count it ignored."""
        s = self.s
        new = TRANSITIONS.get((s.phase, event))
        now = self.kernel.now
        if new is None:
            s.ignored.append((now, s.phase, event))
            return False
        tr = Transition(now, s.phase, event, new)
        s.transitions.append(tr)
        s.phase = new
        s.phase_since_us = now
        for fn in self.listeners:
            fn(tr)
        hook = self.enter.get(new)
        if hook is not None:
            hook(self)
        return True

    def request_start(self) -> None:
        """The operator's start (the harness presses it)."""
        self.s.start_requested = True

    def _elapsed_s(self) -> float:
        return (self.kernel.now - self.s.phase_since_us) / 1e6

    def tick(self) -> None:
        """One tick of the periodic task: raise the events the current situation calls for."""
        s = self.s
        cfg = s.cfg
        if self.stopped() and s.phase not in (Phase.PROTECTIVE_STOP, Phase.FAULT):
            self.fire(Event.PROTECTIVE_STOP)
            return
        if s.phase in (Phase.PROTECTIVE_STOP, Phase.FAULT):
            s.start_requested = False  # a start pressed during a stop is not kept for after the reset
            if self.reset_requested and not self.stopped():
                self.reset_requested = False
                self.fire(Event.RESET)
            return
        if s.phase is Phase.IDLE:
            if s.start_requested:
                s.start_requested = False
                reason = self.can_start()
                if reason:
                    s.start_refused = reason
                else:
                    s.repetition = 0
                    s.session_complete = False
                    self.fire(Event.START)
        elif s.phase is Phase.HOMING:
            if self.job_done():
                self.fire(Event.HOMED)
        elif s.phase is Phase.FLEXION:
            if self.job_done() and self.reached_target():
                self.fire(Event.TARGET_REACHED)
            elif self._elapsed_s() > cfg.repetition_timeout_s:
                s.timed_out = True
                self.fire(Event.REPETITION_TIMEOUT)
        elif s.phase is Phase.EXTENSION:
            if self.job_done():
                if s.repetition >= cfg.repetitions:
                    s.session_complete = True
                    self.fire(Event.SESSION_COMPLETE)
                else:
                    self.fire(Event.LOWERED)
        elif s.phase is Phase.REST:
            if self._elapsed_s() >= cfg.rest_s:
                self.fire(Event.RESTED)
