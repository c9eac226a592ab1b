"""The dock link against hostile input, both ends: what each side receives over the wire, and what the chair's
flash hands its uploader (a repeated, reordered, conflicting, oversized or unparsable record in the log).

The invariants checked in every case: the server never fails internally and goes on serving other chairs; a
record is stored once or kept aside with its reason, never lost and never stored twice; the chair keeps what
the dock has not acknowledged; a refusal is one line naming the bad value. Servers listen on 127.0.0.1 port 0,
every wait is bounded, Hypothesis runs few examples without a deadline.
"""

from __future__ import annotations

import asyncio
import json
import os
import random
import tempfile
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from benchmarks.link_reliability import write_sessions
from firmware_sim.bootloader import Bootloader
from firmware_sim.flash import Flash, RamFlash
from firmware_sim.link import DockClient, summary_line
from firmware_sim.tasks.telemetry import Telemetry
from rehab_link import (
    FLAG_SEALED,
    IDENTITY_BLOB,
    Connection,
    Identity,
    LinkError,
    MessageError,
    MessageType,
    Role,
    encode_payload,
    mac,
    make,
    new_nonce,
    session_sealers,
)
from rehab_link.flash_layout import TELEMETRY_ASIDE, TELEMETRY_LOG
from rehab_link.frame import frame_bytes, frame_head
from rehab_link.messages import SCHEMAS, Message
from tests.test_link_session import FAST, KEY, PROFILE, Dock, run
from tests.loopback import LoopbackServer

#: Few examples by default (each file well under a minute on two busy cores); more to hunt:
#: ``NEUREHAB_HYPOTHESIS_EXAMPLES=500 python -m pytest tests/...``.
HYPOTHESIS = settings(max_examples=int(os.environ.get("NEUREHAB_HYPOTHESIS_EXAMPLES", "25")), deadline=None,
                      suppress_health_check=list(HealthCheck))


def _lines(flash: Flash) -> list[bytes]:
    return (flash.read(TELEMETRY_LOG) or b"").split(b"\n")[:-1]


def _content(rec: dict[str, Any]) -> str:
    return json.dumps(rec, sort_keys=True)


def _accounted(d: Dock, device: str = "chair-01") -> tuple[list[tuple[int, int]], list[dict[str, Any]]]:
    """The dock's telemetry keys and the records it kept aside (as dicts)."""
    return d.store.telemetry_keys(device), [json.loads(r["record"]) for r in d.store.refused_telemetry(device)]


# ------------------------------------------------------------------------------------------------ the chair's log
@HYPOTHESIS
@given(st.lists(st.tuples(st.integers(0, 11), st.sampled_from(["copy", "conflict", "move"])), min_size=1, max_size=6))
def test_a_log_with_repeated_reordered_or_conflicting_seqs_uploads_every_record_once(edits) -> None:
    """A log line written twice (a retried append), a conflicting copy of a key, or lines out of seq order made
    every docking fail ('sequence numbers must increase strictly within a batch') and, acknowledged by seq, could
    erase a record that was never sent."""
    flash = RamFlash()

    async def scenario(tmp: Path) -> None:
        async with Dock(tmp) as d:
            d.device(flash=flash)
            records = write_sessions(flash, random.Random(5), 1, (12, 12))
            lines = _lines(flash)
            for i, how in edits:
                rec = dict(records[i])
                if how == "conflict":
                    rec["spikes"] = rec["spikes"] + 1000
                line = json.dumps(rec, separators=(",", ":")).encode()
                if how == "move":
                    lines.remove(lines[[json.loads(x)["seq"] for x in lines].index(rec["seq"])])
                lines.append(line)
            flash.write(TELEMETRY_LOG, b"".join(x + b"\n" for x in lines))
            distinct = {_content(json.loads(x)) for x in lines}
            report = await d.dock(flash, batch_records=4)
            assert Telemetry(flash, 16).unsent() == []  # everything acknowledged, nothing left behind
            keys, aside = _accounted(d)
            stored = {(r["session"], r["seq"]) for r in records}
            assert sorted(keys) == sorted(stored)  # every key once, none twice
            # every distinct line is at the dock: one content per key stored, each other one kept aside
            lines_per_key = Counter((r["session"], r["seq"]) for r in map(json.loads, distinct))
            assert Counter((r["session"], r["seq"]) for r in aside) == lines_per_key - Counter(set(lines_per_key))
            assert {_content(r) for r in aside} <= distinct
            assert report.telemetry_stored + report.telemetry_refused + report.telemetry_duplicates \
                == report.telemetry_sent
            assert d.server.stats.internal_errors == 0

    with tempfile.TemporaryDirectory() as tmp:
        run(scenario(Path(tmp)))


def test_acknowledging_an_out_of_order_log_erases_only_what_was_acknowledged() -> None:
    flash = RamFlash()
    tel = Telemetry(flash, 16)
    flash.write(TELEMETRY_LOG, b"".join(json.dumps({"seq": s, "session": 1}).encode() + b"\n" for s in (1, 2, 9, 3, 4)))
    assert [r["seq"] for r in tel.unsent()] == [1, 2, 9, 3, 4]
    tel.acknowledge(3)  # the dock stored 1, 2, 3 (the uploader sends in seq order)
    assert [r["seq"] for r in Telemetry(flash, 16).unsent()] == [9, 4]
    tel.acknowledge(4)
    assert [r["seq"] for r in Telemetry(flash, 16).unsent()] == [9]
    tel.acknowledge(9)
    assert Telemetry(flash, 16).unsent() == [] and flash.read(TELEMETRY_LOG) == b""


def test_a_record_too_large_for_any_frame_is_set_aside_and_the_rest_is_uploaded(tmp_path: Path) -> None:
    """A record whose JSON exceeds a frame made every docking fail ('message ... exceeds the message limit')."""
    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            flash = d.device()
            records = write_sessions(flash, random.Random(6), 1, (10, 10))
            huge = {**records[2], "seq": records[-1]["seq"] + 1, "note": "x" * 300_000}
            flash.append(TELEMETRY_LOG, (json.dumps(huge) + "\n").encode())
            more = {**records[3], "seq": huge["seq"] + 1}
            flash.append(TELEMETRY_LOG, (json.dumps(more) + "\n").encode())
            report = await d.dock(flash, batch_records=4)
            assert report.telemetry_stored == 11 and report.telemetry_unsendable == 1
            assert Telemetry(flash, 16).unsent() == []
            (kept,) = [json.loads(x) for x in (flash.read(TELEMETRY_ASIDE) or b"").splitlines()]
            assert kept["record"] == huge and "exceeds" in kept["reason"] and str(huge["seq"]) in kept["reason"]
            assert len(d.store.telemetry_keys("chair-01")) == 11
            assert "1 not sendable kept on the wheelchair" in summary_line(report)

    run(scenario())


@pytest.mark.parametrize("line", [
    b'{"seq": 99, "session": 1, "d": ' + b"[" * 100_000 + b"]" * 100_000 + b"}",  # nesting beyond the parser's stack
    b'{"seq": 99, "session": 1, "d": ' + b"9" * 5000 + b"}",  # an integer beyond Python's digit limit
    b'{"seq": 99, "session": 1, "x": "\xff\xfe"}',  # not UTF-8
], ids=["deep", "long-int", "not-utf8"])
def test_an_unparsable_log_line_neither_stops_the_boot_nor_the_upload(tmp_path: Path, line: bytes) -> None:
    """A deeply nested line made the telemetry boot raise RecursionError: the wheelchair could not start."""
    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            flash = d.device()
            write_sessions(flash, random.Random(7), 1, (5, 5))
            flash.append(TELEMETRY_LOG, line + b"\n")
            tel = Telemetry(flash, 16)  # the boot
            assert len(tel.unsent()) == 5 and tel.skipped == 1
            report = await d.dock(flash)
            assert report.telemetry_stored == 5

    run(scenario())


# ------------------------------------------------------------------------------------------------ the dock's side
def _unchecked(type_: MessageType, body: bytes = b"", **fields: Any) -> Message:
    """A message as a hostile peer sends it: its fields not checked against the schema."""
    msg = object.__new__(Message)
    object.__setattr__(msg, "type", type_)
    object.__setattr__(msg, "fields", fields)
    object.__setattr__(msg, "body", body)
    return msg


async def _authenticated(d: Dock, flash: Flash) -> Connection:
    """A chair's connection after a genuine handshake, for sending what no genuine chair sends."""
    ident = Identity.from_json(flash.read(IDENTITY_BLOB))
    reader, writer = await asyncio.open_connection("127.0.0.1", d.port)
    conn = Connection(reader, writer, FAST)
    nonce = new_nonce()
    await conn.send(make(MessageType.HELLO, device_id=ident.device_id, client_nonce=nonce.hex()))
    server_nonce = bytes.fromhex((await conn.recv(MessageType.CHALLENGE))["server_nonce"])
    await conn.send(make(MessageType.RESPONSE, mac=mac(ident.secret, Role.WHEELCHAIR, ident.device_id, nonce,
                                                        server_nonce)))
    await conn.recv(MessageType.WELCOME)
    conn.secure(*session_sealers(ident.secret, ident.device_id, nonce, server_nonce, Role.WHEELCHAIR, ChaCha20Poly1305))
    return conn


STATUS = {"active_sha256": None, "active_version": None, "candidate_sha256": None, "pending": "none",
          "partial_sha256": None, "partial_offset": 0, "unsent": 0}
#: Values no schema field accepts as they are: wrong types, lone surrogates, NUL, huge numbers, NaN.
HOSTILE = st.one_of(
    st.sampled_from(["\ud800", "a\udcffb", "x\x00y", "\x00", float("nan"), float("inf"), -1, 2**64, 10**30, True,
                     [], {}, [None], {"a": 1}, "", "A" * 600]),
    st.text(alphabet=st.characters(min_codepoint=0xD800, max_codepoint=0xDFFF), min_size=1, max_size=3),
    st.text(max_size=3), st.integers(), st.floats(), st.none())


@pytest.mark.parametrize("value", ["\ud800", "ok\udfffok", "a\x00b"], ids=["surrogate", "inner-surrogate", "nul"])
@pytest.mark.parametrize("field", ["active_version", "pending"])
def test_status_text_that_is_not_unicode_is_refused_by_name_not_an_internal_error(tmp_path: Path, field: str,
                                                                                   value: str) -> None:
    """A lone surrogate (legal JSON escape, not Unicode) in STATUS reached the store and ended the docking with
    an internal error and a traceback in the dock's log."""
    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            flash = d.device()
            conn = await _authenticated(d, flash)
            await conn.send(_unchecked(MessageType.STATUS, **{**STATUS, field: value}))
            with pytest.raises(LinkError, match=f"STATUS.{field}"):
                await conn.recv(MessageType.TELEMETRY_ACK)
            await conn.close()
            assert d.server.stats.internal_errors == 0
            (event,) = [e for e in d.store.events() if f"STATUS.{field}" in e["detail"]]
            assert "\n" not in event["detail"]

    run(scenario())


def test_an_error_message_with_a_lone_surrogate_is_still_recorded(tmp_path: Path) -> None:
    """The dock's event for a peer's ERROR could not be written (the text was not encodable): no reason kept."""
    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            flash = d.device()
            conn = await _authenticated(d, flash)
            await conn.send(_unchecked(MessageType.ERROR, code="internal", message="broken \ud800 here"))
            await asyncio.sleep(0.2)
            await conn.close()
            await d.dock(flash)  # the next docking is served
            assert any("ERROR.message" in e["detail"] for e in d.store.events())
            assert d.server.stats.internal_errors == 0

    run(scenario())


_DOCK_RECEIVES = [MessageType.STATUS, MessageType.TELEMETRY_BATCH, MessageType.ERROR, MessageType.PING,
                  MessageType.BYE, MessageType.IMAGE_ACK, MessageType.IMAGE_RESULT]


@HYPOTHESIS
@given(st.sampled_from(_DOCK_RECEIVES), st.data())
def test_an_authenticated_chair_sending_any_field_of_the_wrong_kind_is_refused_cleanly(kind: MessageType, data) -> None:
    """Every field of every message the dock receives, given a hostile value (one at a time), after a genuine
    handshake: the dock answers with an ERROR naming the field (or ignores it where it is allowed), never fails
    internally, and serves the next chair."""
    fields: dict[str, Any] = {
        MessageType.STATUS: STATUS,
        MessageType.TELEMETRY_BATCH: {"batch": 0, "records": [{"seq": 1, "session": 3, "t_us": 5}]},
        MessageType.ERROR: {"code": "internal", "message": "x"},
        MessageType.PING: {"token": 1},
        MessageType.BYE: {"reason": "x"},
        MessageType.IMAGE_ACK: {"sha256": "0" * 64, "offset": 0},
        MessageType.IMAGE_RESULT: {"sha256": "0" * 64, "outcome": "installed", "reason": "", "version": None},
    }[kind]
    assert set(fields) == set(SCHEMAS[kind])
    name = data.draw(st.sampled_from(sorted(fields)))
    value = data.draw(HOSTILE)
    bad = {**fields, name: value}
    refused = _refused(kind, bad)

    async def scenario(tmp: Path) -> None:
        async with Dock(tmp) as d:
            flash = d.device()
            conn = await _authenticated(d, flash)
            if kind is not MessageType.STATUS:
                await conn.send(make(MessageType.STATUS, **STATUS))
            try:
                await conn.send(_unchecked(kind, **bad))
                await conn.send(make(MessageType.TELEMETRY_DONE))
                while (await conn.recv(MessageType.TELEMETRY_ACK, MessageType.BYE)).type is not MessageType.BYE:
                    pass
            except LinkError:
                pass
            await conn.close()
            if refused:  # one line naming the message and the field (or the JSON constant no field may hold)
                assert any(f"{kind.name}.{name}" in e["detail"] or f"{kind.name}: JSON constant" in e["detail"]
                           for e in d.store.events()), d.store.events()
            write_sessions(flash, random.Random(8), 1, (3, 3))
            assert (await d.dock(flash)).telemetry_stored == 3
            assert d.server.stats.internal_errors == 0
            assert all("\n" not in e["detail"] for e in d.store.events())

    with tempfile.TemporaryDirectory() as tmp:
        run(scenario(Path(tmp)))


def _refused(kind: MessageType, fields: dict[str, Any]) -> bool:
    try:
        make(kind, **fields)
    except MessageError:
        return True
    return False



# ------------------------------------------------------------------------------------------------ the chair's side
class _FakeDock(LoopbackServer):
    """A dock that holds the chair's secret (so it passes the handshake) and answers the first telemetry batches
    with the acknowledgements ``answer`` makes of each batch: out of order, for other records, miscounted."""

    def __init__(self, identity: Identity, answer) -> None:
        self.identity, self.answer = identity, answer
        self.batches: list[list[dict[str, Any]]] = []

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        conn, ident = Connection(reader, writer, FAST), self.identity
        try:
            hello = await conn.recv(MessageType.HELLO)
            client_nonce, server_nonce = bytes.fromhex(hello["client_nonce"]), new_nonce()
            await conn.send(make(MessageType.CHALLENGE, server_nonce=server_nonce.hex()))
            await conn.recv(MessageType.RESPONSE)
            await conn.send(make(MessageType.WELCOME, mac=mac(ident.secret, Role.DOCK, ident.device_id, client_nonce,
                                                              server_nonce), docking_id=1))
            conn.secure(*session_sealers(ident.secret, ident.device_id, client_nonce, server_nonce, Role.DOCK,
                                         ChaCha20Poly1305))
            await conn.recv(MessageType.STATUS)
            while True:
                msg = await conn.recv(MessageType.TELEMETRY_BATCH, MessageType.TELEMETRY_DONE)
                if msg.type is MessageType.TELEMETRY_DONE:
                    await conn.send(make(MessageType.BYE, reason="done"))
                    break
                self.batches.append(list(msg["records"]))
                await conn.send(_unchecked(MessageType.TELEMETRY_ACK, **self.answer(len(self.batches) - 1, msg)))
            await conn.recv(MessageType.BYE, idle_s=1.0)
        except LinkError:
            pass
        finally:
            await conn.close()


def _honest(i: int, msg: Message) -> dict[str, Any]:
    recs = msg["records"]
    return {"batch": msg["batch"], "up_to_seq": recs[-1]["seq"], "stored": len(recs), "duplicates": 0, "refused": 0}


@HYPOTHESIS
@given(st.integers(0, 3), st.sampled_from(["batch", "up_to_seq", "stored", "duplicates", "refused"]), HOSTILE)
def test_a_wrong_acknowledgement_erases_nothing_it_does_not_cover(bad_batch: int, field: str, value: Any) -> None:
    """An acknowledgement for another batch, beyond the records sent, miscounted, of the wrong type, replayed or
    out of order: the chair ends the docking with one line, erases only what earlier honest acks covered, and its
    actor (the slots) is untouched."""
    flash = RamFlash()
    ident = Identity("chair-01", b"s" * 32)
    flash.write(IDENTITY_BLOB, ident.to_json())
    records = write_sessions(flash, random.Random(9), 1, (20, 20))

    def answer(i: int, msg: Message) -> dict[str, Any]:
        honest = _honest(i, msg)
        return honest if i != bad_batch else {**honest, field: value}

    async def scenario() -> None:
        bl = Bootloader(flash, [KEY.public_key], PROFILE)
        fake = _FakeDock(ident, answer)
        port = await fake.start()
        try:
            client = DockClient(flash, bl, timeouts=FAST, batch_records=5)
            sent = records[5 * bad_batch:5 * bad_batch + 5]
            expected = {"batch": bad_batch, "up_to_seq": sent[-1]["seq"], "stored": 5, "duplicates": 0, "refused": 0}
            honest = type(value) is int and value == expected[field]  # the hostile value happens to be the true one
            try:
                await client.dock("127.0.0.1", port)
            except LinkError as exc:
                assert not honest and "\n" not in str(exc)
                left = Telemetry(flash, 16).unsent()
                assert left == records[5 * bad_batch:]  # the batches acknowledged honestly, and nothing else
            else:
                assert honest and Telemetry(flash, 16).unsent() == []
        finally:
            await fake.close()

    run(scenario())


def test_a_chair_that_stops_in_the_middle_of_a_sealed_batch_is_dropped_at_the_frame_timeout(tmp_path: Path) -> None:
    """Slow loris after the handshake: half of a TELEMETRY_BATCH frame, then silence. The dock ends that docking
    within its frame timeout, stores nothing of the half batch, and serves the chair's next docking in full."""
    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            flash = d.device()
            records = write_sessions(flash, random.Random(10), 1, (6, 6))
            conn = await _authenticated(d, flash)
            await conn.send(make(MessageType.STATUS, **STATUS))
            payload = encode_payload(make(MessageType.TELEMETRY_BATCH, batch=0, records=records))
            head = frame_head(MessageType.TELEMETRY_BATCH, conn._tx_seq, len(payload) + 16, FLAG_SEALED)
            data = frame_bytes(head, conn._seal.seal(conn._tx_seq, head, payload))
            conn.writer.write(data[:len(data) // 2])
            await conn.writer.drain()
            loop = asyncio.get_running_loop()
            t0 = loop.time()
            assert await asyncio.wait_for(conn.reader.read(1 << 16), 10) is not None  # the dock's ERROR, then EOF
            while await asyncio.wait_for(conn.reader.read(1 << 16), 10):
                pass
            assert loop.time() - t0 < FAST.frame_s + FAST.idle_s + 2  # bounded by the frame timeout, not the session
            await conn.close()
            assert d.store.telemetry_keys("chair-01") == []
            assert any("finish a frame" in e["detail"] for e in d.store.events())
            report = await d.dock(flash)
            assert report.telemetry_stored == 6 and Telemetry(flash, 16).unsent() == []
            assert d.server.stats.internal_errors == 0

    run(scenario())


@pytest.mark.parametrize("key", [{"session": "x"}, {"session": -1}, {"session": 2**64}, {"seq": 2**64}],
                         ids=["session-text", "session-negative", "session-huge", "seq-huge"])
def test_a_record_without_a_usable_key_is_set_aside_once_not_erased_unsent(tmp_path: Path, key: dict) -> None:
    """A record whose (session, seq) the protocol cannot carry was counted 'unsendable' and then erased with the
    acknowledgement of the records around it (its seq was below theirs): lost without a trace."""
    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            flash = d.device()
            records = write_sessions(flash, random.Random(11), 1, (6, 6))
            lines = _lines(flash)
            bad = {**records[2], **key}
            lines.insert(3, json.dumps(bad).encode())
            flash.write(TELEMETRY_LOG, b"".join(x + b"\n" for x in lines))
            for _ in range(2):  # a second docking sets nothing aside twice
                report = await d.dock(flash)
            assert len(d.store.telemetry_keys("chair-01")) == 6 and report.telemetry_unsendable <= 1
            (kept,) = [json.loads(x) for x in (flash.read(TELEMETRY_ASIDE) or b"").splitlines()]
            assert kept["record"] == bad and "key" in kept["reason"]

    run(scenario())
