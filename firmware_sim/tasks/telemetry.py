"""Telemetry: one record per RL step, kept in the emulated flash until the dock acknowledges it.

The control loop appends an :class:`RLStepRecord` to a RAM buffer (``telemetry_record_us`` of its own CPU
time). **Task ``telemetry``** (periodic, ``telemetry_period_us``, lowest priority) writes the buffered
records to flash: ``telemetry_flush_us`` plus ``telemetry_record_us`` per record. In flash
(:mod:`firmware_sim.flash`) they are lines of JSON in ``telemetry.jsonl``, each with a sequence number
``seq`` that counts from 1 over the wheelchair's life (the last one is kept in ``telemetry.seq``, so a
restarted wheelchair continues the count and never reuses a number). A RAM buffer beyond
``telemetry_ram_records`` drops its oldest records (counted), as a full ring buffer would.

The link (a later issue) reads :meth:`Telemetry.unsent` and calls :meth:`Telemetry.acknowledge` with the
highest sequence number the dock stored; only then are records erased from flash. A torn last line (power
lost mid-append) is skipped when reading.

Record fields: ``seq``, ``session`` (the boot's session number, from 1 over the wheelchair's life, kept in
``telemetry.session``), ``t_us`` (kernel time of the observation), ``repetition``, ``step`` (RL step within
the repetition, from 0), ``obs`` (the actor's observation), ``action`` (the actor's output, env units),
``command`` (``[steps, interval_us]`` sent), ``force_top_n``, ``force_bottom_n``, ``angle_deg``,
``latency_us`` (modelled inference latency), ``spikes``, ``time_steps``, ``energy_uj``, ``response_us``
(release or step → command sent).
"""

from __future__ import annotations

import json
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, fields
from typing import Any

from firmware_sim.flash import Flash
from rtos import YIELD, Charge

LOG = "telemetry.jsonl"
#: Records written per non-preemptive section of the flush.
SECTION_RECORDS = 8
SEQ = "telemetry.seq"
#: Sessions opened over the wheelchair's life (the link keys records by session and seq).
SESSION = "telemetry.session"


@dataclass(frozen=True)
class RLStepRecord:
    """What the wheelchair did in one RL step (see the module docstring for the units)."""

    t_us: int
    repetition: int
    step: int
    obs: tuple[float, ...]
    action: tuple[float, ...]
    command: tuple[int, int]
    force_top_n: float
    force_bottom_n: float
    angle_deg: float
    latency_us: float
    spikes: int
    time_steps: int
    energy_uj: float
    response_us: int


_FIELDS = tuple(f.name for f in fields(RLStepRecord))


class Telemetry:
    """RAM buffer + flash log of RL-step records with sequence numbers and acknowledgement."""

    def __init__(self, flash: Flash, ram_records: int) -> None:
        self.flash = flash
        self.ram: deque[dict[str, Any]] = deque()
        self.ram_records = ram_records
        self.dropped = 0
        self.recorded = 0
        self.flushed = 0
        raw = flash.read(SEQ)
        self.seq = int(raw.decode()) if raw and raw.strip().isdigit() else 0
        self.steps: list[RLStepRecord] = []  # this boot's records (for the session summary)
        self.session = 0  # opened by the first record of this boot (see record)

    def record(self, rec: RLStepRecord) -> None:
        """Append a record to the RAM buffer (from the control loop)."""
        if not self.session:  # the first record of a boot opens the next session number, kept in flash
            raw = self.flash.read(SESSION)
            self.session = (int(raw.decode()) if raw and raw.strip().isdigit() else 0) + 1
            self.flash.write(SESSION, str(self.session).encode())
        self.seq += 1
        self.recorded += 1
        self.steps.append(rec)
        if len(self.ram) >= self.ram_records:
            self.ram.popleft()
            self.dropped += 1
        self.ram.append({"seq": self.seq, "session": self.session, **{name: getattr(rec, name) for name in _FIELDS}})

    def flush(self) -> int:
        """Write the RAM buffer to flash; returns the records written."""
        n = len(self.ram)
        if not n:
            return 0
        lines = "".join(json.dumps(r, separators=(",", ":")) + "\n" for r in self.ram)
        self.flash.append(LOG, lines.encode("utf-8"))
        self.flash.write(SEQ, str(self.seq).encode())
        self.ram.clear()
        self.flushed += n
        return n

    def unsent(self) -> list[dict[str, Any]]:
        """Every record in flash not yet acknowledged, oldest first."""
        raw = self.flash.read(LOG) or b""
        out = []
        for line in raw.decode("utf-8", errors="replace").splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # a torn last line
            if isinstance(rec, dict) and isinstance(rec.get("seq"), int):
                out.append(rec)
        return out

    def acknowledge(self, up_to_seq: int) -> int:
        """The dock stored every record with ``seq ≤ up_to_seq``: erase them from flash; returns how many."""
        keep = [r for r in self.unsent() if r["seq"] > up_to_seq]
        before = len(self.unsent())
        self.flash.write(LOG, "".join(json.dumps(r, separators=(",", ":")) + "\n" for r in keep).encode("utf-8"))
        return before - len(keep)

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
