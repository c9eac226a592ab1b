"""The ARM controller's firmware: its task set on the rtos kernel, wired to the CAN bus and the coprocessor.

Tasks (priority: larger is more urgent; the kernel is cooperative, so a task keeps the core until it blocks
or yields, and a higher-priority task waits at most for the longest section of a lower one):

=============  =====  ==================  ================================================================
task           prio   release             work
=============  =====  ==================  ================================================================
safety         7      every 1 ms          :mod:`firmware_sim.tasks.safety` — protective stops
can_rx         6      each frame          :mod:`firmware_sim.tasks.reception` — RX FIFO → readings
control        5      each RL step        :mod:`firmware_sim.tasks.control` — actor and trajectories
exercise       4      every 10 ms         :mod:`firmware_sim.tasks.exercise` — the state machine
heartbeat      3      every 100 ms        HeartbeatArmCtrl and ControllerState frames
telemetry      2      every 100 ms        :mod:`firmware_sim.tasks.telemetry` — RAM → flash
=============  =====  ==================  ================================================================

An independent watchdog (window: ten exercise periods) is kicked by the exercise task; if the core is
hogged so long that it expires, the supervisor trips ``watchdog`` and the exercise enters ``fault``.

The task set is declared for :func:`rtos.analysis.analyse` (:meth:`Firmware.task_specs`): the periodic
tasks as spawned; ``can_rx`` as a sporadic task whose minimum inter-arrival is the shortest frame on the bus
and whose deadline is ``rx_queue`` such frames (the FIFO overflows only after that);
``control`` as a sporadic task released at most every ``d_min`` (KENV) or Δt (DENV) with its CPU sections as
WCET; its reported bound adds the inference's suspension and one extra blocking (:meth:`Firmware.control_bound_us`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from envs.dynamic import DynamicConfig
from envs.kinematic import KinematicConfig
from firmware_sim.bus import CanBus
from firmware_sim.config import WheelchairConfig
from firmware_sim.flash import Flash
from firmware_sim.frames import Frame, Node, NodeState, Phase, StopCause
from firmware_sim.nodes.coproc import CoprocessorNode
from firmware_sim.plant import EnvKind
from firmware_sim.tasks.control import ControlLoop, Job, JobKind, minimum_jerk_offsets
from firmware_sim.tasks.exercise import Event, Exercise, Outcome, Repetition
from firmware_sim.tasks.reception import Readings, reception_task
from firmware_sim.tasks.safety import StopEvent, Supervisor
from firmware_sim.tasks.telemetry import SECTION_RECORDS, Telemetry
from rtos import Kernel, TaskSpec, Watchdog
from rtos.stats import Histogram

PRIO_SAFETY = 7
PRIO_RX = 6
PRIO_CONTROL = 5
PRIO_EXERCISE = 4
PRIO_HEARTBEAT = 3
PRIO_TELEMETRY = 2
HEARTBEAT_PERIOD_US = 100_000


class Firmware:
    """The controller's tasks and shared state on ``kernel``; ``actor_reason`` is why no actor runs ("" if one does)."""

    def __init__(self, kernel: Kernel, bus: CanBus, cfg: WheelchairConfig, coproc: CoprocessorNode, flash: Flash,
                 kind: EnvKind, env_cfg: KinematicConfig | DynamicConfig, target_steps: int, actor_reason: str) -> None:
        fw = cfg.firmware
        self.kernel = kernel
        self.cfg = cfg
        self.kind = kind
        self.env_cfg = env_cfg
        self.target_steps = target_steps
        self.actor_reason = actor_reason
        self.port = bus.attach(Node.ARM_CTRL, queue=True, rx_capacity=fw.rx_queue)
        self.readings = Readings()
        self.supervisor = Supervisor(kernel, self.port, self.readings, cfg.safety, fw, lambda: self.exercise.phase)
        self.telemetry = Telemetry(flash, fw.telemetry_ram_records)
        self.control = ControlLoop(kernel, self.port, self.readings, self.supervisor, coproc, self.telemetry, fw,
                                   kind, env_cfg, target_steps, lambda: self.exercise.s.repetition)
        self.exercise = Exercise(
            kernel, cfg.exercise, can_start=lambda: self.actor_reason, job_done=lambda: self.control.done,
            reached_target=lambda: self.readings.position >= target_steps, stopped=lambda: self.supervisor.stopped,
            enter={Phase.HOMING: self._enter_homing, Phase.FLEXION: self._enter_flexion,
                   Phase.EXTENSION: self._enter_extension, Phase.REST: self._enter_rest, Phase.IDLE: self._enter_idle,
                   Phase.PROTECTIVE_STOP: self._enter_stop, Phase.FAULT: self._enter_stop},
        )
        self.supervisor.on_clear.append(self._on_clear)
        self.rx_response = Histogram()
        self._hb = 0
        self._rep_steps_at_start = 0
        c = fw.costs
        self.watchdog: Watchdog = kernel.watchdog(10 * fw.exercise_period_us, self._watchdog_expired, name="iwdg")
        kernel.spawn_periodic("safety", fw.safety_period_us, PRIO_SAFETY, self.supervisor.check,
                              cost_us=c.safety_check_us)
        kernel.spawn("can_rx", PRIO_RX, reception_task, kernel, self.port, self.readings, c.rx_frame_us, self.rx_response)
        self.control.task_handle = kernel.spawn("control", PRIO_CONTROL, self.control.task)
        kernel.spawn_periodic("exercise", fw.exercise_period_us, PRIO_EXERCISE, self._exercise_tick,
                              cost_us=c.exercise_tick_us)
        kernel.spawn_periodic("heartbeat", HEARTBEAT_PERIOD_US, PRIO_HEARTBEAT, self._heartbeat,
                              cost_us=2 * c.tx_frame_us, offset_us=HEARTBEAT_PERIOD_US // 2)
        max_records = math.ceil(fw.telemetry_period_us / self.min_rl_period_us)
        kernel.spawn_periodic("telemetry", fw.telemetry_period_us, PRIO_TELEMETRY,
                              lambda: self.telemetry.task(c.telemetry_flush_us, c.telemetry_record_us),
                              wcet_us=c.telemetry_flush_us + c.telemetry_record_us * max_records,
                              section_us=max(c.telemetry_flush_us, c.telemetry_record_us * SECTION_RECORDS))

    # ------------------------------------------------------------------ operator
    def start(self) -> None:
        """The operator's start button."""
        self.exercise.request_start()

    @property
    def min_rl_period_us(self) -> int:
        """Shortest time between two RL steps: KENV's d_min, DENV's Δt."""
        if isinstance(self.env_cfg, KinematicConfig):
            return max(1, round(self.env_cfg.delay_min_ms * 1000))
        return max(1, round(self.env_cfg.dt_s * 1e6))

    # ------------------------------------------------------------------ periodic bodies
    def _exercise_tick(self) -> None:
        self.watchdog.kick()
        self.exercise.tick()

    def _heartbeat(self) -> None:
        phase = self.exercise.phase
        state = (NodeState.FAULT if phase is Phase.FAULT else NodeState.SAFE_STOP if self.supervisor.stopped
                 else NodeState.OPERATIONAL)
        self.port.send(Frame.HEARTBEAT_ARM_CTRL, {"HeartbeatCounter": self._hb, "NodeState": int(state)})
        self._hb = (self._hb + 1) & 0xFF
        angle = self.readings.position * self.env_cfg.stepper.step_rad
        self.port.send(Frame.CONTROLLER_STATE, {
            "Phase": int(phase), "Repetition": min(255, self.exercise.s.repetition),
            "RepetitionsTarget": min(255, self.cfg.exercise.repetitions),
            "Angle": round(max(-180.0, min(180.0, math.degrees(angle))), 2), "StopCause": int(self.supervisor.cause),
        })

    def _watchdog_expired(self, kernel: Kernel, wd: Watchdog) -> None:
        self.supervisor.trip(StopCause.WATCHDOG, Node.ARM_CTRL, f"watchdog {wd.name} not kicked for {wd.window_us} µs")
        self.exercise.fire(Event.FAULT)  # the reset handler runs in interrupt context, as a watchdog's would

    # ------------------------------------------------------------------ on entering a phase
    def _enter_homing(self, ex: Exercise) -> None:
        p = self.readings.position
        iv = self.cfg.exercise.homing_interval_us
        self.control.start(Job(JobKind.TRAJECTORY, "homing", direction=-1 if p > 0 else 1,
                               pulse_offsets_us=tuple(iv * (j + 1) for j in range(abs(p)))))

    def _enter_flexion(self, ex: Exercise) -> None:
        s = ex.s
        s.repetition += 1
        s.timed_out = False
        s.repetitions.append(Repetition(index=s.repetition, start_us=self.kernel.now))
        self._rep_steps_at_start = self.control.stats.rl_steps
        self.control.start(Job(JobKind.ACTOR, "flexion"))

    def _close_repetition(self, outcome: Outcome, cause: str) -> None:
        reps = self.exercise.s.repetitions
        if reps and reps[-1].outcome is Outcome.UNFINISHED:
            rep = reps[-1]
            rep.end_us = self.kernel.now
            rep.outcome = outcome
            rep.cause = cause
            rep.position = self.readings.position
            rep.rl_steps = self.control.stats.rl_steps - self._rep_steps_at_start

    def _enter_extension(self, ex: Exercise) -> None:
        cfg = self.cfg.exercise
        if ex.s.timed_out:
            self._close_repetition(Outcome.TIMEOUT, f"target not reached within {cfg.repetition_timeout_s:g} s "
                                   f"(at {self.readings.position} of {self.target_steps} steps): hold, then lower")
        else:
            self._close_repetition(Outcome.TARGET_REACHED, "")
        p = self.readings.position
        hold = round(cfg.hold_s * 1e6) if ex.s.timed_out else 0
        self.control.start(Job(JobKind.TRAJECTORY, "extension", hold_us=hold, direction=-1,
                               pulse_offsets_us=minimum_jerk_offsets(p, round(cfg.lower_s * 1e6))))

    def _enter_rest(self, ex: Exercise) -> None:
        self.control.abort()

    def _enter_idle(self, ex: Exercise) -> None:
        self.control.abort()

    def _enter_stop(self, ex: Exercise) -> None:
        self.control.abort()
        last = self.supervisor.events[-1] if self.supervisor.events else None
        cause = f"{last.cause.name.lower()}: {last.detail}" if isinstance(last, StopEvent) else "fault"
        self._close_repetition(Outcome.PROTECTIVE_STOP, cause)

    def _on_clear(self) -> None:
        self.exercise.reset_requested = True

    # ------------------------------------------------------------------ analysis
    def task_specs(self, bus: CanBus, frame_time_us: Callable[[Frame], int]) -> list[TaskSpec]:
        """The firmware's task set for :func:`rtos.analysis.analyse` (see the module docstring)."""
        fw, c = self.cfg.firmware, self.cfg.firmware.costs
        specs = list(self.kernel.task_set())
        shortest = min(frame_time_us(f) for f in Frame)
        # A frame may wait in the RX FIFO: it is lost only when rx_queue frames arrive before it is read.
        specs.append(TaskSpec(name="can_rx", wcet_us=c.rx_frame_us, period_us=max(1, shortest), priority=PRIO_RX,
                              deadline_us=max(1, shortest) * fw.rx_queue))
        specs.append(TaskSpec(name="control", wcet_us=sum(self.control_sections()), period_us=self.min_rl_period_us,
                              priority=PRIO_CONTROL, deadline_us=fw.control_deadline_us, section_us=max(self.control_sections())))
        return specs

    def control_sections(self) -> list[int]:
        """The CPU sections of one RL step of the control task, µs."""
        c = self.cfg.firmware.costs
        return [c.observation_us, c.coproc_io_us, c.coproc_io_us, c.mapping_us, c.tx_frame_us, c.telemetry_record_us]

    def control_bound_us(self, cpu_wcrt_us: int | None, specs: list[TaskSpec]) -> int | None:
        """Worst-case response of an RL step: the analysis' CPU-only WCRT, plus the inference's suspension
        (at most ``coproc_deadline_us``, else a protective stop), plus one more blocking by a lower-priority
        section that may start while the task is suspended (non-preemptive: it then runs to its end)."""
        if cpu_wcrt_us is None:
            return None
        lower = [s.section for s in specs if s.priority < PRIO_CONTROL]
        return cpu_wcrt_us + self.cfg.firmware.coproc_deadline_us + max(lower, default=0)
