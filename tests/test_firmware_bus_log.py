"""``--can-log``: traffic written with python-can's writers, read back by python-can, cantools and can.player."""

from __future__ import annotations

import itertools
import subprocess
import sys

import can
import pytest

from firmware_sim.bus import BusConfig, CanBus, socketcan_unavailable
from firmware_sim.canlog import cantools_decode_log, decode_log, read_log
from firmware_sim.errors import BusConfigError
from firmware_sim.frames import Frame, Node, Phase, decode
from rtos import Kernel, VirtualClock

_channels = itertools.count()


@pytest.fixture(params=["virtual", "socketcan"])
def interface(request) -> tuple[str, str]:
    if request.param == "socketcan":
        reason = socketcan_unavailable("vcan0")
        if reason:
            pytest.skip(reason)
        return "socketcan", "vcan0"
    return "virtual", f"test-log-{next(_channels)}"


def _session(interface: tuple[str, str], log_file) -> list[can.Message]:
    """A short deterministic session: forces, a command, a status, a controller state, heartbeats."""
    k = Kernel(VirtualClock())
    seen: list[can.Message] = []
    with CanBus(k, BusConfig(interface=interface[0], channel=interface[1], log_file=log_file)) as bus:
        bus.add_listener(lambda m: seen.append(can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id,
                                                           is_extended_id=False, data=bytes(m.data))))
        arm = bus.attach(Node.ARM_CTRL)
        stepper = bus.attach(Node.STEPPER)
        top = bus.attach(Node.FORCE_TOP)
        bottom = bus.attach(Node.FORCE_BOTTOM)
        n = itertools.count()

        def forces():
            i = next(n)
            top.send(Frame.FORCE_TOP, {"Force": 0.25 * i, "SampleCounter": i})
            bottom.send(Frame.FORCE_BOTTOM, {"Force": -0.5 * i, "SampleCounter": i})

        k.call_every(2_000, forces, start_us=0)
        k.call_every(10_000, lambda: stepper.send(Frame.STEPPER_STATUS, {
            "Position": 12, "StepperState": 2, "StepperFault": 0, "CommandEcho": 3, "StepsRemaining": 0}), start_us=500)
        k.call_at(3_000, lambda: arm.send(Frame.STEPPER_COMMAND, {
            "StepDelay": 2_500, "StepCount": 4, "StepDirection": 0, "CommandCounter": 3}))
        k.call_at(7_000, lambda: arm.send(Frame.CONTROLLER_STATE, {
            "Phase": Phase.FLEXION, "Repetition": 1, "RepetitionsTarget": 5, "Angle": 1.44, "StopCause": 0}))
        k.call_at(0, lambda: arm.send(Frame.HEARTBEAT_ARM_CTRL, {"HeartbeatCounter": 0, "NodeState": 1}))
        k.run(until_us=19_000)
    return seen


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".db", ".csv", ".trc"])
def test_log_reads_back_with_python_can(interface, tmp_path, suffix):
    path = tmp_path / f"traffic{suffix}"
    seen = _session(interface, path)
    back = list(read_log(path))
    assert len(back) == len(seen) > 20
    tol = 1e-3 if suffix == ".trc" else 1e-6  # PCAN trace stores milliseconds with 3 decimals
    for a, b in zip(seen, back):
        assert (b.arbitration_id, bytes(b.data)) == (a.arbitration_id, bytes(a.data))
        # .asc stores time relative to its first frame; compare times from the first frame in every format.
        assert b.timestamp - back[0].timestamp == pytest.approx(a.timestamp - seen[0].timestamp, abs=tol)
    if suffix == ".log":
        assert [b.timestamp for b in back] == [a.timestamp for a in seen]
    decoded = list(decode_log(path))
    assert [f for _, f, _ in decoded] == [decode(m)[0] for m in seen]


@pytest.mark.parametrize("suffix", [".log", ".trc"])
def test_candump_and_pcan_logs_decode_with_cantools_alone(interface, tmp_path, suffix):
    path = tmp_path / f"traffic{suffix}"
    seen = _session(interface, path)
    got = list(cantools_decode_log(path))
    assert len(got) == len(seen)
    for (ts, name, signals), m in zip(got, seen):
        frame, expected = decode(m)
        assert name == frame.value and signals == expected
        if suffix == ".log":
            assert ts == pytest.approx(m.timestamp, abs=1e-6)


def test_asc_log_decodes_with_the_dbc(interface, tmp_path):
    # cantools has no ASC reader: python-can reads the file, cantools decodes each frame with the DBC.
    import cantools

    path = tmp_path / "traffic.asc"
    seen = _session(interface, path)
    db = cantools.database.load_file("firmware_sim/neurehab.dbc")
    frames = [(db.get_message_by_frame_id(m.arbitration_id).name,
               db.decode_message(m.arbitration_id, bytes(m.data), decode_choices=False)) for m in read_log(path)]
    assert frames == [(decode(m)[0].value, decode(m)[1]) for m in seen]


def test_same_virtual_session_writes_byte_identical_candump_logs(tmp_path):
    a, b = tmp_path / "a.log", tmp_path / "b.log"
    _session(("virtual", f"test-det-{next(_channels)}"), a)
    _session(("virtual", f"test-det-{next(_channels)}"), b)
    assert a.read_bytes() == b.read_bytes() and a.stat().st_size > 0


def test_can_player_replays_the_log(tmp_path):
    path = tmp_path / "traffic.log"
    seen = _session(("virtual", f"test-play-{next(_channels)}"), path)
    out = subprocess.run([sys.executable, "-m", "can.player", "-i", "virtual", "-c", "replay", "-v",
                          "--ignore-timestamps", str(path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stdout.splitlines() if "ID:" in ln]
    assert len(lines) == len(seen)


def test_bad_log_path_is_one_clear_line(tmp_path):
    with pytest.raises(BusConfigError, match="does not exist"):
        BusConfig(log_file=tmp_path / "missing" / "x.log")
    with pytest.raises(BusConfigError, match="use one of .asc, .blf, .log, .db"):
        BusConfig(log_file=tmp_path / "x.pcap")
