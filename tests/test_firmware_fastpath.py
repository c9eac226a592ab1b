"""The per-event fast paths give cantools' and the bit-by-bit model's results exactly.

* :mod:`firmware_sim.frame_layout`: every DBC frame has a layout (none fell back to cantools), packs the same
  bytes as cantools for values across the signals' ranges and unpacks any payload to the same values and types;
* :func:`firmware_sim.frames.encode` with ``local=True`` gives the same message as cantools' encoding;
* the bus encodes with cantools whenever bytes leave the process (a log writer);
* the stuff-bit count from the header's cached state equals the count over the whole bit stream.
"""

from __future__ import annotations

import math
import random

import pytest

from firmware_sim.bus import CanBus, message_bits
from firmware_sim.bus_config import BusConfig
from firmware_sim.bus_timing import _count_exact, _count_stuff_stream, _stream, count_stuff_bits, unstuffed_bits
from firmware_sim.errors import SignalRangeError
from firmware_sim.frame_layout import Layout, build_layouts
from firmware_sim.frames import Frame, _load, database, decode, encode, info
from rtos import Kernel, VirtualClock


def _random_signals(frame: Frame, rng: random.Random) -> dict[str, float | int]:
    m = database().get_message_by_name(frame.value)
    out: dict[str, float | int] = {}
    for s in m.signals:
        x = rng.uniform(s.minimum, s.maximum)
        out[s.name] = round(x, rng.choice((0, 2, 3, 7))) if s.scale != 1 else int(round(x))
    return out


def test_every_frame_has_a_layout_checked_against_cantools() -> None:
    assert set(_load().layouts) == set(Frame)


@pytest.mark.parametrize("frame", list(Frame), ids=lambda f: f.value)
def test_pack_and_unpack_agree_with_cantools(frame: Frame) -> None:
    m = database().get_message_by_name(frame.value)
    lay = _load().layouts[frame]
    rng = random.Random(info(frame).frame_id)
    for _ in range(300):
        values = _random_signals(frame, rng)
        want = m.encode(values, scaling=True, padding=False, strict=False)
        assert lay.pack(values) == want, values
        data = bytes(rng.getrandbits(8) for _ in range(m.length))
        got, ref = lay.unpack(data), m.decode_simple(data, decode_choices=False, scaling=True)
        assert list(got) == list(ref)
        for k in ref:
            assert type(got[k]) is type(ref[k]) and got[k] == ref[k], (k, data)


@pytest.mark.parametrize("frame", list(Frame), ids=lambda f: f.value)
def test_local_encode_is_cantools_encode(frame: Frame) -> None:
    rng = random.Random(3)
    for _ in range(100):
        values = _random_signals(frame, rng)
        values.pop("E2ECrc", None)  # encode fills the CRC
        a, b = encode(frame, values), encode(frame, values, local=True)
        assert (a.arbitration_id, bytes(a.data), a.dlc, a.is_extended_id) == (b.arbitration_id, bytes(b.data), b.dlc,
                                                                              b.is_extended_id)
        assert decode(a) == decode(b)


def test_local_encode_keeps_the_errors() -> None:
    for bad in (float("nan"), math.inf, 300.5, -301.0):
        with pytest.raises(SignalRangeError):
            encode(Frame.FORCE_TOP, {"Force": bad, "SampleCounter": 1}, local=True)


def test_a_message_the_layout_cannot_represent_gets_none() -> None:
    import cantools

    db = cantools.database.load_string(
        'VERSION ""\nBS_:\nBU_: A\nBO_ 1 M: 8 A\n SG_ S : 7|16@0+ (1,0) [0|65535] "" A\n', database_format="dbc")
    assert not Layout.representable(db.messages[0])  # big-endian: cantools keeps it
    assert build_layouts(db.messages) == {}


def test_a_bus_with_a_log_writer_encodes_with_cantools(tmp_path) -> None:
    with CanBus(Kernel(VirtualClock())) as plain:
        assert plain._local
    with CanBus(Kernel(VirtualClock()), BusConfig(log_file=str(tmp_path / "x.log"))) as logged:
        assert not logged._local


def test_stuff_count_from_the_cached_header_equals_the_whole_stream() -> None:
    rng = random.Random(5)
    for _ in range(20_000):
        fid, n = rng.randrange(0x800), rng.randrange(9)
        data = bytes(rng.choice((0, 0xFF, 0xAA, rng.randrange(256))) for _ in range(n))
        want = _count_stuff_stream(*_stream(fid, data))
        assert _count_exact(fid, data) == want
        if n < 2:
            assert count_stuff_bits(unstuffed_bits(fid, data)) == want
    m = encode(Frame.FORCE_TOP, {"Force": 0.0, "SampleCounter": 0})
    assert message_bits(m).stuffable == 34 + 8 * info(Frame.FORCE_TOP).length
