"""The bus's per-frame short cuts keep what they replace (issue 28): ``frame_bits`` without a payload cache still
validates and shares its results; the end of frame's receive_ok() pass, skipped while no REC is nonzero, still
brings every REC back down after each burst of receive errors."""

from __future__ import annotations

import pytest

from firmware_sim.bus import CanBus, RxFrame
from firmware_sim.bus_timing import _count_stuff_stream, _stream, frame_bits
from firmware_sim.frames import Frame, Node
from rtos import Kernel, VirtualClock

HB = {"HeartbeatCounter": 0, "NodeState": 1}


def test_frame_bits_takes_any_byte_sequence_and_shares_one_object_per_length_and_stuff() -> None:
    data = bytes([0x00, 0xFF, 0x0F, 0xF0, 0x55])
    a, b, c = frame_bits(0x123, data), frame_bits(0x123, bytearray(data)), frame_bits(0x123, list(data))
    assert a is b is c  # one shared FrameBits, whatever sequence type carried the bytes
    assert a.stuff == _count_stuff_stream(*_stream(0x123, data))
    assert a.stuffable == 34 + 8 * len(data)


@pytest.mark.parametrize("frame_id, data", [(0x800, b""), (-1, b"\x00"), (0x100, bytes(9)), (0x100, [0, 256])])
def test_frame_bits_still_refuses_a_bad_identifier_length_or_byte(frame_id: int, data: object) -> None:
    with pytest.raises(ValueError):
        frame_bits(frame_id, data)  # type: ignore[arg-type]


def test_rec_comes_back_to_zero_after_each_burst_of_errors() -> None:
    kernel = Kernel(VirtualClock())
    bus = CanBus(kernel)
    stepper = bus.attach(Node.STEPPER, queue=False)
    arm = bus.attach(Node.ARM_CTRL, rx_capacity=64)
    coproc = bus.attach(Node.COPROC, queue=False)
    with bus:
        for burst in (5, 3):
            stepper.inject_tx_errors(burst)
            stepper.send(Frame.HEARTBEAT_STEPPER, HB)  # destroyed `burst` times, then through
            kernel.run(for_us=50_000)
            assert arm.errors.rec == coproc.errors.rec == burst - 1
            for _ in range(burst + 2):  # more good frames than errors: every REC back to 0, and it stays there
                stepper.send(Frame.HEARTBEAT_STEPPER, HB)
                kernel.run(for_us=5_000)
            assert arm.errors.rec == coproc.errors.rec == 0
            while len(arm.rx):
                assert isinstance(arm.rx.get_nowait(), RxFrame)
