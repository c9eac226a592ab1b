"""The control loop: the actor's RL steps and the firmware's own trajectories, as one rtos task.

**Task ``control``** (event-driven, priority :data:`firmware_sim.tasks.PRIO_CONTROL`) runs one job at a time,
given by the exercise state machine (:meth:`ControlLoop.start`); a new job or a protective stop abandons the
current one at its next wait (it never sends a command once the supervisor has stopped).

**Actor job, KENV-trained actor** — first the coprocessor's episode reset (an abandoned job's inference still
running is awaited, at most ``coproc_deadline_us`` → else ``coproc_deadline``: the device takes no reset while it
infers), then one RL step per motor step, as KENV's steps are:

1. wait for both cuff forces received at least ``sample_settle_us`` after the stepper reported the last
   step done (so the samples were taken after the step: a force frame reaches the controller within that
   bound of its sample), at most ``sensor_deadline_us`` → else protective stop ``sensor_deadline``;
2. observation ``envs.observation.kinematic_observation(F_top, F_bottom, Position, last delay)`` —
   the function KENV itself builds its observations with (``observation_us`` of CPU);
3. coprocessor: write observation, start (``coproc_io_us``), wait for its done interrupt at most
   ``coproc_deadline_us`` → else ``coproc_deadline``; read the action (``coproc_io_us``); a NaN / out-of-
   range action → ``signal_invalid``;
4. ``envs.observation.kinematic_command`` → StepperCommand (1 pulse, ``StepDelay`` = the delay in µs;
   ``mapping_us`` + ``tx_frame_us``); the telemetry record (``telemetry_record_us``);
5. wait for the driver's StepperStatus echoing this command with no steps remaining (at most the delay
   plus ``stepper_timeout_us``), then repeat until the step counter reaches the env's range (750 steps).

The RL step's response time runs from its inputs being ready (KENV: the fresh samples; DENV: the release)
to the command sent; beyond ``control_deadline_us`` it is a counted deadline miss. The wait for the
samples is measured separately (``ControlStats.sensor_wait``).

**Actor job, DENV-trained actor** — periodic RL steps of the env's Δt (50 ms), released drift-free with
``DelayUntil``: latest forces (none younger than ``sensor_deadline_us`` → ``sensor_deadline``),
``envs.observation.dynamic_observation`` (with DENV's prescribed minimum-jerk reference from the angle the
repetition started at, ``envs.observation.dynamic_reference_angle`` at k·Δt, and the step counter's previous
value), the coprocessor as above, then ``envs.observation.dynamic_command``
(the device's own integration of the paper's hardware mapping, with its velocity estimate), clamped to
[rest, target]; the move's pulses are spaced to end ``move_guard_us`` before the next release, so the next
observation sees the arm where the command put it. The supervisor's speed limit applies to each move: no
more steps per Δt than ``SafetyConfig.speed_limit``·ω_peak·Δt (ω_peak = 1.875·(θ* − θ0)/D, the pace
:mod:`envs.pace` measures; ⌊·⌋ in steps, so the limit is never exceeded); a faster command is slowed to it,
the device's velocity estimate follows what it commanded, and ``ControlStats.speed_limited`` counts it. The
job ends when the target step is commanded and reached.

**Trajectory job** (homing, extension): optionally hold first (StepCount 0), then the pulses of the
firmware's profile (one pulse time per step) in chunks of at most ``trajectory_chunk_us``: each chunk is one
command of n pulses at the chunk's mean interval, sent when the driver reports the previous chunk done —
which it does within one pulse interval, so the driver keeps the pulse train's rhythm from one chunk to the
next (see the driver's reference rule) and the arm never pauses.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from envs.dynamic import DynamicConfig
from envs.kinematic import KinematicConfig, minimum_jerk_position
from envs.observation import (
    MINIMUM_JERK_PEAK,
    ReadingError,
    dynamic_command,
    dynamic_observation,
    dynamic_reference_angle,
    kinematic_command,
    kinematic_observation,
)
from firmware_sim.bus import NodePort
from firmware_sim.config import FirmwareConfig
from firmware_sim.frames import CoprocState, Frame, Node, StepDirection, StepperState, StopCause
from firmware_sim.nodes.coproc import CoprocessorNode
from firmware_sim.plant import EnvKind
from firmware_sim.tasks.reception import Readings
from firmware_sim.tasks.safety import Supervisor
from firmware_sim.tasks.telemetry import RLStepRecord, Telemetry
from neuromorphic_coproc import CoprocError, ObservationError
from rtos import Charge, DelayUntil, Kernel, Task, Timeout, WaitNotify
from rtos.stats import Histogram


class JobKind(enum.Enum):
    """What the control loop is doing."""

    ACTOR = "actor"
    TRAJECTORY = "trajectory"


@dataclass(frozen=True)
class Job:
    """A job: the actor's flexion, or a trajectory: after a hold of ``hold_us``, one pulse in ``direction``
    (±1) at each of ``pulse_offsets_us`` (increasing, µs after the motion starts)."""

    kind: JobKind
    name: str
    pulse_offsets_us: tuple[int, ...] = ()
    direction: int = -1
    hold_us: int = 0


@lru_cache(maxsize=64)
def minimum_jerk_offsets(steps: int, duration_us: int) -> tuple[int, ...]:
    """When a minimum-jerk move of ``steps`` over ``duration_us`` passes each step: t_j = D·s_j with
    x(s_j) = j/steps, x(s) = 10s³ − 15s⁴ + 6s⁵ (``envs.kinematic.minimum_jerk_position``), by bisection.

    A pure function of its arguments returning a tuple: cached, since every repetition's extension asks for
    the same one (50 bisection rounds over every step cost about as much as a second of virtual time)."""
    if steps <= 0:
        return ()
    p = np.arange(1, steps + 1, dtype=np.float64) / steps
    lo, hi = np.zeros_like(p), np.ones_like(p)
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        below = np.array([minimum_jerk_position(float(m)) for m in mid]) < p
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    return tuple(int(round(float(x) * duration_us)) for x in 0.5 * (lo + hi))


class _Aborted(Exception):
    """The job was replaced or a protective stop is in force."""


@dataclass
class ControlStats:
    """What the control loop measured: RL steps, response times, deadline misses, late releases."""

    rl_steps: int = 0
    commands: int = 0
    deadline_misses: int = 0
    late_releases: int = 0
    speed_limited: int = 0  # DENV moves the supervisor's speed limit slowed

    def __post_init__(self) -> None:
        self.response = Histogram()  # inputs ready (KENV: fresh samples; DENV: release) → command sent, µs
        self.sensor_wait = Histogram()  # KENV: step reported → fresh samples of both sensors, µs


class ControlLoop:
    """The control task's state; :meth:`task` is its body."""

    def __init__(self, kernel: Kernel, port: NodePort, readings: Readings, supervisor: Supervisor,
                 coproc: CoprocessorNode, telemetry: Telemetry, fw: FirmwareConfig,
                 kind: EnvKind, env_cfg: KinematicConfig | DynamicConfig, target_steps: int,
                 repetition: Callable[[], int]) -> None:
        self.kernel = kernel
        self.port = port
        self.r = readings
        self.sup = supervisor
        self.coproc = coproc
        self.telemetry = telemetry
        self.fw = fw
        self.costs = fw.costs
        self.kind = kind
        self.env_cfg = env_cfg
        self.target_steps = target_steps
        self.repetition = repetition
        self.task_handle: Task | None = None
        self.job: Job | None = None
        self.gen = 0
        self.finished = 0
        self.counter = 0
        self.stats = ControlStats()
        self._coproc_done = False
        supervisor.on_trip.append(lambda _e: self._wake())

    # ------------------------------------------------------------------ the exercise's interface
    def start(self, job: Job) -> None:
        """Replace the current job with ``job``."""
        self.gen += 1
        self.job = job
        self._wake()

    def abort(self) -> None:
        """Drop the current job (the stepper keeps holding where it is)."""
        self.gen += 1
        self.job = None
        self._wake()

    @property
    def done(self) -> bool:
        """Whether the current job has finished."""
        return self.job is not None and self.finished == self.gen

    def _wake(self) -> None:
        if self.task_handle is not None:
            self.kernel.notify(self.task_handle)

    # ------------------------------------------------------------------ the task
    def task(self) -> Iterator[Any]:
        while True:
            job = self.job
            if job is None or self.finished == self.gen or self.sup.stopped:
                yield WaitNotify()
                continue
            gen = self.gen
            try:
                if job.kind is JobKind.ACTOR:
                    body = self._actor_kenv(gen) if self.kind is EnvKind.KINEMATIC else self._actor_denv(gen)
                else:
                    body = self._trajectory(gen, job)
                yield from body
                if gen == self.gen:
                    self.finished = gen
            except _Aborted:
                pass

    def _check(self, gen: int) -> None:
        if gen != self.gen or self.sup.stopped:
            raise _Aborted

    def _wait(self, gen: int, cond: Callable[[], bool], timeout_us: int) -> Generator[Any, Any, bool]:
        """Block until ``cond()`` (re-checked at every notification) or ``timeout_us``; False on timeout."""
        kernel, r, me, sup = self.kernel, self.r, self.task_handle, self.sup
        deadline = kernel.now + timeout_us
        while True:  # woken by most frames while waiting: _check inline, the look-ups done once above
            if gen != self.gen or sup.stopped:
                raise _Aborted
            if cond():
                return True
            left = deadline - kernel.now
            if left <= 0:
                return False
            r.waiter = me
            try:
                yield WaitNotify(left)
            except Timeout:
                pass
            finally:
                r.waiter = None

    def _send_move(self, gen: int, steps: int, interval_us: int) -> Iterator[Any]:
        """Send a StepperCommand for ``steps`` (signed; 0 = hold for ``interval_us``)."""
        yield Charge(self.costs.tx_frame_us)
        self._check(gen)
        self.counter = (self.counter + 1) & 0xFF
        self.port.send(Frame.STEPPER_COMMAND, {
            "StepDelay": max(1, min(int(interval_us), 16_777_215)), "StepCount": min(abs(steps), 65535),
            "StepDirection": int(StepDirection.NEGATIVE if steps < 0 else StepDirection.POSITIVE),
            "CommandCounter": self.counter,
        })
        self.stats.commands += 1

    def _move_done(self) -> bool:
        r = self.r
        return r.command_echo == self.counter and r.steps_remaining == 0 and r.stepper_state is not StepperState.MOVING

    def _infer(self, gen: int, obs: np.ndarray) -> Generator[Any, Any, Any]:
        """Coprocessor round trip; returns the InferenceResult (trips and aborts on a deadline miss or NaN)."""
        yield Charge(self.costs.coproc_io_us)
        self._check(gen)
        self._coproc_done = False

        def done() -> None:
            if gen == self.gen:  # an inference of an abandoned job must not satisfy the next job's wait
                self._coproc_done = True
            self._wake()  # but it ends an episode reset's wait for the device (_reset_coproc)

        try:
            self.coproc.start(obs, done)
        except ObservationError as exc:
            self.sup.trip(StopCause.SIGNAL_INVALID, Node.COPROC, f"observation refused by the coprocessor: {exc}")
            raise _Aborted from None
        except CoprocError as exc:  # the device refused the command itself (its state), not the observation
            self.sup.trip(StopCause.INTERNAL_FAULT, Node.COPROC, f"coprocessor refused the inference: {exc}")
            raise _Aborted from None
        ok = yield from self._wait(gen, lambda: self._coproc_done, self.fw.coproc_deadline_us)
        if not ok:
            self.sup.trip(StopCause.COPROC_DEADLINE, Node.COPROC,
                          f"no inference result within {self.fw.coproc_deadline_us} µs of its start")
            raise _Aborted
        yield Charge(self.costs.coproc_io_us)
        result = self.coproc.read()
        return result

    def _reset_coproc(self, gen: int) -> Iterator[Any]:
        """Episode reset of the coprocessor (SLeaky membranes to 0) at the start of an actor job.

        The device takes no reset while it infers: an inference of an abandoned job (a stop came during it, then
        the operator's reset and a new flexion) may still run. Its done interrupt is awaited, at most
        ``coproc_deadline_us`` → else ``coproc_deadline``, as for an inference of this job."""
        coproc = self.coproc
        if coproc.state() is CoprocState.BUSY:
            idle = yield from self._wait(gen, lambda: coproc.state() is not CoprocState.BUSY, self.fw.coproc_deadline_us)
            if not idle:
                self.sup.trip(StopCause.COPROC_DEADLINE, Node.COPROC,
                              f"the coprocessor is still running an abandoned inference {self.fw.coproc_deadline_us} µs "
                              "after the episode reset was due (it takes no reset while it infers)")
                raise _Aborted
        try:
            coproc.reset_state()
        except CoprocError as exc:
            self.sup.trip(StopCause.INTERNAL_FAULT, Node.COPROC, f"coprocessor refused its reset: {exc}")
            raise _Aborted from None

    def _observe(self, build: Callable[[], np.ndarray]) -> np.ndarray:
        try:
            return build()
        except ReadingError as exc:
            self.sup.trip(StopCause.SIGNAL_INVALID, Node.ARM_CTRL, str(exc))
            raise _Aborted from None

    def _record(self, t_us: int, step: int, obs: np.ndarray, result: Any, steps: int, interval: int, response: int) -> None:
        c = result.counters
        self.telemetry.record(RLStepRecord(
            t_us=t_us, repetition=self.repetition(), step=step, obs=tuple(float(x) for x in obs),
            action=tuple(float(x) for x in result.action), command=(steps, interval),
            force_top_n=self.r.force_top_n, force_bottom_n=self.r.force_bottom_n,
            angle_deg=math.degrees(self.r.position * self.env_cfg.stepper.step_rad), latency_us=float(result.latency_us),
            spikes=int(c.total_spikes), time_steps=int(c.time_steps), energy_uj=float(result.energy_uj),
            response_us=response,
        ))
        self.stats.rl_steps += 1
        self.stats.response.add(response)
        if response > self.fw.control_deadline_us:
            self.stats.deadline_misses += 1

    # ------------------------------------------------------------------ KENV actor
    def _actor_kenv(self, gen: int) -> Iterator[Any]:
        cfg: KinematicConfig = self.env_cfg  # type: ignore[assignment]
        kw = dict(arm=cfg.arm, stepper=cfg.stepper, delay_min_ms=cfg.delay_min_ms, delay_max_ms=cfg.delay_max_ms)
        r, fw = self.r, self.fw
        yield from self._reset_coproc(gen)
        last_delay_ms = cfg.delay_max_ms  # KENV's reset: the stepper idles slowly
        t_step = self.kernel.now
        step = 0
        while r.position < self.target_steps:
            since = t_step + fw.sample_settle_us
            fresh = yield from self._wait(gen, lambda: r.fresh_forces(since), fw.sample_settle_us + fw.sensor_deadline_us)
            if not fresh:
                self.sup.trip(StopCause.SENSOR_DEADLINE, Node.FORCE_TOP if r.force_top_us < since else Node.FORCE_BOTTOM,
                              f"no force sample within {fw.sensor_deadline_us} µs after the step")
                raise _Aborted
            t_obs = self.kernel.now
            self.stats.sensor_wait.add(t_obs - t_step)
            position = r.position
            obs = self._observe(lambda: kinematic_observation(r.force_top_n, r.force_bottom_n, position, last_delay_ms, **kw))
            yield Charge(self.costs.observation_us)
            result = yield from self._infer(gen, obs)
            delay = float(result.action[0])
            if not self.sup.check_value("KENV action (delay ms)", delay, -1e6, 1e6, Node.COPROC):
                raise _Aborted
            yield Charge(self.costs.mapping_us)
            cmd = kinematic_command(delay, position, delay_min_ms=cfg.delay_min_ms, delay_max_ms=cfg.delay_max_ms)
            yield from self._send_move(gen, cmd.steps, cmd.step_interval_us)
            yield Charge(self.costs.telemetry_record_us)
            self._record(t_obs, step, obs, result, cmd.steps, cmd.step_interval_us, self.kernel.now - t_obs)
            last_delay_ms = cmd.step_interval_us / 1000.0
            step += 1
            ok = yield from self._wait(gen, self._move_done, cmd.duration_us + fw.stepper_timeout_us)
            if not ok:
                self.sup.trip(StopCause.STEPPER_STALL, Node.STEPPER,
                              f"the stepper did not report the step done within {cmd.duration_us + fw.stepper_timeout_us} µs")
                raise _Aborted
            t_step = r.stepper_us

    # ------------------------------------------------------------------ DENV actor
    def _actor_denv(self, gen: int) -> Iterator[Any]:
        cfg: DynamicConfig = self.env_cfg  # type: ignore[assignment]
        r, fw = self.r, self.fw
        yield from self._reset_coproc(gen)
        dt_us = round(cfg.dt_s * 1e6)
        peak = MINIMUM_JERK_PEAK * cfg.target_angle_rad / cfg.exercise_duration_s  # the env's speed unit
        t0 = self.kernel.now
        theta0 = r.position * cfg.stepper.step_rad
        limit = self.sup.cfg.speed_limit  # the pace's peak-speed limit, in steps per RL step
        omega_peak = MINIMUM_JERK_PEAK * (cfg.target_angle_rad - theta0) / cfg.exercise_duration_s
        max_steps = max(1, math.floor(limit * omega_peak * cfg.dt_s / cfg.stepper.step_rad)) if limit > 0 else None
        prev_position = r.position
        omega = 0.0
        last_torque = 0.0
        k = 0
        while True:
            release = t0 + k * dt_us
            late = yield DelayUntil(release)
            if late:
                self.stats.late_releases += 1
            self._check(gen)
            now = self.kernel.now
            if now - min(r.force_top_us, r.force_bottom_us) > fw.sensor_deadline_us:
                node = Node.FORCE_TOP if r.force_top_us <= r.force_bottom_us else Node.FORCE_BOTTOM
                self.sup.trip(StopCause.SENSOR_DEADLINE, node, f"latest force sample older than {fw.sensor_deadline_us} µs")
                raise _Aborted
            position = r.position
            top, bottom = r.force_top_n, r.force_bottom_n
            reference = dynamic_reference_angle(k * cfg.dt_s, theta0, cfg.target_angle_rad, cfg.exercise_duration_s)
            obs = self._observe(lambda: dynamic_observation(
                top, bottom, position, last_torque, prev_step_count=prev_position, reference_angle_rad=reference,
                arm=cfg.arm, stepper=cfg.stepper, target_angle_rad=cfg.target_angle_rad,
                torque_max_nm=cfg.torque_max_nm, dt_s=cfg.dt_s, peak_speed_rad_s=peak))
            yield Charge(self.costs.observation_us)
            result = yield from self._infer(gen, obs)
            torque = float(result.action[0])
            if not self.sup.check_value("DENV action (torque N·m)", torque, -1e6, 1e6, Node.COPROC):
                raise _Aborted
            yield Charge(self.costs.mapping_us)
            cmd, omega = dynamic_command(torque, position, omega, top, bottom, arm=cfg.arm, stepper=cfg.stepper,
                                         friction=cfg.friction, dt_s=cfg.dt_s, torque_max_nm=cfg.torque_max_nm)
            target = min(max(cmd.target_step, 0), self.target_steps)
            if target != cmd.target_step and target == 0:
                omega = 0.0  # the arm rests on the lower stop
            steps = target - position
            if max_steps is not None and abs(steps) > max_steps:
                steps = max_steps if steps > 0 else -max_steps
                target = position + steps
                omega = steps * cfg.stepper.step_rad / cfg.dt_s  # the device moves at the limit, and knows it
                self.stats.speed_limited += 1
            span = max(1, dt_us - fw.move_guard_us)
            interval = span // abs(steps) if steps else span
            yield from self._send_move(gen, steps, interval)
            yield Charge(self.costs.telemetry_record_us)
            self._record(now, k, obs, result, steps, interval, self.kernel.now - release)
            last_torque = min(max(torque, 0.0), cfg.torque_max_nm)  # the env's action clip: its τ_s,prev
            prev_position = position
            k += 1
            if target >= self.target_steps:
                ok = yield from self._wait(gen, lambda: self._move_done() and r.position >= self.target_steps,
                                           dt_us + fw.stepper_timeout_us)
                if ok:
                    return

    # ------------------------------------------------------------------ firmware trajectories
    def _trajectory(self, gen: int, job: Job) -> Iterator[Any]:
        fw, r = self.fw, self.r
        if job.hold_us:
            yield from self._send_move(gen, 0, job.hold_us)
            yield from self._wait(gen, lambda: False, job.hold_us)
        times = job.pulse_offsets_us
        i, n = 0, len(times)
        while i < n:
            start = times[i - 1] if i else 0
            j = i + 1
            while j < n and times[j] - start <= fw.trajectory_chunk_us:
                j += 1
            count = j - i
            interval = max(1, round((times[j - 1] - start) / count))
            yield from self._send_move(gen, job.direction * count, interval)
            ok = yield from self._wait(gen, self._move_done, count * interval + fw.stepper_timeout_us)
            if not ok:
                self.sup.trip(StopCause.STEPPER_STALL, Node.STEPPER,
                              f"the stepper did not finish a {count}-step move within {count * interval + fw.stepper_timeout_us} µs")
                raise _Aborted
            i = j
