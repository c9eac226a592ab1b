"""asyncio stream helpers: read and write whole frames with timeouts; a :class:`Connection` with sequence
numbers, keep-alives and the ERROR convention.

Timeouts (:class:`Timeouts`, seconds, all bounded):

* ``frame_s``: a frame that has begun must be complete within it (a half frame or a stalled peer is dropped);
* ``idle_s``: the longest wait for the next frame (keep-alives count), so a silent peer is dropped;
* ``write_s``: the longest wait for the peer to take our bytes (a peer that stops reading is dropped);
* ``keepalive_s``: with :meth:`Connection.start_keepalive`, a PING goes out whenever we sent nothing for this long,
  so a peer doing slow work (a database commit, verifying an image) is not taken for dead;
* ``connect_s``: TCP connect; ``handshake_s``: HELLO to WELCOME; ``session_s``: a whole docking.

Keep-alives are handled inside :meth:`Connection.recv`: a PING is answered with a PONG at once, a PONG is
dropped, and an ERROR raises :class:`~rehab_link.errors.RemoteError`.

Sealing (:mod:`rehab_link.secure`): once both ends called :meth:`Connection.secure` (right after WELCOME),
every frame either way is sealed, keep-alives and ERRORs included, and an unsealed frame is refused
(:class:`~rehab_link.errors.IntegrityError`); before it, a sealed frame is refused. The state decides, never
the flag a frame carries, so an attacker cannot switch a connection back to clear.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
from collections.abc import AsyncIterator
from dataclasses import dataclass

from rehab_link.errors import (IntegrityError, LinkClosed, LinkError, LinkTimeout, RemoteError, SequenceError,
                               UnexpectedMessage)
from rehab_link.frame import (FLAG_SEALED, HEADER_SIZE, MAX_SEQ, SEAL_OVERHEAD, Frame, MessageType, check_payload,
                              decode_header, encode_frame, frame_bytes, frame_head)
from rehab_link.messages import ErrorCode, Message, decode_payload, encode_payload, make
from rehab_link.secure import Sealer


@dataclass(frozen=True)
class Timeouts:
    """Link timeouts in seconds (see the module docstring); every one is finite and > 0."""

    connect_s: float = 5.0
    handshake_s: float = 10.0
    frame_s: float = 10.0
    idle_s: float = 30.0
    write_s: float = 10.0
    keepalive_s: float = 5.0
    session_s: float = 600.0

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not (isinstance(value, (int, float)) and 0 < value < float("inf")):
                raise ValueError(f"timeout {name}={value!r} must be a finite number of seconds > 0")


async def read_frame(reader: asyncio.StreamReader, frame_s: float, first_byte_s: float | None = None) -> Frame:
    """Read one whole frame: wait up to ``first_byte_s`` (default ``frame_s``) for it to begin, then ``frame_s``
    for the rest. Raises :class:`LinkTimeout`, :class:`LinkClosed` or a :class:`~rehab_link.errors.FrameError`."""
    started = False
    try:
        first = await asyncio.wait_for(reader.readexactly(1), first_byte_s if first_byte_s is not None else frame_s)
        started = True
        async with asyncio.timeout(frame_s):
            header = decode_header(first + await reader.readexactly(HEADER_SIZE - 1))
            payload = await reader.readexactly(header.length) if header.length else b""
    except asyncio.IncompleteReadError:
        where = "in the middle of a frame" if started else "between frames"
        raise LinkClosed(f"the peer closed the connection {where}") from None
    except TimeoutError:
        where = "to finish a frame it began" if started else "to send anything"
        raise LinkTimeout(f"the peer took longer than the timeout {where}") from None
    except (ConnectionError, OSError) as exc:
        raise LinkClosed(f"connection lost: {exc}") from None
    return check_payload(header, payload)


class Connection:
    """One end of a link connection: framed messages with sequence numbers in each direction."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, timeouts: Timeouts,
                 peer: str = "") -> None:
        self.reader = reader
        self.writer = writer
        self.timeouts = timeouts
        self.peer = peer or _peername(writer)
        self._tx_seq = 0
        self._rx_seq = 0
        self._last_tx = asyncio.get_running_loop().time()
        self._tokens = itertools.count()
        self._keepalive: asyncio.Task[None] | None = None
        self._seal: Sealer | None = None
        self._open: Sealer | None = None
        self.bytes_in = 0
        self.bytes_out = 0

    # ---------------------------------------------------------------- sealing
    def secure(self, tx: Sealer, rx: Sealer) -> None:
        """From now on seal every frame sent with ``tx`` and accept only frames that ``rx`` opens."""
        if self._seal is not None:
            raise LinkError("the connection is already sealed")
        self._seal, self._open = tx, rx

    @property
    def sealed(self) -> bool:
        return self._seal is not None

    # ---------------------------------------------------------------- sending
    async def send(self, msg: Message) -> None:
        """Write ``msg`` as the next frame and wait (``write_s``) until the transport took it."""
        if self._tx_seq > MAX_SEQ:
            raise LinkError("sequence numbers exhausted on this connection; reconnect")
        payload = encode_payload(msg)
        if self._seal is not None:
            head = frame_head(msg.type, self._tx_seq, len(payload) + SEAL_OVERHEAD, FLAG_SEALED)
            data = frame_bytes(head, self._seal.seal(self._tx_seq, head, payload))
        else:
            data = encode_frame(msg.type, self._tx_seq, payload)
        self._tx_seq += 1
        if self.writer.is_closing():
            raise LinkClosed("the connection is closed")
        self.writer.write(data)  # one write per frame: frames from concurrent senders never interleave
        self.bytes_out += len(data)
        self._last_tx = asyncio.get_running_loop().time()
        try:
            await asyncio.wait_for(self.writer.drain(), self.timeouts.write_s)
        except TimeoutError:
            raise LinkTimeout(f"the peer took no data for {self.timeouts.write_s} s") from None
        except (ConnectionError, OSError) as exc:
            raise LinkClosed(f"connection lost while sending: {exc}") from None

    async def error(self, code: ErrorCode, message: str) -> None:
        """Tell the peer why we are closing (best effort: a dead peer is not an error here)."""
        with contextlib.suppress(LinkError, ConnectionError, OSError):
            await self.send(make(MessageType.ERROR, code=code.value, message=message[:500]))

    # ---------------------------------------------------------------- receiving
    async def recv(self, *expected: MessageType, idle_s: float | None = None) -> Message:
        """The next message of one of the ``expected`` types (PING/PONG handled, ERROR raised)."""
        while True:
            frame = await read_frame(self.reader, self.timeouts.frame_s,
                                     idle_s if idle_s is not None else self.timeouts.idle_s)
            self.bytes_in += HEADER_SIZE + len(frame.payload)
            if frame.seq != self._rx_seq:
                raise SequenceError(f"frame sequence number {frame.seq}, expected {self._rx_seq}")
            self._rx_seq += 1
            msg = decode_payload(self._opened(frame))
            if msg.type is MessageType.PING:
                await self.send(make(MessageType.PONG, token=msg["token"]))
                continue
            if msg.type is MessageType.PONG:
                continue
            if msg.type is MessageType.ERROR:
                raise RemoteError(msg["code"], msg["message"])
            if msg.type not in expected:
                names = ", ".join(t.name for t in expected)
                raise UnexpectedMessage(f"got {msg.type.name} where {names} was expected")
            return msg

    def _opened(self, frame: Frame) -> Frame:
        what = f"{frame.type.name} frame (seq {frame.seq})"
        if self._open is None:
            if frame.sealed:
                raise IntegrityError(f"{what} is sealed before the handshake finished")
            return frame
        if not frame.sealed:
            raise IntegrityError(f"{what} arrived unsealed after the handshake: refused")
        plain = self._open.open(frame.seq, frame.head, frame.payload, what)
        return Frame(frame.type, frame.seq, plain, frame.flags, frame.head)

    # ---------------------------------------------------------------- keep-alive and closing
    def start_keepalive(self) -> None:
        """PING whenever nothing was sent for ``keepalive_s`` (until :meth:`close`)."""
        if self._keepalive is None:
            self._keepalive = asyncio.create_task(self._pinger())

    async def stop_keepalive(self) -> None:
        if self._keepalive is not None:
            self._keepalive.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._keepalive
            self._keepalive = None

    async def _pinger(self) -> None:
        loop = asyncio.get_running_loop()
        period = self.timeouts.keepalive_s
        with contextlib.suppress(LinkError, ConnectionError, OSError):
            while not self.writer.is_closing():
                await asyncio.sleep(max(0.0, self._last_tx + period - loop.time()))
                if loop.time() - self._last_tx >= period:
                    await self.send(make(MessageType.PING, token=next(self._tokens) & 0xFFFF_FFFF))

    async def close(self, linger_s: float = 0.0) -> None:
        """Close; with ``linger_s`` > 0 (after an ERROR), half-close first and discard what the peer still sends
        for up to that long, so that closing with unread bytes does not reset the connection before the peer
        has read our ERROR."""
        if linger_s > 0 and not self.writer.is_closing():
            with contextlib.suppress(Exception):
                if self.writer.can_write_eof():
                    self.writer.write_eof()
                async with asyncio.timeout(linger_s):
                    while len(await self.reader.read(65536)):
                        pass
        await self.stop_keepalive()
        self.writer.close()
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self.writer.wait_closed(), 1.0)


def _peername(writer: asyncio.StreamWriter) -> str:
    peer = writer.get_extra_info("peername")
    if isinstance(peer, tuple) and len(peer) >= 2:
        return f"{peer[0]}:{peer[1]}"
    return str(peer or "?")


async def connect(host: str, port: int, timeouts: Timeouts) -> Connection:
    """Open a TCP connection to a dock within ``connect_s``."""
    try:
        reader, writer = await asyncio.wait_for(asyncio.open_connection(host, port), timeouts.connect_s)
    except TimeoutError:
        raise LinkTimeout(f"no connection to {host}:{port} within {timeouts.connect_s} s") from None
    except OSError as exc:
        raise LinkClosed(f"cannot connect to the dock at {host}:{port}: {exc.strerror or exc}") from None
    return Connection(reader, writer, timeouts, f"{host}:{port}")


@contextlib.asynccontextmanager
async def deadline(seconds: float, what: str) -> AsyncIterator[None]:
    """Raise :class:`LinkTimeout` naming ``what`` if the block takes longer than ``seconds``."""
    try:
        async with asyncio.timeout(seconds):
            yield
    except TimeoutError:
        raise LinkTimeout(f"{what} did not finish within {seconds} s") from None


def parse_hostport(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``HOST:PORT`` (or ``:PORT``, ``[v6]:PORT``) → (host, port); raises ValueError with one clear line."""
    host, sep, port = text.rpartition(":")
    if not sep:
        raise ValueError(f"{text!r} is not HOST:PORT (e.g. 127.0.0.1:7420)")
    host = host.strip("[]") or default_host
    try:
        n = int(port)
    except ValueError:
        raise ValueError(f"port {port!r} in {text!r} is not an integer") from None
    if not 0 <= n <= 65535:
        raise ValueError(f"port {n} in {text!r} is outside 0-65535")
    return host, n
