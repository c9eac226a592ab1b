"""The telemetry store in the emulated flash: sequence numbers after a power cut, torn last lines, and what an
acknowledgement costs (counted flash operations, never time)."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest

from firmware_sim.config import WheelchairConfig, load_exercise
from firmware_sim.flash import DirectoryFlash, Flash, RamFlash
from firmware_sim.summary import summarise, text
from firmware_sim.tasks import telemetry as telemetry_mod
from firmware_sim.tasks.telemetry import SEQ, AckState, RLStepRecord, Telemetry
from firmware_sim.wheelchair import Wheelchair
from rehab_link.flash_layout import TELEMETRY_ACK, TELEMETRY_LOG


class PowerCut(Exception):
    """The emulated power cut: raised in place of the operation it interrupts."""


class ProbeFlash(Flash):
    """A flash that counts operations per blob and can lose power at its ``cut_at``-th change (a write or
    truncate then does not happen — they are atomic —, an append leaves the first half of its bytes)."""

    def __init__(self, inner: Flash, cut_at: int | None = None) -> None:
        self.inner = inner
        self.cut_at = cut_at
        self.changes = 0
        self.reads: Counter[str] = Counter()
        self.read_bytes: Counter[str] = Counter()
        self.writes: Counter[str] = Counter()
        self.written_bytes: Counter[str] = Counter()

    def _change(self) -> bool:
        self.changes += 1
        return self.changes == self.cut_at

    def read(self, name: str, offset: int = 0) -> bytes | None:
        data = self.inner.read(name, offset)
        self.reads[name] += 1
        self.read_bytes[name] += len(data or b"")
        return data

    def size(self, name: str) -> int | None:
        return self.inner.size(name)

    def write(self, name: str, data: bytes) -> None:
        if self._change():
            raise PowerCut(f"write {name}")
        self.writes[name] += 1
        self.written_bytes[name] += len(data)
        self.inner.write(name, data)

    def append(self, name: str, data: bytes) -> None:
        if self._change():
            part = data[:len(data) // 2]
            self.inner.append(name, part[:-1] if part.endswith(b"\n") else part)  # ends inside a line
            raise PowerCut(f"append {name}")
        self.writes[name] += 1
        self.written_bytes[name] += len(data)
        self.inner.append(name, data)

    def truncate(self, name: str, size: int) -> None:
        if self._change():
            raise PowerCut(f"truncate {name}")
        self.writes[name] += 1
        self.inner.truncate(name, size)

    def delete(self, name: str) -> None:
        if self._change():
            raise PowerCut(f"delete {name}")
        self.inner.delete(name)

    @property
    def persistent(self) -> bool:
        return self.inner.persistent

    def reset_counts(self) -> None:
        for c in (self.reads, self.read_bytes, self.writes, self.written_bytes):
            c.clear()


def step(i: int) -> RLStepRecord:
    return RLStepRecord(t_us=10_000 * i, repetition=1, step=i, obs=(0.1 * i, -0.5, 0.25, 0.0, 1.0), action=(3.5,),
                        command=(1, 20_000), force_top_n=1.5, force_bottom_n=0.5, angle_deg=0.12 * i,
                        latency_us=120.0, spikes=40, time_steps=6, energy_uj=0.5, response_us=300)


def boot_and_record(flash: Flash, n: int, ram: int = 10_000) -> Telemetry:
    tel = Telemetry(flash, ram_records=ram)
    for i in range(n):
        tel.record(step(i))
    tel.flush()
    return tel


def log_seqs(flash: Flash) -> list[int]:
    """Every complete line's seq, in order (a line that does not decode fails the test)."""
    raw = flash.read(TELEMETRY_LOG) or b""
    assert raw == b"" or raw.endswith(b"\n"), raw[-40:]
    return [json.loads(line)["seq"] for line in raw.split(b"\n")[:-1]]


# ---------------------------------------------------------------------------------------------- 1. sequence numbers
def test_a_counter_older_than_the_log_does_not_make_numbers_repeat() -> None:
    flash = RamFlash()
    boot_and_record(flash, 10)
    flash.write(SEQ, b"4")  # a cut between the records and the counter, as the store used to write them
    tel = boot_and_record(flash, 3)
    assert tel.seq == 13 and log_seqs(flash) == list(range(1, 14))


def test_the_acknowledged_seq_also_bounds_the_count() -> None:
    flash = RamFlash()
    tel = boot_and_record(flash, 6)
    tel.unsent()
    assert tel.acknowledge(6) == 6 and flash.read(TELEMETRY_LOG) == b""  # everything acknowledged: the log emptied
    flash.delete(SEQ)  # the counter lost as well: the acknowledgement still remembers 6
    assert Telemetry(flash, 16).seq == 6


@pytest.mark.parametrize("cut_at", [2, 3])  # (1: the session number) 2: writing the counter, 3: appending the records
def test_a_power_cut_during_a_flush_never_reuses_a_number(cut_at: int) -> None:
    base = RamFlash()
    boot_and_record(base, 5)
    tel = Telemetry(ProbeFlash(base, cut_at=cut_at), ram_records=100)
    for i in range(4):
        tel.record(step(i))
    with pytest.raises(PowerCut):
        tel.flush()
    after = boot_and_record(base, 3)  # the restarted wheelchair
    seqs = log_seqs(base)
    if cut_at == 2:  # nothing of the lost flush reached the flash: its numbers were never seen, 6 follows 5
        assert seqs == list(range(1, 9)) and after.torn == 0
    else:  # the counter (9) was written first; half the records made it, the torn one is cut at the boot
        assert seqs[-3:] == [10, 11, 12] and seqs[:-3] == list(range(1, len(seqs) - 2)) and 5 < len(seqs) - 3 < 9
        assert after.torn == 1


def test_the_crash_recovery_holds_at_every_change_of_many_boots() -> None:
    """Cut the power at each flash change of three boots in turn; what is in flash afterwards is always a
    strictly increasing run of distinct numbers, and the boot after the cut records intact lines."""
    changes = ProbeFlash(RamFlash())
    for _ in range(3):
        boot_and_record(changes, 7)
    for cut_at in range(1, changes.changes + 1):
        base = RamFlash()
        probe = ProbeFlash(base, cut_at=cut_at)
        try:
            for _ in range(3):
                boot_and_record(probe, 7)
        except PowerCut:
            pass
        boot_and_record(base, 2)
        seqs = log_seqs(base)
        assert seqs == sorted(set(seqs)) and len(seqs) >= 2, (cut_at, seqs)


# ---------------------------------------------------------------------------------------------- 2. torn last line
def test_a_torn_last_line_is_cut_at_boot_and_the_next_records_are_intact(tmp_path: Path) -> None:
    boot_and_record(DirectoryFlash(tmp_path), 4)
    torn = b'{"seq":5,"session":1,"t_us":50000,"repet'
    with open(tmp_path / TELEMETRY_LOG, "ab") as fh:
        fh.write(torn)
    tel = boot_and_record(DirectoryFlash(tmp_path), 2)
    assert (tel.torn, tel.torn_bytes) == (1, len(torn))
    assert log_seqs(DirectoryFlash(tmp_path)) == [1, 2, 3, 4, 5, 6]
    got = Telemetry(DirectoryFlash(tmp_path), 16)
    assert [r["seq"] for r in got.unsent()] == [1, 2, 3, 4, 5, 6] and got.skipped == 0 and got.torn == 0


def test_a_tail_of_zeros_after_a_cut_is_cut_as_well() -> None:
    flash = RamFlash()
    boot_and_record(flash, 3)
    flash.append(TELEMETRY_LOG, bytes(700))  # space allocated, data never written
    tel = boot_and_record(flash, 1)
    assert (tel.torn, tel.torn_bytes, tel.seq) == (1, 700, 4) and log_seqs(flash) == [1, 2, 3, 4]


def test_the_boot_reads_only_the_end_of_a_long_log(monkeypatch: pytest.MonkeyPatch) -> None:
    base = RamFlash()
    boot_and_record(base, 2000)
    size = base.size(TELEMETRY_LOG)
    probe = ProbeFlash(base)
    assert Telemetry(probe, 16).seq == 2000
    assert probe.read_bytes[TELEMETRY_LOG] <= telemetry_mod.TAIL_CHUNK < size // 100
    monkeypatch.setattr(telemetry_mod, "TAIL_CHUNK", 16)  # shorter than a line: the chunk doubles until one fits
    base.write(SEQ, b"0")
    base.append(TELEMETRY_LOG, b'{"seq":2001,"ses')
    tel = Telemetry(base, 16)
    assert (tel.seq, tel.torn, tel.torn_bytes) == (2000, 1, 16) and log_seqs(base)[-1] == 2000


def test_the_session_summary_reports_a_torn_line(tmp_path: Path) -> None:
    cfg = WheelchairConfig(exercise=load_exercise("shoulder-flexion-quick"))
    with Wheelchair(cfg, flash=DirectoryFlash(tmp_path)) as w:
        w.run_session(seconds=0.3)
    with open(tmp_path / TELEMETRY_LOG, "ab") as fh:
        fh.write(b'{"seq":99999,"sess')
    with Wheelchair(cfg, flash=DirectoryFlash(tmp_path)) as w:
        w.run_session(seconds=0.3)
        summary = summarise(w)
    tel = summary["telemetry"]
    assert (tel["torn_lines_cut"], tel["torn_bytes_cut"], tel["skipped_lines"]) == (1, 18, 0)
    assert "torn last line (18 bytes" in text(summary)
    seqs = log_seqs(DirectoryFlash(tmp_path))
    assert seqs == list(range(1, len(seqs) + 1)) and tel["unsent"] == len(seqs)


# ---------------------------------------------------------------------------------------------- 3. acknowledgement
def _ack_in_batches(records: int, batch: int) -> tuple[ProbeFlash, list[int]]:
    """A log of ``records``, indexed by one unsent(), then acknowledged in batches except the last one;
    returns the probe (counts since the index was built) and how many each acknowledgement erased."""
    base = RamFlash()
    boot_and_record(base, records)
    probe = ProbeFlash(base)
    tel = Telemetry(probe, 16)
    assert len(tel.unsent()) == records
    probe.reset_counts()
    erased = [tel.acknowledge(up_to) for up_to in range(batch, records - batch + 1, batch)]
    return probe, erased


def test_an_acknowledgement_reads_no_log_and_rewrites_only_its_small_state() -> None:
    for records in (200, 2000):  # ten times the log, the same flash work per acknowledgement
        probe, erased = _ack_in_batches(records, 50)
        assert erased == [50] * (records // 50 - 1)
        assert probe.reads[TELEMETRY_LOG] == 0 and probe.writes[TELEMETRY_LOG] == 0
        assert probe.writes[TELEMETRY_ACK] == len(erased) and probe.reads[TELEMETRY_ACK] == len(erased)
        assert probe.written_bytes[TELEMETRY_ACK] <= 60 * len(erased)


def test_acknowledged_records_are_gone_after_a_restart_and_the_last_ack_empties_the_log() -> None:
    base = RamFlash()
    boot_and_record(base, 300)
    tel = Telemetry(base, 16)
    tel.unsent()
    assert tel.acknowledge(120) == 120 and tel.acknowledge(120) == 0 and tel.acknowledge(100) == 0
    state = AckState.decode(base.read(TELEMETRY_ACK))
    assert state.seq == 120 and 0 < state.offset < base.size(TELEMETRY_LOG)
    probe = ProbeFlash(base)
    again = Telemetry(probe, 16)  # a restart: only the unacknowledged end of the log is read
    probe.reset_counts()
    assert [r["seq"] for r in again.unsent()] == list(range(121, 301))
    assert probe.read_bytes[TELEMETRY_LOG] == base.size(TELEMETRY_LOG) - state.offset + 1
    assert again.acknowledge(300) == 180 and base.read(TELEMETRY_LOG) == b"" and AckState.decode(base.read(TELEMETRY_ACK)).gen == 1
    later = boot_and_record(base, 2)
    assert [r["seq"] for r in later.unsent()] == [301, 302]


def test_a_long_acknowledged_prefix_is_dropped_by_copying_the_rest(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(telemetry_mod, "COMPACT_BYTES", 4096)
    base = RamFlash()
    boot_and_record(base, 100)
    probe = ProbeFlash(base)
    tel = Telemetry(probe, 16)
    tel.unsent()
    probe.reset_counts()
    for up_to in range(10, 61, 10):
        tel.acknowledge(up_to)
    assert probe.writes[TELEMETRY_LOG] == 1  # once the acknowledged half outweighed the rest
    first = log_seqs(base)[0]
    assert 10 < first <= 61 and log_seqs(base) == list(range(first, 101))  # the acknowledged head is gone
    assert [r["seq"] for r in Telemetry(base, 16).unsent()] == list(range(61, 101))
    assert tel.acknowledge(70) == 10 and [r["seq"] for r in tel.unsent()] == list(range(71, 101))


def test_an_index_of_a_changed_log_is_rebuilt() -> None:
    base = RamFlash()
    firmware = boot_and_record(base, 20)
    link = Telemetry(base, 16)
    link.unsent()
    for i in range(5):  # the firmware flushes more after the link indexed the log
        firmware.record(step(i))
    firmware.flush()
    assert link.acknowledge(25) == 25 and base.read(TELEMETRY_LOG) == b""
    other = Telemetry(base, 16)
    other.unsent()
    boot_and_record(base, 4)  # seq 26–29
    assert other.acknowledge(27) == 2 and [r["seq"] for r in link.unsent()] == [28, 29]


def test_an_offset_that_is_not_a_line_start_is_not_trusted() -> None:
    base = RamFlash()
    boot_and_record(base, 10)
    base.write(TELEMETRY_ACK, AckState(seq=3, offset=5, gen=0).encode())  # inside the first line
    assert [r["seq"] for r in Telemetry(base, 16).unsent()] == list(range(4, 11))
    base.write(TELEMETRY_ACK, b"not json")  # unreadable: nothing acknowledged, the dock drops what it has
    assert len(Telemetry(base, 16).unsent()) == 10


def test_a_power_cut_during_an_acknowledgement_loses_nothing_and_brings_nothing_back(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(telemetry_mod, "COMPACT_BYTES", 2048)
    for last in (40, 60):  # 40: a copy of the rest (the prefix outweighs it); 60: everything, the log emptied
        for cut_at in (1, 2, 3):  # the acknowledgement state, then the log; 3: no cut
            base = RamFlash()
            boot_and_record(base, 60)
            tel = Telemetry(base, 16)
            tel.unsent()
            assert tel.acknowledge(20) == 20 and AckState.decode(base.read(TELEMETRY_ACK)).offset > 0  # an offset only
            tel.flash = probe = ProbeFlash(base, cut_at=cut_at)
            try:
                assert tel.acknowledge(last) == last - 20
            except PowerCut:
                assert cut_at < 3
            assert probe.changes == min(cut_at, 2)  # both cases rewrite the log: two changes
            left = [r["seq"] for r in Telemetry(base, 16).unsent()]
            assert left == list(range(21 if cut_at == 1 else last + 1, 61)), (last, cut_at, left)
