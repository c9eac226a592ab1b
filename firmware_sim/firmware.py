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

An independent watchdog (window: ``watchdog_periods`` exercise periods, ten by default) is kicked by the
exercise task; if the core is hogged so long that it expires, the supervisor trips ``watchdog`` and the
exercise enters ``fault``. A task or hardware model that raises is the kernel's fault (:meth:`rtos.Kernel.on_fault`):
the firmware's fault handler trips ``internal_fault`` at that instant (the enable line drops), naming what raised.

The task set is declared for :func:`rtos.analysis.analyse` (:meth:`Firmware.task_specs`): the periodic
tasks as spawned; ``can_rx`` as a sporadic task whose minimum inter-arrival is the shortest frame on the bus
and whose deadline is ``rx_queue`` such frames (the FIFO overflows only after that);
``control`` as a sporadic task released at most every ``d_min`` (KENV) or Δt (DENV) with its CPU sections as
WCET. An RL step also suspends while the coprocessor infers, so its reported bound (:meth:`Firmware.control_bound`)
is a suspension-aware one, and the firmware's verdict (:meth:`Firmware.analysis`) is schedulable only if that
bound meets the control deadline as well.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from envs.dynamic import DynamicConfig
from envs.kinematic import KinematicConfig
from firmware_sim.bus import CanBus
from firmware_sim.bus_monitor import BusMonitor, MonitorLimits
from firmware_sim.config import WheelchairConfig
from firmware_sim.enable_line import EnableLine
from firmware_sim.flash import Flash
from firmware_sim.frames import Frame, Node, NodeState, Phase, StopCause
from firmware_sim.nodes.coproc import CoprocessorNode
from firmware_sim.plant import EnvKind
from firmware_sim.tasks.control import ControlLoop, Job, JobKind, minimum_jerk_offsets
from firmware_sim.tasks.exercise import Event, Exercise, Outcome, Repetition
from firmware_sim.tasks.reception import Readings, reception_task
from firmware_sim.tasks.safety import StopEvent, Supervisor
from firmware_sim.tasks.telemetry import SECTION_RECORDS, Telemetry
from neuromorphic_coproc import worst_case_latency_us
from rtos import ClockKind, FaultRecord, Kernel, TaskSpec, Watchdog, analyse
from rtos.analysis import Analysis, TaskAnalysis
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
                 kind: EnvKind, env_cfg: KinematicConfig | DynamicConfig, target_steps: int, actor_reason: str,
                 enable: EnableLine | None = None, wall_allowance_us: int = 0) -> None:
        fw = cfg.firmware
        self.kernel = kernel
        self.cfg = cfg
        self.kind = kind
        self.env_cfg = env_cfg
        self.target_steps = target_steps
        self.actor_reason = actor_reason
        self.port = bus.attach(Node.ARM_CTRL, queue=True, rx_capacity=fw.rx_queue)
        self.readings = Readings()
        sc = cfg.safety
        fast = max(sc.flood_frames_per_id, 2 * math.ceil(sc.flood_window_us / cfg.sensors.period_us))
        self.monitor = BusMonitor(bus, Node.ARM_CTRL, MonitorLimits(
            window_us=sc.flood_window_us, per_id_limit=sc.flood_frames_per_id, unknown_limit=sc.flood_unknown_frames,
            load_limit=sc.flood_load_limit, error_limit=sc.bus_error_frames, per_id={Frame.FORCE_TOP.frame_id: fast, Frame.FORCE_BOTTOM.frame_id: fast},
            slack_us=wall_allowance_us))
        self.enable = enable if enable is not None else EnableLine()
        self.supervisor = Supervisor(kernel, self.port, self.readings, sc, fw, lambda: self.exercise.phase,
                                     force_full_scale_n=cfg.sensors.full_scale_n, enable=self.enable,
                                     monitor=self.monitor)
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
        # A driver that moves during a stop is broken, not just stopped: the exercise goes to fault.
        self.supervisor.on_motion.append(lambda _e: self.exercise.fire(Event.FAULT))
        self.rx_response = Histogram()
        self._hb = 0
        self._rep_steps_at_start = 0
        c = fw.costs
        # The controller's fault handler: a task or hardware model that raises drops the drive's enable at that
        # instant, whoever runs the kernel (and if it is run on, the stop stays in force).
        kernel.on_fault(self._kernel_fault)
        self.watchdog: Watchdog = kernel.watchdog(fw.watchdog_periods * fw.exercise_period_us, self._watchdog_expired, name="iwdg")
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

    def _kernel_fault(self, record: FaultRecord) -> None:
        self.supervisor.trip(StopCause.INTERNAL_FAULT, Node.ARM_CTRL, f"firmware fault: {record.what}")

    def _watchdog_expired(self, kernel: Kernel, wd: Watchdog) -> None:
        unkicked = kernel.now - wd.last_kick_us
        why = (f"watchdog {wd.name} not kicked for {unkicked / 1000:.1f} ms (window {wd.window_us / 1000:g} ms)"
               + ("; on a wall clock: the host did not run the emulation meanwhile (its lateness is in the summary)"
                  if kernel.clock.kind is ClockKind.WALL else ""))
        self.supervisor.trip(StopCause.WATCHDOG, Node.ARM_CTRL, why)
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

    def open_repetition(self) -> tuple[int, int]:
        """RL steps run so far in the repetition in progress, and the step counter now (for a summary of a
        session that ended during a flexion: its record is closed only when the flexion ends)."""
        return self.control.stats.rl_steps - self._rep_steps_at_start, self.readings.position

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

    def inference_suspension_us(self) -> tuple[float | None, int]:
        """The loaded image's worst-case modelled latency (µs; None without an image) and the longest the control
        task can stay suspended on an inference: ``min(⌈latency⌉, coproc_deadline_us)`` — the done interrupt
        comes ``⌈latency⌉`` after the start, and at ``coproc_deadline_us`` the task resumes to make a protective
        stop. Without an image it is ``coproc_deadline_us``."""
        cap = self.cfg.firmware.coproc_deadline_us
        emulator = self.control.coproc.device.emulator
        if emulator is None:
            return None, cap
        latency = worst_case_latency_us(emulator.network, emulator.profile)
        return latency, min(math.ceil(latency), cap)

    def control_bound(self, specs: list[TaskSpec], cpu: Analysis) -> ControlBound:
        """The worst-case response of an RL step, suspension-oblivious (the suspension counted as execution:
        Chen et al., "Many suspensions, many problems", Real-Time Systems 55, 2019): :func:`rtos.analysis.analyse`
        of ``specs`` with control's WCET raised by the inference's suspension (:meth:`inference_suspension_us`)
        and by one more blocking, the longest lower-priority section, which may start while the task is
        suspended and then runs to its end (non-preemptive). Higher-priority work released during the
        suspension is so counted as interference. ``cpu`` is the CPU-only analysis of ``specs``."""
        spec = next(s for s in specs if s.name == "control")
        latency, suspension = self.inference_suspension_us()
        blocking = max((s.section for s in specs if s.priority < spec.priority), default=0)
        aware = dataclasses.replace(spec, wcet_us=spec.wcet_us + suspension + blocking)
        row = analyse([aware if s.name == "control" else s for s in specs]).task("control")
        return ControlBound(cpu_wcrt_us=cpu.task("control").wcrt_us, latency_us=latency, suspension_us=suspension,
                            suspension_capped=latency is None or math.ceil(latency) > suspension,
                            blocking_us=blocking, bound_us=row.wcrt_us, deadline_us=spec.deadline,
                            cpu_schedulable=cpu.schedulable, row=row)

    def analysis(self, specs: list[TaskSpec]) -> tuple[Analysis, ControlBound]:
        """The firmware's analysis of ``specs`` (:meth:`task_specs`): the CPU-only :func:`rtos.analysis.analyse`
        with control's row replaced by its suspension-aware one (:meth:`control_bound`: its C is the CPU WCET plus
        the suspension and the extra blocking), schedulable only if the CPU analysis is and the bound meets the
        control deadline; and the bound itself. ``neurehab wheelchair``'s summary and ``neurehab rtos`` use it."""
        cpu = analyse(specs)
        bound = self.control_bound(specs, cpu)
        tasks = tuple(bound.row if t.name == "control" else t for t in cpu.tasks)
        return dataclasses.replace(cpu, tasks=tasks, schedulable=bound.schedulable), bound


@dataclass(frozen=True)
class ControlBound:
    """An RL step's worst-case response against the control deadline (:meth:`Firmware.control_bound`), all µs.

    ``cpu_wcrt_us``: the CPU-only WCRT (None: unbounded); ``latency_us``: the image's worst-case modelled
    inference latency (None: no image); ``suspension_us``: the longest suspension on an inference,
    ``suspension_capped`` when that is ``coproc_deadline_us`` rather than the image's latency;
    ``blocking_us``: the extra lower-priority blocking; ``bound_us``: the suspension-aware WCRT (None: unbounded,
    the control level's utilisation with the suspension reaches 1); ``cpu_schedulable``: the CPU-only verdict of
    the whole task set; ``row``: control's row of the suspension-aware analysis.
    """

    cpu_wcrt_us: int | None
    latency_us: float | None
    suspension_us: int
    suspension_capped: bool
    blocking_us: int
    bound_us: int | None
    deadline_us: int
    cpu_schedulable: bool
    row: TaskAnalysis

    @property
    def holds(self) -> bool:
        """Whether the bound meets the control deadline."""
        return self.bound_us is not None and self.bound_us <= self.deadline_us

    @property
    def schedulable(self) -> bool:
        """The CPU analysis' verdict and the bound within the deadline."""
        return self.cpu_schedulable and self.holds

    @property
    def reason(self) -> str:
        """Why the firmware is not schedulable, in one line ("" if it is)."""
        parts = []
        if not self.cpu_schedulable:
            parts.append("the CPU-only response-time analysis fails (see the task table)")
        if not self.holds:
            source = ("coproc_deadline_us, the inference timeout" if self.latency_us is None else
                      f"coproc_deadline_us, below the image's worst-case latency {self.latency_us:.1f} µs"
                      if self.suspension_capped else f"the image's worst-case latency {self.latency_us:.1f} µs")
            bound = (f"is unbounded (its level's utilisation reaches 1), deadline {self.deadline_us} µs"
                     if self.bound_us is None else f"{self.bound_us} µs exceeds its deadline {self.deadline_us} µs")
            parts.append(f"control's worst-case response {bound} "
                         f"(CPU-only {self.cpu_wcrt_us} µs + inference suspension {self.suspension_us} µs, "
                         f"bounded by {source}, + blocking {self.blocking_us} µs + higher-priority interference)")
        return "; ".join(parts)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: the fields (``row`` left out), ``holds``, ``schedulable`` and ``reason``."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "row"}
        out.update(holds=self.holds, schedulable=self.schedulable, reason=self.reason)
        return out
