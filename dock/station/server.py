"""The dock's side of the link: an asyncio TCP server that authenticates wheelchairs, stores their telemetry
and flashes queued images (protocol: ``docs/link-protocol.md``, wire format: :mod:`rehab_link`).

One docking, as the server runs it (each step bounded by a :class:`~rehab_link.Timeouts` value)::

    HELLO → CHALLENGE → RESPONSE → WELCOME      authentication first (handshake_s); nothing else is accepted
    STATUS                                     the wheelchair's slots → devices table, flash jobs updated
    (TELEMETRY_BATCH → TELEMETRY_ACK)* TELEMETRY_DONE
                                               each batch stored in one transaction, then acknowledged
    [IMAGE_OFFER → (IMAGE_ACK → IMAGE_CHUNK)* → IMAGE_RESULT]
                                               the device's newest queued image, from the offset it asks for
    BYE

Refusals (unknown device, wrong key, a replayed handshake) are answered with ERROR ``auth-failed`` (the
reason is not told to the peer), logged and recorded in the ``events`` table. Garbage, an oversized length,
half a frame, a stall or a disconnect ends that connection only: every connection runs in its own task, with
every read, write and the whole docking under a timeout, and the store's transactions leave nothing half
written. A second docking of the same device (a reconnect while the old connection has not timed out yet)
cancels the older one. At most ``max_connections`` run at once; one more is answered ``busy``.

The dock does not trust the wheelchair's word about bytes it holds: the resume offset it asks for is checked
against the image size, and the image is verified again by the wheelchair's bootloader after the transfer.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305

from dock.station.store import EventKind, FlashJob, JobState, MAX_CORRUPT_ATTEMPTS, Store
from rehab_link import (
    AuthError,
    Connection,
    ErrorCode,
    ImageOutcome,
    LinkError,
    Message,
    MessageType,
    RemoteError,
    Role,
    Timeouts,
    check_mac,
    deadline,
    mac,
    make,
    new_nonce,
    new_secret,
    session_sealers,
)
from rehab_link.errors import MessageError, UnexpectedMessage

DEFAULT_PORT = 7420
DEFAULT_CHUNK = 16 * 1024
LOG = logging.getLogger("neurehab.dock.server")


@dataclass(frozen=True)
class ServerConfig:
    """Where to listen (loopback by default), timeouts, image chunk size (bytes), concurrent connections."""

    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    timeouts: Timeouts = field(default_factory=Timeouts)
    chunk_size: int = DEFAULT_CHUNK
    #: Connections at once, authenticated or not.
    max_connections: int = 512
    #: Connections at once that have not finished the handshake: in all, and from one address (IP).
    max_preauth: int = 128
    max_preauth_per_peer: int = 32
    #: The whole handshake (first byte to WELCOME) must finish within this (capped by ``timeouts.handshake_s``).
    preauth_s: float = 5.0
    #: Refusals before authentication written to the events table per peer address per minute (the rest are
    #: counted and reported with the next one written).
    events_per_minute: int = 20

    def __post_init__(self) -> None:
        if not 1 <= self.chunk_size <= 128 * 1024:
            raise ValueError(f"chunk size {self.chunk_size} must be 1 to {128 * 1024} bytes")
        for name in ("max_connections", "max_preauth", "max_preauth_per_peer", "events_per_minute"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} {getattr(self, name)} must be at least 1")
        if not 0 < self.preauth_s < float("inf"):
            raise ValueError(f"preauth_s {self.preauth_s!r} must be a finite number of seconds > 0")


@dataclass
class ServerStats:
    """Counters since the server started."""

    connections: int = 0
    completed: int = 0
    auth_refused: int = 0
    link_errors: int = 0
    busy: int = 0
    events_suppressed: int = 0
    internal_errors: int = 0
    rows_stored: int = 0
    rows_duplicate: int = 0
    rows_refused: int = 0
    images_installed: int = 0


class DockServer:
    """Serve dockings from ``store`` (see the module docstring)."""

    def __init__(self, store: Store, config: ServerConfig | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.store = store
        self.clock = clock
        self._preauth: dict[str, int] = {}  # peer address → connections not yet authenticated
        self._event_log: dict[str, tuple[float, int, int]] = {}  # peer address → (window start, written, suppressed)
        self.config = config if config is not None else ServerConfig()
        self.stats = ServerStats()
        self.completed = asyncio.Condition()
        self._server: asyncio.base_events.Server | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self._by_device: dict[str, asyncio.Task[None]] = {}
        #: Answers an unknown id's handshake exactly as a known one's (never matches: nobody else holds it).
        self._decoy_secret = new_secret()

    # ------------------------------------------------------------------ life cycle
    async def start(self) -> tuple[str, int]:
        """Listen; returns the bound (host, port) (port 0 picks a free one)."""
        self._server = await asyncio.start_server(self._accept, self.config.host, self.config.port)
        host, port = self._server.sockets[0].getsockname()[:2]
        LOG.info("listening on %s:%d", host, port)
        return str(host), int(port)

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
        for task in list(self._tasks):
            task.cancel()
        for task in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        if self._server is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 2.0)
            self._server = None

    async def wait_completed(self, n: int) -> None:
        """Until ``n`` dockings have completed since the start."""
        async with self.completed:
            await self.completed.wait_for(lambda: self.stats.completed >= n)

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self._tasks.add(task)
        try:
            await self._handle(Connection(reader, writer, self.config.timeouts))
        except asyncio.CancelledError:
            pass  # closed by close() or replaced by a newer docking: the handler's own cleanup already ran
        finally:
            self._tasks.discard(task)

    # ------------------------------------------------------------------ one connection
    def _admit(self, addr: str) -> str | None:
        """Why a new connection from ``addr`` is turned away now (None: admitted, counted as pre-auth)."""
        cfg = self.config
        if len(self._tasks) > cfg.max_connections:
            return "the dock is serving its maximum of connections; retry later"
        if sum(self._preauth.values()) >= cfg.max_preauth or self._preauth.get(addr, 0) >= cfg.max_preauth_per_peer:
            return "too many connections are authenticating at once; retry later"
        self._preauth[addr] = self._preauth.get(addr, 0) + 1
        return None

    def _authenticated(self, addr: str) -> None:
        n = self._preauth.get(addr, 0) - 1
        if n > 0:
            self._preauth[addr] = n
        else:
            self._preauth.pop(addr, None)

    async def _handle(self, conn: Connection) -> None:
        self.stats.connections += 1
        addr = conn.peer.rsplit(":", 1)[0]
        busy = self._admit(addr)
        if busy is not None:
            self.stats.busy += 1  # not logged to the database: a flood must not turn into a flood of writes
            await conn.error(ErrorCode.BUSY, busy)
            await conn.close(linger_s=0.2)
            return
        device: str | None = None
        docking_id: int | None = None
        outcome = "error"
        image: tuple[str, str] | None = None
        try:
            async with deadline(self.config.timeouts.session_s, "the docking"):
                try:
                    device, docking_id = await self._authenticate(conn)
                finally:  # refused, cut, timed out, cancelled or through: no longer counted as authenticating
                    self._authenticated(addr)
                self._take_over(device)
                conn.start_keepalive()
                image = await self._session(conn, device, docking_id)
                outcome = "complete"
        except AuthError as exc:
            self.stats.auth_refused += 1
            self._event(EventKind.AUTH_REFUSED, conn.peer, None, f"refused {conn.peer}: {exc}", limited=True)
            await conn.error(ErrorCode.AUTH_FAILED, "authentication failed")
        except RemoteError as exc:
            self.stats.link_errors += 1
            self._event(EventKind.LINK_ERROR, conn.peer, device, f"{conn.peer} ({device or '?'}) closed with an "
                        f"error: {exc}", limited=docking_id is None)
        except LinkError as exc:
            self.stats.link_errors += 1
            self._event(EventKind.LINK_ERROR, conn.peer, device, f"{conn.peer} ({device or '?'}): {exc}",
                        limited=docking_id is None)
            await conn.error(_code(exc), str(exc))
        except asyncio.CancelledError:
            outcome = "cancelled"
            raise
        except Exception as exc:  # noqa: BLE001 - a bug or a store failure ends this docking, never the server
            self.stats.internal_errors += 1
            LOG.exception("internal error with %s (%s)", conn.peer, device or "?")
            self._event(EventKind.LINK_ERROR, conn.peer, device, f"internal error: {type(exc).__name__}: {exc}",
                        warn=False)  # logged with its traceback just above
            await conn.error(ErrorCode.INTERNAL, "internal error at the dock; retry later")
        finally:
            if device is not None and self._by_device.get(device) is asyncio.current_task():
                del self._by_device[device]
            if docking_id is not None:
                with contextlib.suppress(Exception):
                    self.store.end_docking(docking_id, outcome, image_sha256=image[0] if image else None,
                                           image_outcome=image[1] if image else None)
            await conn.close(linger_s=0.0 if outcome in ("complete", "cancelled") else (0.2 if docking_id is None else 1.0))
        if outcome == "complete":
            async with self.completed:
                self.stats.completed += 1
                self.completed.notify_all()

    def _event(self, kind: EventKind, peer: str, device: str | None, detail: str, limited: bool = False,
               warn: bool = True) -> None:
        """Log and record a refusal; ``limited`` (one before authentication, which anyone can cause): at most
        ``events_per_minute`` per peer address, in the log and the table, the rest counted into the next one."""
        if limited:
            addr = peer.rsplit(":", 1)[0]
            now = self.clock()
            start, written, suppressed = self._event_log.get(addr, (now, 0, 0))
            if now - start >= 60.0:
                start, written = now, 0
            if written >= self.config.events_per_minute:
                self._event_log[addr] = (start, written, suppressed + 1)
                self.stats.events_suppressed += 1
                return
            if suppressed:
                detail += f" (and {suppressed} similar refusals from {addr} not recorded)"
            self._event_log[addr] = (start, written + 1, 0)
            if len(self._event_log) > 4096:  # bounded: forget the oldest windows
                for key in sorted(self._event_log, key=lambda k: self._event_log[k][0])[:1024]:
                    del self._event_log[key]
        if warn:
            LOG.warning("%s", detail)
        with contextlib.suppress(Exception):  # the log must not turn one failure into two
            self.store.log_event(kind, peer, device, detail)

    def _take_over(self, device: str) -> None:
        """A device docks once at a time: a newer connection replaces an older, probably dead, one."""
        old = self._by_device.get(device)
        current = asyncio.current_task()
        if old is not None and old is not current and not old.done():
            LOG.info("%s docked again: dropping its older connection", device)
            old.cancel()
        assert current is not None
        self._by_device[device] = current

    async def _authenticate(self, conn: Connection) -> tuple[str, int]:
        """The handshake. An unknown id, a replayed nonce and a wrong key all get the same CHALLENGE and the same
        ``auth-failed`` after RESPONSE, so a peer cannot tell which ids exist (the reason is only logged)."""
        t = self.config.timeouts
        async with deadline(min(t.handshake_s, self.config.preauth_s), "authentication"):
            hello = await conn.recv(MessageType.HELLO)
            device = str(hello["device_id"])
            known = self.store.device_secret(device)
            secret = known if known is not None else self._decoy_secret
            client_hex = str(hello["client_nonce"])
            client_nonce, server_nonce = bytes.fromhex(client_hex), new_nonce()
            await conn.send(make(MessageType.CHALLENGE, server_nonce=server_nonce.hex()))
            response = await conn.recv(MessageType.RESPONSE)
            good = check_mac(secret, Role.WHEELCHAIR, device, client_nonce, server_nonce, str(response["mac"]))
            if known is None:
                raise AuthError(f"unknown device {device!r}")
            if self.store.nonce_seen(device, client_hex):
                raise AuthError(f"replayed handshake from {device!r}: its nonce was used before")
            if not good:
                raise AuthError(f"wrong key: {device!r} answered the challenge with a MAC its secret does not give")
            if not self.store.use_nonce(device, client_hex):
                raise AuthError(f"replayed handshake from {device!r}: its nonce was used before")
            docking_id = self.store.begin_docking(device, conn.peer)
            await conn.send(make(MessageType.WELCOME, mac=mac(secret, Role.DOCK, device, client_nonce, server_nonce),
                                 docking_id=docking_id))
            # Every later frame, both ways, is sealed with this connection's keys (rehab_link.secure).
            conn.secure(*session_sealers(secret, device, client_nonce, server_nonce, Role.DOCK, ChaCha20Poly1305))
        LOG.info("%s authenticated from %s (docking %d)", device, conn.peer, docking_id)
        return device, docking_id

    async def _session(self, conn: Connection, device: str, docking_id: int) -> tuple[str, str] | None:
        status = await conn.recv(MessageType.STATUS)
        self.store.update_status(device, status["active_sha256"], status["active_version"], status["candidate_sha256"],
                                 str(status["pending"]))
        while True:
            msg = await conn.recv(MessageType.TELEMETRY_BATCH, MessageType.TELEMETRY_DONE)
            if msg.type is MessageType.TELEMETRY_DONE:
                break
            records = msg["records"]
            result = self.store.store_telemetry(device, docking_id, records)
            self.stats.rows_stored += result.stored
            self.stats.rows_duplicate += result.duplicates
            self.stats.rows_refused += result.refused
            for why in result.reasons[:3]:  # kept in telemetry_refused with every reason; a few in the log
                LOG.warning("%s: a telemetry record kept aside: %s", device, why)
            await conn.send(make(MessageType.TELEMETRY_ACK, batch=msg["batch"], up_to_seq=records[-1]["seq"],
                                 stored=result.stored, duplicates=result.duplicates, refused=result.refused))
        image = None
        job = self.store.next_job(device)
        if job is not None:
            image = (job.sha256, await self._flash(conn, device, job))
        await conn.send(make(MessageType.BYE, reason="docking complete"))
        return image

    async def _flash(self, conn: Connection, device: str, job: FlashJob) -> str:
        data = self.store.image_data(job.sha256)
        assert data is not None and len(data) == job.size
        chunk = self.config.chunk_size
        await conn.send(make(MessageType.IMAGE_OFFER, sha256=job.sha256, size=job.size, version=job.version,
                             chunk_size=chunk))
        msg = await conn.recv(MessageType.IMAGE_ACK, MessageType.IMAGE_RESULT)
        while msg.type is MessageType.IMAGE_ACK:
            offset = self._checked_offset(msg, job)
            if offset != job.acked_offset:
                self.store.job_progress(job.job_id, offset)
            await conn.send(make(MessageType.IMAGE_CHUNK, sha256=job.sha256, offset=offset,
                                 body=data[offset:offset + chunk]))
            msg = await conn.recv(MessageType.IMAGE_ACK, MessageType.IMAGE_RESULT)
        return self._result(device, job, msg)

    @staticmethod
    def _checked_offset(msg: Message, job: FlashJob) -> int:
        if msg["sha256"] != job.sha256:
            raise UnexpectedMessage(f"IMAGE_ACK for image {msg['sha256'][:12]}…, the offer was {job.sha256[:12]}…")
        offset = int(msg["offset"])
        if offset >= job.size:
            raise MessageError(f"IMAGE_ACK offset {offset} is not below the image size {job.size}")
        return offset

    def _result(self, device: str, job: FlashJob, msg: Message) -> str:
        if msg["sha256"] != job.sha256:
            raise UnexpectedMessage(f"IMAGE_RESULT for image {msg['sha256'][:12]}…, the offer was {job.sha256[:12]}…")
        outcome = ImageOutcome(msg["outcome"])
        reason = str(msg["reason"])
        if outcome is ImageOutcome.INSTALLED:
            self.stats.images_installed += 1
            self.store.job_progress(job.job_id, job.size)
            self.store.job_result(job.job_id, JobState.INSTALLED, "candidate written; test boot at the next start")
        elif outcome is ImageOutcome.ALREADY:
            self.store.job_result(job.job_id, JobState.INSTALLED, f"already on the wheelchair: {reason}")
        elif outcome is ImageOutcome.REFUSED:
            self.store.job_result(job.job_id, JobState.REFUSED, reason)
        elif outcome is ImageOutcome.BUSY:  # stays queued, no attempt counted: offered again at the next docking
            self.store.job_result(job.job_id, JobState.QUEUED, reason)
        else:  # CORRUPT: the partial upload was discarded; try again at the next docking, a few times
            state = JobState.FAILED if job.attempts + 1 >= MAX_CORRUPT_ATTEMPTS else JobState.QUEUED
            self.store.job_result(job.job_id, state, reason, attempt=True)
            self.store.job_progress(job.job_id, 0)
        LOG.info("%s: image %s… %s (%s)", device, job.sha256[:12], outcome.value, reason)
        self._event(EventKind.IMAGE, "", device, f"{job.sha256} {outcome.value}: {reason}", warn=False)
        return outcome.value


def _code(exc: LinkError) -> ErrorCode:
    try:
        return ErrorCode(exc.code)
    except ValueError:
        return ErrorCode.PROTOCOL
