"""Dockings over loopback: authentication and its refusals, hostile peers, telemetry upload, image transfer
(install, resume, corrupt, untrusted, rollback, busy) and the flashed image's test boot.

Every server listens on 127.0.0.1 port 0 (a free port); timeouts are short and every wait is bounded.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import logging
import random
from pathlib import Path

import pytest

from benchmarks.link_reliability import CutProxy, signed_image, write_sessions
from dock.station.server import DockServer, ServerConfig
from dock.station.store import EventKind, JobState, Store
from rehab_link import (
    IDENTITY_BLOB,
    AuthError,
    Connection,
    Identity,
    LinkClosed,
    LinkTimeout,
    MessageType,
    RemoteError,
    Role,
    Timeouts,
    encode_frame,
    encode_payload,
    mac,
    make,
    new_nonce,
    new_secret,
)
from firmware_sim.bootloader import Bootloader, Pending, Slot
from firmware_sim.flash import DirectoryFlash, Flash, RamFlash
from firmware_sim.link import RX_META, DockClient, DockReport
from firmware_sim.tasks.telemetry import Telemetry
from rehab_link.messages import session_ordinal
from neuromorphic_coproc import ImageVersion, SigningKey, load_profile

KEY, OTHER = SigningKey.generate(), SigningKey.generate()
PROFILE = load_profile("loihi")
IMG_A = signed_image(KEY, ImageVersion(1, 0, 0), seed=1)
IMG_B = signed_image(KEY, ImageVersion(1, 1, 0), seed=2)
OLD = signed_image(KEY, ImageVersion(0, 9, 0), seed=3)
UNTRUSTED = signed_image(OTHER, ImageVersion(2, 0, 0), seed=4)
FAST = Timeouts(connect_s=5, handshake_s=2, frame_s=0.5, idle_s=1.0, write_s=2, keepalive_s=0.25, session_s=20)


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


class Dock:
    """A store and a running server on a free loopback port."""

    def __init__(self, tmp: Path, **config) -> None:
        self.store = Store(tmp / "dock.db", durable=False)
        self.server = DockServer(self.store, ServerConfig(port=0, timeouts=FAST, **config))
        self.port = 0

    async def __aenter__(self) -> Dock:
        self.port = (await self.server.start())[1]
        return self

    async def __aexit__(self, *exc) -> None:
        await self.server.close()
        self.store.close()

    def device(self, device_id: str = "chair-01", flash: Flash | None = None, active: bytes = IMG_A) -> Flash:
        """Register a device and provision its flash (identity, active image)."""
        flash = flash if flash is not None else RamFlash()
        identity = Identity(device_id, new_secret())
        self.store.add_device(device_id, identity.secret)
        flash.write(IDENTITY_BLOB, identity.to_json())
        Bootloader(flash, [KEY.public_key], PROFILE).provision(active)
        return flash

    def queue(self, device_id: str, data: bytes, stored: bytes | None = None) -> int:
        """Queue ``data`` (``stored``: what the dock actually holds under that hash, to model a bad dock)."""
        self.store.add_image(sha(data), stored if stored is not None else data, "x", "k")
        return self.store.queue_flash(device_id, sha(data))

    async def dock(self, flash: Flash, port: int | None = None, identity: Identity | None = None, **kw) -> DockReport:
        client = DockClient(flash, Bootloader(flash, [KEY.public_key], PROFILE), identity, timeouts=FAST, **kw)
        return await client.dock("127.0.0.1", port or self.port)


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 60))


def slots(flash: Flash) -> tuple[bytes | None, bytes | None, Pending]:
    bl = Bootloader(flash, [KEY.public_key], PROFILE)
    return bl.slot_image(Slot.ACTIVE), bl.slot_image(Slot.CANDIDATE), bl.pending


# ------------------------------------------------------------------------------------------------ happy path
def test_a_docking_uploads_telemetry_and_installs_the_queued_image(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with Dock(tmp_path, chunk_size=700) as d:
            flash = d.device()
            records = write_sessions(flash, random.Random(1), 2, (40, 90))
            job = d.queue("chair-01", IMG_B)
            report = await d.dock(flash, batch_records=25)
            assert report.telemetry_sent == report.telemetry_stored == len(records) and report.telemetry_duplicates == 0
            assert report.batches == -(-len(records) // 25) and report.acked_up_to == records[-1]["seq"]
            assert report.image_outcome == "installed" and report.image_version == "1.1.0+0" and report.resumed_from == 0
            assert Telemetry(flash, 16).unsent() == []  # erased only after the acknowledgements
            assert slots(flash) == (IMG_A, IMG_B, Pending.TEST)  # previous actor active; B waits for a test boot
            assert flash.read(RX_META) is None
            keys = d.store.telemetry_keys("chair-01")
            assert keys == [(r["session"], r["seq"]) for r in records]
            assert [session_ordinal(s.session) for s in d.store.sessions("chair-01")] == [1, 2]
            (j,) = d.store.jobs("chair-01")
            assert (j.job_id, j.state, j.acked_offset) == (job, JobState.INSTALLED, len(IMG_B))
            again = await d.dock(flash)  # nothing left: no telemetry, no image offered
            assert again.telemetry_sent == 0 and again.image_outcome is None
            device = d.store.devices()[0]
            assert (device.active_sha256, device.candidate_sha256, device.pending) == (sha(IMG_A), sha(IMG_B), "test")
            assert d.server.stats.completed == 2

    run(scenario())


def test_the_flashed_image_is_test_booted_by_the_wheelchair(tmp_path: Path) -> None:
    from firmware_sim.wheelchair import Wheelchair

    async def scenario() -> Flash:
        async with Dock(tmp_path) as d:
            flash = d.device(flash=DirectoryFlash(tmp_path / "chair"))
            d.queue("chair-01", IMG_B)
            assert (await d.dock(flash)).image_outcome == "installed"
            return flash

    flash = run(scenario())
    with Wheelchair(flash=DirectoryFlash(tmp_path / "chair"), trusted_keys=[KEY.public_key]) as w:
        assert w.boot.slot is Slot.CANDIDATE and w.boot.testing and w.boot.data == IMG_B and not w.refused
    assert slots(flash)[0] == IMG_A  # not confirmed yet: the next boot without a confirm reverts to A


def test_an_image_already_on_the_wheelchair_is_not_sent_again(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            flash = d.device()
            d.queue("chair-01", IMG_A)
            report = await d.dock(flash)
            assert report.image_outcome == "already" and report.image_bytes_received == 0
            assert d.store.jobs("chair-01")[0].state is JobState.INSTALLED
            await d.dock(flash)  # the status now shows it active
            assert d.store.jobs("chair-01")[0].state is JobState.CONFIRMED

    run(scenario())


# ------------------------------------------------------------------------------------------------ authentication
def test_wrong_key_and_unknown_device_are_refused_and_logged(tmp_path: Path, caplog) -> None:
    caplog.set_level(logging.WARNING, "neurehab.dock.server")

    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            flash = d.device()
            with pytest.raises(RemoteError, match="auth-failed"):
                await d.dock(flash, identity=Identity("chair-01", new_secret()))
            with pytest.raises(RemoteError, match="auth-failed"):
                await d.dock(flash, identity=Identity("chair-99", new_secret()))
            assert (await d.dock(flash)).docking_id > 0  # the right key still docks
            events = [e["detail"] for e in d.store.events(EventKind.AUTH_REFUSED)]
            assert len(events) == 2 and "wrong key" in events[0] and "unknown device 'chair-99'" in events[1]
            assert d.server.stats.auth_refused == 2 and len(d.store.dockings()) == 1

    run(scenario())
    assert "wrong key" in caplog.text and "unknown device" in caplog.text


def test_a_replayed_handshake_is_refused(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            flash = d.device()
            ident = Identity.from_json(flash.read(IDENTITY_BLOB))
            # A legitimate handshake, recorded frame by frame as an eavesdropper would.
            nonce = new_nonce()
            hello = make(MessageType.HELLO, device_id="chair-01", client_nonce=nonce.hex())
            conn = await _raw(d.port)
            await conn.send(hello)
            challenge = await conn.recv(MessageType.CHALLENGE)
            response = make(MessageType.RESPONSE, mac=mac(ident.secret, Role.WHEELCHAIR, "chair-01", nonce,
                                                         bytes.fromhex(challenge["server_nonce"])))
            await conn.send(response)
            await conn.recv(MessageType.WELCOME)
            await conn.close()
            # 1. The same HELLO again: its nonce was used. Answered like any HELLO (a CHALLENGE), refused at the
            #    RESPONSE, so that a replay, an unknown id and a wrong key look the same from outside.
            replay = await _raw(d.port)
            await replay.send(hello)
            await replay.recv(MessageType.CHALLENGE)
            await replay.send(response)
            with pytest.raises(RemoteError, match="auth-failed"):
                await replay.recv(MessageType.WELCOME)
            await replay.close()
            # 2. A fresh nonce but the recorded RESPONSE: it does not answer the new challenge.
            replay = await _raw(d.port)
            await replay.send(make(MessageType.HELLO, device_id="chair-01", client_nonce=new_nonce().hex()))
            await replay.recv(MessageType.CHALLENGE)
            await replay.send(response)
            with pytest.raises(RemoteError, match="auth-failed"):
                await replay.recv(MessageType.WELCOME)
            await replay.close()
            details = [e["detail"] for e in d.store.events(EventKind.AUTH_REFUSED)]
            assert "replayed handshake" in details[0] and "wrong key" in details[1]

    run(scenario())


def test_a_dock_that_does_not_know_the_secret_is_refused_by_the_wheelchair(tmp_path: Path) -> None:
    async def impostor(reader, writer) -> None:
        conn = Connection(reader, writer, FAST)
        await conn.recv(MessageType.HELLO)
        await conn.send(make(MessageType.CHALLENGE, server_nonce=new_nonce().hex()))
        await conn.recv(MessageType.RESPONSE)
        await conn.send(make(MessageType.WELCOME, mac=new_nonce().hex(), docking_id=1))
        with pytest.raises((RemoteError, LinkClosed)):
            await conn.recv(MessageType.STATUS)
        await conn.close()

    async def scenario() -> None:
        server = await asyncio.start_server(impostor, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        flash = RamFlash()
        flash.write(IDENTITY_BLOB, Identity("chair-01", new_secret()).to_json())
        Bootloader(flash, [KEY.public_key], PROFILE).provision(IMG_A)
        write_sessions(flash, random.Random(2), 1, (5, 5))
        client = DockClient(flash, Bootloader(flash, [KEY.public_key], PROFILE), timeouts=FAST)
        with pytest.raises(AuthError, match="not our dock"):
            await client.dock("127.0.0.1", port)
        assert len(Telemetry(flash, 16).unsent()) == 5  # nothing was told to the impostor
        server.close()
        await server.wait_closed()

    run(scenario())


# ------------------------------------------------------------------------------------------------ hostile peers
async def _raw(port: int) -> Connection:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    return Connection(reader, writer, FAST)


async def _closed_by_server(reader: asyncio.StreamReader) -> bytes:
    """Everything the server sends until it closes (bounded)."""
    return await asyncio.wait_for(reader.read(1 << 20), 10)


@pytest.mark.parametrize("attack", ["garbage", "oversized", "half-frame", "stall", "disconnect", "bad-json", "skip-auth"])
def test_a_hostile_peer_leaves_the_server_serving_others(tmp_path: Path, attack: str) -> None:
    hello = make(MessageType.HELLO, device_id="chair-01", client_nonce=new_nonce().hex())
    wire = {
        "garbage": b"GET / HTTP/1.1\r\nHost: dock\r\n\r\n",
        "oversized": b"NRDL\x01\x01\x00\x00\x00\x00\x00\x00\xff\xff\xff\xff\x00\x00\x00\x00",
        "half-frame": encode_frame(MessageType.HELLO, 0, encode_payload(hello))[:25],
        "stall": b"",
        "disconnect": encode_frame(MessageType.HELLO, 0, encode_payload(hello))[:10],
        "bad-json": encode_frame(MessageType.HELLO, 0, b"\x00\x00\x00\x05{oops"),
        "skip-auth": encode_frame(MessageType.TELEMETRY_DONE, 0, encode_payload(make(MessageType.TELEMETRY_DONE))),
    }[attack]

    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            flash = d.device()
            write_sessions(flash, random.Random(3), 1, (10, 10))
            reader, writer = await asyncio.open_connection("127.0.0.1", d.port)
            writer.write(wire)
            await writer.drain()
            if attack == "disconnect":
                writer.transport.abort()
            report = await d.dock(flash)  # served while the hostile connection is still open (or just cut)
            assert report.telemetry_stored == 10
            if attack != "disconnect":
                answer = await _closed_by_server(reader)  # the server ends it within its timeouts
                assert answer == b"" or answer[:4] == b"NRDL"
                writer.close()
            assert d.server.stats.completed == 1 and d.store.telemetry_keys("chair-01")[-1][1] == 10

    run(scenario())


def test_connections_beyond_the_limit_are_told_busy(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with Dock(tmp_path, max_connections=1) as d:
            flash = d.device()
            first = await asyncio.open_connection("127.0.0.1", d.port)  # holds the only place, silently
            await asyncio.sleep(0.05)
            with pytest.raises(RemoteError, match="busy"):
                await d.dock(flash)
            first[1].close()
            assert d.server.stats.busy == 1

    run(scenario())


def test_keepalives_hold_a_slow_link_open_and_silence_times_out() -> None:
    async def scenario() -> None:
        got: dict[str, object] = {}

        async def peer(reader, writer) -> None:
            conn = Connection(reader, writer, FAST)
            got["msg"] = await conn.recv(MessageType.BYE, idle_s=5.0)  # answers PINGs meanwhile
            try:
                await conn.recv(MessageType.BYE, idle_s=0.2)
            except LinkTimeout as exc:
                got["timeout"] = str(exc)
            await conn.close()

        server = await asyncio.start_server(peer, "127.0.0.1", 0)
        reader, writer = await asyncio.open_connection("127.0.0.1", server.sockets[0].getsockname()[1])
        conn = Connection(reader, writer, Timeouts(keepalive_s=0.05, idle_s=5.0))
        conn.start_keepalive()
        await asyncio.sleep(0.4)  # "slow work": eight keep-alive periods without a message
        await conn.send(make(MessageType.BYE, reason="done"))
        await conn.stop_keepalive()  # now silence: the peer's short idle timeout ends it
        with pytest.raises(LinkClosed):  # the PONGs were read and dropped; then the peer closed
            await conn.recv(MessageType.BYE, idle_s=5.0)
        await conn.close()
        server.close()
        await server.wait_closed()
        assert got["msg"].type is MessageType.BYE and "send anything" in str(got["timeout"])
        assert conn.bytes_in > 0  # PONG frames came back

    run(scenario())


# ------------------------------------------------------------------------------------------------ images
def test_an_interrupted_upload_resumes_from_the_acknowledged_offset(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with Dock(tmp_path, chunk_size=256) as d:
            proxy = CutProxy(("127.0.0.1", d.port))
            pport = await proxy.start()
            flash = d.device()
            d.queue("chair-01", IMG_B)
            proxy.arm(1200 + len(IMG_B) // 2)
            with pytest.raises((LinkClosed, RemoteError, LinkTimeout)):
                await d.dock(flash, port=pport)
            held = slots(flash)
            assert held == (IMG_A, None, Pending.NONE)  # the previous actor stays, nothing half-written in a slot
            offset = int(__import__("json").loads(flash.read(RX_META))["offset"])
            assert 0 < offset < len(IMG_B)
            assert 0 < d.store.jobs("chair-01")[0].acked_offset <= offset
            proxy.arm(None)
            report = await d.dock(flash, port=pport)  # the wheelchair restarted: a fresh client and bootloader
            assert report.resumed_from == offset and report.image_bytes_received == len(IMG_B) - offset
            assert report.image_outcome == "installed" and slots(flash) == (IMG_A, IMG_B, Pending.TEST)
            await proxy.close()

    run(scenario())


def test_a_corrupt_chunk_is_refused_and_the_previous_actor_stays(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with Dock(tmp_path, chunk_size=512) as d:
            flash = d.device()
            bad = bytearray(IMG_B)
            bad[len(bad) // 2] ^= 0xFF
            job = d.queue("chair-01", IMG_B, stored=bytes(bad))  # a dock whose copy went bad on its disk
            report = await d.dock(flash)
            assert report.image_outcome == "corrupt" and "hash" in report.image_reason
            assert slots(flash) == (IMG_A, None, Pending.NONE) and flash.read(RX_META) is None
            j = d.store.jobs("chair-01")[0]
            assert (j.state, j.attempts) == (JobState.QUEUED, 1)  # offered again at the next docking
            d.store.db.execute("UPDATE images SET data = ? WHERE sha256 = ?", (IMG_B, sha(IMG_B)))
            assert (await d.dock(flash)).image_outcome == "installed" and d.store.jobs()[0].job_id == job

    run(scenario())


def test_a_frame_corrupted_on_the_wire_is_caught_and_the_next_docking_recovers(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with Dock(tmp_path, chunk_size=512) as d:
            proxy = CutProxy(("127.0.0.1", d.port))
            pport = await proxy.start()
            flash = d.device()
            d.queue("chair-01", IMG_B)
            proxy.arm(None, flip=600 + len(IMG_B) // 2)  # inside an IMAGE_CHUNK the dock sends
            with pytest.raises(Exception) as info:
                await d.dock(flash, port=pport)
            assert "CRC-32" in str(info.value) and slots(flash) == (IMG_A, None, Pending.NONE)
            proxy.arm(None)
            report = await d.dock(flash, port=pport)
            assert report.image_outcome == "installed" and report.resumed_from and slots(flash)[1] == IMG_B
            await proxy.close()

    run(scenario())


@pytest.mark.parametrize("case", ["untrusted-key", "bad-signature", "older-version"])
def test_refused_images_change_no_slot(tmp_path: Path, case: str) -> None:
    if case == "untrusted-key":
        data = UNTRUSTED
    elif case == "bad-signature":
        b = bytearray(IMG_B)
        b[-1] ^= 0x01  # the last byte of the Ed25519 signature in the trailer
        data = bytes(b)
    else:
        data = OLD

    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            flash = d.device()
            d.queue("chair-01", data)
            report = await d.dock(flash)
            assert report.image_outcome == "refused" and slots(flash) == (IMG_A, None, Pending.NONE)
            word = {"untrusted-key": "trusted", "bad-signature": "signature", "older-version": "anti-rollback"}[case]
            assert word in report.image_reason.lower()
            assert d.store.jobs("chair-01")[0].state is JobState.REFUSED
            if case == "older-version":  # offered again: still refused (no dock message overrides anti-rollback)
                d.queue("chair-01", data)
                assert (await d.dock(flash)).image_outcome == "refused" and slots(flash) == (IMG_A, None, Pending.NONE)

    run(scenario())


def test_no_image_is_taken_while_a_test_boot_is_undecided(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            flash = d.device()
            bl = Bootloader(flash, [KEY.public_key], PROFILE)
            bl.write_candidate(IMG_B)
            bl.request_test()
            bl.boot()  # test boot running: pending "testing"
            d.queue("chair-01", signed_image(KEY, ImageVersion(1, 2, 0), seed=5))
            report = await d.dock(flash)
            assert report.image_outcome == "busy" and slots(flash) == (IMG_A, IMG_B, Pending.TESTING)
            assert d.store.jobs("chair-01")[0].state is JobState.QUEUED

    run(scenario())


# ------------------------------------------------------------------------------------------------ telemetry keys and limits
def test_a_wheelchair_that_lost_its_counter_files_loses_no_record(tmp_path: Path) -> None:
    """Finding 3: deleting telemetry.session, .seq and .ack after a docking made the next boot reuse (session 1,
    seq 1..): the dock called the new records duplicates and the wheelchair erased them."""
    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            state = tmp_path / "chair"
            flash = d.device(flash=DirectoryFlash(state))
            first = write_sessions(flash, random.Random(11), 1, (30, 30))
            assert (await d.dock(flash)).telemetry_stored == 30
            for name in ("telemetry.session", "telemetry.seq", "telemetry.ack"):
                (state / name).unlink()
            second = write_sessions(flash, random.Random(12), 1, (30, 30))
            assert [r["seq"] for r in second] == [r["seq"] for r in first]  # the counters really restarted
            assert session_ordinal(second[0]["session"]) == session_ordinal(first[0]["session"]) == 1
            report = await d.dock(flash)
            assert (report.telemetry_stored, report.telemetry_duplicates, report.telemetry_refused) == (30, 0, 0)
            assert len(d.store.telemetry_keys("chair-01")) == 60 and len(d.store.sessions("chair-01")) == 2

    run(scenario())


def test_a_value_beyond_the_protocol_limits_does_not_stop_a_wheelchairs_uploads(tmp_path: Path) -> None:
    """Finding 4: a field of 2**70 made the dock answer 'internal' for that batch forever, and every later batch
    waited behind it."""
    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            flash = d.device()
            records = write_sessions(flash, random.Random(13), 1, (20, 20))
            tel = Telemetry(flash, 16)
            bad = {**records[5], "seq": records[-1]["seq"] + 1, "spikes": 2**70}
            flash.append("telemetry.jsonl", (json.dumps(bad) + "\n").encode())  # as a damaged log would hold it
            assert len(tel.unsent()) == 21
            report = await d.dock(flash, batch_records=8)
            assert (report.telemetry_stored, report.telemetry_refused, report.batches) == (20, 1, 3)
            assert Telemetry(flash, 16).unsent() == []  # acknowledged: the dock holds it, with the reason
            (kept,) = d.store.refused_telemetry("chair-01")
            assert "signed 64-bit" in kept["reason"] and json.loads(kept["record"])["spikes"] == 2**70
            assert d.server.stats.internal_errors == 0
            more = write_sessions(flash, random.Random(14), 1, (5, 5))
            assert (await d.dock(flash)).telemetry_stored == len(more) == 5  # the queue moves on

    run(scenario())


# ------------------------------------------------------------------------------------------------ before authentication
async def _silent_from(addr: str, port: int, n: int) -> list[tuple[asyncio.StreamReader, asyncio.StreamWriter]]:
    conns = [await asyncio.open_connection("127.0.0.1", port, local_addr=(addr, 0)) for _ in range(n)]
    await asyncio.sleep(0.05)  # let the server accept them all
    return conns


def test_silent_connections_from_one_address_cannot_lock_others_out(tmp_path: Path) -> None:
    """Finding 5: 512 silent connections, re-opened as they time out, made every other peer 'busy'."""
    async def scenario() -> None:
        async with Dock(tmp_path, max_preauth_per_peer=4, max_preauth=8) as d:
            flash = d.device()
            write_sessions(flash, random.Random(15), 1, (5, 5))
            flood = await _silent_from("127.0.0.2", d.port, 4)
            extra = await asyncio.open_connection("127.0.0.1", d.port, local_addr=("127.0.0.2", 0))
            got = await _closed_by_server(extra[0])  # the fifth from that address is told busy at once
            assert b"busy" in got or b"too many" in got
            assert (await d.dock(flash)).telemetry_stored == 5  # another address still docks
            for _, w in flood + [extra]:
                w.close()
            assert d.server.stats.busy == 1 and d.store.events() == []  # a busy answer writes nothing

    run(scenario())


def test_a_silent_peer_is_dropped_at_the_short_preauth_deadline(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with Dock(tmp_path, preauth_s=0.3) as d:  # FAST's handshake_s is 2 s: the shorter one applies
            reader, writer = await asyncio.open_connection("127.0.0.1", d.port)
            answer = await _closed_by_server(reader)
            assert b"authentication did not finish within 0.3 s" in answer
            writer.close()

    run(scenario())


def test_refusals_before_authentication_are_rate_limited_and_the_events_table_is_bounded(tmp_path: Path,
                                                                                          monkeypatch) -> None:
    import dock.station.store

    monkeypatch.setattr(dock.station.store, "MAX_EVENTS", 12)

    async def scenario() -> None:
        async with Dock(tmp_path, events_per_minute=5) as d:
            for _ in range(20):  # junk from one address: 5 written, the rest counted
                r, w = await asyncio.open_connection("127.0.0.1", d.port)
                w.write(b"GET / HTTP/1.1\r\n\r\n")
                await _closed_by_server(r)
                w.close()
            assert len(d.store.events()) == 5 and d.server.stats.events_suppressed == 15
            d.server.clock = lambda: 1e9  # a minute later: the next one is written and says how many were not
            r, w = await asyncio.open_connection("127.0.0.1", d.port)
            w.write(b"junk-junk-junk-junk-junk")
            await _closed_by_server(r)
            w.close()
            assert "15 similar refusals" in d.store.events()[-1]["detail"]
            for i in range(20):  # retention: the table keeps the newest MAX_EVENTS rows
                d.store.log_event(EventKind.LINK_ERROR, "p", None, f"e{i}")
            details = [e["detail"] for e in d.store.events()]
            assert len(details) == 12 and details[-1] == "e19"

    run(scenario())


def test_an_unknown_id_and_a_wrong_key_get_the_same_answers(tmp_path: Path) -> None:
    """Finding 5: a registered id got CHALLENGE and an unknown one ERROR, so ids could be enumerated."""
    async def attempt(port: int, device_id: str) -> list[tuple[MessageType, tuple]]:
        conn = await _raw(port)
        seen = []
        await conn.send(make(MessageType.HELLO, device_id=device_id, client_nonce=new_nonce().hex()))
        challenge = await conn.recv(MessageType.CHALLENGE)
        seen.append((MessageType.CHALLENGE, tuple(sorted(challenge.fields))))
        await conn.send(make(MessageType.RESPONSE, mac=new_nonce().hex()))
        with pytest.raises(RemoteError) as info:
            await conn.recv(MessageType.WELCOME)
        seen.append((MessageType.ERROR, (info.value.remote_code, info.value.remote_message)))
        await conn.close()
        return seen

    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            d.device("chair-01")
            known, unknown = await attempt(d.port, "chair-01"), await attempt(d.port, "chair-99")
            assert known == unknown == [(MessageType.CHALLENGE, ("server_nonce",)),
                                        (MessageType.ERROR, ("auth-failed", "authentication failed"))]
            details = [e["detail"] for e in d.store.events(EventKind.AUTH_REFUSED)]
            assert "wrong key" in details[0] and "unknown device 'chair-99'" in details[1]  # the log knows why

    run(scenario())


def test_a_job_queued_with_force_still_cannot_downgrade(tmp_path: Path) -> None:
    """Finding 1's second half at the dock's own hand: a job marked force (the old override) is offered like any
    other, and the wheelchair's floor refuses the older image."""
    async def scenario() -> None:
        async with Dock(tmp_path) as d:
            flash = d.device(active=IMG_B)
            d.store.add_image(sha(OLD), OLD, "0.9.0", "k")
            d.store.queue_flash("chair-01", sha(OLD), force=True)
            report = await d.dock(flash)
            assert report.image_outcome == "refused" and "anti-rollback" in report.image_reason
            assert slots(flash) == (IMG_B, None, Pending.NONE)

    run(scenario())
