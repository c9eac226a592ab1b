"""The DBC and the typed frame helpers: structure, round trips, and errors on bad frames and bad values."""

from __future__ import annotations

import math

import can
import cantools
import pytest

from firmware_sim import frames as F
from firmware_sim.errors import (
    E2EError,
    FrameError,
    FrameFormatError,
    FrameLengthError,
    SenderError,
    SignalError,
    SignalRangeError,
    UnknownFrameError,
)


def test_dbc_parses_strictly_with_every_frame_named_and_classic():
    db = cantools.database.load_file(str(F.DBC_PATH), strict=True)
    assert {m.name for m in db.messages} == {f.value for f in F.Frame}
    assert {n.name for n in db.nodes} == {n.value for n in F.Node}
    for m in db.messages:
        assert not m.is_extended_frame and not m.is_fd and m.frame_id <= 0x7FF
        assert len(m.senders) == 1 and m.senders[0] in {n.value for n in F.Node}
        for s in m.signals:
            assert s.minimum is not None and s.maximum is not None, (m.name, s.name)
            assert s.receivers, (m.name, s.name)
    assert [b.name for b in db.buses] == [F.BUS_NAME]
    assert db.buses[0].baudrate == F.default_bitrate() == 500_000


def test_identifiers_ordered_by_priority_protective_stop_first():
    order = F.frames_by_priority()
    assert order[0].frame is F.Frame.PROTECTIVE_STOP
    assert order[1].frame is F.Frame.RESET_COMMAND
    assert [i.priority for i in order] == list(range(len(order)))
    ids = [i.frame_id for i in order]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    # Control traffic outranks telemetry and heartbeats.
    assert F.Frame.STEPPER_COMMAND.frame_id < F.Frame.COPROC_STATUS.frame_id < F.Frame.CONTROLLER_STATE.frame_id
    assert all(F.heartbeat_frame(n).frame_id == 0x700 + n.number for n in F.Node if n is not F.Node.OPERATOR)


def test_cycle_times_and_senders_as_the_tester_reads_them():
    db = F.database()
    event = {F.Frame.PROTECTIVE_STOP, F.Frame.RESET_COMMAND, F.Frame.STEPPER_COMMAND, F.Frame.COPROC_STATUS}
    for frame in F.Frame:
        m = db.get_message_by_name(frame.value)
        i = F.info(frame)
        assert i.cycle_time_ms == m.cycle_time
        if frame in event:
            assert m.cycle_time is None and m.send_type == "Event"
        else:
            assert m.cycle_time and m.cycle_time > 0 and m.send_type == "Cyclic"
        assert i.sender.value == m.senders[0]
    assert F.info(F.Frame.RESET_COMMAND).sender is F.Node.OPERATOR
    assert F.info(F.Frame.STEPPER_STATUS).sender is F.Node.STEPPER
    assert F.info(F.Frame.FORCE_BOTTOM).sender is F.Node.FORCE_BOTTOM


@pytest.mark.parametrize(
    ("frame", "signal", "enum"),
    [(f, s, e) for f, s, e in F._CHOICE_ENUMS],
)
def test_value_tables_match_the_enums(frame, signal, enum):
    choices = F.database().get_message_by_name(frame.value).get_signal_by_name(signal).choices
    assert sorted(int(k) for k in choices) == sorted(int(e) for e in enum)
    sig = F.database().get_message_by_name(frame.value).get_signal_by_name(signal)
    assert (sig.minimum, sig.maximum) == (min(enum), max(enum))


def test_phase_value_table_is_the_exercise_phases():
    choices = F.database().get_message_by_name("ControllerState").get_signal_by_name("Phase").choices
    assert {int(k): str(v) for k, v in choices.items()} == {
        0: "idle", 1: "homing", 2: "flexion", 3: "extension", 4: "rest", 5: "protective_stop", 6: "fault"}


def _values(frame: F.Frame, where: str) -> dict[str, float]:
    """Every signal of ``frame`` at its minimum, maximum, or a value in between that is on the signal's grid."""
    m = F.database().get_message_by_name(frame.value)
    out = {}
    for s in m.signals:
        lo, hi = s.minimum, s.maximum
        if where == "min":
            v = lo
        elif where == "max":
            v = hi
        else:
            v = lo + (hi - lo) * 0.37
            v = round(v / s.scale) * s.scale
        out[s.name] = v if s.scale != 1 else int(v)
    return out


@pytest.mark.parametrize("frame", list(F.Frame))
@pytest.mark.parametrize("where", ["min", "mid", "max"])
def test_every_frame_round_trips_through_the_dbc(frame, where):
    values = _values(frame, where)
    values.pop(F.E2E_SIGNAL, None)  # the encoder fills a protected frame's CRC
    msg = F.encode(frame, values, timestamp_s=1.25)
    assert msg.arbitration_id == F.info(frame).frame_id and not msg.is_extended_id
    assert msg.dlc == len(msg.data) == F.info(frame).length
    assert msg.timestamp == 1.25
    got_frame, got = F.decode(msg)
    assert got_frame is frame
    assert set(got) == set(values) | ({F.E2E_SIGNAL} if frame in F.E2E_FRAMES else set())
    m = F.database().get_message_by_name(frame.value)
    for name, v in values.items():
        scale = m.get_signal_by_name(name).scale
        assert math.isclose(got[name], v, abs_tol=scale / 2), (name, got[name], v)
    # Decoding the same bytes with cantools directly gives the same values: the helpers add nothing of their own.
    assert m.decode(bytes(msg.data), decode_choices=False) == got


def test_scaled_values_round_to_the_signal_grid():
    msg = F.encode(F.Frame.FORCE_TOP, {"Force": -12.3449, "SampleCounter": 65535})
    assert bytes(msg.data) == (round(-1234.49) & 0xFFFF).to_bytes(2, "little") + (65535).to_bytes(2, "little")
    assert F.decode(msg)[1] == {"Force": -12.34, "SampleCounter": 65535}


def test_enum_members_encode_as_their_values():
    sig = {"Phase": F.Phase.EXTENSION, "Repetition": 3, "RepetitionsTarget": 5, "Angle": 45.0,
           "StopCause": F.StopCause.NONE}
    _, got = F.decode(F.encode(F.Frame.CONTROLLER_STATE, sig))
    assert F.Phase(got["Phase"]) is F.Phase.EXTENSION and got["Angle"] == 45.0


@pytest.mark.parametrize(
    ("signals", "error", "text"),
    [
        ({"Force": 300.01, "SampleCounter": 0}, SignalRangeError, "outside its DBC range"),
        ({"Force": float("nan"), "SampleCounter": 0}, SignalRangeError, "not finite"),
        ({"Force": float("inf"), "SampleCounter": 0}, SignalRangeError, "not finite"),
        ({"Force": 1.0, "SampleCounter": 65536}, SignalRangeError, "outside its DBC range"),
        ({"Force": 1.0}, SignalError, "needs signal 'SampleCounter'"),
        ({"Force": 1.0, "SampleCounter": 0, "Bogus": 1}, SignalError, "no signal 'Bogus'"),
        ({"Force": "1.0", "SampleCounter": 0}, SignalError, "is not a number"),
        ({"Force": True, "SampleCounter": 0}, SignalError, "is not a number"),
    ],
)
def test_encode_refuses_bad_values_in_one_line(signals, error, text):
    with pytest.raises(error, match=text) as info:
        F.encode(F.Frame.FORCE_TOP, signals)
    assert "\n" not in str(info.value)


def test_decode_refuses_frames_the_dbc_cannot_describe():
    with pytest.raises(UnknownFrameError, match="0x055"):
        F.decode(can.Message(arbitration_id=0x055, is_extended_id=False, data=b"\x00\x00"))
    with pytest.raises(FrameLengthError, match="3 data bytes, the DBC says 4"):
        F.decode(can.Message(arbitration_id=0x120, is_extended_id=False, data=b"\x00\x00\x00"))
    with pytest.raises(FrameFormatError, match="extended-id"):
        F.decode(can.Message(arbitration_id=0x120, is_extended_id=True, data=b"\x00" * 4))
    with pytest.raises(FrameFormatError, match="remote"):
        F.decode(can.Message(arbitration_id=0x120, is_extended_id=False, is_remote_frame=True, dlc=4))
    with pytest.raises(FrameFormatError, match="error"):
        F.decode(can.Message(arbitration_id=0, is_error_frame=True))


def test_decode_flags_out_of_range_values_and_keeps_them():
    raw = (32767).to_bytes(2, "little", signed=True) + (5).to_bytes(2, "little")  # 327.67 N > 300 N
    msg = can.Message(arbitration_id=0x120, is_extended_id=False, data=raw)
    with pytest.raises(SignalRangeError) as info:
        F.decode(msg)
    assert info.value.frame is F.Frame.FORCE_TOP and info.value.signals == ("Force",)
    assert info.value.decoded == {"Force": 327.67, "SampleCounter": 5}
    assert F.decode(msg, check_range=False)[1] == {"Force": 327.67, "SampleCounter": 5}


def test_lookups_and_their_errors():
    assert F.frame_for_id(0x010) is F.Frame.PROTECTIVE_STOP
    assert F.Frame.STEPPER_STATUS.frame_id == 0x110
    assert F.Node.COPROC.number is F.NodeNumber.COPROC
    with pytest.raises(UnknownFrameError):
        F.frame_for_id(0x7FF)
    with pytest.raises(UnknownFrameError, match="OPERATOR"):
        F.heartbeat_frame(F.Node.OPERATOR)
    assert issubclass(SenderError, FrameError) and issubclass(UnknownFrameError, FrameError)


def test_e2e_crc_is_crc8_sae_j1850_over_the_identifier_and_the_data() -> None:
    from firmware_sim.frames import _CRC8

    crc = 0xFF
    for b in b"123456789":
        crc = _CRC8[crc ^ b]
    assert crc ^ 0xFF == 0x4B  # the published check value of CRC-8/SAE-J1850
    msg = F.encode(F.Frame.RESET_COMMAND, {"ResetAction": 1, "ResetCounter": 7})
    assert msg.data[-1] == F.e2e_crc(0x020, bytes(msg.data))
    assert F.with_e2e(F.Frame.RESET_COMMAND, {"ResetAction": 1, "ResetCounter": 7})[F.E2E_SIGNAL] == msg.data[-1]


@pytest.mark.parametrize("frame", sorted(F.E2E_FRAMES, key=lambda f: f.frame_id))
def test_a_protected_frame_with_any_bit_flipped_fails_its_e2e_check(frame) -> None:
    values = {k: v for k, v in _values(frame, "mid").items() if k != F.E2E_SIGNAL}
    good = F.encode(frame, values)
    for bit in range(8 * len(good.data)):
        data = bytearray(good.data)
        data[bit // 8] ^= 1 << (bit % 8)
        bad = can.Message(arbitration_id=good.arbitration_id, data=bytes(data), is_extended_id=False)
        with pytest.raises(E2EError, match="fails its end-to-end check"):
            F.decode(bad)
    assert F.decode(good)[0] is frame
    assert F.e2e_crc(good.arbitration_id ^ 1, bytes(good.data)) != good.data[-1]  # the identifier is in the CRC
