"""Telemetry: one record per RL step, kept in the emulated flash until the dock acknowledges it.

The control loop appends an :class:`RLStepRecord` to a RAM buffer (``telemetry_record_us`` of its own CPU
time). **Task ``telemetry``** (periodic, ``telemetry_period_us``, lowest priority) writes the buffered
records to flash: ``telemetry_flush_us`` plus ``telemetry_record_us`` per record. In flash
(:mod:`firmware_sim.flash`) they are lines of JSON in ``telemetry.jsonl``, each with a sequence number
``seq`` that counts from 1 over the wheelchair's life and never repeats (the dock keys records by it, so a
reused number would make every later upload fail). A RAM buffer beyond ``telemetry_ram_records`` drops its
oldest records (counted), as a full ring buffer would.

Flash layout and the order of writes (a power cut between any two leaves a state the next boot recovers):

* ``telemetry.seq`` — the highest number handed out. A flush writes it (atomically) *before* it appends the
  records, so a cut between the two only skips numbers. At boot the count resumes from
  ``max(telemetry.seq, last seq in the log, acknowledged seq)``: a counter older than the log (a flash
  written the other way round) cannot make numbers repeat either.
* ``telemetry.jsonl`` — the records, appended in ``seq`` order (one fsynced append per flush). A cut during
  an append can leave a torn last line (a prefix of the batch); the boot (:class:`Telemetry`'s constructor)
  cuts the log back to its last complete line, so the next flush starts on a fresh line, and counts what it
  cut (:attr:`Telemetry.torn`, :attr:`Telemetry.torn_bytes`; the session summary reports it). A complete line
  that does not decode (garbled, not UTF-8, nested deeper than the parser's stack) is skipped when reading
  (:attr:`Telemetry.skipped`): it never stops the boot or an upload.
* ``telemetry.ack`` — ``{"seq": S, "offset": B, "gen": G}``, written atomically: every record with
  ``seq ≤ S`` is acknowledged, and none of the log's first ``B`` bytes is unacknowledged. ``seq`` is the
  guarantee (readers drop records ``≤ S``), ``offset`` only saves reading the acknowledged prefix, and ``gen``
  counts the log's rewrites (so a cached index of an older log is not used).

The link reads :meth:`Telemetry.unsent` (the records after ``B`` with ``seq > S``; it also indexes where each
record ends) and, after each TELEMETRY_ACK, calls :meth:`Telemetry.acknowledge` with the highest sequence
number the dock stored. An acknowledgement costs O(1) flash work whatever the log's length: it looks up the
record's end in the index and rewrites the small ``telemetry.ack`` blob; it does not read the log. The log
itself is rewritten only when every record in it is acknowledged (emptied), or when the acknowledged prefix
is at least :data:`COMPACT_BYTES` and at least as long as the rest (the rest is copied: amortised O(1) per
record). Either rewrite first sets ``offset`` to 0 (always safe, as ``seq`` still filters) and only then
replaces the log.

Record fields: ``seq``, ``session`` (the boot's session id, see below) and the step record's fields, declared
once in :mod:`rehab_link.records` (``STEP_RECORD``: names, types, units; the dock stores them by the same
table). When the session ends, :meth:`Telemetry.close_session` appends the session record (what the session
was: patient, exercise, image, actor, start time, outcome; :mod:`rehab_link.records`) with the next ``seq``:
it travels, is acknowledged and is erased like the step records, and the step records before it are byte for
byte what they were without it.

The session id (:func:`rehab_link.messages.new_session_id`): ``ordinal << 32 | r`` with ``r`` 32 random bits
drawn at the boot's first record and ``ordinal`` the boot's number, from 1 over the wheelchair's life
(``telemetry.session``; :func:`~rehab_link.messages.session_ordinal` gives it back). The dock keys a record by (device, session, seq), so the key must never repeat: with the
ordinal alone it hung on three small files (delete ``telemetry.session``, ``.seq`` and ``.ack`` after a docking
and the next boot reused session 1, seq 1…). With the random part a lost counter repeats a key only with
probability 2⁻³² per earlier session of the same ordinal, and the dock compares content before it calls a
record a duplicate, so even then nothing is dropped. Ids still sort by ordinal while the counter survives.
"""

from __future__ import annotations

import bisect
import json
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, make_dataclass
from typing import Any

from firmware_sim.flash import Flash, FlashError
from rehab_link.flash_layout import TELEMETRY_ACK, TELEMETRY_ASIDE, TELEMETRY_LOG
from rehab_link.messages import new_session_id
from rehab_link.records import KIND_FIELD, SESSION_KIND, STEP_FIELDS, STEP_RECORD
from rtos import YIELD, Charge

#: Acknowledged bytes at the head of the log before a partly acknowledged log is rewritten without them.
COMPACT_BYTES = 1 << 20
#: Bytes read from the end of the log per step when the boot looks for its last complete line.
TAIL_CHUNK = 4096
#: Records written per non-preemptive section of the flush.
SECTION_RECORDS = 8
SEQ = "telemetry.seq"
#: Sessions opened over the wheelchair's life (the link keys records by session and seq).
SESSION = "telemetry.session"
#: Highest boot number a session id holds (it stays within signed 64 bits).
MAX_ORDINAL = 2**31 - 1


#: What the wheelchair did in one RL step: a frozen dataclass of :data:`rehab_link.records.STEP_RECORD`'s fields
#: (declared there once, with their units; the dock stores them by the same table).
RLStepRecord = make_dataclass("RLStepRecord", [(name, kind) for name, kind, _ in STEP_RECORD], frozen=True)
RLStepRecord.__module__ = __name__  # (make_dataclass's own ``module=`` is Python 3.12's)
RLStepRecord.__doc__ = "What the wheelchair did in one RL step: " + "; ".join(
    f"``{name}`` {what}" for name, _, what in STEP_RECORD) + " (rehab_link.records.STEP_RECORD)."
_FIELDS = STEP_FIELDS


@dataclass(frozen=True)
class AckState:
    """The ``telemetry.ack`` blob: records ``seq ≤ seq`` acknowledged; log bytes ``< offset`` all acknowledged;
    ``gen``: rewrites of the log so far."""

    seq: int = 0
    offset: int = 0
    gen: int = 0

    def encode(self) -> bytes:
        return json.dumps({"seq": self.seq, "offset": self.offset, "gen": self.gen}, sort_keys=True).encode()

    @classmethod
    def decode(cls, raw: bytes | None) -> AckState:
        """An absent or unreadable blob means nothing acknowledged (the dock drops what it already has)."""
        try:
            d = json.loads(raw) if raw else None
        except ValueError:
            return cls()
        if not isinstance(d, dict) or not all(type(d.get(k)) is int and d[k] >= 0 for k in ("seq", "offset", "gen")):
            return cls()
        return cls(d["seq"], d["offset"], d["gen"])


@dataclass
class _Index:
    """Where the unacknowledged records of one version of the log end: ``seqs[i]`` ends at byte ``ends[i]``;
    ``first``: the first not yet acknowledged; valid while the log has ``gen``, ``size`` and ``ack_seq``;
    ``ordered``: the seqs never go down (as the firmware writes them; a damaged log may hold them in any order)."""

    gen: int
    size: int
    ack_seq: int
    seqs: list[int]
    ends: list[int]
    first: int = 0
    ordered: bool = True


def _counter(raw: bytes | None) -> int:
    return int(raw.decode()) if raw and raw.strip().isdigit() else 0


def _seq_of(line: bytes) -> int | None:
    """The ``seq`` of one log line, or None if it is not a record."""
    try:
        rec = json.loads(line)
    except (ValueError, RecursionError):  # torn, garbled, not UTF-8, or nested past the parser's stack
        return None
    seq = rec.get("seq") if isinstance(rec, dict) else None
    return seq if type(seq) is int else None


class Telemetry:
    """RAM buffer + flash log of RL-step records with sequence numbers and acknowledgement.

    Constructing one is the boot of the telemetry store: it cuts a torn last line off the log and resumes the
    sequence count (module docstring)."""

    def __init__(self, flash: Flash, ram_records: int) -> None:
        self.flash = flash
        self.ram: deque[dict[str, Any]] = deque()
        self.ram_records = ram_records
        self.dropped = 0
        self.recorded = 0
        self.flushed = 0
        #: Torn last lines cut off the log at this boot (0 or 1) and their bytes.
        self.torn = 0
        self.torn_bytes = 0
        #: Complete lines that did not decode, in the last :meth:`unsent`.
        self.skipped = 0
        self._index: _Index | None = None
        last = self._repair_tail()
        self.seq = max(_counter(flash.read(SEQ)), last, AckState.decode(flash.read(TELEMETRY_ACK)).seq)
        self.steps: list[RLStepRecord] = []  # this boot's records (for the session summary)
        self.session = 0  # opened by the first record of this boot (see record)
        self.closed_seq: int | None = None  # the session record's seq, once close_session wrote it

    def _repair_tail(self) -> int:
        """Cut a torn last line off the log; returns the highest ``seq`` in it (0 if none). Reads only the end
        of the log: :data:`TAIL_CHUNK` bytes, doubled until a complete record is found or the log is read."""
        total = self.flash.size(TELEMETRY_LOG) or 0
        want = TAIL_CHUNK
        cut: int | None = None  # where the last complete line ends
        last = 0
        while total:
            start = max(0, total - want)
            tail = self.flash.read(TELEMETRY_LOG, start) or b""
            nl = tail.rfind(b"\n")
            if cut is None and (nl >= 0 or start == 0):
                cut = start + nl + 1
            first = 0 if start == 0 else tail.find(b"\n") + 1  # skip the line the chunk begins inside
            lines = tail[first:nl + 1].split(b"\n")[:-1] if nl >= 0 else []
            seq = next((q for q in map(_seq_of, reversed(lines)) if q is not None), None)
            if seq is not None or start == 0:
                last = seq or 0
                break
            want *= 2
        if cut is not None and cut < total:
            self.flash.truncate(TELEMETRY_LOG, cut)  # the next append starts on a fresh line
            self.torn, self.torn_bytes = 1, total - cut
        return last

    def record(self, rec: RLStepRecord) -> None:
        """Append a record to the RAM buffer (from the control loop)."""
        self._open_session()
        self.seq += 1
        self.recorded += 1
        self.steps.append(rec)
        if len(self.ram) >= self.ram_records:
            self.ram.popleft()
            self.dropped += 1
        self.ram.append({"seq": self.seq, "session": self.session, **{name: getattr(rec, name) for name in _FIELDS}})

    def _open_session(self) -> None:
        if not self.session:  # the first record of a boot opens the next session, its ordinal kept in flash
            ordinal = min(_counter(self.flash.read(SESSION)) + 1, MAX_ORDINAL)  # ids stay within signed 64 bits
            self.flash.write(SESSION, str(ordinal).encode())
            self.session = new_session_id(ordinal)

    def close_session(self, info: dict[str, Any]) -> int:
        """Append the session record (``info``: the fields of :mod:`rehab_link.records`' session record, None
        values left out) after this boot's step records and flush; returns its ``seq``. A boot without any step
        record opens its session here. Call once, when the session is over."""
        self._open_session()
        self.seq += 1
        self.ram.append({"seq": self.seq, "session": self.session, KIND_FIELD: SESSION_KIND,
                         **{k: v for k, v in info.items() if v is not None and k not in ("seq", "session", KIND_FIELD)}})
        self.flush()
        self.closed_seq = self.seq
        return self.seq

    def flush(self) -> int:
        """Write the RAM buffer to flash (counter first, then one append); returns the records written. An append
        cut short by Ctrl-C or a flash error leaves the log as it was and the records in RAM, or, if it was whole,
        the records written and RAM empty: the next flush loses no record and writes none twice."""
        n = len(self.ram)
        if not n:
            return 0
        data = "".join(json.dumps(r, separators=(",", ":")) + "\n" for r in self.ram).encode("utf-8")
        self.flash.write(SEQ, str(self.seq).encode())  # before the records: a cut between skips numbers, never reuses
        size = self.flash.size(TELEMETRY_LOG) or 0
        try:
            self.flash.append(TELEMETRY_LOG, data)
        except (KeyboardInterrupt, FlashError):
            # Ctrl-C, or a write that failed half-way (a full disk): the process goes on, and the session's last
            # flush follows. The batch is in the log whole, or it is taken back whole: a part would garble the next
            # flush's first line, a whole batch left in RAM would be written twice. (A power cut runs no handler:
            # the boot repairs its torn line.)
            if (self.flash.size(TELEMETRY_LOG) or 0) == size + len(data):
                self._written(n)
            else:
                try:
                    self.flash.truncate(TELEMETRY_LOG, size)
                except FlashError:
                    pass  # a flash that cannot even be cut back: the next boot repairs the torn line
            raise
        self._written(n)
        return n

    def _written(self, n: int) -> None:
        self.ram.clear()
        self.flushed += n

    def _ack(self) -> AckState:
        return AckState.decode(self.flash.read(TELEMETRY_ACK))

    def unsent(self) -> list[dict[str, Any]]:
        """Every record in flash not yet acknowledged, oldest first (reads the log from the acknowledged
        offset on, and indexes the records for :meth:`acknowledge`)."""
        ack = self._ack()
        size = self.flash.size(TELEMETRY_LOG) or 0
        offset = ack.offset if 0 < ack.offset <= size else 0
        raw = b""
        if offset:
            raw = self.flash.read(TELEMETRY_LOG, offset - 1) or b""
            if raw[:1] == b"\n":  # the offset is at the start of a line, as written
                raw = raw[1:]
            else:  # not a line start of this log: read it all (seq still filters)
                offset = 0
        if not offset:
            raw = self.flash.read(TELEMETRY_LOG) or b""
        out: list[dict[str, Any]] = []
        seqs: list[int] = []
        ends: list[int] = []
        self.skipped = 0
        pos = offset
        for line in raw.split(b"\n")[:-1]:  # the piece after the last newline is a torn tail: not a record
            pos += len(line) + 1
            try:
                rec = json.loads(line)
            except (ValueError, RecursionError):  # as _seq_of: a line no record can be read from
                self.skipped += 1
                continue
            if not (isinstance(rec, dict) and type(rec.get("seq")) is int):
                self.skipped += 1
            elif rec["seq"] > ack.seq:
                out.append(rec)
                seqs.append(rec["seq"])
                ends.append(pos)
        self._index = _Index(ack.gen, size, ack.seq, seqs, ends,
                             ordered=all(a <= b for a, b in zip(seqs, seqs[1:])))
        return out

    def set_aside(self, rec: dict[str, Any], reason: str) -> bool:
        """Keep a record the link cannot send as it is (:data:`~rehab_link.flash_layout.TELEMETRY_ASIDE`, one JSON
        line with ``reason``), before an acknowledgement past its ``seq`` erases it from the log; returns False
        when that line is there already (a record no acknowledgement erases, e.g. a seq beyond 64 bits, is seen
        again at every docking)."""
        line = (json.dumps({"reason": reason, "record": rec}, separators=(",", ":"), sort_keys=True) + "\n").encode()
        held = self.flash.read(TELEMETRY_ASIDE) or b""
        if line in held.splitlines(keepends=True):
            return False
        self.flash.append(TELEMETRY_ASIDE, line)
        return True

    def acknowledge(self, up_to_seq: int) -> int:
        """The dock stored every record with ``seq ≤ up_to_seq``: erase them from flash; returns how many.

        Uses the index of the last :meth:`unsent` (rebuilt only if the log changed since): one small
        atomic write of ``telemetry.ack``, or a rewrite of the log when that is due (module docstring)."""
        ack = self._ack()
        if up_to_seq <= ack.seq:
            return 0
        size = self.flash.size(TELEMETRY_LOG) or 0
        idx = self._index
        if idx is None or (idx.gen, idx.size, idx.ack_seq) != (ack.gen, size, ack.seq):
            self.unsent()
            idx = self._index
            assert idx is not None
        if not idx.ordered:
            return self._acknowledge_unordered(idx, ack, up_to_seq, size)
        i = bisect.bisect_right(idx.seqs, up_to_seq, lo=idx.first)
        n = i - idx.first
        if n == 0:
            return 0
        seq, end = idx.seqs[i - 1], idx.ends[i - 1]
        if i == len(idx.seqs) and end == size:  # everything acknowledged: empty the log
            self._rewrite(AckState(seq, 0, ack.gen + 1), b"")
            self._index = _Index(ack.gen + 1, 0, seq, [], [])
        elif end >= COMPACT_BYTES and end >= size - end:  # a long acknowledged prefix: keep only the rest
            rest = self.flash.read(TELEMETRY_LOG, end) or b""
            self._rewrite(AckState(seq, 0, ack.gen + 1), rest)
            self._index = _Index(ack.gen + 1, len(rest), seq, idx.seqs[i:], [e - end for e in idx.ends[i:]])
        else:
            self.flash.write(TELEMETRY_ACK, AckState(seq, end, ack.gen).encode())
            idx.first, idx.ack_seq = i, seq
        return n

    def _acknowledge_unordered(self, idx: _Index, ack: AckState, up_to_seq: int, size: int) -> int:
        """:meth:`acknowledge` on a log whose seqs are out of order: ``seq`` still says what is acknowledged, and
        ``offset`` moves only past the prefix of records that all are (the uploader sends in seq order, so
        every record up to ``up_to_seq`` reached the dock; later lines keep the rest)."""
        seqs, ends = idx.seqs, idx.ends
        n = sum(1 for q in seqs[idx.first:] if idx.ack_seq < q <= up_to_seq)
        if n == 0:
            return 0
        i = idx.first
        while i < len(seqs) and seqs[i] <= up_to_seq:
            i += 1
        if all(q <= up_to_seq for q in seqs[i:]) and (not ends or ends[-1] == size):  # all of it: empty the log
            self._rewrite(AckState(up_to_seq, 0, ack.gen + 1), b"")
            self._index = _Index(ack.gen + 1, 0, up_to_seq, [], [])
            return n
        offset = ends[i - 1] if i > idx.first else ack.offset
        self.flash.write(TELEMETRY_ACK, AckState(up_to_seq, offset, ack.gen).encode())
        idx.first, idx.ack_seq = i, up_to_seq
        return n

    def _rewrite(self, ack: AckState, log: bytes) -> None:
        """Replace the log: offset 0 first (safe over the old log too), then the new contents."""
        self.flash.write(TELEMETRY_ACK, ack.encode())
        self.flash.write(TELEMETRY_LOG, log)

    def task(self, flush_us: int, per_record_us: int) -> Iterator[Any]:
        """The periodic ``telemetry`` task's body: the flush's CPU time in sections of at most
        ``max(flush_us, SECTION_RECORDS · per_record_us)`` with a yield between them (so the task blocks more
        urgent ones for one section only), then the write."""
        n = len(self.ram)
        if n:
            yield Charge(flush_us)
            for i in range(0, n, SECTION_RECORDS):
                yield YIELD
                yield Charge(per_record_us * min(SECTION_RECORDS, n - i))
            self.flush()
