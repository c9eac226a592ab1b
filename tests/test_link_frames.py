"""The dock link's wire format: frames, messages, the handshake MACs, the identity file, and a fuzz test of
the frame parser.

The fuzz test runs ``NEUREHAB_FUZZ_EXAMPLES`` hypothesis examples (default 300, a few seconds); the issue's
figure is reached with ``NEUREHAB_FUZZ_EXAMPLES=100000 python -m pytest tests/test_link_frames.py -k fuzz``.
"""

from __future__ import annotations

import json
import os
import struct
import zlib

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rehab_link import (
    HEADER_SIZE,
    MAX_FRAME,
    MAX_PAYLOAD,
    ChecksumError,
    FrameDecoder,
    FrameError,
    FrameTooLarge,
    Identity,
    IdentityError,
    ImageOutcome,
    MessageError,
    MessageType,
    Role,
    check_mac,
    decode_header,
    decode_payload,
    encode_frame,
    encode_payload,
    mac,
    make,
    new_nonce,
    new_secret,
    parse_hostport,
)
from rehab_link.frame import MAGIC, PROTOCOL_VERSION, Frame, check_payload
from rehab_link.messages import record_problem
from rehab_link.messages import SCHEMAS

FUZZ_EXAMPLES = int(os.environ.get("NEUREHAB_FUZZ_EXAMPLES", "300"))
SHA = "ab" * 32

#: One valid message of every type.
SAMPLES = {
    MessageType.HELLO: make(MessageType.HELLO, device_id="chair-01", client_nonce=SHA),
    MessageType.CHALLENGE: make(MessageType.CHALLENGE, server_nonce=SHA),
    MessageType.RESPONSE: make(MessageType.RESPONSE, mac=SHA),
    MessageType.WELCOME: make(MessageType.WELCOME, mac=SHA, docking_id=7),
    MessageType.ERROR: make(MessageType.ERROR, code="auth-failed", message="authentication failed"),
    MessageType.PING: make(MessageType.PING, token=3),
    MessageType.PONG: make(MessageType.PONG, token=3),
    MessageType.STATUS: make(MessageType.STATUS, active_sha256=SHA, active_version="1.0.0+0", candidate_sha256=None,
                             pending="none", partial_sha256=None, partial_offset=0, unsent=12),
    MessageType.TELEMETRY_BATCH: make(MessageType.TELEMETRY_BATCH, batch=0, records=[
        {"seq": 1, "session": 1, "t_us": 10, "obs": [0.5, float("nan")], "action": [1.0]},
        {"seq": 2, "session": 1, "t_us": 20, "note": "x"}]),
    MessageType.TELEMETRY_ACK: make(MessageType.TELEMETRY_ACK, batch=0, up_to_seq=2, stored=2, duplicates=0, refused=0),
    MessageType.TELEMETRY_DONE: make(MessageType.TELEMETRY_DONE),
    MessageType.IMAGE_OFFER: make(MessageType.IMAGE_OFFER, sha256=SHA, size=1000, version="1.1.0", chunk_size=256),
    MessageType.IMAGE_ACK: make(MessageType.IMAGE_ACK, sha256=SHA, offset=256),
    MessageType.IMAGE_CHUNK: make(MessageType.IMAGE_CHUNK, sha256=SHA, offset=256, body=bytes(range(256))),
    MessageType.IMAGE_RESULT: make(MessageType.IMAGE_RESULT, sha256=SHA, outcome="installed", reason="ok", version="1.1.0+0"),
    MessageType.BYE: make(MessageType.BYE, reason="docking complete"),
}


def test_every_message_type_has_a_sample_and_a_schema() -> None:
    assert set(SAMPLES) == set(MessageType) == set(SCHEMAS)


@pytest.mark.parametrize("kind", list(MessageType), ids=[t.name for t in MessageType])
def test_message_round_trip_through_a_frame(kind: MessageType) -> None:
    msg = SAMPLES[kind]
    wire = encode_frame(msg.type, 41, encode_payload(msg))
    frames = FrameDecoder().feed(wire)
    assert len(frames) == 1 and frames[0].type is kind and frames[0].seq == 41
    back = decode_payload(frames[0])
    assert back.type is kind and back.body == msg.body
    assert json.dumps(dict(back.fields), sort_keys=True) == json.dumps(dict(msg.fields), sort_keys=True)


def test_header_layout_is_the_documented_one() -> None:
    payload = b"\x00\x00\x00\x02{}"
    wire = encode_frame(MessageType.PING, 5, payload)
    assert wire[:4] == MAGIC == b"NRDL" and wire[4] == PROTOCOL_VERSION == 2 and wire[5] == int(MessageType.PING)
    flags, seq, length, crc = struct.unpack(">HIII", wire[6:20])
    assert (flags, seq, length) == (0, 5, len(payload)) and len(wire) == HEADER_SIZE + len(payload) == 20 + 6
    assert crc == zlib.crc32(wire[:16] + payload)


def test_decoder_accepts_any_split_and_several_frames_at_once() -> None:
    wire = b"".join(encode_frame(m.type, i, encode_payload(m)) for i, m in enumerate(SAMPLES.values()))
    for step in (1, 7, 19, 20, 21, 1000):
        dec = FrameDecoder()
        frames = [f for i in range(0, len(wire), step) for f in dec.feed(wire[i:i + step])]
        assert [f.seq for f in frames] == list(range(len(SAMPLES))) and dec.buffered == 0


def _header(magic: bytes = MAGIC, version: int = PROTOCOL_VERSION, kind: int = 6, flags: int = 0, seq: int = 0, length: int = 0) -> bytes:
    return struct.pack(">4sBBHIII", magic, version, kind, flags, seq, length, 0)


@pytest.mark.parametrize(("raw", "words"), [
    (_header(magic=b"HTTP"), "bad magic"),
    (_header(version=1), "protocol version 1"),  # the unsealed protocol of before: refused, never spoken
    (_header(version=3), "protocol version 3"),
    (_header(kind=0), "unknown message type 0"),
    (_header(kind=200), "unknown message type 200"),
    (_header(flags=2), "reserved flags"),
    (_header(flags=0x8001), "reserved flags"),
])
def test_bad_headers_are_refused_by_name(raw: bytes, words: str) -> None:
    with pytest.raises(FrameError, match=words):
        decode_header(raw)


def test_an_oversized_length_is_refused_before_any_payload_is_read() -> None:
    dec = FrameDecoder()
    with pytest.raises(FrameTooLarge, match=str(MAX_PAYLOAD + 1)):
        dec.feed(_header(length=MAX_PAYLOAD + 1))  # only the 20 header bytes: nothing waits for the payload
    assert dec.buffered == 0
    with pytest.raises(FrameTooLarge):
        dec.feed(b"")  # a failed stream stays failed
    with pytest.raises(FrameTooLarge):
        encode_frame(MessageType.PING, 0, bytes(MAX_PAYLOAD + 1))
    assert MAX_FRAME == HEADER_SIZE + MAX_PAYLOAD


def test_a_flipped_bit_anywhere_is_caught() -> None:
    wire = encode_frame(MessageType.IMAGE_CHUNK, 3, encode_payload(SAMPLES[MessageType.IMAGE_CHUNK]))
    for i in range(len(wire)):
        bad = bytearray(wire)
        bad[i] ^= 0x10
        dec = FrameDecoder()
        try:
            frames = dec.feed(bytes(bad))
        except FrameError:
            continue
        # Only a header change that makes the frame longer can pass the header checks: then it is incomplete.
        assert frames == [] and dec.buffered > 0, i


def test_checksum_error_names_the_frame() -> None:
    wire = bytearray(encode_frame(MessageType.BYE, 9, encode_payload(SAMPLES[MessageType.BYE])))
    wire[-1] ^= 1
    with pytest.raises(ChecksumError, match="BYE frame \\(seq 9\\)"):
        FrameDecoder().feed(bytes(wire))


@pytest.mark.parametrize(("kind", "fields", "body", "words"), [
    (MessageType.HELLO, {"device_id": "chair 01", "client_nonce": SHA}, b"", "not a device id"),
    (MessageType.HELLO, {"device_id": "c", "client_nonce": "AB" * 32}, b"", "64 lowercase hex"),
    (MessageType.HELLO, {"device_id": "c"}, b"", "missing client_nonce"),
    (MessageType.HELLO, {"device_id": "c", "client_nonce": SHA, "x": 1}, b"", "unknown x"),
    (MessageType.PING, {"token": True}, b"", "integer"),
    (MessageType.PING, {"token": 1}, b"x", "carries no body"),
    (MessageType.ERROR, {"code": "nope", "message": ""}, b"", "not one of"),
    (MessageType.IMAGE_CHUNK, {"sha256": SHA, "offset": 0}, b"", "body must be 1 to"),
    (MessageType.IMAGE_RESULT, {"sha256": SHA, "outcome": "maybe", "reason": "", "version": None}, b"", "not one of"),
    (MessageType.TELEMETRY_BATCH, {"batch": 0, "records": []}, b"", "1 to"),
    (MessageType.TELEMETRY_BATCH, {"batch": 0, "records": [{"seq": 0, "session": 1}]}, b"", "seq"),
    (MessageType.TELEMETRY_BATCH, {"batch": 0, "records": [{"seq": 2, "session": 1}, {"seq": 2, "session": 1}]}, b"", "increase"),
    (MessageType.TELEMETRY_BATCH, {"batch": 0, "records": [{"seq": 2**63, "session": 1}]}, b"", "seq"),
    (MessageType.TELEMETRY_BATCH, {"batch": 0, "records": [{"seq": 1, "session": -1}]}, b"", "session"),
    (MessageType.TELEMETRY_BATCH, {"batch": 0, "records": [[1, 2]]}, b"", "must be an object"),
])
def test_bad_messages_are_refused_with_the_field_named(kind, fields, body, words) -> None:
    with pytest.raises(MessageError, match=words):
        make(kind, body=body, **fields)
    # The same from the wire: a peer cannot get past the schema either.
    blob = json.dumps(fields).encode()
    with pytest.raises(MessageError, match=words):
        decode_payload(Frame(kind, 0, struct.pack(">I", len(blob)) + blob + body))


@pytest.mark.parametrize("payload", [b"", b"\x00\x00", b"\x00\x00\x00\x09{}", b"\x00\x00\x00\x02[]",
                                     b"\x00\x00\x00\x03\xff\xfe{", b"\x00\x00\x00\x0c{\"token\":NaN}",
                                     struct.pack(">I", 5000) + b"9" * 5000])
def test_malformed_payloads_are_message_errors(payload: bytes) -> None:
    with pytest.raises(MessageError):
        decode_payload(Frame(MessageType.PING, 0, payload))


def test_handshake_macs_bind_role_device_and_both_nonces() -> None:
    secret, nw, nd = new_secret(), new_nonce(), new_nonce()
    m = mac(secret, Role.WHEELCHAIR, "chair-01", nw, nd)
    assert check_mac(secret, Role.WHEELCHAIR, "chair-01", nw, nd, m)
    assert not check_mac(secret, Role.DOCK, "chair-01", nw, nd, m)            # no reflection
    assert not check_mac(secret, Role.WHEELCHAIR, "chair-02", nw, nd, m)      # bound to the device
    assert not check_mac(secret, Role.WHEELCHAIR, "chair-01", nw, new_nonce(), m)  # a fresh challenge
    assert not check_mac(new_secret(), Role.WHEELCHAIR, "chair-01", nw, nd, m)  # the key
    assert nw != nd and len(nw) == 32


def test_identity_file_round_trip_and_refusals() -> None:
    ident = Identity("chair-01", new_secret())
    assert Identity.from_json(ident.to_json()) == ident
    assert ident.secret.hex() not in repr(ident)
    for bad in (b"{", b"[]", json.dumps({"format": 1, "device_id": "x"}).encode(),
                json.dumps({"format": 1, "device_id": "x", "secret": "zz"}).encode(),
                json.dumps({"format": 1, "device_id": "x", "secret": "ab"}).encode()):
        with pytest.raises(IdentityError):
            Identity.from_json(bad)


@pytest.mark.parametrize(("text", "expected"), [("127.0.0.1:7420", ("127.0.0.1", 7420)), (":9", ("127.0.0.1", 9)),
                                                ("[::1]:80", ("::1", 80))])
def test_hostport(text: str, expected: tuple[str, int]) -> None:
    assert parse_hostport(text) == expected


@pytest.mark.parametrize("text", ["7420", "host:port", "h:70000"])
def test_bad_hostport_is_one_line(text: str) -> None:
    with pytest.raises(ValueError, match=text.split(":")[-1]):
        parse_hostport(text)


def test_outcomes_are_the_documented_ones() -> None:
    assert [o.value for o in ImageOutcome] == ["installed", "already", "refused", "corrupt", "busy"]


# ------------------------------------------------------------------------------------------------ fuzz
_VALID = [encode_frame(m.type, i, encode_payload(m)) for i, m in enumerate(SAMPLES.values())]


def _mutations() -> st.SearchStrategy[bytes]:
    """Random bytes, valid frames, and valid frames with bytes flipped, cut, inserted or glued together."""
    valid = st.sampled_from(_VALID)
    flipped = st.tuples(valid, st.integers(0, 10_000), st.integers(1, 255)).map(
        lambda t: t[0][: t[1] % len(t[0])] + bytes([t[0][t[1] % len(t[0])] ^ t[2]]) + t[0][t[1] % len(t[0]) + 1:])
    cut = st.tuples(valid, st.integers(0, 10_000)).map(lambda t: t[0][: t[1] % len(t[0])])
    header_then_junk = st.tuples(st.sampled_from(list(MessageType)), st.integers(0, 2**32 - 1),
                                 st.integers(0, 2**32 - 1), st.binary(max_size=64)).map(
        lambda t: struct.pack(">4sBBHIII", MAGIC, 1, int(t[0]), 0, 0, t[1], t[2]) + t[3])
    glued = st.lists(st.one_of(valid, flipped, cut), min_size=1, max_size=4).map(b"".join)
    return st.one_of(st.binary(max_size=300), valid, flipped, cut, header_then_junk, glued)


@settings(max_examples=FUZZ_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=_mutations(), step=st.integers(1, 64))
def test_fuzz_frame_parser_never_crashes_or_overbuffers(data: bytes, step: int) -> None:
    """Any byte stream, fed in any pieces: frames come out or a FrameError / MessageError is raised — nothing
    else, no buffer beyond one frame, and every frame that comes out has a valid CRC and decodes or is refused."""
    dec = FrameDecoder()
    try:
        for i in range(0, len(data), step):
            for frame in dec.feed(data[i:i + step]):
                assert len(frame.payload) <= MAX_PAYLOAD
                try:
                    decode_payload(frame)
                except MessageError:
                    pass
            assert dec.buffered <= MAX_FRAME
    except FrameError:
        pass


def test_check_payload_refuses_a_length_mismatch() -> None:
    header = decode_header(encode_frame(MessageType.PING, 0, b"abcd")[:HEADER_SIZE])
    with pytest.raises(FrameError, match="announced 4"):
        check_payload(header, b"abc")


@pytest.mark.parametrize("record, words", [
    ({"Bad": 1}, "field name"),
    ({"obs": [{}]}, "numbers only"),
    ({"obs": [1, None]}, "numbers only"),
    ({"x": 2**63}, "signed 64-bit"),
    ({"x": -(2**63) - 1}, "signed 64-bit"),
    ({"x": {"a": 1}}, "must be a number"),
    ({"x": "y" * 201}, "at most 200"),
    ({"x": list(range(257))}, "at most 256"),
])
def test_a_record_beyond_its_own_limits_does_not_fail_the_batch(record, words) -> None:
    """The per-record limits are record_problem's, stated once in rehab_link: the batch is a valid message and
    the dock keeps the record aside with this reason (tests/test_dock_store.py), so the queue is never stuck."""
    rec = {"seq": 1, "session": 1, **record}
    msg = make(MessageType.TELEMETRY_BATCH, batch=0, records=[rec, {"seq": 2, "session": 1, "x": 2**63 - 1}])
    problem = record_problem(msg["records"][0])
    assert problem is not None and words in problem and "\n" not in problem
    assert record_problem(msg["records"][1]) is None  # the limits are inclusive
