"""The CAN bus: frame bits and durations, arbitration, bus load, malformed frames, lifecycle.

Bus tests run on every interface that can be opened here: ``virtual`` always, ``socketcan`` on ``vcan0`` where
the kernel has a CAN socket family (they skip with the reason otherwise).
"""

from __future__ import annotations

import itertools
import random

import can
import pytest

from firmware_sim.bus import (
    NO_CAN_SOCKET_REASON,
    BusConfig,
    CanBus,
    RxFrame,
    message_bits,
    socketcan_unavailable,
)
from firmware_sim.bus_timing import (
    Stuffing,
    bits_to_us,
    count_stuff_bits,
    crc15,
    frame_bits,
    unstuffed_bits,
    worst_case_stuff_bits,
)
from firmware_sim.errors import BusConfigError, SenderError
from firmware_sim.frames import Frame, Node, encode
from rtos import Charge, Kernel, VirtualClock, WallClock

_channels = itertools.count()


@pytest.fixture(params=["virtual", "socketcan"])
def bus_config(request) -> BusConfig:
    """A fresh bus configuration per test: its own virtual channel, or vcan0."""
    if request.param == "socketcan":
        reason = socketcan_unavailable("vcan0")
        if reason:
            pytest.skip(reason)
        return BusConfig(interface="socketcan", channel="vcan0")
    return BusConfig(interface="virtual", channel=f"test-bus-{next(_channels)}")


# ------------------------------------------------------------------------------------------ frame timing

def _stuff_literally(bits: str) -> str:
    """Insert stuff bits one by one, as a transmitter does (independent of bus_timing's run arithmetic)."""
    out, last, run = [], "", 0
    for b in bits:
        out.append(b)
        run = run + 1 if b == last else 1
        last = b
        if run == 5:
            s = "1" if b == "0" else "0"
            out.append(s)
            last, run = s, 1
    return "".join(out)


def _crc_by_division(bits: str) -> int:
    """Remainder of M(x)·x^15 divided by the CAN generator (0xC599 with its x^15 term), by long division."""
    m = int(bits, 2) << 15 if bits else 0
    g = 0xC599
    while m.bit_length() >= 16:
        m ^= g << (m.bit_length() - 16)
    return m


def test_crc15_against_long_division():
    rng = random.Random(1)
    for n in [1, 5, 19, 27, 83]:
        bits = "".join(rng.choice("01") for _ in range(n))
        assert crc15(bits) == _crc_by_division(bits)
    for fid, data in [(0x000, b""), (0x120, b"\xd2\x04\x07\x00"), (0x7FF, b"\xff" * 8), (0x555, b"\xaa\x55")]:
        seq = unstuffed_bits(fid, data)
        assert crc15(seq[:-15]) == int(seq[-15:], 2) == _crc_by_division(seq[:-15])
        assert _crc_by_division(seq) == 0  # message followed by its CRC divides exactly


def test_stuff_count_against_literal_stuffing():
    rng = random.Random(2)
    for _ in range(300):
        bits = "".join(rng.choice("0011" if rng.random() < 0.5 else "01") for _ in range(rng.randint(1, 120)))
        assert count_stuff_bits(bits) == len(_stuff_literally(bits)) - len(bits)
    for bits, n in [("00000", 1), ("0000011110000", 3), ("0000", 0), ("1" * 10, 2), ("000001111", 2)]:
        assert count_stuff_bits(bits) == n, bits


def test_frame_bits_by_hand():
    # Identifier 0, no data: SOF, 11 id bits, RTR, IDE, r0 and DLC are 19 zeros; the CRC of zeros is zero, so the
    # 34 stuffable bits are all zero: a stuff bit after every fifth -> 6. 34 + 6 + 10 = 50 bits to the end of EOF,
    # 53 with the intermission: 100 us and 106 us at 500 kbit/s.
    fb = frame_bits(0x000, b"")
    assert unstuffed_bits(0x000, b"") == "0" * 34
    assert (fb.stuffable, fb.stuff, fb.to_eof, fb.total) == (34, 6, 50, 53)
    assert bits_to_us(fb.to_eof, 500_000) == 100 and bits_to_us(fb.total, 500_000) == 106
    assert bits_to_us(fb.total, 1_000_000) == 53 and bits_to_us(fb.total, 125_000) == 424
    # Worst case (Davis et al. 2007): 8 data bytes take 47 + 64 + 24 = 135 bits; no data 47 + 8 = 55 bits.
    assert worst_case_stuff_bits(8) == 24 and frame_bits(0x7FF, b"\x00" * 8, Stuffing.WORST_CASE).total == 135
    assert frame_bits(0x123, b"", Stuffing.WORST_CASE).total == 55
    # Exact stuffing never exceeds the bound.
    rng = random.Random(3)
    for _ in range(200):
        n = rng.randint(0, 8)
        data = bytes(rng.choice([0, 0xFF, rng.randrange(256)]) for _ in range(n))
        fid = rng.randrange(0x800)
        assert frame_bits(fid, data).stuff <= worst_case_stuff_bits(n)
        assert frame_bits(fid, data).stuff == len(_stuff_literally(unstuffed_bits(fid, data))) - 34 - 8 * n


def test_bits_of_frames_this_bus_never_sends_use_the_bound():
    ext = can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, data=b"\x01\x02")
    assert message_bits(ext).stuffable == 54 + 16 and message_bits(ext).stuff == (54 + 16 - 1) // 4
    rtr = can.Message(arbitration_id=0x120, is_extended_id=False, is_remote_frame=True, dlc=4)
    assert message_bits(rtr).stuffable == 34


# ------------------------------------------------------------------------------------------ arbitration

def _make(kernel: Kernel, config: BusConfig, **kw) -> CanBus:
    try:
        return CanBus(kernel, config, **kw)
    except Exception as exc:  # pragma: no cover - only where an interface exists but fails to open
        pytest.skip(str(exc))


def _hb(counter: int = 1) -> dict:
    return {"HeartbeatCounter": counter, "NodeState": 1}


def _force(f: float = 1.0, n: int = 0) -> dict:
    return {"Force": f, "SampleCounter": n}


STOP = {"StopActive": 1, "StopCause": 1, "StopSource": 3, "StopCounter": 1}


def test_arbitration_lowest_identifier_first_and_no_preemption(bus_config):
    k = Kernel(VirtualClock())
    with _make(k, bus_config) as bus:
        arm = bus.attach(Node.ARM_CTRL, accept=list(Frame))
        stepper = bus.attach(Node.STEPPER, accept=list(Frame))
        top = bus.attach(Node.FORCE_TOP)
        watcher = bus.attach(Node.OPERATOR, accept=list(Frame))
        # t = 0: three nodes queue at the same instant, the lowest-priority one first.
        k.call_at(0, lambda: stepper.send(Frame.HEARTBEAT_STEPPER, _hb()))
        k.call_at(0, lambda: top.send(Frame.FORCE_TOP, _force()))
        k.call_at(0, lambda: arm.send(Frame.PROTECTIVE_STOP, STOP))
        # t = 10 us: the stop frame is on the wire; a force sample and a command queued now must wait for it,
        # then the command (0x100) wins over the heartbeat (0x702) queued earlier.
        k.call_at(10, lambda: arm.send(Frame.STEPPER_COMMAND, {"StepDelay": 2000, "StepCount": 1,
                                                               "StepDirection": 0, "CommandCounter": 7}))
        k.run(for_us=5_000)
        got = []
        while not watcher.rx.empty():
            got.append(watcher.rx.get_nowait())
    order = [r.frame for r in got]
    assert order == [Frame.PROTECTIVE_STOP, Frame.STEPPER_COMMAND, Frame.FORCE_TOP, Frame.HEARTBEAT_STEPPER]
    # Completion times by hand: each frame starts when the previous one's intermission ends.
    t, expected = 0, []
    for r in got:
        fb = message_bits(r.message)
        expected.append(t + bits_to_us(fb.to_eof, 500_000))
        t += bits_to_us(fb.total, 500_000)
    assert [r.time_us for r in got] == expected
    assert all(r.valid for r in got)


def test_frames_from_one_task_step_arbitrate_together_and_wire_sees_bus_time(bus_config):
    k = Kernel(VirtualClock())
    with _make(k, bus_config) as bus:
        watch = can.Bus(interface=bus_config.interface, channel=bus_config.resolved_channel,
                        **({"preserve_timestamps": True} if bus_config.interface == "virtual" else {}))
        try:
            arm = bus.attach(Node.ARM_CTRL)
            stepper = bus.attach(Node.STEPPER, accept=[Frame.STEPPER_COMMAND, Frame.CONTROLLER_STATE])

            def task():
                yield Charge(100)
                arm.send(Frame.CONTROLLER_STATE, {"Phase": 2, "Repetition": 1, "RepetitionsTarget": 5,
                                                  "Angle": 10.0, "StopCause": 0})
                arm.send(Frame.STEPPER_COMMAND, {"StepDelay": 5000, "StepCount": 3, "StepDirection": 1,
                                                 "CommandCounter": 2})
                yield Charge(10)

            k.spawn("ctrl", 1, task)
            k.run(for_us=2_000)
            a, b = stepper.rx.get_nowait(), stepper.rx.get_nowait()
            assert (a.frame, b.frame) == (Frame.STEPPER_COMMAND, Frame.CONTROLLER_STATE)
            assert a.time_us == 100 + bus.frame_time_us(a.message) - bits_to_us(3, 500_000)
            wire = [watch.recv(1.0), watch.recv(1.0)]
            assert [m.arbitration_id for m in wire] == [0x100, 0x300]
            if bus_config.interface == "virtual":
                assert [m.timestamp for m in wire] == [a.time_us / 1e6, b.time_us / 1e6]
        finally:
            watch.shutdown()


def test_bus_load_per_frame_and_total(bus_config):
    k = Kernel(VirtualClock())
    with _make(k, bus_config) as bus:
        top = bus.attach(Node.FORCE_TOP)
        bottom = bus.attach(Node.FORCE_BOTTOM)
        stepper = bus.attach(Node.STEPPER)
        bus.attach(Node.ARM_CTRL, queue=False)
        k.call_every(2_000, lambda: top.send(Frame.FORCE_TOP, _force(2.5)), start_us=0)
        k.call_every(2_000, lambda: bottom.send(Frame.FORCE_BOTTOM, _force(-2.5)), start_us=0)
        k.call_every(100_000, lambda: stepper.send(Frame.HEARTBEAT_STEPPER, _hb()), start_us=0)
        k.run(until_us=99_999)  # 50 force periods, one heartbeat: every frame is complete by then
        load = bus.load()
    rows = {r.frame: r for r in load.by_frame}
    assert rows[Frame.FORCE_TOP].count == rows[Frame.FORCE_BOTTOM].count == 50
    assert rows[Frame.HEARTBEAT_STEPPER].count == 1
    for frame, sig in [(Frame.FORCE_TOP, _force(2.5)), (Frame.FORCE_BOTTOM, _force(-2.5)),
                       (Frame.HEARTBEAT_STEPPER, _hb())]:
        msg = encode(frame, sig)
        r = rows[frame]
        assert r.bits == r.count * message_bits(msg).total
        assert r.busy_us == r.count * bits_to_us(message_bits(msg).total, 500_000)
        assert r.load == r.busy_us / 99_999
    assert load.elapsed_us == 99_999
    assert load.busy_us == sum(r.busy_us for r in load.by_frame)
    assert load.load == load.busy_us / 99_999
    assert "ForceTop" in load.table() and "total" in load.table()


def test_malformed_and_out_of_range_frames_are_counted_and_never_reach_a_task_as_an_exception(bus_config):
    k = Kernel(VirtualClock())
    with _make(k, bus_config) as bus:
        arm = bus.attach(Node.ARM_CTRL)
        top = bus.attach(Node.FORCE_TOP)
        seen: list[RxFrame] = []

        def rx_task():
            while True:
                rx = yield arm.rx.get()
                seen.append(rx)

        k.spawn("can-rx", 2, rx_task)
        bad = [
            can.Message(arbitration_id=0x055, is_extended_id=False, data=b"\x01\x02"),  # unknown id
            can.Message(arbitration_id=0x120, is_extended_id=False, data=b"\x01\x02\x03"),  # wrong length
            can.Message(arbitration_id=0x120, is_extended_id=True, data=b"\x00" * 4),  # extended id
            can.Message(arbitration_id=0x120, is_extended_id=False, is_remote_frame=True, dlc=4),  # remote
            can.Message(arbitration_id=0x120, is_extended_id=False,
                        data=(30_000).to_bytes(2, "little", signed=True) + b"\x09\x00"),  # 300.00 N: in range
            can.Message(arbitration_id=0x120, is_extended_id=False,
                        data=(32_767).to_bytes(2, "little", signed=True) + b"\x0a\x00"),  # 327.67 N: out of range
        ]
        for i, m in enumerate(bad):
            k.call_at(1_000 * i, bus.inject, m)
        k.call_at(10_000, lambda: top.send(Frame.FORCE_TOP, _force(5.0, 11)))
        report = k.run(for_us=20_000)
        assert report.faults == ()
        c = bus.counters
        assert (c.unknown_id, c.bad_length, c.bad_format, c.out_of_range) == (1, 1, 2, 1)
        assert c.malformed == 4 and c.frames == 7
    assert [(r.frame, r.signals["SampleCounter"], r.valid) for r in seen] == [
        (Frame.FORCE_TOP, 9, True), (Frame.FORCE_TOP, 10, False), (Frame.FORCE_TOP, 11, True)]
    assert seen[1].error.signals == ("Force",) and seen[1].signals["Force"] == 327.67
    assert arm.counters.rx == 3 and arm.counters.rx_invalid == 1


def test_rx_overflow_and_tx_backlog_are_counted(bus_config):
    k = Kernel(VirtualClock())
    with _make(k, bus_config) as bus:
        arm = bus.attach(Node.ARM_CTRL, rx_capacity=2)
        top = bus.attach(Node.FORCE_TOP, tx_capacity=3)
        results = [top.send(Frame.FORCE_TOP, _force(1.0, n)) for n in range(5)]
        assert results == [True, True, True, False, False]
        assert top.pending == 3 and bus.pending() == 3
        k.run(for_us=5_000)
        assert top.counters.tx == 3 and top.counters.tx_dropped == 2
        assert arm.counters.rx == 3 and arm.counters.rx_dropped == 1 and len(arm.rx) == 2


def test_callbacks_run_at_end_of_frame_like_an_rx_interrupt(bus_config):
    k = Kernel(VirtualClock())
    calls: list[tuple[int, Frame]] = []
    with _make(k, bus_config) as bus:
        bus.attach(Node.STEPPER, queue=False, on_frame=lambda rx: calls.append((k.now, rx.frame)))
        arm = bus.attach(Node.ARM_CTRL)
        arm.send(Frame.STEPPER_COMMAND, {"StepDelay": 1, "StepCount": 0, "StepDirection": 0, "CommandCounter": 0})
        k.run(for_us=1_000)
        msg = encode(Frame.STEPPER_COMMAND, {"StepDelay": 1, "StepCount": 0, "StepDirection": 0,
                                             "CommandCounter": 0})
        assert calls == [(bits_to_us(message_bits(msg).to_eof, 500_000), Frame.STEPPER_COMMAND)]
        assert bus.port(Node.STEPPER).rx is None


def test_worst_case_stuffing_and_bit_rate_change_durations(bus_config):
    k = Kernel(VirtualClock())
    cfg = BusConfig(interface=bus_config.interface, channel=bus_config.channel, bitrate=250_000,
                    stuffing=Stuffing.WORST_CASE)
    with _make(k, cfg) as bus:
        arm = bus.attach(Node.ARM_CTRL)
        top = bus.attach(Node.FORCE_TOP)
        top.send(Frame.FORCE_TOP, _force())
        k.run(for_us=1_000)
        rx = arm.rx.get_nowait()
        # 4 data bytes: 34 + 32 = 66 stuffable, 16 stuff bits, 10 tail -> 92 bits to EOF, 4 us each.
        assert rx.time_us == 92 * 4
        assert bus.frame_time_us(rx.message) == 95 * 4


def test_sender_is_checked_against_the_dbc(bus_config):
    k = Kernel(VirtualClock())
    with _make(k, bus_config) as bus:
        stepper = bus.attach(Node.STEPPER)
        with pytest.raises(SenderError, match="STEPPER cannot send ForceTop"):
            stepper.send(Frame.FORCE_TOP, _force())
        with pytest.raises(BusConfigError, match="already attached"):
            bus.attach(Node.STEPPER)


def test_shutdown_is_safe_twice_and_stops_traffic(bus_config):
    k = Kernel(VirtualClock())
    bus = _make(k, bus_config)
    top = bus.attach(Node.FORCE_TOP)
    bus.shutdown()
    bus.shutdown()
    assert bus.closed and top.send(Frame.FORCE_TOP, _force()) is False
    assert k.run(for_us=1_000).faults == ()


def test_wall_clock_mode_runs_the_same_model(bus_config):
    k = Kernel(WallClock())
    with _make(k, bus_config) as bus:
        arm = bus.attach(Node.ARM_CTRL)
        top = bus.attach(Node.FORCE_TOP)
        bottom = bus.attach(Node.FORCE_BOTTOM)
        stepper = bus.attach(Node.STEPPER)
        stepper.send(Frame.HEARTBEAT_STEPPER, _hb())
        bottom.send(Frame.FORCE_BOTTOM, _force())
        top.send(Frame.FORCE_TOP, _force())
        report = k.run()  # no time limit: the run ends when the last frame is delivered and nothing is left
        got = [arm.rx.get_nowait() for _ in range(len(arm.rx))]
    assert report.faults == ()
    assert [r.frame for r in got] == [Frame.FORCE_TOP, Frame.FORCE_BOTTOM, Frame.HEARTBEAT_STEPPER]
    assert [r.time_us for r in got] == sorted(r.time_us for r in got)


def test_bad_configuration_is_one_clear_line():
    with pytest.raises(BusConfigError, match="'nonsense' is not a python-can interface"):
        BusConfig(interface="nonsense")
    with pytest.raises(BusConfigError, match="bitrate 2000000"):
        BusConfig(bitrate=2_000_000)
    with pytest.raises(BusConfigError, match="remote needs --can-channel"):
        BusConfig(interface="remote")
    with pytest.raises(BusConfigError, match="unknown log format '.xyz'"):
        BusConfig(log_file="traffic.xyz")


def test_socketcan_reason_names_the_missing_can_family():
    reason = socketcan_unavailable("vcan0")
    assert reason is None or reason == NO_CAN_SOCKET_REASON or "vcan0" in reason
