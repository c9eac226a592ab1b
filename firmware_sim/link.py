"""The wheelchair's side of the dock link: dock, upload unacknowledged telemetry, receive a queued image.

Docking happens between sessions (never during one): the wheelchair connects to the dock over TCP, proves
its identity (``link-identity.json`` in its flash, provisioned by ``neurehab dock add-device --state-dir``)
and checks the dock's proof in turn (:mod:`rehab_link.auth`), then

1. reports its slots (STATUS: SHA-256 of the active and candidate images, pending test, partial upload);
2. uploads the records :meth:`~firmware_sim.tasks.telemetry.Telemetry.unsent` returns, in seq order
   (:func:`upload_order`: a damaged log's repeated lines once, its reordered ones sorted), in batches of at most
   ``batch_records`` (and one frame); after each TELEMETRY_ACK it calls
   :meth:`~firmware_sim.tasks.telemetry.Telemetry.acknowledge` up to the seq below the first record still
   unsent, so a record is erased from flash only after the dock stored it, and a batch whose acknowledgement
   was lost is sent again (the dock keeps one copy). A record too large for any frame, or without a usable
   (session, seq) key, is set aside in the flash (:meth:`~firmware_sim.tasks.telemetry.Telemetry.set_aside`,
   with its reason) and counted ``telemetry_unsendable``: it never blocks the records after it, and the
   acknowledgement of those never erases it unsent;
3. receives an offered image in chunks into the flash (``link-rx.part``, progress in ``link-rx.json``),
   resuming from the offset it has after an interruption or a restart. Once whole, the bytes must hash to
   the offered SHA-256; then :meth:`~firmware_sim.bootloader.Bootloader.write_candidate` verifies hash,
   signature, trusted key, version (anti-rollback: nothing the dock sends can override it) and fit to the chip
   profile, and
   :meth:`~firmware_sim.bootloader.Bootloader.request_test` asks for a test boot. The switch is the next boot
   — a safe point, between sessions; self-check, confirm and revert stay the bootloader's and the
   wheelchair's. A refused or corrupt image is discarded and changes no slot: the previous actor stays.

Progress in flash is ordered so that a power cut between any two writes leaves a state the next docking
resumes from: a chunk is appended before the offset is advanced (a longer part file is cut back to the
offset), and the candidate is written before the partial upload is dropped (a finished upload found again is
installed again, idempotently, or recognised as the pending candidate).

Link time is wall-clock time on the network: docking is outside the kernel's virtual clock, which does not
run while the wheelchair docks. Entry points: :func:`dock` (synchronous), :class:`DockClient` (asyncio),
``python -m firmware_sim.link --dock HOST:PORT --state-dir DIR``.
"""

from __future__ import annotations

import argparse
import asyncio
import hashlib
import json
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from rehab_link import (
    IDENTITY_BLOB,
    MAX_PAYLOAD,
    AuthError,
    Connection,
    ErrorCode,
    Identity,
    IdentityError,
    ImageOutcome,
    LinkError,
    Message,
    MessageType,
    RemoteError,
    Role,
    Timeouts,
    check_mac,
    connect,
    deadline,
    mac,
    make,
    new_nonce,
    parse_hostport,
)
from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305
from rehab_link import session_sealers
from rehab_link.flash_layout import TELEMETRY_ASIDE
from rehab_link.errors import LinkClosed, LinkTimeout, MessageError, UnexpectedMessage
from rehab_link.messages import MAX_BATCH_RECORDS
from rehab_link.messages import record as record_key
from firmware_sim.bootloader import Bootloader, Pending, Slot
from firmware_sim.errors import FirmwareError
from firmware_sim.flash import Flash
from firmware_sim.tasks.telemetry import Telemetry
from neuromorphic_coproc import ImageError

RX_META = "link-rx.json"
RX_PART = "link-rx.part"
#: Bytes of JSON a batch may take (leaves room in the frame for the envelope).
BATCH_BYTES = MAX_PAYLOAD - 8 * 1024
#: Remote error codes worth another attempt (the dock was busy or failed; not a refusal of this wheelchair).
TRANSIENT = {ErrorCode.BUSY.value, ErrorCode.INTERNAL.value, ErrorCode.TIMEOUT.value}


def load_identity(flash: Flash) -> Identity:
    """The wheelchair's link identity from its flash (:data:`rehab_link.IDENTITY_BLOB`)."""
    raw = flash.read(IDENTITY_BLOB)
    if raw is None:
        raise IdentityError(f"no {IDENTITY_BLOB} in the wheelchair's flash: provision it with "
                            "'neurehab dock add-device --id ID --state-dir DIR'")
    return Identity.from_json(raw)


def sha256_hex(data: bytes | None) -> str | None:
    return hashlib.sha256(data).hexdigest() if data is not None else None


@dataclass
class DockReport:
    """What one docking did (``attempts``: connections tried, the last one succeeded)."""

    docking_id: int = -1
    attempts: int = 0
    telemetry_sent: int = 0
    telemetry_stored: int = 0
    telemetry_duplicates: int = 0
    #: Records the dock kept aside with a reason (a value outside the protocol's limits, a key reused with other
    #: content): stored there, not in its telemetry table; erased here like the others.
    telemetry_refused: int = 0
    #: Records in flash the link cannot send: without a usable (session, seq) key (they would fail the whole
    #: batch) or too large for any frame; kept in flash beside the log (TELEMETRY_ASIDE) with their reason.
    telemetry_unsendable: int = 0
    batches: int = 0
    acked_up_to: int = 0
    image_sha256: str | None = None
    image_outcome: str | None = None
    image_reason: str = ""
    image_version: str | None = None
    resumed_from: int | None = None
    image_bytes_received: int = 0
    errors: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# ---------------------------------------------------------------------------------------------- image receiver
@dataclass(frozen=True)
class Reply:
    """The receiver's answer: the next offset wanted (``outcome`` None) or the final result."""

    offset: int = 0
    outcome: ImageOutcome | None = None
    reason: str = ""
    version: str | None = None


class ImageReceiver:
    """An image upload into the flash, resumable, installed through the bootloader (module docstring)."""

    def __init__(self, flash: Flash, bootloader: Bootloader) -> None:
        self.flash = flash
        self.bootloader = bootloader

    def _meta(self) -> dict[str, Any] | None:
        raw = self.flash.read(RX_META)
        try:
            meta = json.loads(raw.decode("utf-8")) if raw else None
        except (UnicodeDecodeError, ValueError):
            return None
        ok = isinstance(meta, dict) and all(isinstance(meta.get(k), t) for k, t in
                                            (("sha256", str), ("size", int), ("offset", int)))
        return meta if ok else None

    def _write_meta(self, meta: dict[str, Any]) -> None:
        self.flash.write(RX_META, json.dumps(meta, sort_keys=True).encode("utf-8"))

    def discard(self) -> None:
        self.flash.delete(RX_META)
        self.flash.delete(RX_PART)

    def partial(self) -> tuple[str | None, int]:
        """(SHA-256, bytes held) of the upload in progress, or (None, 0)."""
        meta = self._meta()
        if meta is None:
            return None, 0
        return meta["sha256"], min(meta["offset"], len(self.flash.read(RX_PART) or b""))

    def offer(self, sha256: str, size: int, version: str) -> Reply:
        bl = self.bootloader
        if sha256 == sha256_hex(bl.slot_image(Slot.ACTIVE)):
            self.discard()
            return Reply(outcome=ImageOutcome.ALREADY, reason="it is the active image", version=version)
        candidate = bl.slot_image(Slot.CANDIDATE)
        if sha256 == sha256_hex(candidate) and bl.pending is Pending.TEST:
            self.discard()
            return Reply(outcome=ImageOutcome.ALREADY, reason="it is the candidate, test boot pending", version=version)
        if bl.pending is Pending.TESTING:
            return Reply(outcome=ImageOutcome.BUSY, reason="a test boot is still undecided (confirm or revert first)")
        meta = self._meta()
        if meta is not None and meta["sha256"] == sha256 and meta["size"] == size:
            part = self.flash.read(RX_PART) or b""
            offset = min(meta["offset"], len(part))
            if len(part) != offset:  # a chunk appended but not yet counted (power cut): drop the tail
                self.flash.write(RX_PART, part[:offset])
            if meta["offset"] != offset:
                self._write_meta({**meta, "offset": offset})
        else:
            if sha256 == sha256_hex(candidate):  # the bytes are already in the candidate slot: test them again
                self.flash.write(RX_PART, candidate or b"")
                offset = size
            else:
                self.flash.write(RX_PART, b"")
                offset = 0
            self._write_meta({"sha256": sha256, "size": size, "offset": offset, "version": version})
        return self._finish() if offset >= size else Reply(offset=offset)

    def chunk(self, sha256: str, offset: int, data: bytes) -> Reply:
        meta = self._meta()
        if meta is None or meta["sha256"] != sha256:
            raise UnexpectedMessage(f"IMAGE_CHUNK for image {sha256[:12]}… that was not offered on this docking")
        expected = meta["offset"]
        if offset != expected:  # out of step: ask again for the byte we need (mcumgr's "off" reply)
            return Reply(offset=expected)
        if offset + len(data) > meta["size"]:
            raise MessageError(f"IMAGE_CHUNK at {offset} with {len(data)} bytes runs past the image size {meta['size']}")
        self.flash.append(RX_PART, data)
        meta["offset"] = offset + len(data)
        self._write_meta(meta)
        return self._finish() if meta["offset"] == meta["size"] else Reply(offset=meta["offset"])

    def _finish(self) -> Reply:
        meta = self._meta()
        assert meta is not None
        data = (self.flash.read(RX_PART) or b"")[:meta["size"]]
        got = hashlib.sha256(data).hexdigest()
        if got != meta["sha256"]:
            self.discard()
            return Reply(outcome=ImageOutcome.CORRUPT,
                         reason=f"received bytes hash to {got[:16]}…, the offer said {meta['sha256'][:16]}…; discarded")
        try:
            image = self.bootloader.write_candidate(data)  # anti-rollback is the bootloader's: no dock overrides it
            self.bootloader.request_test()
        except ImageError as exc:
            self.discard()
            return Reply(outcome=ImageOutcome.REFUSED, reason=str(exc))
        except FirmwareError as exc:  # a bootloader state that forbids it now (a test boot in progress)
            self.discard()
            return Reply(outcome=ImageOutcome.BUSY, reason=str(exc))
        self.discard()
        return Reply(outcome=ImageOutcome.INSTALLED, reason="candidate written; test boot at the next start",
                     version=str(image.header.version))


# ---------------------------------------------------------------------------------------------- client
def _json_size(rec: dict[str, Any]) -> int:
    return len(json.dumps(rec, separators=(",", ":"))) + 1


def batches(records: Sequence[dict[str, Any]], max_records: int) -> list[list[dict[str, Any]]]:
    """Split records (in seq order) into batches of at most ``max_records`` and :data:`BATCH_BYTES` of JSON, each
    with strictly increasing seqs (a second record with a seq already in the batch starts the next one)."""
    out: list[list[dict[str, Any]]] = []
    current: list[dict[str, Any]] = []
    size = 0
    for rec in records:
        n = _json_size(rec)
        if current and (len(current) >= max_records or size + n > BATCH_BYTES or rec["seq"] <= current[-1]["seq"]):
            out.append(current)
            current, size = [], 0
        current.append(rec)
        size += n
    if current:
        out.append(current)
    return out


def upload_order(records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The records to upload in seq order, each exact copy once. The log holds them in seq order as the firmware
    writes it; a damaged one (an append retried, lines out of order, a key reused with other content) may not, and
    the dock takes a batch only with strictly increasing seqs. Records with the same seq and other content all
    travel (:func:`batches` puts them in successive batches): the dock keeps the later ones aside with a reason."""
    seen: set[tuple[int, str]] = set()
    out = []
    for rec in sorted(records, key=lambda r: r["seq"]):  # stable: copies of one seq keep the log's order
        key = (rec["seq"], json.dumps(rec, sort_keys=True, separators=(",", ":")))
        if key not in seen:
            seen.add(key)
            out.append(rec)
    return out


class DockClient:
    """Docks one wheelchair: ``flash`` holds its identity, telemetry and partial uploads; ``bootloader`` its slots."""

    def __init__(self, flash: Flash, bootloader: Bootloader, identity: Identity | None = None, *,
                 timeouts: Timeouts | None = None, batch_records: int = 500) -> None:
        if not 1 <= batch_records <= MAX_BATCH_RECORDS:
            raise ValueError(f"batch_records {batch_records} must be 1 to {MAX_BATCH_RECORDS}")
        self.flash = flash
        self.bootloader = bootloader
        self.identity = identity if identity is not None else load_identity(flash)
        self.timeouts = timeouts if timeouts is not None else Timeouts()
        self.batch_records = batch_records
        self.telemetry = Telemetry(flash, ram_records=16)  # flash side only: unsent() and acknowledge()
        self.receiver = ImageReceiver(flash, bootloader)

    async def dock(self, host: str, port: int, report: DockReport | None = None) -> DockReport:
        """One docking over one connection (raises a :class:`~rehab_link.LinkError` if it is cut or refused)."""
        report = report if report is not None else DockReport()
        report.attempts += 1
        conn = await connect(host, port, self.timeouts)
        try:
            async with deadline(self.timeouts.session_s, "the docking"):
                report.docking_id = await self._authenticate(conn)
                conn.start_keepalive()
                await conn.send(self._status())
                await self._upload(conn, report)
                await self._receive(conn, report)
        except LinkError as exc:
            if not isinstance(exc, (RemoteError, LinkClosed, LinkTimeout, AuthError)):  # our refusal: say why
                await conn.error(_error_code(exc), str(exc))
            raise
        finally:
            await conn.close()
        return report

    async def _authenticate(self, conn: Connection) -> int:
        ident = self.identity
        nonce = new_nonce()
        async with deadline(self.timeouts.handshake_s, "authentication"):
            await conn.send(make(MessageType.HELLO, device_id=ident.device_id, client_nonce=nonce.hex()))
            challenge = await conn.recv(MessageType.CHALLENGE)
            server_nonce = bytes.fromhex(challenge["server_nonce"])
            await conn.send(make(MessageType.RESPONSE,
                                 mac=mac(ident.secret, Role.WHEELCHAIR, ident.device_id, nonce, server_nonce)))
            welcome = await conn.recv(MessageType.WELCOME)
            if not check_mac(ident.secret, Role.DOCK, ident.device_id, nonce, server_nonce, welcome["mac"]):
                await conn.error(ErrorCode.AUTH_FAILED, "authentication failed")
                raise AuthError("the dock could not prove it holds this wheelchair's secret: not our dock")
            # Every later frame, both ways, is sealed with this connection's keys (rehab_link.secure).
            conn.secure(*session_sealers(ident.secret, ident.device_id, nonce, server_nonce, Role.WHEELCHAIR,
                                         ChaCha20Poly1305))
        return int(welcome["docking_id"])

    def _status(self) -> Message:
        bl = self.bootloader
        active = bl.slot_image(Slot.ACTIVE)
        version = None
        if active is not None:
            try:
                version = str(bl.verify(active).header.version)
            except ImageError:
                version = None
        partial_sha, partial_offset = self.receiver.partial()
        return make(MessageType.STATUS, active_sha256=sha256_hex(active), active_version=version,
                    candidate_sha256=sha256_hex(bl.slot_image(Slot.CANDIDATE)), pending=bl.pending.value,
                    partial_sha256=partial_sha, partial_offset=partial_offset, unsent=len(self.telemetry.unsent()))

    async def _upload(self, conn: Connection, report: DockReport) -> None:
        records = []
        for r in self.telemetry.unsent():
            r = r if "session" in r else {**r, "session": 0}
            try:
                records.append(record_key("record", r))
            except MessageError as exc:  # no usable (session, seq) key (a damaged log): never blocks the rest, and
                # kept beside the log, since an acknowledgement of the records around it would erase it unsent
                self.telemetry.set_aside(r, f"no usable (session, seq) key, not sent: {exc}")
                report.telemetry_unsendable += 1
        records = upload_order(records)
        sendable = []
        for r in records:
            n = _json_size(r)
            if n > BATCH_BYTES:  # no frame carries it: kept in flash beside the log, the docking goes on
                self.telemetry.set_aside(r, f"record seq {r['seq']} (session {r['session']}) is {n} bytes of JSON, "
                                            f"which exceeds the {BATCH_BYTES} bytes a telemetry batch may carry: "
                                            "kept on the wheelchair, not sent")
                report.telemetry_unsendable += 1
            else:
                sendable.append(r)
        todo = batches(sendable, self.batch_records)
        if not todo and len(sendable) < len(records):  # only set-aside records: the log no longer needs them
            self.telemetry.acknowledge(records[-1]["seq"])
        for i, batch in enumerate(todo):
            await conn.send(make(MessageType.TELEMETRY_BATCH, batch=i, records=batch))
            ack = await conn.recv(MessageType.TELEMETRY_ACK)
            last = batch[-1]["seq"]
            counted = ack["stored"] + ack["duplicates"] + ack["refused"]
            if ack["batch"] != i or ack["up_to_seq"] != last or counted != len(batch):
                raise UnexpectedMessage(f"TELEMETRY_ACK for batch {ack['batch']} up to {ack['up_to_seq']} "
                                        f"({ack['stored']} stored + {ack['duplicates']} duplicates + {ack['refused']} "
                                        f"refused), expected batch {i} up to {last} ({len(batch)} records): nothing erased")
            # Only now (the dock committed these rows), and only as far as every record of a lower seq is done: a
            # record with this seq and other content may still be waiting in the next batch; set-aside ones are.
            self.telemetry.acknowledge(todo[i + 1][0]["seq"] - 1 if i + 1 < len(todo) else records[-1]["seq"])
            report.batches += 1
            report.telemetry_sent += len(batch)
            report.telemetry_stored += int(ack["stored"])
            report.telemetry_duplicates += int(ack["duplicates"])
            report.telemetry_refused += int(ack["refused"])
            report.acked_up_to = last
        await conn.send(make(MessageType.TELEMETRY_DONE))

    async def _receive(self, conn: Connection, report: DockReport) -> None:
        while True:
            msg = await conn.recv(MessageType.IMAGE_OFFER, MessageType.BYE)
            if msg.type is MessageType.BYE:
                return
            sha = str(msg["sha256"])
            report.image_sha256 = sha
            reply = self.receiver.offer(sha, int(msg["size"]), str(msg["version"]))
            if reply.outcome is None:
                report.resumed_from = reply.offset
            while reply.outcome is None:
                await conn.send(make(MessageType.IMAGE_ACK, sha256=sha, offset=reply.offset))
                chunk = await conn.recv(MessageType.IMAGE_CHUNK)
                if chunk["sha256"] != sha:
                    raise UnexpectedMessage(f"IMAGE_CHUNK for image {chunk['sha256'][:12]}…, the offer was {sha[:12]}…")
                reply = self.receiver.chunk(sha, int(chunk["offset"]), chunk.body)
                report.image_bytes_received += len(chunk.body)
            report.image_outcome = reply.outcome.value
            report.image_reason = reply.reason
            report.image_version = reply.version
            await conn.send(make(MessageType.IMAGE_RESULT, sha256=sha, outcome=reply.outcome.value,
                                 reason=reply.reason[:500], version=reply.version))


def _error_code(exc: LinkError) -> ErrorCode:
    try:
        return ErrorCode(exc.code)
    except ValueError:
        return ErrorCode.PROTOCOL


def _transient(exc: LinkError) -> bool:
    if isinstance(exc, AuthError):
        return False
    if isinstance(exc, RemoteError):
        return exc.remote_code in TRANSIENT
    return isinstance(exc, (LinkClosed, LinkTimeout))


async def dock_async(client: DockClient, host: str, port: int, *, attempts: int = 3,
                     retry_delay_s: float = 1.0) -> DockReport:
    """Dock, reconnecting after a cut, a timeout or a busy dock (up to ``attempts`` connections; a refusal
    is not retried). Raises the last :class:`~rehab_link.LinkError` if no attempt completed."""
    report = DockReport()
    for n in range(1, attempts + 1):
        try:
            return await client.dock(host, port, report)
        except LinkError as exc:
            report.errors.append(str(exc))
            if n == attempts or not _transient(exc):
                raise
            await asyncio.sleep(retry_delay_s * n)
    raise AssertionError("unreachable")


def dock(flash: Flash, bootloader: Bootloader, host: str, port: int, *, timeouts: Timeouts | None = None,
         attempts: int = 3, retry_delay_s: float = 1.0, batch_records: int = 500) -> DockReport:
    """Dock once from synchronous code (e.g. between two sessions of ``neurehab wheelchair``)."""
    client = DockClient(flash, bootloader, timeouts=timeouts, batch_records=batch_records)
    return asyncio.run(dock_async(client, host, port, attempts=attempts, retry_delay_s=retry_delay_s))


def summary_line(report: DockReport) -> str:
    """One line for a person: what the docking did."""
    parts = [f"docked (docking {report.docking_id}, {report.attempts} connection{'s' * (report.attempts != 1)})",
             f"telemetry: {report.telemetry_sent} records sent in {report.batches} batches, "
             f"{report.telemetry_stored} new at the dock, {report.telemetry_duplicates} already there"
             + (f", {report.telemetry_refused} kept aside by the dock with a reason" if report.telemetry_refused else "")
             + (f", {report.telemetry_unsendable} not sendable kept on the wheelchair (no usable key, or too large: "
                f"{TELEMETRY_ASIDE} says why)" if report.telemetry_unsendable else "")]
    if report.image_outcome is not None:
        sha = (report.image_sha256 or "")[:12]
        parts.append(f"image {sha}… {report.image_outcome}" + (f" (version {report.image_version})" if report.image_version else "")
                     + (f": {report.image_reason}" if report.image_reason else ""))
    else:
        parts.append("no image queued")
    return "; ".join(parts)


# ---------------------------------------------------------------------------------------------- the wheelchair's --dock
class DockUsageError(FirmwareError):
    """``--dock`` cannot be used as given (bad HOST:PORT, no ``--state-dir``, no provisioned identity)."""


def check_dock_option(address: str, flash: Flash) -> tuple[str, int]:
    """Validate ``neurehab wheelchair --dock HOST:PORT`` before anything runs (raises :class:`DockUsageError`)."""
    try:
        host, port = parse_hostport(address)
    except ValueError as exc:
        raise DockUsageError(f"--dock: {exc}") from None
    if not flash.persistent:
        raise DockUsageError("--dock needs --state-dir DIR: the identity and the unsent telemetry live in the flash")
    try:
        load_identity(flash)
    except IdentityError as exc:
        raise DockUsageError(f"--dock: {exc}") from None
    return host, port


def dock_between_sessions(prog: str, address: str, flash: Flash, trusted_keys: Sequence[bytes], profile: str,
                          telemetry: Telemetry | None = None) -> DockReport | None:
    """Dock from ``neurehab wheelchair --dock`` (before and after a session); ``telemetry``: this boot's, flushed
    first. A dock that cannot be reached or refuses is reported in one line and the wheelchair carries on."""
    from neuromorphic_coproc import load_profile

    from firmware_sim.trust import chair_keys

    host, port = check_dock_option(address, flash)
    if telemetry is not None:
        telemetry.flush()  # what is still in RAM goes to flash before it is uploaded (as at power-down)
    bootloader = Bootloader(flash, chair_keys(flash, trusted_keys), load_profile(profile))
    try:
        report = dock(flash, bootloader, host, port, attempts=2, retry_delay_s=0.5)
    except LinkError as exc:
        print(f"{prog}: docking at {host}:{port} failed: {exc}; the wheelchair carries on with what it has", file=sys.stderr)
        return None
    print(f"{prog}: {summary_line(report)}", flush=True)
    return report


# ---------------------------------------------------------------------------------------------- command
def main(argv: list[str] | None = None) -> int:
    """``python -m firmware_sim.link --dock HOST:PORT --state-dir DIR``: dock once, print what happened."""
    from envs.config import ConfigError, read_user_file
    from firmware_sim.flash import DirectoryFlash
    from firmware_sim.trust import chair_keys
    from firmware_sim.wheelchair import DEFAULT_PROFILE
    from neuromorphic_coproc import CoprocError, load_profile
    from neuromorphic_coproc.keys import parse_public_key

    prog = "python -m firmware_sim.link"
    ap = argparse.ArgumentParser(prog=prog, description="Dock the emulated wheelchair once: upload telemetry, receive a queued image.")
    ap.add_argument("--dock", required=True, metavar="HOST:PORT", help="the dock's address (neurehab dock serve --listen)")
    ap.add_argument("--state-dir", type=Path, required=True, help="the wheelchair's emulated flash (identity, slots, telemetry)")
    ap.add_argument("--trusted-key", type=Path, action="append", default=[], metavar="KEY.pub",
                    help="a public key images may be signed by, added to the shipped key and the provisioned ones "
                         "(repeatable)")
    ap.add_argument("--profile", default=DEFAULT_PROFILE, help=f"chip profile images must fit (default {DEFAULT_PROFILE})")
    ap.add_argument("--attempts", type=int, default=3, help="connections to try after a cut or timeout (default 3)")
    ap.add_argument("--json", action="store_true", help="print the docking report as JSON")
    ns = ap.parse_args(argv)
    try:
        host, port = parse_hostport(ns.dock)
        if not 1 <= ns.attempts <= 100:
            raise ValueError(f"--attempts {ns.attempts} must be 1 to 100")
        flash = DirectoryFlash(ns.state_dir)
        keys = chair_keys(flash, [parse_public_key(read_user_file(k, "--trusted-key", 1 << 16)) for k in ns.trusted_key])
        bootloader = Bootloader(flash, keys, load_profile(ns.profile))
        load_identity(flash)
    except (ValueError, FirmwareError, CoprocError, IdentityError, ConfigError, OSError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    try:
        report = dock(flash, bootloader, host, port, attempts=ns.attempts)
    except LinkError as exc:
        print(f"{prog}: docking failed: {exc}", file=sys.stderr)
        return 1
    except FirmwareError as exc:  # the flash itself (a blob that is a directory): nothing was erased
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(report.to_dict(), sort_keys=True) if ns.json else summary_line(report))
    return 1 if report.image_outcome in (ImageOutcome.REFUSED.value, ImageOutcome.CORRUPT.value) else 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
