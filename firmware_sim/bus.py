"""The wheelchair's CAN bus: a python-can bus plus the frame timing and arbitration python-can does not model.

Two layers:

- **The wire** is a python-can bus opened with ``can.Bus(interface=..., channel=...)``: ``virtual`` (the
  default, in one process; opened with ``preserve_timestamps=True`` so other handles on the channel see bus
  time), ``socketcan`` on ``vcan0`` where the kernel has a CAN socket family, ``remote`` (the optional
  python-can-remote package: a bus served over a websocket so nodes and tools can sit in other processes,
  channel ``ws://HOST:PORT/``), or any other python-can interface name (opened by
  :mod:`firmware_sim.bus_config`, re-exported here). Every frame that completes goes out on
  the wire with ``timestamp`` = bus time in seconds, so ``python -m can.logger``, cantools' ``Tester`` and other
  processes see the traffic.
- **The timing model** runs as hardware beside the CPU on the :class:`rtos.Kernel`'s timers. A node queues a
  frame (:meth:`NodePort.send`, from a task or from a timer callback); when the bus is idle the pending frame
  with the lowest identifier wins arbitration (frames queued at the same instant all take part; one queued
  while another is on the wire waits for the intermission after it); the frame occupies the bus for its
  duration from :mod:`firmware_sim.bus_timing` (exact stuff bits by default, or the worst-case bound); at the
  end of its EOF it is stamped with the kernel time, written to the wire and the CAN log, decoded once with
  the DBC, and handed to every receiving node — into its rtos :class:`~rtos.Queue` with ``put_nowait`` (a CAN
  RX interrupt filling a FIFO) and/or to its ``on_frame`` callback.

On a :class:`~rtos.VirtualClock` all of this is deterministic; on a :class:`~rtos.WallClock` the same timers
are paced to real time (the frame then also takes its real time on a real bus: the model still adds its own
duration, which is what a node behind a real controller would see at most).

Frames that arrive *from* the wire (sent by another process, a Tester, a bench tool) are read by polling the
wire every ``poll_us`` (off by default on ``virtual``, 1 ms otherwise); they are counted in the bus load and
delivered like local frames at the poll instant, without arbitrating against local frames (they have already
been on the wire).

**Fault confinement** (:mod:`firmware_sim.bus_errors`, ISO 11898-1): an error frame — injected by a bench tool
(:meth:`CanBus.inject` of ``can.Message(is_error_frame=True)``) or a node's transceiver fault
(:meth:`NodePort.inject_tx_errors`) — destroys the next frame at its end; its sender's TEC rises by 8, every
other controller's REC by 1, the frame is sent again; each controller is error-active, error-passive
(TEC or REC ≥ 128) or bus-off (TEC > 255: its queue dropped, sends refused, nothing received, until
128 × 11 recessive bits have passed). The injected frames are one sender (:meth:`CanBus.inject`).

Reception never raises into a task: a frame with an unknown identifier, a wrong length, an extended id, or
the remote/error/FD flag is counted (:class:`BusCounters`) and dropped; a frame whose signals decode outside
their DBC ranges, or whose end-to-end CRC fails (:data:`firmware_sim.frames.E2E_FRAMES`), is counted and
delivered with ``RxFrame.error`` set, so the safety supervisor sees it. A full
RX queue drops the new frame and counts it (``PortCounters.rx_dropped``), as a CAN FIFO overrun does.

Example::

    kernel = Kernel(VirtualClock())
    with CanBus(kernel) as bus:
        arm = bus.attach(Node.ARM_CTRL)             # accepts the frames the DBC lists ARM_CTRL as receiver of
        stepper = bus.attach(Node.STEPPER)
        arm.send(Frame.STEPPER_COMMAND, {"StepDelay": 2000, "StepCount": 1, "StepDirection": 0,
                                         "CommandCounter": 1})
        kernel.run(for_us=1_000)
        rx = stepper.rx.get_nowait()                # RxFrame(frame=Frame.STEPPER_COMMAND, signals=…, time_us=…)
        print(bus.load().table())
"""

from __future__ import annotations

import heapq
import itertools
from collections import deque
from collections.abc import Callable, Iterable
from typing import NamedTuple

import can
from can.interfaces.virtual import VirtualBus

from firmware_sim.bus_timing import (
    INTERMISSION_BITS,
    UNSTUFFED_TAIL_BITS,
    FrameBits,
    Stuffing,
    bits_to_us,
    frame_bits,
)
from firmware_sim.bus_errors import (
    BUS_OFF_RECOVERY_BITS,
    ERROR_FRAME_BITS,
    SUSPEND_TRANSMISSION_BITS,
    ErrorCounters,
    ErrorState,
)
from firmware_sim.bus_config import (
    DEFAULT_SOCKETCAN_CHANNEL,
    DEFAULT_VIRTUAL_CHANNEL,
    NO_CAN_SOCKET_REASON,
    BusConfig,
    Interface,
    open_wire,
    remote_unavailable,
    socketcan_unavailable,
)
from firmware_sim.bus_stats import BusCounters, BusLoad, FrameLoad, PortCounters
from firmware_sim.canlog import open_log
from firmware_sim.errors import (
    BusConfigError,
    E2EError,
    FrameFormatError,
    FrameLengthError,
    SenderError,
    SignalRangeError,
    UnknownFrameError,
)
from firmware_sim.frames import Frame, Node, SignalValue, decode, encode, frame_for_id, info
from rtos import Kernel, Queue, QueueFull, Timer

__all__ = [
    "Interface",
    "Stuffing",
    "BusConfig",
    "RxFrame",
    "PortCounters",
    "BusCounters",
    "FrameLoad",
    "BusLoad",
    "NodePort",
    "CanBus",
    "NO_CAN_SOCKET_REASON",
    "socketcan_unavailable",
    "remote_unavailable",
    "open_wire",
    "message_bits",
    "wire_problem",
    "DEFAULT_VIRTUAL_CHANNEL",
    "DEFAULT_SOCKETCAN_CHANNEL",
]

#: Frames read from the wire per poll at most (a bound, so a flooding sender cannot stall the kernel).
_POLL_BATCH = 256


class RxFrame(NamedTuple):
    """A frame as a node receives it.

    ``signals`` in physical units (as :func:`firmware_sim.frames.decode` returns them); ``time_us`` the bus
    time at the end of its EOF (or the poll instant, for a frame from the wire); ``message`` the python-can
    message; ``error`` is ``None`` for a valid frame and the :class:`SignalRangeError` when a signal lies
    outside its DBC range (the frame is delivered anyway so that safety can act on it). Every receiver of a
    frame gets the same ``signals`` dict: read it, do not modify it.
    """

    frame: Frame
    signals: dict[str, SignalValue]
    time_us: int
    message: can.Message
    error: SignalRangeError | None = None

    @property
    def valid(self) -> bool:
        return self.error is None


#: The tuple constructor RxFrame's generated ``__new__`` calls: the same object, one Python call less per frame.
_new_rx = tuple.__new__


def wire_problem(msg: can.Message) -> str | None:
    """Why no CAN wire can carry ``msg`` (None: one can): an identifier outside 0…0x7FF (standard) or 0…0x1FFFFFFF
    (extended), or more data bytes than a classic (8) or FD (64) frame holds. An error frame has no identifier on
    the wire (python-can puts its error class there, 0…0x1FFFFFFF) and no data."""
    fid = msg.arbitration_id
    if msg.is_error_frame:
        ok = isinstance(fid, int) and not isinstance(fid, bool) and 0 <= fid <= 0x1FFF_FFFF
        return None if ok else f"error frame with error class {fid!r} (0..0x1FFFFFFF): no CAN wire carries it"
    top, kind = (0x1FFF_FFFF, "extended 29-bit") if msg.is_extended_id else (0x7FF, "standard 11-bit")
    if not isinstance(fid, int) or isinstance(fid, bool) or not 0 <= fid <= top:
        shown = f"0x{fid:X}" if isinstance(fid, int) and fid >= 0 else repr(fid)
        return f"CAN id {shown} is not a {kind} identifier (0..0x{top:X}): no CAN wire carries it"
    most = 64 if msg.is_fd else 8
    if len(msg.data) > most:
        return (f"frame 0x{fid:X} has {len(msg.data)} data bytes, a {'CAN FD' if msg.is_fd else 'classic CAN'} "
                f"frame holds at most {most}: no CAN wire carries it")
    return None


def _arbitration_key(msg: can.Message) -> int:
    """Where ``msg`` ranks in arbitration (lowest wins): its identifier, an extended one after every standard one."""
    return msg.arbitration_id + (0x2000_0000 if msg.is_extended_id else 0)


def message_bits(msg: can.Message, stuffing: Stuffing = Stuffing.EXACT) -> FrameBits:
    """Length on the wire of any classic frame.

    Standard-id data frames: :func:`firmware_sim.bus_timing.frame_bits`. Frames this bus never sends itself
    but may be handed (extended ids: 54 + 8n stuffable bits; remote frames: no data field) use the worst-case
    stuffing bound on their own stuffable length, whatever ``stuffing`` says.
    """
    if not msg.is_extended_id and not msg.is_remote_frame and not msg.is_fd and 0 <= msg.arbitration_id <= 0x7FF \
            and len(msg.data) <= 8:
        return frame_bits(msg.arbitration_id, msg.data, stuffing)
    n = 0 if msg.is_remote_frame else min(len(msg.data), 8)
    stuffable = (54 if msg.is_extended_id else 34) + 8 * n
    return FrameBits(stuffable=stuffable, stuff=(stuffable - 1) // 4, tail=UNSTUFFED_TAIL_BITS,
                     intermission=INTERMISSION_BITS)


class NodePort:
    """One node's CAN controller on the bus (made by :meth:`CanBus.attach`).

    ``rx`` is the node's RX queue (an rtos :class:`~rtos.Queue` of :class:`RxFrame`, filled ``put_nowait`` at
    each frame's end of EOF), or ``None`` when attached with ``queue=False``; ``on_frame`` callbacks run at the
    same instant, beside the CPU, like an RX interrupt handler. ``accepts`` is its acceptance filter.
    """

    def __init__(self, bus: CanBus, node: Node, accepts: frozenset[Frame], rx: Queue[RxFrame] | None,
                 on_frame: Callable[[RxFrame], None] | None, tx_capacity: int) -> None:
        self.bus = bus
        self.node = node
        self.accepts = accepts
        self.rx = rx
        self.on_frame = on_frame
        self.tx_capacity = tx_capacity
        self.counters = PortCounters()
        self.errors = ErrorCounters()  # TEC / REC, error-passive, bus-off (firmware_sim.bus_errors)
        self.pending = 0
        self._tx_faults = 0
        # The frames the DBC lets this node send, looked up once rather than per frame.
        self._sends = frozenset(f for f in Frame if info(f).sender is node)

    def send(self, frame: Frame, signals: dict[str, SignalValue]) -> bool:
        """Queue ``frame`` with ``signals`` for transmission; safe from tasks and from timer callbacks.

        Returns ``False`` (and counts ``tx_dropped``) when the node already has ``tx_capacity`` frames waiting.
        Raises :class:`SenderError` if the DBC names another node as the frame's sender, and the
        :func:`~firmware_sim.frames.encode` errors for bad signals (the caller's bug, never the wire's).
        """
        if frame.__class__ is not Frame:
            frame = Frame(frame)
        if frame not in self._sends:
            sender = info(frame).sender
            raise SenderError(f"{self.node.value} cannot send {frame.value}: the DBC's sender is {sender.value}")
        msg = encode(frame, signals, local=self.bus._local)
        return self.bus._enqueue(msg, self)

    @property
    def state(self) -> ErrorState:
        """The controller's fault-confinement state (error-active, error-passive, bus-off)."""
        return self.errors.state

    def inject_tx_errors(self, count: int) -> None:
        """A transceiver fault: the node's next ``count`` transmissions are destroyed by an error frame."""
        self._tx_faults += count

    def __repr__(self) -> str:
        return f"<NodePort {self.node.value} pending={self.pending} {self.counters}>"


class CanBus:
    """The bus: a python-can wire plus the virtual-time timing model on ``kernel``.

    ``config`` says which python-can interface to open; ``wire`` hands in an already opened python-can bus
    instead (then the caller shuts it down). Use as a context manager or call :meth:`shutdown` (safe twice).
    """

    def __init__(self, kernel: Kernel, config: BusConfig | None = None, *, wire: can.BusABC | None = None) -> None:
        self.kernel = kernel
        self.config = config if config is not None else BusConfig()
        self.bitrate = self.config.resolved_bitrate
        self.stuffing = self.config.stuffing
        self.counters = BusCounters()
        self._own_wire = wire is None
        self._wire: can.BusABC = wire if wire is not None else open_wire(self.config)
        self._ports: dict[Node, NodePort] = {}
        self._routes: dict[Frame, list[NodePort]] = {f: [] for f in Frame}
        self._listeners: list[Callable[[can.Message], None]] = []
        self._observers: list[Callable[[can.Message, Node | None, int], None]] = []
        self._injected: deque[can.Message] = deque()  # the bench / babbling node's frames, one on offer at a time
        self._error_frames_pending = 0  # injected error frames waiting for a frame to destroy
        self._pending: list[tuple[int, int, can.Message, NodePort | None]] = []
        self._seq = itertools.count()
        self._scheduled = False  # an arbitration (or a frame on the wire) is scheduled
        self._busy_until = kernel.now
        self._load: dict[int, list[int]] = {}  # id -> [frames, bits, busy_us]
        self._load_start = kernel.now
        self._closed = False
        # False only while every port's REC is 0: REC rises only in _destroyed (receive_error), so a frame's
        # end skips the per-port receive_ok() pass while no receive error is outstanding.
        self._rec_nonzero = False
        self._writer: can.io.generic.MessageWriter | None = None
        if self.config.log_file is not None:
            try:
                self._writer = open_log(self.config.log_file)
            except Exception:
                self._shutdown_wire()
                raise
            self._listeners.append(self._writer.on_message_received)
        # Frames stay in this process (no log writer, an in-process wire): the DBC layouts checked against
        # cantools encode them (frames.encode(local=True)); cantools encodes wherever bytes leave the process.
        self._local = self._writer is None and isinstance(self._wire, VirtualBus)
        # bus time of each (shared) FrameBits at this bit rate: (to EOF, total) in µs
        self._times: dict[tuple[int, int], tuple[int, int]] = {}  # (to EOF, total) bits -> µs
        self._poll_timer: Timer | None = None
        poll = self.config.resolved_poll_us
        if poll:
            self._poll_timer = kernel.call_every(poll, self._poll, name="can-rx-poll")

    # ------------------------------------------------------------------------------------------ nodes

    def attach(
        self,
        node: Node,
        *,
        accept: Iterable[Frame] | None = None,
        queue: bool = True,
        rx_capacity: int | None = None,
        on_frame: Callable[[RxFrame], None] | None = None,
        tx_capacity: int | None = None,
    ) -> NodePort:
        """Connect ``node``'s controller; one port per node.

        ``accept``: the frames it receives (default: those whose DBC signals list it as a receiver). ``queue``:
        give it an RX queue of ``rx_capacity`` frames (default ``config.rx_capacity``). ``on_frame``: a callback
        run for each accepted frame at its end of EOF (interrupt context: it must not block; an exception in it
        stops the kernel as a faulty hardware model does). A node never receives its own frames.
        """
        node = Node(node)
        if node in self._ports:
            raise BusConfigError(f"node {node.value} is already attached to this bus")
        if accept is None:
            accepts = frozenset(i.frame for i in (info(f) for f in Frame) if node in i.receivers)
        else:
            accepts = frozenset(Frame(f) for f in accept)
        rx = None
        if queue:
            rx = self.kernel.queue(rx_capacity or self.config.rx_capacity, name=f"can-rx-{node.value}")
        port = NodePort(self, node, accepts, rx, on_frame, tx_capacity or self.config.tx_capacity)
        self._ports[node] = port
        for f in accepts:
            self._routes[f].append(port)
        return port

    def port(self, node: Node) -> NodePort:
        """The port attached for ``node``."""
        try:
            return self._ports[Node(node)]
        except KeyError:
            raise BusConfigError(f"node {Node(node).value} is not attached to this bus") from None

    @property
    def ports(self) -> tuple[NodePort, ...]:
        return tuple(self._ports.values())

    def add_listener(self, fn: Callable[[can.Message], None]) -> None:
        """Call ``fn(msg)`` for every frame on the bus (local and from the wire), after it is stamped."""
        self._listeners.append(fn)

    def add_observer(self, fn: Callable[[can.Message, Node | None, int], None]) -> None:
        """Call ``fn(msg, sender, busy_us)`` for every frame on the bus, after it is stamped: ``sender`` is the
        local node whose controller sent it, ``None`` for an injected frame or one read from the wire (a CAN
        controller sees every frame, whatever its acceptance filter; a bus monitor is built on this)."""
        self._observers.append(fn)

    def inject(self, msg: can.Message) -> None:
        """Put a raw frame on the bus as if from a node outside the DBC (fault injection, bench tools).

        It arbitrates and takes bus time like any other frame; receivers see it decoded, or it is counted as
        malformed. Its ``timestamp`` is overwritten with the bus time when it completes. The injected frames are
        one sender, as a babbling node or a bench tool is: they go out in the order given, and only the first
        not yet sent takes part in each arbitration (so a flood of equal-identifier frames delays another
        node's frame by at most one of them; a flood at a *lower* identifier wins every arbitration until it
        ends, as it does on a real CAN bus).

        An error frame (``can.Message(is_error_frame=True)``) is not queued: it destroys the next frame to
        complete on the wire (:mod:`firmware_sim.bus_errors`: the transmitter's TEC += 8, the frame is sent again).
        A frame no CAN wire can carry (:func:`wire_problem`: an identifier out of its range, too many data bytes) is
        refused with :class:`~firmware_sim.errors.FrameFormatError`, as a CAN controller refuses to send it.
        """
        if self._closed:
            return
        why = wire_problem(msg)
        if why is not None:  # a CAN controller refuses to transmit it: the tool's mistake, said at once, in one line
            raise FrameFormatError(f"cannot inject: {why}")
        if msg.is_error_frame:
            self._error_frames_pending += 1
            return
        self._injected.append(msg)
        if len(self._injected) == 1:
            self._enqueue(msg, None)

    # ----------------------------------------------------------------------------------------- timing

    @property
    def wire(self) -> can.BusABC:
        """The python-can bus frames go out on."""
        return self._wire

    def frame_time_us(self, msg: can.Message) -> int:
        """Bus time ``msg`` takes at this bit rate, intermission included (µs, rounded up)."""
        return bits_to_us(message_bits(msg, self.stuffing).total, self.bitrate)

    def pending(self) -> int:
        """Frames waiting for arbitration (the injector's whole backlog included)."""
        return len(self._pending) + max(0, len(self._injected) - 1)

    def _enqueue(self, msg: can.Message, port: NodePort | None) -> bool:
        if self._closed:
            return False
        if port is not None:
            if port.pending >= port.tx_capacity or port.errors.bus_off_state:
                port.counters.tx_dropped += 1
                return False
            port.pending += 1
            port.counters.tx_queued += 1
        heapq.heappush(self._pending, (_arbitration_key(msg), next(self._seq), msg, port))
        if not self._scheduled:
            self._scheduled = True
            k = self.kernel
            # Not started at once: every frame queued at this same instant must take part in arbitration.
            k.post(max(k.now, self._busy_until), self._arbitrate, name="can-arbitration")
        return True

    def _arbitrate(self) -> None:
        if self._closed or not self._pending:
            self._scheduled = False
            return
        _, _, msg, port = heapq.heappop(self._pending)
        if port is not None:
            port.pending -= 1
        else:
            self._injected.popleft()
            if self._injected:  # the injector's next frame takes part from the next arbitration on
                nxt = self._injected[0]
                heapq.heappush(self._pending, (_arbitration_key(nxt), next(self._seq), nxt, None))
        # A port's frames come from frames.encode: standard-id data frames of at most 8 bytes, which is all
        # message_bits would check before calling frame_bits.
        bits = message_bits(msg, self.stuffing) if port is None else frame_bits(msg.arbitration_id, msg.data,
                                                                               self.stuffing)
        to_eof, busy = self._bus_times(bits)
        now = self.kernel.now
        t_free = now + busy
        self._busy_until = t_free
        self.kernel.post(now + to_eof, self._complete, msg, port, bits, t_free, busy, name="can-frame")

    def _complete(self, msg: can.Message, port: NodePort | None, bits: FrameBits, t_free: int, busy: int) -> None:
        """``msg`` reached its end of EOF: stamp, count, wire, log, observers, receivers; ``busy`` is its bus
        time (µs, intermission included), ``t_free`` when the next arbitration may start."""
        if self._closed:
            return
        if self._error_frames_pending or (port is not None and port._tx_faults):
            self._destroyed(msg, port, bits)
            return
        now = self.kernel.now
        msg.timestamp = now / 1e6
        self.counters.frames += 1
        if port is not None:
            port.counters.tx += 1
            e = port.errors
            if e.tec:
                e.transmit_ok()
        if self._rec_nonzero:  # some REC may be nonzero: receive_ok() changes only a nonzero REC
            nonzero = False
            for p in self._ports.values():
                e = p.errors
                if e.rec:
                    if p is not port and not e.bus_off_state:
                        e.receive_ok()
                    nonzero = nonzero or e.rec > 0
            self._rec_nonzero = nonzero
        self._account(msg.arbitration_id, 1, bits.total, busy)
        try:
            self._wire.send(msg)
        except (can.CanError, OSError) as exc:  # a wire that went away must not stop the firmware
            self.counters.wire_errors += 1
            self.counters.last_wire_error = f"{type(exc).__name__}: {exc}"
        for fn in self._listeners:
            fn(msg)
        if self._observers:
            sender = None if port is None else port.node
            for ob in self._observers:
                ob(msg, sender, busy)
        self._deliver(msg, port, now)
        if self._pending:
            # max(): on a wall clock this callback may run late, past t_free; the next frame then starts now.
            self.kernel.post(max(t_free, now), self._arbitrate, name="can-arbitration")
        else:
            self._scheduled = False

    def _destroyed(self, msg: can.Message, port: NodePort | None, bits: FrameBits) -> None:
        """An error frame destroyed ``msg`` at its end: count, confine, retransmit (see :mod:`bus_errors`)."""
        now = self.kernel.now
        if self._error_frames_pending:
            self._error_frames_pending -= 1
        else:
            assert port is not None
            port._tx_faults -= 1
        self.counters.error_frames += 1
        lost_us = bits_to_us(bits.total + ERROR_FRAME_BITS, self.bitrate)  # the frame and the error frame
        self._account(msg.arbitration_id, 0, bits.total + ERROR_FRAME_BITS, lost_us)
        error = can.Message(timestamp=now / 1e6, arbitration_id=msg.arbitration_id, is_error_frame=True,
                            is_extended_id=msg.is_extended_id)
        for fn in self._listeners:
            fn(error)
        for ob in self._observers:
            ob(error, None if port is None else port.node, lost_us)
        for p in self._ports.values():
            if p is not port and not p.errors.bus_off_state:
                p.errors.receive_error()
                self._rec_nonzero = True
        extra = ERROR_FRAME_BITS
        if port is None:
            self._injected.appendleft(msg)  # the injector sends it again, before its next frame
            if len(self._injected) > 1:  # its next frame was already on offer: take that back
                self._pending = [e for e in self._pending if e[3] is not None]
                heapq.heapify(self._pending)
            heapq.heappush(self._pending, (_arbitration_key(msg), next(self._seq), msg, None))
        elif port.errors.transmit_error():  # bus-off: it drops what it had queued and leaves the bus
            self._pending = [e for e in self._pending if e[3] is not port]
            heapq.heapify(self._pending)
            port.counters.tx_dropped += port.pending + 1
            port.pending = 0
            self.kernel.call_at(now + bits_to_us(BUS_OFF_RECOVERY_BITS, self.bitrate), port.errors.recover,
                                name="can-bus-off-recovery")
        else:
            if port.errors.state is ErrorState.ERROR_PASSIVE:
                extra += SUSPEND_TRANSMISSION_BITS
            port.pending += 1
            heapq.heappush(self._pending, (_arbitration_key(msg), next(self._seq), msg, port))
        t_next = now + bits_to_us(extra, self.bitrate)
        self._busy_until = t_next
        if self._pending:
            self.kernel.post(t_next, self._arbitrate, name="can-arbitration")
        else:
            self._scheduled = False

    def _bus_times(self, bits: FrameBits) -> tuple[int, int]:
        """(µs to the end of EOF, µs on the bus with the intermission) of ``bits`` at this bit rate."""
        key = (bits.to_eof, bits.total)  # a tuple of ints hashes in C; a FrameBits would call its dataclass __hash__
        times = self._times.get(key)
        if times is None:
            times = self._times[key] = (bits_to_us(bits.to_eof, self.bitrate), bits_to_us(bits.total, self.bitrate))
        return times

    def _account(self, frame_id: int, frames: int, bits: int, busy_us: int) -> None:
        """Add ``frames`` completed frames, ``bits`` and ``busy_us`` of bus time to ``frame_id``'s load."""
        entry = self._load.get(frame_id)
        if entry is None:
            entry = self._load[frame_id] = [0, 0, 0]
        entry[0] += frames
        entry[1] += bits
        entry[2] += busy_us

    def _deliver(self, msg: can.Message, sender: NodePort | None, now: int) -> None:
        error = None
        try:
            frame, signals = decode(msg)
        except SignalRangeError as exc:  # E2EError too: delivered marked invalid, so the receivers act on it
            frame, signals, error = exc.frame, exc.decoded, exc  # type: ignore[assignment]
            if isinstance(exc, E2EError):
                self.counters.e2e_errors += 1
            else:
                self.counters.out_of_range += 1
        except UnknownFrameError:
            self.counters.unknown_id += 1
            return
        except FrameLengthError:
            self.counters.bad_length += 1
            return
        except FrameFormatError:
            self.counters.bad_format += 1
            return
        routes = self._routes[frame]
        if not routes:
            return
        rx = _new_rx(RxFrame, (frame, signals, now, msg, error))  # RxFrame(...) without its Python __new__
        for p in routes:
            if p is sender or p.errors.bus_off_state:
                continue
            c = p.counters
            c.rx += 1
            if error is not None:
                c.rx_invalid += 1
            if p.on_frame is not None:
                p.on_frame(rx)
            if p.rx is not None:
                try:
                    p.rx.put_nowait(rx)
                except QueueFull:
                    c.rx_dropped += 1

    def _poll(self) -> None:
        wire = self._wire
        for _ in range(_POLL_BATCH):
            try:
                msg = wire.recv(0)
            # A peer's garbage makes a python-can interface raise whatever its decoder raises (python-can-remote:
            # struct.error for a short binary message, ValueError for bad JSON or a data byte of 300): counted as a
            # wire error like a lost connection, never a firmware fault; the next poll reads on.
            except Exception as exc:  # noqa: BLE001
                self.counters.wire_errors += 1
                self.counters.last_wire_error = f"{type(exc).__name__}: {exc}"
                return
            if msg is None:
                return
            self.receive_external(msg)

    def receive_external(self, msg: can.Message) -> None:
        """Take in a frame that was already on the wire (from another process): count its bus time, stamp it
        with the kernel time, log it and deliver it now. The wire poll calls this; a test may too. A frame no
        wire can carry (:func:`wire_problem`) is counted in ``bad_format`` and dropped: it never raises."""
        if self._closed:
            return
        if wire_problem(msg) is not None:  # garbage from a wire interface (a remote peer's JSON): counted, dropped
            self.counters.bad_format += 1
            return
        now = self.kernel.now
        msg.timestamp = now / 1e6
        self.counters.external += 1
        bits = message_bits(msg, self.stuffing)
        busy = self._bus_times(bits)[1]
        self._account(msg.arbitration_id, 1, bits.total, busy)
        for fn in self._listeners:
            fn(msg)
        if self._observers:
            for ob in self._observers:
                ob(msg, None, busy)
        self._deliver(msg, None, now)

    # ------------------------------------------------------------------------------------------- load

    def load(self) -> BusLoad:
        """Bus load from the start (or the last :meth:`reset_load`) until now."""
        elapsed = self.kernel.now - self._load_start
        rows = []
        busy_total = 0
        for fid in sorted(self._load):
            count, bits, busy = self._load[fid]
            busy_total += busy
            try:
                frame: Frame | None = frame_for_id(fid)
            except UnknownFrameError:
                frame = None
            rows.append(FrameLoad(frame_id=fid, frame=frame, count=count, bits=bits, busy_us=busy,
                                  load=busy / elapsed if elapsed > 0 else 0.0))
        return BusLoad(elapsed_us=elapsed, busy_us=busy_total, load=busy_total / elapsed if elapsed > 0 else 0.0,
                       bitrate=self.bitrate, by_frame=tuple(rows))

    def reset_load(self) -> None:
        """Start a new load measurement window now."""
        self._load.clear()
        self._load_start = self.kernel.now

    # -------------------------------------------------------------------------------------- lifecycle

    def _shutdown_wire(self) -> None:
        if self._own_wire:
            try:
                self._wire.shutdown()
            except Exception:  # shutting down a half-dead remote connection must not mask the real error
                pass

    def shutdown(self) -> None:
        """Stop polling, flush and close the CAN log, close the wire (if this bus opened it). Safe twice."""
        if self._closed:
            return
        self._closed = True
        if self._poll_timer is not None:
            self._poll_timer.cancel()
        if self._writer is not None:
            self._writer.stop()
        self._shutdown_wire()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> CanBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    def __repr__(self) -> str:
        return (f"<CanBus {self.config.interface}:{self.config.resolved_channel} {self.bitrate} bit/s "
                f"{len(self._ports)} nodes>")

