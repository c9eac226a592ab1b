"""CAN fault confinement in the timing model: error frames, TEC / REC, error-passive, bus-off and recovery
(ISO 11898-1's thresholds), and the supervisor's stop on a failing bus (hazard "bus-off")."""

from __future__ import annotations

import can

from firmware_sim.bus import CanBus
from firmware_sim.bus_errors import BUS_OFF_RECOVERY_BITS, ErrorState
from firmware_sim.bus_timing import bits_to_us
from firmware_sim.frames import Frame, Node, StopCause
from rtos import Kernel, VirtualClock
from tests.test_firmware_safety import watched  # noqa: F401  (fixture)
from tests.test_firmware_safety_hostile import _no_pulse_after, _recorded, _stops

HB = {"HeartbeatCounter": 0, "NodeState": 1}


def _rig():
    kernel = Kernel(VirtualClock())
    bus = CanBus(kernel)
    stepper = bus.attach(Node.STEPPER, queue=False)
    arm = bus.attach(Node.ARM_CTRL)
    return kernel, bus, stepper, arm


def test_tec_rises_by_8_per_error_error_passive_at_128_and_a_success_takes_one_off() -> None:
    kernel, bus, stepper, arm = _rig()
    with bus:
        stepper.inject_tx_errors(16)
        stepper.send(Frame.HEARTBEAT_STEPPER, HB)
        kernel.run(for_us=100_000)
        assert bus.counters.error_frames == 16 and stepper.counters.tx == 1  # sent again until it got through
        assert stepper.errors.tec == 16 * 8 - 1 and stepper.state is ErrorState.ERROR_ACTIVE  # 127 after the success
        assert arm.errors.rec == 15 and len(arm.rx) == 1  # 16 errors seen, one good frame, delivered once
        stepper.inject_tx_errors(1)
        stepper.send(Frame.HEARTBEAT_STEPPER, HB)
        kernel.run(for_us=100_000)
        assert stepper.errors.tx_errors == 17 and stepper.errors.tec == 134


def test_bus_off_above_255_drops_the_queue_refuses_sends_and_recovers_after_128_x_11_bits() -> None:
    kernel, bus, stepper, arm = _rig()
    with bus:
        stepper.inject_tx_errors(32)
        for _ in range(3):
            stepper.send(Frame.HEARTBEAT_STEPPER, HB)
        for _ in range(1000):  # bounded: until the 32nd error
            kernel.run(for_us=10)
            if stepper.state is ErrorState.BUS_OFF:
                break
        t_off = kernel.now
        assert stepper.state is ErrorState.BUS_OFF and stepper.errors.bus_offs == 1
        assert stepper.errors.tec == 256 and stepper.counters.tx == 0 and stepper.counters.tx_dropped == 3
        assert stepper.send(Frame.HEARTBEAT_STEPPER, HB) is False
        recovery = bits_to_us(BUS_OFF_RECOVERY_BITS, bus.bitrate)
        kernel.run(until_us=t_off + recovery - 20)
        assert stepper.state is ErrorState.BUS_OFF  # 128 × 11 recessive bits: 2.8 ms at 500 kbit/s
        kernel.run(until_us=t_off + recovery + 20)
        assert stepper.state is ErrorState.ERROR_ACTIVE and stepper.errors.tec == 0
        assert stepper.send(Frame.HEARTBEAT_STEPPER, HB) is True
        kernel.run(for_us=10_000)
        assert stepper.counters.tx == 1 and len(arm.rx) == 1


def test_an_error_frame_from_a_bench_tool_destroys_the_next_frame_which_is_sent_again() -> None:
    kernel, bus, stepper, arm = _rig()
    logged: list[can.Message] = []
    bus.add_listener(logged.append)
    with bus:
        for _ in range(3):
            bus.inject(can.Message(is_error_frame=True))
        stepper.send(Frame.HEARTBEAT_STEPPER, HB)
        kernel.run(for_us=50_000)
        assert bus.counters.error_frames == 3 and stepper.errors.tec == 3 * 8 - 1
        assert [m.is_error_frame for m in logged] == [True, True, True, False]
        assert len(arm.rx) == 1


def test_hazard_bus_off_the_controllers_own_interface_failing_stops_and_is_named(watched) -> None:  # noqa: F811
    m = watched()
    w = m.w
    w.firmware.port.inject_tx_errors(1000)  # its transceiver destroys every frame it sends
    m.run(w.kernel.now + 100_000)
    (stop,) = _stops(m)
    assert stop.cause is StopCause.BUS_ERROR and not w.enable.high  # error frames, then its own error-passive
    _no_pulse_after(m, stop.time_us)
    assert w.firmware.port.state is ErrorState.BUS_OFF or w.firmware.port.errors.bus_offs
    named = [e.detail for e in w.firmware.supervisor.events if e.cause is StopCause.BUS_ERROR]
    assert any("ARM_CTRL's CAN controller is bus_off" in d and "cannot send" in d for d in named), named
    assert StopCause.STOP_NOT_SENT in _recorded(m)


def test_hazard_bus_off_error_frames_on_the_bus_stop_the_chair(watched) -> None:  # noqa: F811
    m = watched()
    w = m.w
    t0 = w.kernel.now
    for _ in range(40):
        w.bus.inject(can.Message(is_error_frame=True))
    m.run(t0 + 50_000)
    (stop,) = _stops(m)
    assert stop.cause is StopCause.BUS_ERROR and "error frames in 10 ms" in stop.detail
    _no_pulse_after(m, stop.time_us)
    assert w.bus.counters.error_frames == 40 and not w.kernel.faults
