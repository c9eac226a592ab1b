"""One emulated wheelchair, assembled from a config: kernel, CAN bus, plant, nodes, bootloader, firmware.

:class:`Wheelchair` builds, in this order:

1. the rtos :class:`~rtos.Kernel` on the given clock (virtual by default) and the :class:`~firmware_sim.bus.CanBus`;
2. the bootloader on the emulated flash: an ``image`` handed in is written to the candidate slot (verified:
   trusted key, signature, hash, version counter, chip profile) and test-booted; without one, an empty active
   slot is provisioned with the shipped actor (:data:`DEFAULT_IMAGE`); then :meth:`Bootloader.boot` picks
   the image to run. A refused image leaves every slot as it was and the wheelchair idle and safe: no actor,
   ``start`` refused with the reason (:attr:`Wheelchair.refused`);
3. the coprocessor node with the booted image (its metadata names the env the actor was trained on, which
   picks the plant's model and the firmware's observation and command mapping; an image whose observation
   or action size differs from that mapping's is not run, with the reason);
4. the plant (:class:`~firmware_sim.plant.Plant`), the stepper driver and the two force sensor nodes; with
   ``remote_stepper`` the driver runs in another process on the shared bus
   (:mod:`firmware_sim.nodes.stepper_process`) and :class:`~firmware_sim.nodes.remote_stepper.RemoteStepper`
   makes the plant follow the rotor position it reports;
5. the firmware (:class:`~firmware_sim.firmware.Firmware`). On a wall clock its sensor, coprocessor and
   stepper deadlines, the supervisor's stop-frame deadline and motion settle time, and the bus monitor's
   budgets get ``firmware.wall_clock_allowance_us`` more: the emulation is itself late by the host's
   scheduling (the clock reports it), which a real controller is not.

The plant's repetitions are bracketed by the exercise's transitions (entering ``flexion`` begins one, leaving
it ends it and stores the env's return in the repetition's record). A test-booted image is confirmed once a
repetition reached its target with no protective stop (the self-check); otherwise the next boot reverts it.

:meth:`Wheelchair.run_session` presses start and runs until the session is over (complete, stopped,
refused) or ``seconds`` of kernel time; :mod:`firmware_sim.summary` turns the result into the report.
With ``on_stop=OnStop.WAIT`` a protective stop does not end the session: the wheelchair waits (motor off,
enable line low) for the documented reset — a ResetCommand on the bus, from :meth:`send_reset` (the
operator's key) or a bench tool — and then presses start again, so the session restarts from homing. When a
firmware task or a hardware model raises, the firmware's fault handler (:meth:`rtos.Kernel.on_fault`) trips
``internal_fault`` at that instant (the enable line drops), as a real controller's fault handler would leave the
drive, and the kernel stops on the fault; :meth:`interrupt` does the same for Ctrl-C.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import can
import numpy as np

from envs.controllers import ReferenceReturns, reference_returns
from envs.replay import DynamicPricer

from firmware_sim.bootloader import Bootloader, BootResult, Slot
from firmware_sim.bus import BusConfig, CanBus
from firmware_sim.config import WheelchairConfig
from firmware_sim.enable_line import EnableLine
from firmware_sim.firmware import Firmware
from firmware_sim.flash import Flash, RamFlash
from firmware_sim.frames import Frame, Node, Phase, ResetAction, StopCause, info
from firmware_sim.nodes.coproc import CoprocessorNode
from firmware_sim.nodes.force import ForceSensorNode
from firmware_sim.nodes.remote_stepper import RemoteStepper
from firmware_sim.nodes.stepper import StepperNode
from firmware_sim.plant import EnvKind, Plant
from firmware_sim.tasks.exercise import Repetition, Transition
from firmware_sim.trust import SHIPPED_KEY, chair_keys  # noqa: F401 - SHIPPED_KEY: re-exported (callers import it from here)
from neuromorphic_coproc import Coprocessor, ImageError, load_profile
from rtos import Clock, ClockKind, Kernel, KernelConfig, RunReport, StopReason

IMAGE_DIR = Path(__file__).with_name("images")
DEFAULT_IMAGE = IMAGE_DIR / "kenv-hsac-s1-sleaky-tau6.img"
DEFAULT_PROFILE = "loihi"
#: Kernel time after the session ends during which the wheelchair keeps running (telemetry flush, last frames).
TAIL_US = 200_000


class OnStop(enum.Enum):
    """What a protective stop does to the session (``--on-stop``)."""

    EXIT = "exit"  # the session ends (after TAIL_US)
    WAIT = "wait"  # wait for the reset, then start again


class Wheelchair:
    """An emulated wheelchair; see the module docstring for what it is made of."""

    def __init__(
        self,
        cfg: WheelchairConfig | None = None,
        *,
        image: bytes | None = None,
        trusted_keys: Sequence[bytes] | None = None,
        clock: Clock | None = None,
        bus: BusConfig | None = None,
        flash: Flash | None = None,
        seed: int = 0,
        profile: str = DEFAULT_PROFILE,
        kernel_config: KernelConfig | None = None,
        remote_stepper: bool = False,
    ) -> None:
        cfg = cfg if cfg is not None else WheelchairConfig()
        self.allowance_us = 0
        if clock is not None and clock.kind is ClockKind.WALL:
            # The emulation itself runs late by the host's scheduling (reported as lateness); a deadline this
            # close would turn that into protective stops the wheelchair would never see.
            fw = cfg.firmware
            self.allowance_us = a = fw.wall_clock_allowance_us
            sc = cfg.safety
            cfg = replace(cfg, firmware=replace(fw, sensor_deadline_us=fw.sensor_deadline_us + a,
                                                coproc_deadline_us=fw.coproc_deadline_us + a,
                                                stepper_timeout_us=fw.stepper_timeout_us + a),
                          safety=replace(sc, stop_frame_deadline_us=sc.stop_frame_deadline_us + a,
                                         motion_settle_us=sc.motion_settle_us + a))
        self.cfg = cfg
        self.seed = seed
        self.flash = flash if flash is not None else RamFlash()
        self.kernel = Kernel(clock, kernel_config)
        self.bus = CanBus(self.kernel, bus)
        try:  # a part that cannot be built (a bad patient profile, a flash) must not leave the bus open
            keys = chair_keys(self.flash, trusted_keys or ())  # factory + provisioned + given: each adds (firmware_sim.trust)
            chip = load_profile(profile)
            self.bootloader = Bootloader(self.flash, keys, chip)
            self.refused = ""
            self.boot: BootResult = self._boot(image)
            self.coproc = CoprocessorNode(self.kernel, self.bus, Coprocessor(keys, chip))
            kind = EnvKind.KINEMATIC
            reason = self.refused or ("" if self.boot.data is not None else self.boot.reason)
            if self.boot.data is not None and not self.refused:
                try:
                    self.coproc.load(self.boot.data)
                    assert self.boot.image is not None
                    kind = EnvKind.from_image_metadata(self.boot.image.description.get("metadata", {}))
                except (ImageError, ValueError) as exc:
                    reason = f"actor image cannot run: {exc}"
            self.kind = kind
            self.plant = Plant(kind, self.cfg.patient, seed)
            summary = self.coproc.summary
            if not reason and summary is not None:
                obs = self.plant.env.observation_space.shape
                act = self.plant.env.action_space.shape
                if (summary.obs_dim,) != obs or (summary.act_dim,) != act:
                    reason = (f"actor image expects observation ({summary.obs_dim},) and action ({summary.act_dim},), the "
                              f"firmware's {kind.short.upper()} mapping gives {obs} and {act}: export an actor trained on "
                              f"the current {kind.short.upper()}")
            self.actor_reason = reason
            # A driver in another process (on a remote bus) moves its own rotor; the plant here follows its reports.
            # The drive's hard-wired enable (safe torque off) from the supervisor; a driver in another process has none.
            self.enable = EnableLine()
            self.stepper: StepperNode | RemoteStepper = (
                RemoteStepper(self.bus, self.plant, self.cfg.stepper) if remote_stepper
                else StepperNode(self.kernel, self.bus, self.plant, self.cfg.stepper, enable=self.enable))
            self.sensors = [ForceSensorNode(self.kernel, self.bus, self.plant, node, self.cfg.sensors, seed)
                            for node in (Node.FORCE_TOP, Node.FORCE_BOTTOM)]
            self.firmware = Firmware(self.kernel, self.bus, self.cfg, self.coproc, self.flash, kind, self.plant.cfg,
                                     self.plant.target_steps(), reason, enable=self.enable,
                                     wall_allowance_us=self.allowance_us)
            self.operator = self.bus.attach(Node.OPERATOR, queue=False)
            self.confirmed = False
            self.report: RunReport | None = None
            self.firmware.exercise.listeners.append(self._on_transition)
            self._reset_counter = 0
            self.interrupted = False
            self.time_limited = False  # run_session's time limit came before the end of the session
            self.restarts = 0  # starts pressed again after a reset (OnStop.WAIT)
            self._pricer: DynamicPricer | None = None  # DENV repetitions' return (made at the first)
            self._reference: ReferenceReturns | None = None  # and the patient's reference returns for their score
        except BaseException:
            self.bus.shutdown()
            raise

    # ------------------------------------------------------------------ boot
    def _boot(self, image: bytes | None) -> BootResult:
        bl = self.bootloader
        if image is not None:
            try:
                bl.write_candidate(image)
                bl.request_test()
            except ImageError as exc:
                self.refused = str(exc) if str(exc).startswith("image refused") else f"image refused: {exc}"
                return BootResult(bl.boot().slot, None, None, False, False, self.refused)
        elif bl.slot_image(Slot.ACTIVE) is None:
            bl.provision(DEFAULT_IMAGE.read_bytes())
        return bl.boot()

    # ------------------------------------------------------------------ harness hooks
    def _on_transition(self, tr: Transition) -> None:
        ex = self.firmware.exercise
        if tr.new is Phase.FLEXION:
            self.plant.begin_repetition(self.kernel.now)
        elif tr.old is Phase.FLEXION:
            ret = self.plant.end_repetition()
            if ex.s.repetitions and self.kind is EnvKind.KINEMATIC:
                ex.s.repetitions[-1].env_return = ret
            elif ex.s.repetitions and self.kind is EnvKind.DYNAMIC:
                self._price_denv(ex.s.repetitions[-1])
            if (self.boot.testing and not self.confirmed and tr.new is Phase.EXTENSION and not ex.s.timed_out
                    and not self.firmware.supervisor.events):
                self.bootloader.confirm()
                self.confirmed = True

    def _price_denv(self, rep: Repetition) -> None:
        """A DENV repetition's return — DENV's own reward of what the wheelchair did, step by recorded step
        (:class:`envs.replay.DynamicPricer`) — and its score against the patient's reference controllers."""
        records = [r for r in self.firmware.telemetry.steps if r.repetition == rep.index]
        if not records:
            return
        if self._pricer is None:
            self._pricer = DynamicPricer(self.plant.cfg)
        priced = self._pricer.price(np.array([r.obs for r in records]), np.array([r.action for r in records]))
        rep.env_return = float(sum(p.reward for p in priced))
        rep.env_score = self._denv_reference().score(rep.env_return)

    def _denv_reference(self) -> ReferenceReturns:
        if self._reference is None:
            self._reference = reference_returns(self.plant.env.patient.profile, self.plant.cfg)
        return self._reference

    def send_reset(self, action: ResetAction = ResetAction.CLEAR_STOP) -> None:
        """The operator's explicit reset (a ResetCommand frame on the bus)."""
        self._reset_counter = (self._reset_counter + 1) & 0xFF
        self.operator.send(Frame.RESET_COMMAND, {"ResetAction": int(action), "ResetCounter": self._reset_counter})

    # ------------------------------------------------------------------ running
    def session_over(self, on_stop: OnStop = OnStop.EXIT) -> bool:
        """Complete, refused to start, or (``OnStop.EXIT``) stopped or faulted."""
        ex = self.firmware.exercise
        s = ex.s
        stopped = on_stop is OnStop.EXIT and ex.phase in (Phase.PROTECTIVE_STOP, Phase.FAULT)
        return (s.session_complete and ex.phase is Phase.IDLE) or stopped or bool(s.start_refused)

    def run_session(self, seconds: float | None = None, *, on_tick: Callable[[Wheelchair], None] | None = None,
                    tick_us: int = 100_000, on_stop: OnStop = OnStop.EXIT) -> RunReport:
        """Press start and run until the session is over (plus :data:`TAIL_US`) or ``seconds`` of kernel time."""
        k = self.kernel
        limit = None if seconds is None else k.now + round(seconds * 1e6)
        if limit is None:
            ex = self.cfg.exercise
            per_rep = ex.repetition_timeout_s + ex.hold_s + ex.lower_s + ex.rest_s + 5.0
            limit = k.now + round((ex.repetitions * per_rep + 10.0) * 1e6)
        self.firmware.start()
        end_at: int | None = None
        report = None
        exercise = self.firmware.exercise
        was_stopped = False
        while True:
            target = min(limit, k.now + tick_us) if end_at is None else min(limit, end_at)
            report = k.run(until_us=target)
            if report.reason is StopReason.FAULT:
                self.report = report
                self.fault_stop(report.message)
            if on_tick is not None:
                on_tick(self)
            if report.reason is not StopReason.UNTIL or k.now >= limit:
                self.time_limited = report.reason is StopReason.UNTIL and end_at is None
                break
            if end_at is not None and k.now >= end_at:
                break
            stopped = exercise.phase in (Phase.PROTECTIVE_STOP, Phase.FAULT)
            if on_stop is OnStop.WAIT and was_stopped and exercise.phase is Phase.IDLE \
                    and not exercise.s.session_complete:
                self.restarts += 1
                self.firmware.start()  # reset done: the operator's start again
            was_stopped = stopped
            if end_at is None and self.session_over(on_stop):
                end_at = k.now + TAIL_US
        self.report = report
        return report

    def fault_stop(self, why: str) -> None:
        """The kernel stopped on a fault: make sure the drive's enable is off. The firmware's fault handler has
        already tripped at the fault's instant (:meth:`rtos.Kernel.on_fault`); this catches a stop with no
        fault record behind it (the first stop wins, so the handler's reason is the one kept)."""
        self.firmware.supervisor.trip(StopCause.INTERNAL_FAULT, Node.ARM_CTRL, f"firmware fault: {why}")

    def interrupt(self) -> None:
        """Ctrl-C: stop the motion now (enable line low, ProtectiveStop queued) and mark the session interrupted."""
        self.interrupted = True
        self.firmware.supervisor.trip(StopCause.OPERATOR, Node.OPERATOR, "session interrupted (Ctrl-C)")

    def close(self) -> None:
        self.bus.shutdown()

    def __enter__(self) -> Wheelchair:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ helpers for reports and tests
    def frame_time_us(self, frame: Frame) -> int:
        """Duration of ``frame`` with all-zero data bytes (the analysis' shortest inter-arrival of frames)."""
        i = info(frame)
        return self.bus.frame_time_us(can.Message(arbitration_id=i.frame_id, data=bytes(i.length), is_extended_id=False))

