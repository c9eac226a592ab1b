"""The neuromorphic coprocessor on the controller board: the emulator behind its command interface.

The ARM drives :class:`neuromorphic_coproc.Coprocessor` through its commands (``load_image``,
``reset_state``, ``write_observation``, ``start``, ``read_counters``), each given the kernel's time in µs;
the commands themselves are register accesses whose CPU cost the firmware charges (``coproc_io_us``). An
inference started at t finishes at ``t + ⌈latency⌉`` (the chip profile's model): at that instant this node
raises its *done interrupt* (the callback the controller passed to :meth:`CoprocessorNode.start`) and sends
**CoprocStatus** (``InferenceLatency`` µs, ``Spikes`` summed over time steps and layers, ``TimeSteps``,
``CoprocState``, ``InferenceCounter``) on the CAN bus as node ``COPROC``, for the operator and the logs. It also
sends **HeartbeatCoproc** every ``heartbeat_period_us``.

Faults (:meth:`CoprocessorNode.inject`): ``HANG`` — the next inference never raises its done interrupt;
``NAN_OUTPUT`` — the next action read back is NaN (a corrupted result register); ``SILENT`` — no more
heartbeats (a dead chip).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable

import numpy as np

from firmware_sim.bus import CanBus
from firmware_sim.frames import CoprocState, Frame, Node, NodeState
from neuromorphic_coproc import Coprocessor, DeviceState, InferenceResult
from neuromorphic_coproc.interface import ImageSummary
from rtos import Kernel

_STATE = {
    DeviceState.EMPTY: CoprocState.NO_IMAGE, DeviceState.IDLE: CoprocState.IDLE, DeviceState.READY: CoprocState.READY,
    DeviceState.BUSY: CoprocState.BUSY, DeviceState.DONE: CoprocState.IDLE,
}


class CoprocFault(enum.Enum):
    """Faults a test can inject into the coprocessor (see the module docstring)."""

    HANG = "hang"
    NAN_OUTPUT = "nan_output"
    SILENT = "silent"


class CoprocessorNode:
    """``device`` (a :class:`Coprocessor` with the wheelchair's trusted keys and chip profile) on the board."""

    def __init__(self, kernel: Kernel, bus: CanBus, device: Coprocessor, heartbeat_period_us: int = 100_000) -> None:
        self.kernel = kernel
        self.device = device
        self.port = bus.attach(Node.COPROC, queue=False)
        self.summary: ImageSummary | None = None
        self.inferences = 0
        self.last: InferenceResult | None = None
        self._hang = False
        self._nan = False
        self._silent = False
        self._hb = 0
        kernel.call_every(heartbeat_period_us, self._heartbeat, start_us=kernel.now + heartbeat_period_us // 8,
                          name="hb-coproc")

    def inject(self, fault: CoprocFault) -> None:
        if fault is CoprocFault.HANG:
            self._hang = True
        elif fault is CoprocFault.NAN_OUTPUT:
            self._nan = True
        else:
            self._silent = True

    # ------------------------------------------------------------------ the command interface (ARM side)
    def load(self, data: bytes) -> ImageSummary:
        """Install a (bootloader-verified) image; the device verifies it once more itself."""
        self.summary = self.device.load_image(data, self.kernel.now)
        return self.summary

    def reset_state(self) -> None:
        """Episode reset: membranes to 0; the next inference is an episode's first (SLeaky: T time steps)."""
        self.device.reset_state(self.kernel.now)

    def start(self, obs: np.ndarray, on_done: Callable[[], None]) -> int:
        """Latch ``obs`` and start an inference; ``on_done`` runs (interrupt context) when it finishes.

        Returns the time it will finish. Raises :class:`neuromorphic_coproc.ObservationError` for a NaN or
        mis-shaped observation (nothing starts).
        """
        now = self.kernel.now
        self.device.write_observation(obs, now)
        done_at = self.device.start(now)
        if self._hang:
            self._hang = False
        else:
            self.kernel.call_at(done_at, self._done, on_done, name="coproc-done")
        return done_at

    def read(self) -> InferenceResult:
        """The finished inference (action, counters, modelled latency µs and energy µJ)."""
        result = self.device.read_counters(self.kernel.now)
        if self._nan:
            self._nan = False
            result = InferenceResult(np.full_like(result.action, np.nan), result.mean, result.counters,
                                     result.latency_us, result.energy_uj, result.first_step)
        self.last = result
        return result

    def state(self) -> CoprocState:
        return _STATE[self.device.state(self.kernel.now)]

    # ------------------------------------------------------------------ hardware side
    def _done(self, on_done: Callable[[], None]) -> None:
        self.inferences += 1
        result = self.device.read_counters(self.kernel.now)
        c = result.counters
        self.port.send(Frame.COPROC_STATUS, {
            "InferenceLatency": min(65535, math.ceil(result.latency_us)), "Spikes": min(2**24 - 1, c.total_spikes),
            "TimeSteps": min(255, c.time_steps), "CoprocState": int(self.state()),
            "InferenceCounter": self.inferences & 0xFF,
        })
        on_done()

    def _heartbeat(self) -> None:
        if self._silent:
            return
        state = NodeState.OPERATIONAL if self.summary is not None else NodeState.BOOT
        self.port.send(Frame.HEARTBEAT_COPROC, {"HeartbeatCounter": self._hb, "NodeState": int(state)})
        self._hb = (self._hb + 1) & 0xFF
