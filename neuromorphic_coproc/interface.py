"""The coprocessor as the ARM controller sees it: a small command interface driven in virtual time.

Commands (every one takes ``now_us``, the caller's clock in integer microseconds; the coprocessor never
reads the wall clock, and time must not go backwards)::

    load_image(data, now_us)        verify (magic, version, size, hash, trusted key, signature, profile)
                                    and install; a refused image leaves the device as it was
    reset_state(now_us)             episode reset: membranes to 0, next inference is the first (SLeaky: T steps)
    write_observation(obs, now_us)  latch an observation; a NaN / wrong-shape one is refused
                                    (ObservationError) and nothing changes, not even the latch
    start(now_us) -> done_at_us     run the inference; its result appears at now + ⌈latency⌉ µs
    done(now_us) -> bool            whether the started inference has finished
    read_action(now_us)             the finished inference's action (float32, env units)
    read_counters(now_us)           its InferenceResult (counters, latency µs, energy µJ)

States::

    EMPTY ──load──▶ IDLE ──write_observation──▶ READY ──start──▶ BUSY ──(now ≥ done_at)──▶ DONE
                     ▲                                                                     │
                     └──────────── reset_state / load_image ◀── (any state but BUSY) ──────┘
    DONE ──write_observation──▶ READY (the previous result stays readable until the next start)

A command the current state does not allow raises :class:`~neuromorphic_coproc.errors.CommandError`.
The inference itself is computed when ``start`` is called (the emulator is deterministic); only its
visibility waits for the modelled latency, which is what the firmware's schedule sees.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from neuromorphic_coproc.emulator import Accumulation, Emulator, InferenceResult
from neuromorphic_coproc.errors import CommandError
from neuromorphic_coproc.image import ImageVersion, LoadedImage, load_image
from neuromorphic_coproc.network import ActorHeader, check_observation
from neuromorphic_coproc.profiles import ChipProfile, default_profile
from neuromorphic_coproc.quant import Quantisation


class DeviceState(enum.Enum):
    """Command-interface state of the coprocessor."""

    EMPTY = "empty"
    IDLE = "idle"
    READY = "ready"
    BUSY = "busy"
    DONE = "done"


@dataclass(frozen=True, kw_only=True)
class ImageSummary(ActorHeader):
    """What ``load_image`` reports about the installed image: its network header (the
    :class:`~neuromorphic_coproc.network.ActorHeader` fields: sizes, neuron, T, τ, early exit, readout),
    signer key id, version, quantisation, SHA-256 (hex) and the chip profile it runs on."""

    key_id: str
    version: ImageVersion
    quant: Quantisation
    sha256: str
    profile: str


@dataclass(frozen=True)
class DeviceStatus:
    """A snapshot of the device: state, the time the running inference finishes, inference count."""

    state: DeviceState
    done_at_us: int | None
    inferences: int
    image: ImageSummary | None


class Coprocessor:
    """The emulated neuromorphic coprocessor behind its command interface.

    ``trusted_keys``: raw 32-byte Ed25519 public keys (the firmware's key store). ``profile``: the chip;
    ``None`` picks :func:`~neuromorphic_coproc.profiles.default_profile` for each image's quantisation.
    """

    def __init__(
        self,
        trusted_keys: Sequence[bytes],
        profile: ChipProfile | None = None,
        *,
        accumulation: Accumulation = Accumulation.AUTO,
        near_threshold_eps: float | None = None,
    ) -> None:
        self._trusted = tuple(bytes(k) for k in trusted_keys)
        self._profile = profile
        self._accumulation = accumulation
        self._eps = near_threshold_eps
        self._emulator: Emulator | None = None
        self._image: LoadedImage | None = None
        self._summary: ImageSummary | None = None
        self._obs: npt.NDArray[np.float32] | None = None
        self._result: InferenceResult | None = None
        self._pending: InferenceResult | None = None
        self._done_at: int | None = None
        self._now = 0
        self._inferences = 0

    # ------------------------------------------------------------------ time and state
    def _tick(self, now_us: int) -> None:
        if isinstance(now_us, bool) or not isinstance(now_us, (int, np.integer)):
            raise CommandError(f"now_us must be an integer number of microseconds, got {now_us!r}")
        now = int(now_us)
        if now < self._now:
            raise CommandError(f"time went backwards: {now} µs after {self._now} µs")
        self._now = now
        if self._pending is not None and self._done_at is not None and now >= self._done_at:
            self._result, self._pending = self._pending, None

    def state(self, now_us: int) -> DeviceState:
        """The state at ``now_us`` (finishing a running inference whose time has come)."""
        self._tick(now_us)
        if self._emulator is None:
            return DeviceState.EMPTY
        if self._pending is not None:
            return DeviceState.BUSY
        if self._obs is not None:
            return DeviceState.READY
        if self._result is not None:
            return DeviceState.DONE
        return DeviceState.IDLE

    def status(self, now_us: int) -> DeviceStatus:
        st = self.state(now_us)
        return DeviceStatus(st, self._done_at if st is DeviceState.BUSY else None, self._inferences, self._summary)

    def _require(self, now_us: int, allowed: tuple[DeviceState, ...], command: str) -> DeviceState:
        st = self.state(now_us)
        if st not in allowed:
            raise CommandError(f"{command} is not allowed in state {st.value} (allowed: {', '.join(s.value for s in allowed)})")
        return st

    # ------------------------------------------------------------------ commands
    def load_image(self, data: bytes, now_us: int) -> ImageSummary:
        """Verify and install an image (ImageError names the failed check; the old image stays)."""
        self._require(now_us, (DeviceState.EMPTY, DeviceState.IDLE, DeviceState.READY, DeviceState.DONE), "load_image")
        image = load_image(data, self._trusted, self._profile)
        profile = self._profile if self._profile is not None else default_profile(image.quant)
        emulator = Emulator(image.network, profile, accumulation=self._accumulation, near_threshold_eps=self._eps)
        self._emulator, self._image = emulator, image
        self._summary = ImageSummary(
            **image.network.header_fields(),
            key_id=image.key_id,
            version=image.header.version,
            quant=image.quant,
            sha256=image.sha256.hex(),
            profile=profile.name,
        )
        self._obs = self._result = None
        return self._summary

    def reset_state(self, now_us: int) -> None:
        """Episode reset (Algorithm 2's reset_mem): membranes to 0, the latch and last result cleared."""
        self._require(now_us, (DeviceState.IDLE, DeviceState.READY, DeviceState.DONE), "reset_state")
        assert self._emulator is not None
        self._emulator.reset()
        self._obs = self._result = None

    def write_observation(self, obs: Any, now_us: int) -> None:
        """Latch an observation; refused (ObservationError) without any change if NaN or mis-shaped."""
        self._require(now_us, (DeviceState.IDLE, DeviceState.READY, DeviceState.DONE), "write_observation")
        assert self._emulator is not None
        self._obs = check_observation(obs, self._emulator.network.obs_dim)

    def start(self, now_us: int) -> int:
        """Start an inference on the latched observation; returns the time (µs) it will be done."""
        self._require(now_us, (DeviceState.READY,), "start")
        assert self._emulator is not None and self._obs is not None
        result = self._emulator.step(self._obs)
        self._obs = None
        self._result = None
        self._pending = result
        self._done_at = self._now + max(1, math.ceil(result.latency_us))
        self._inferences += 1
        return self._done_at

    def done(self, now_us: int) -> bool:
        """Whether the last started inference has finished by ``now_us``."""
        st = self.state(now_us)
        return st is not DeviceState.BUSY and self._result is not None

    def read_counters(self, now_us: int) -> InferenceResult:
        """The finished inference's result: action, counters, modelled latency (µs) and energy (µJ)."""
        self._require(now_us, (DeviceState.DONE, DeviceState.READY), "read_counters")
        if self._result is None:
            raise CommandError("no finished inference to read")
        return self._result

    def read_action(self, now_us: int) -> npt.NDArray[np.float32]:
        """The finished inference's action (a copy)."""
        return self.read_counters(now_us).action.copy()

    # ------------------------------------------------------------------ introspection (not commands)
    @property
    def image(self) -> LoadedImage | None:
        return self._image

    @property
    def emulator(self) -> Emulator | None:
        return self._emulator
