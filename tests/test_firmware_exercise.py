"""The exercise state machine: the one transition table and the events a tick raises."""

from __future__ import annotations

from firmware_sim.config import ExerciseConfig
from firmware_sim.frames import Phase
from firmware_sim.tasks.exercise import TRANSITIONS, Event, Exercise
from rtos import Kernel, VirtualClock

MOTION = (Phase.IDLE, Phase.HOMING, Phase.FLEXION, Phase.EXTENSION, Phase.REST)


def test_every_phase_can_stop_and_only_a_reset_leaves_a_stop() -> None:
    for p in MOTION:
        assert TRANSITIONS[(p, Event.PROTECTIVE_STOP)] is Phase.PROTECTIVE_STOP
        assert TRANSITIONS[(p, Event.FAULT)] is Phase.FAULT
    leaving_stop = {e: n for (p, e), n in TRANSITIONS.items() if p is Phase.PROTECTIVE_STOP and n is not p}
    assert leaving_stop == {Event.RESET: Phase.IDLE, Event.FAULT: Phase.FAULT}
    assert {e for (p, e) in TRANSITIONS if p is Phase.FAULT} == {Event.RESET}
    assert {n for n in TRANSITIONS.values()} | {Phase.IDLE} == set(Phase)  # every phase is reachable


def test_flexion_ends_only_at_the_target_by_a_timeout_a_stop_or_a_fault() -> None:
    out = {e for (p, e) in TRANSITIONS if p is Phase.FLEXION}
    assert out == {Event.TARGET_REACHED, Event.REPETITION_TIMEOUT, Event.PROTECTIVE_STOP, Event.FAULT}


class Machine:
    def __init__(self, cfg: ExerciseConfig, can_start: str = "") -> None:
        self.kernel = Kernel(VirtualClock())
        self.done = False
        self.at_target = False
        self.stop = False
        self.entered: list[Phase] = []
        hooks = {p: (lambda ex, p=p: self.entered.append(p)) for p in Phase}
        self.ex = Exercise(self.kernel, cfg, can_start=lambda: can_start, job_done=lambda: self.done,
                           reached_target=lambda: self.at_target, stopped=lambda: self.stop, enter=hooks)

    def tick(self) -> Phase:
        self.ex.tick()
        return self.ex.phase


def test_a_two_repetition_session_runs_through_the_table() -> None:
    m = Machine(ExerciseConfig(repetitions=2, rest_s=0.0))
    assert m.tick() is Phase.IDLE
    m.ex.request_start()
    assert m.tick() is Phase.HOMING
    m.done = True
    assert m.tick() is Phase.FLEXION
    m.ex.s.repetition = 1
    m.at_target = True
    assert m.tick() is Phase.EXTENSION
    assert m.tick() is Phase.REST
    assert m.tick() is Phase.FLEXION
    m.ex.s.repetition = 2
    assert m.tick() is Phase.EXTENSION
    assert m.tick() is Phase.IDLE and m.ex.s.session_complete
    assert m.entered == [Phase.HOMING, Phase.FLEXION, Phase.EXTENSION, Phase.REST, Phase.FLEXION, Phase.EXTENSION,
                         Phase.IDLE]
    assert [t.event for t in m.ex.s.transitions] == [
        Event.START, Event.HOMED, Event.TARGET_REACHED, Event.LOWERED, Event.RESTED, Event.TARGET_REACHED,
        Event.SESSION_COMPLETE]


def test_timeout_stop_reset_and_refused_start() -> None:
    m = Machine(ExerciseConfig(repetition_timeout_s=0.5))
    m.ex.request_start()
    m.tick()
    m.done = True
    m.tick()
    m.done = False
    m.kernel.run(until_us=600_000)
    assert m.tick() is Phase.EXTENSION and m.ex.s.timed_out
    m.stop = True
    assert m.tick() is Phase.PROTECTIVE_STOP
    assert m.tick() is Phase.PROTECTIVE_STOP  # no way out while the supervisor holds the stop
    m.ex.reset_requested = True
    assert m.tick() is Phase.PROTECTIVE_STOP
    m.stop = False
    assert m.tick() is Phase.IDLE
    refused = Machine(ExerciseConfig(), can_start="no actor image in the active slot")
    refused.ex.request_start()
    assert refused.tick() is Phase.IDLE and refused.ex.s.start_refused == "no actor image in the active slot"


def test_an_event_without_a_table_entry_is_ignored_and_counted() -> None:
    m = Machine(ExerciseConfig())
    assert not m.ex.fire(Event.TARGET_REACHED)
    assert m.ex.phase is Phase.IDLE and m.ex.s.ignored == [(0, Phase.IDLE, Event.TARGET_REACHED)]


def test_shipped_exercises_load_and_bad_keys_are_refused(tmp_path) -> None:
    import pytest

    from envs.config import ConfigError
    from firmware_sim.config import load_exercise, shipped_exercises

    assert shipped_exercises() == ["shoulder-flexion", "shoulder-flexion-quick"]
    assert load_exercise(None) == load_exercise("shoulder-flexion")
    bad = tmp_path / "bad.yaml"
    bad.write_text("repetitions: 3\nrest_seconds: 2\n")
    with pytest.raises(ConfigError, match="unknown config key 'rest_seconds'"):
        load_exercise(bad)
    bad.write_text("repetitions: 0\n")
    with pytest.raises(ConfigError, match="'repetitions' = 0"):
        load_exercise(bad)
