"""The cuff's two force sensor nodes (top, bottom): load cell, ADC, and one CAN frame per sample.

Hardware beside the CPU (kernel timers). Node ``FORCE_TOP`` sends **ForceTop** and ``FORCE_BOTTOM`` sends
**ForceBottom** at the same instants ``offset_us + k · period`` (:class:`firmware_sim.config.SensorConfig`):

    F      = plant.forces(t)[top | bottom]                 the load cell, N
    F'     = F + n,  n ~ N(0, noise_std_n²)                 (no draw when noise_std_n = 0)
    counts = round(clip(F', 0, full_scale) / full_scale · (2^bits − 1))
    Force  = counts · full_scale / (2^bits − 1)              the frame's signal (the DBC's 0.01 N steps)
    SampleCounter = k mod 2^16

Each node has its own noise generator, seeded from the wheelchair seed and the node number, so runs are
reproducible and the two sensors' noise is independent. **Heartbeat** frames every ``heartbeat_period_us``.

Faults (:meth:`ForceSensorNode.inject`): ``BIAS`` adds a constant (finite) offset in N before the ADC (a drifting
or knocked load cell), ``STUCK`` stops the samples while the heartbeats go on (a hung ADC), ``SILENT`` stops
both (a dead node).
"""

from __future__ import annotations

import enum
import math

import numpy as np

from firmware_sim.bus import CanBus
from firmware_sim.config import SensorConfig
from firmware_sim.frames import Frame, Node, NodeState
from firmware_sim.plant import Plant
from rtos import Kernel


class SensorFault(enum.Enum):
    """Faults a test can inject into a force sensor node (see the module docstring)."""

    BIAS = "bias"
    STUCK = "stuck"
    SILENT = "silent"


class ForceSensorNode:
    """One cuff load cell with its ADC on the bus (``node`` is ``FORCE_TOP`` or ``FORCE_BOTTOM``)."""

    def __init__(self, kernel: Kernel, bus: CanBus, plant: Plant, node: Node, cfg: SensorConfig, seed: int) -> None:
        if node not in (Node.FORCE_TOP, Node.FORCE_BOTTOM):
            raise ValueError(f"a force sensor node is FORCE_TOP or FORCE_BOTTOM, not {node!r}")
        self.kernel = kernel
        self.plant = plant
        self.cfg = cfg
        self.node = node
        self.index = 0 if node is Node.FORCE_TOP else 1
        self.frame = Frame.FORCE_TOP if node is Node.FORCE_TOP else Frame.FORCE_BOTTOM
        self.heartbeat_frame = Frame.HEARTBEAT_FORCE_TOP if node is Node.FORCE_TOP else Frame.HEARTBEAT_FORCE_BOTTOM
        self.port = bus.attach(node, queue=False)
        self.rng = np.random.default_rng([seed, int(node.number)])
        self.levels = 2**cfg.adc_bits - 1
        self.samples = 0
        self.last_value = 0.0
        self.bias_n = 0.0
        self.stuck = False
        self.silent = False
        self._hb = 0
        self._noise: list[float] = []
        self._noise_i = 0
        kernel.call_every(cfg.period_us, self._sample, start_us=kernel.now + cfg.offset_us, name=f"adc-{node.value}")
        kernel.call_every(cfg.heartbeat_period_us, self._heartbeat, start_us=kernel.now + cfg.heartbeat_period_us // 4,
                          name=f"hb-{node.value}")

    def inject(self, fault: SensorFault, bias_n: float = 0.0) -> None:
        """Inject ``fault`` from now on (``bias_n`` for ``BIAS``: a finite force, ValueError otherwise)."""
        if fault is SensorFault.BIAS:
            if not math.isfinite(bias_n):
                raise ValueError(f"bias_n = {bias_n!r} N is not a finite force: a load cell's offset is a number of newtons")
            self.bias_n = float(bias_n)
        elif fault is SensorFault.STUCK:
            self.stuck = True
        else:
            self.silent = True

    def convert(self, force_n: float) -> float:
        """The ADC: noise, clip to [0, full scale], quantise; returns the reading in N.

        A load cell feels a finite force: a non-finite ``force_n`` is the plant model's bug, a ValueError naming
        it (the kernel's fault: the firmware's fault handler stops the chair), not a reading."""
        cfg = self.cfg
        if not math.isfinite(force_n):
            raise ValueError(f"the {self.node.value} load cell model gave {force_n!r} N at {self.kernel.now} µs: the "
                             "plant's force is not a number (check the patient profile and the plant model)")
        f = force_n + self.bias_n
        if cfg.noise_std_n > 0.0:
            if self._noise_i >= len(self._noise):  # drawn in blocks: one generator call per 1024 samples
                self._noise = self.rng.normal(0.0, cfg.noise_std_n, size=1024).tolist()
                self._noise_i = 0
            f += self._noise[self._noise_i]
            self._noise_i += 1
        f = min(max(f, 0.0), cfg.full_scale_n)
        counts = round(f / cfg.full_scale_n * self.levels)
        return counts * cfg.full_scale_n / self.levels

    def _sample(self) -> None:
        if self.stuck or self.silent:
            return
        value = self.convert(self.plant.forces(self.kernel.now)[self.index])
        self.last_value = value
        self.port.send(self.frame, {"Force": round(value, 2), "SampleCounter": self.samples & 0xFFFF})
        self.samples += 1

    def _heartbeat(self) -> None:
        if self.silent:
            return
        self.port.send(self.heartbeat_frame, {"HeartbeatCounter": self._hb, "NodeState": int(NodeState.OPERATIONAL)})
        self._hb = (self._hb + 1) & 0xFF
