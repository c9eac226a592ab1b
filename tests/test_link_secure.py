"""The session after the handshake, attacked: an on-path relay that passes the handshake through and then plays
the dock (forged telemetry acknowledgements, a forced downgrade), injects, replays or reflects frames, or
just listens; HKDF against RFC 5869's vectors.

Finding 1 of issue 25: with a keyless CRC after WELCOME, such a relay made the chair erase 750 records the dock
never stored and install a signed v1.0.0 over a counter at 3.0.0. Every server listens on 127.0.0.1 port 0;
every wait is bounded.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import random
from collections.abc import Callable
from pathlib import Path

import pytest

from benchmarks.link_reliability import signed_image, write_sessions
from firmware_sim.bootloader import Pending
from firmware_sim.tasks.telemetry import Telemetry
from neuromorphic_coproc import ImageVersion
from rehab_link import (
    FLAG_SEALED,
    FrameDecoder,
    IntegrityError,
    MessageType,
    RemoteError,
    encode_frame,
    encode_payload,
    make,
)
from rehab_link.frame import Frame
from rehab_link.secure import hkdf_expand, hkdf_extract, session_key
from tests.test_link_session import IMG_A, IMG_B, KEY, OLD, Dock, run, sha, slots
from tests.loopback import LoopbackServer

#: What a relay's hook returns for one frame: None forwards it unchanged, else the bytes to send instead
#: (``b""`` drops it) and optionally bytes to send back the other way.
Hook = Callable[[str, Frame, bytes], "tuple[bytes, bytes] | None"]


class Relay(LoopbackServer):
    """An on-path attacker between the chair and the dock: forwards whole frames, lets ``hook`` rewrite them, and
    records every byte it sees (``seen``)."""

    def __init__(self, target: int, hook: Hook | None = None) -> None:
        self.target = target
        self.hook = hook
        self.seen = bytearray()
        self.frames: list[tuple[str, Frame, bytes]] = []

    async def _serve(self, c_reader: asyncio.StreamReader, c_writer: asyncio.StreamWriter) -> None:
        d_reader, d_writer = await asyncio.open_connection("127.0.0.1", self.target)
        writers = {"up": d_writer, "down": c_writer}
        back = {"up": c_writer, "down": d_writer}

        async def pump(reader: asyncio.StreamReader, way: str) -> None:
            decoder = FrameDecoder()
            with contextlib.suppress(Exception):
                while data := await reader.read(65536):
                    self.seen += data
                    for frame in decoder.feed(data):
                        raw = encode_frame(frame.type, frame.seq, frame.payload, frame.flags)
                        self.frames.append((way, frame, raw))
                        out = self.hook(way, frame, raw) if self.hook else None
                        forward, reply = (raw, b"") if out is None else out
                        writers[way].write(forward)
                        back[way].write(reply)
                        await writers[way].drain()
                        await back[way].drain()

        tasks = [asyncio.create_task(pump(c_reader, "up")), asyncio.create_task(pump(d_reader, "down"))]
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for w in (c_writer, d_writer):
            w.close()
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)


def _plain(type_: MessageType, seq: int, **fields) -> bytes:
    return encode_frame(type_, seq, encode_payload(make(type_, **fields)))


def _fake_sealed(type_: MessageType, seq: int, **fields) -> bytes:
    """The attacker's best guess at a sealed frame: the sealed flag and 16 random 'tag' bytes."""
    return encode_frame(type_, seq, encode_payload(make(type_, **fields)) + random.randbytes(16), FLAG_SEALED)


@pytest.mark.parametrize("forgery", [_plain, _fake_sealed], ids=["in-clear", "with-a-made-up-tag"])
def test_a_relay_cannot_forge_telemetry_acknowledgements(tmp_path: Path, forgery) -> None:
    """The relay swallows every batch and acknowledges it itself: the chair refuses the ack and erases nothing."""
    seqs = {"down": 0}

    def hook(way: str, frame: Frame, raw: bytes):
        if way == "down":
            seqs["down"] = frame.seq + 1
            return None
        if frame.type is MessageType.TELEMETRY_BATCH:  # the dock never sees it; the chair gets a forged ack
            n = int.from_bytes(frame.payload[:4], "big")
            # the relay cannot read the sealed batch, so it guesses its last seq (the real count is 40)
            ack = forgery(MessageType.TELEMETRY_ACK, seqs["down"], batch=0, up_to_seq=40, stored=40, duplicates=0,
                          refused=0)
            assert n > 0
            return b"", ack
        return None

    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            flash = d.device()
            records = write_sessions(flash, random.Random(5), 1, (40, 40))
            relay = Relay(d.port, hook)
            port = await relay.start()
            with pytest.raises(IntegrityError, match="TELEMETRY_ACK"):
                await d.dock(flash, port=port)
            assert Telemetry(flash, 16).unsent() == records  # nothing erased
            assert d.store.telemetry_keys("chair-01") == []  # and the dock really has none of them
            await relay.close()
            report = await d.dock(flash)  # the next docking without the relay stores all of them
            assert report.telemetry_stored == 40 and Telemetry(flash, 16).unsent() == []

    run(scenario())


def test_a_relay_cannot_force_a_downgrade_or_substitute_an_image(tmp_path: Path) -> None:
    """The relay replaces the dock's offer of the queued image with an older, validly signed one: refused."""
    seqs = {"down": 0}
    substituted = []

    def hook(way: str, frame: Frame, raw: bytes):
        if way == "down":
            if frame.type is MessageType.IMAGE_OFFER:
                substituted.append(frame.seq)
                return _plain(MessageType.IMAGE_OFFER, frame.seq, sha256=sha(OLD), size=len(OLD), version="0.9.0",
                              chunk_size=4096), b""
        return None

    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            flash = d.device(active=IMG_B)
            d.queue("chair-01", signed_image(KEY, ImageVersion(2, 0, 0), seed=7))
            relay = Relay(d.port, hook)
            port = await relay.start()
            with pytest.raises(IntegrityError, match="IMAGE_OFFER"):
                await d.dock(flash, port=port)
            assert substituted and slots(flash) == (IMG_B, None, Pending.NONE)
            await relay.close()

    run(scenario())


def test_injected_replayed_and_reflected_frames_are_refused(tmp_path: Path) -> None:
    """After the handshake: a frame in clear, a sealed frame recorded on an earlier connection, and the dock's own
    sealed frame sent back to it are all refused; a frame with one bit flipped and a fixed CRC too."""
    recorded: list[tuple[str, Frame, bytes]] = []

    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            flash = d.device()
            write_sessions(flash, random.Random(6), 1, (10, 10))
            relay = Relay(d.port)
            port = await relay.start()
            await d.dock(flash, port=port)  # a clean docking, recorded
            recorded.extend(relay.frames)
            await relay.close()
            old_status = next(raw for way, f, raw in recorded if f.type is MessageType.STATUS)
            old_ack = next(f for way, f, raw in recorded if f.type is MessageType.TELEMETRY_ACK)

            write_sessions(flash, random.Random(7), 1, (10, 10))
            last_down: list[Frame] = []

            def reflect(way: str, f: Frame, raw: bytes):
                """The dock's own last sealed frame, sent back to it in place of the chair's TELEMETRY_DONE."""
                if way == "down":
                    last_down[:] = [f]
                elif f.type is MessageType.TELEMETRY_DONE and last_down:
                    return encode_frame(f.type, f.seq, last_down[0].payload, FLAG_SEALED), b""
                return None

            attacks: dict[str, Callable[[str, Frame, bytes], object]] = {
                "replayed-status": lambda way, f, raw: (old_status, b"") if f.type is MessageType.STATUS else None,
                "clear-status": lambda way, f, raw: (_plain(MessageType.STATUS, f.seq, active_sha256=None,
                                                            active_version=None, candidate_sha256=None, pending="none",
                                                            partial_sha256=None, partial_offset=0, unsent=0), b"")
                if f.type is MessageType.STATUS else None,
                "bit-flip": lambda way, f, raw: (encode_frame(f.type, f.seq, f.payload[:-1] + bytes([f.payload[-1] ^ 1]),
                                                              f.flags), b"")
                if f.type is MessageType.TELEMETRY_BATCH else None,
                "old-ack": lambda way, f, raw: (encode_frame(MessageType.TELEMETRY_ACK, f.seq, old_ack.payload,
                                                             FLAG_SEALED), b"")
                if f.type is MessageType.TELEMETRY_ACK else None,
                "reflected": reflect,  # last: the genuine batch before it is stored and acknowledged
            }
            for name, hook in attacks.items():
                relay = Relay(d.port, hook)  # type: ignore[arg-type]
                port = await relay.start()
                with pytest.raises((IntegrityError, RemoteError)) as info:
                    await d.dock(flash, port=port)
                assert "integrity" in str(info.value) or "authentication tag" in str(info.value), name
                await relay.close()
                if name != "reflected":
                    assert len(Telemetry(flash, 16).unsent()) == 10, name  # no attack erased a record
            assert len(d.store.telemetry_keys("chair-01")) == 20 and Telemetry(flash, 16).unsent() == []

    run(scenario())


def test_the_two_directions_have_different_keys_so_a_frame_cannot_be_reflected() -> None:
    secret, nw, nd = bytes(range(32)), bytes(32), bytes([1]) * 32
    up, down = session_key(secret, "chair-01", nw, nd, 0x57), session_key(secret, "chair-01", nw, nd, 0x44)
    assert up != down and len(up) == len(down) == 32
    assert session_key(secret, "chair-01", nw, bytes([2]) * 32, 0x57) != up  # a fresh nonce, a fresh key
    assert session_key(secret, "chair-02", nw, nd, 0x57) != up


def test_telemetry_does_not_cross_the_link_in_clear(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            flash = d.device()
            records = write_sessions(flash, random.Random(8), 1, (30, 30))
            relay = Relay(d.port)
            port = await relay.start()
            assert (await d.dock(flash, port=port)).telemetry_stored == 30
            await relay.close()
            wire = bytes(relay.seen)
            for rec in records[:5]:  # values the dock stored are nowhere on the wire
                assert json.dumps(rec["obs"], separators=(",", ":")).encode() not in wire
            assert b"force_top_n" not in wire and b"active_sha256" not in wire and sha(IMG_A).encode() not in wire
            assert b"chair-01" in wire  # the HELLO (the device id) is the one thing in clear, by design

    run(scenario())


def test_hkdf_sha256_matches_rfc5869_test_case_1() -> None:
    ikm, salt, info = bytes([0x0B]) * 22, bytes(range(13)), bytes(range(0xF0, 0xFA))
    prk = hkdf_extract(salt, ikm)
    assert prk.hex() == "077709362c2e32df0ddc3f0dc47bba6390b6c73bb50f9c3122ec844ad7c2b3e5"
    assert hkdf_expand(prk, info, 42).hex() == ("3cb25f25faacd57a90434f64d0362f2a2d2d0a90cf1a5a4c5db02d56ecc4c5bf"
                                                "34007208d5b887185865")
