"""Power cuts at every write of the wheelchair's flash: an image transfer, a test boot, a confirm and two
telemetry uploads, each trial cut at one random flash operation. Counted: chairs left without a verified
runnable actor (*bricked*), anti-rollback floors that went down (*rollbacks*), telemetry records lost or
stored twice / with other content at the dock. All should be 0.

A trial is one wheelchair on an emulated flash (:class:`CutFlash` over a RAM one) and one dock store (SQLite
in memory). The chair's own code does every write, in its own order — :class:`~firmware_sim.link.ImageReceiver`
(chunks, progress, the candidate), :class:`~firmware_sim.bootloader.Bootloader` (boot record, slots, test boot,
confirm) and :class:`~firmware_sim.tasks.telemetry.Telemetry` (records, counters, acknowledgements) — driven
as :class:`~firmware_sim.link.DockClient` drives them in a docking, with the dock's commit before each
acknowledgement (the link itself is measured under cuts by ``benchmarks/link_reliability.py``). The scenario:

1. a session's records flushed to flash, uploaded in batches (store, then acknowledge);
2. image v2 (the chair runs v1) received in chunks and installed as the candidate, test boot requested;
3. the boot (test boot of v2), the self-check's confirm;
4. another session's records, uploaded.

The restart after a cut is a boot (a test boot if one was requested, confirmed by a clean session).

Operation ``k`` (drawn uniformly over the scenario's write / append / truncate / delete operations) loses the
power: a write or a delete either happened or did not (``DirectoryFlash`` writes a temporary file, fsyncs and
renames it), an append may leave any prefix of its bytes (a torn tail), a truncate happened or not. Then the
chair restarts from what the flash holds: the boot must run a verified image, the floor must not be below
the highest it had reached; then the rest of the scenario runs again from the chair's state (resuming the
upload, the transfer, the test) without cuts, and at the end the dock must hold every record that reached the
flash exactly once, with its content, and v2 must be the active image.

Usage: ``python benchmarks/power_cut.py [--cuts N] [--records R] [--seed S] [--results
benchmarks/results/power_cut.json]`` (defaults 10 000 cuts, 60 records a session). The test suite runs it
with a few hundred cuts (``tests/test_power_cut.py``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import random
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.link_reliability import PROFILE, signed_image  # noqa: E402
from benchmarks.record import add_results_argument, write_result  # noqa: E402
from dock.station.store import Store  # noqa: E402
from firmware_sim.bootloader import Bootloader, Pending, Slot  # noqa: E402
from firmware_sim.flash import Flash, RamFlash  # noqa: E402
from firmware_sim.link import ImageReceiver, batches  # noqa: E402
from firmware_sim.tasks.telemetry import RLStepRecord, Telemetry  # noqa: E402
from neuromorphic_coproc import ImageVersion, SigningKey  # noqa: E402

CHUNK = 700
BATCH = 25


class PowerCut(Exception):
    """The power went at this flash operation."""


class CutFlash(Flash):
    """A flash whose ``cut_at``-th mutating operation (from 0) loses the power (module docstring)."""

    def __init__(self, inner: RamFlash, cut_at: int | None, rng: random.Random) -> None:
        self.inner, self.cut_at, self.rng, self.ops = inner, cut_at, rng, 0

    def _op(self, apply, torn=None) -> None:
        n, self.ops = self.ops, self.ops + 1
        if n != self.cut_at:
            apply()
            return
        how = self.rng.random()
        if torn is not None and how < 0.5:
            torn()
        elif how < 0.75:
            apply()
        raise PowerCut(n)

    def read(self, name: str, offset: int = 0) -> bytes | None:
        return self.inner.read(name, offset)

    def size(self, name: str) -> int | None:
        return self.inner.size(name)

    def write(self, name: str, data: bytes) -> None:
        self._op(lambda: self.inner.write(name, data))

    def append(self, name: str, data: bytes) -> None:
        cut = self.rng.randrange(0, len(data) + 1)
        self._op(lambda: self.inner.append(name, data), lambda: self.inner.append(name, data[:cut]))

    def truncate(self, name: str, size: int) -> None:
        self._op(lambda: self.inner.truncate(name, size))

    def delete(self, name: str) -> None:
        self._op(lambda: self.inner.delete(name))

    @property
    def persistent(self) -> bool:
        return True


@dataclass
class Counts:
    cuts: int = 0
    bricked: int = 0
    rollbacks: int = 0
    rows_lost: int = 0
    rows_duplicated: int = 0
    rows_mismatched: int = 0
    rows_refused: int = 0
    final_state_wrong: int = 0
    ops_per_scenario: int = 0
    errors: list[str] = field(default_factory=list)

    @property
    def bad(self) -> int:
        return (self.bricked + self.rollbacks + self.rows_lost + self.rows_duplicated + self.rows_mismatched
                + self.rows_refused + self.final_state_wrong)

    def note(self, what: str) -> None:
        if len(self.errors) < 20:
            self.errors.append(what)


class Chair:
    """The scenario's steps on one flash (each step idempotent from whatever state the flash holds)."""

    def __init__(self, flash: Flash, keys: list[bytes], store: Store, docking: int, image: bytes, records: int,
                 rng: random.Random, flushed: dict[tuple[int, int], dict[str, Any]]) -> None:
        self.flash, self.keys, self.store, self.docking = flash, keys, store, docking
        self.flushed = flushed  # every record whose flush returned: durable, so the dock must end up with it
        self.image, self.sha = image, hashlib.sha256(image).hexdigest()
        self.records, self.rng = records, rng

    def session(self, tag: int) -> None:
        tel = Telemetry(self.flash, ram_records=100_000)
        for step in range(self.records):
            tel.record(RLStepRecord(t_us=1000 * (step + 1), repetition=tag, step=step, obs=(0.1 * step, 0.0, 0.0, 0.0, 0.0),
                                    action=(float(step),), command=(1, 1000 + step), force_top_n=1.0, force_bottom_n=0.0,
                                    angle_deg=0.1 * step, latency_us=100.0, spikes=step, time_steps=6, energy_uj=0.1,
                                    response_us=200))
        pending = list(tel.ram)
        tel.flush()
        self.flushed.update({(r["session"], r["seq"]): r for r in pending})

    def upload(self) -> None:
        tel = Telemetry(self.flash, ram_records=16)
        for batch in batches([r if "session" in r else {**r, "session": 0} for r in tel.unsent()], BATCH):
            self.store.store_telemetry("chair", self.docking, batch)  # committed at the dock ...
            tel.acknowledge(batch[-1]["seq"])  # ... before the chair erases it

    def transfer(self) -> None:
        bl = Bootloader(self.flash, self.keys, PROFILE)
        receiver = ImageReceiver(self.flash, bl)
        reply = receiver.offer(self.sha, len(self.image), "2.0.0")
        while reply.outcome is None:
            reply = receiver.chunk(self.sha, reply.offset, self.image[reply.offset:reply.offset + CHUNK])

    def test_and_confirm(self) -> None:
        bl = Bootloader(self.flash, self.keys, PROFILE)
        result = bl.boot()
        if result.testing and result.data == self.image:
            bl.confirm()


def _trial(rng: random.Random, key: SigningKey, v1: bytes, v2: bytes, records: int, cut_at: int | None,
           counts: Counts, chair_cls: type[Chair] = Chair) -> int:
    """One trial cut at operation ``cut_at`` (None: no cut); returns the operations the scenario made."""
    base = RamFlash()
    keys = [key.public_key]
    Bootloader(base, keys, PROFILE).provision(v1)
    store = Store(":memory:", durable=False)
    store.add_device("chair", b"k" * 32)
    docking = store.begin_docking("chair", "bench")
    flash = CutFlash(base, cut_at, rng)
    flushed: dict[tuple[int, int], dict[str, Any]] = {}
    chair = chair_cls(flash, keys, store, docking, v2, records, rng, flushed)
    steps = [lambda: chair.session(1), chair.upload, chair.transfer, chair.test_and_confirm,
             lambda: chair.session(2), chair.upload]
    floor = Bootloader(base, keys, PROFILE).floor
    done = 0
    cut = False
    try:
        for step in steps:
            step()
            done += 1
            floor = max(floor, Bootloader(base, keys, PROFILE).floor)
    except PowerCut:
        cut = True
    ops = flash.ops
    if cut:
        counts.cuts += 1
        durable = {(r["session"], r["seq"]): r for r in Telemetry(base, 16).unsent()}  # what the flash still holds
        boot = Bootloader(base, keys, PROFILE)
        result = boot.boot()
        if result.data is None or result.image is None:
            counts.bricked += 1
            counts.note(f"cut at op {cut_at} (step {done}): no runnable actor: {result.reason}")
            store.close()
            return ops
        if Bootloader(base, keys, PROFILE).floor < floor:
            counts.rollbacks += 1
            counts.note(f"cut at op {cut_at}: floor {Bootloader(base, keys, PROFILE).floor} below {floor}")
        if result.testing:  # the restart test-boots a candidate the cut left requested: its session confirms it
            boot.confirm()
        # the chair carries on from its state: the upload, the transfer (resumed, or the candidate tested again
        # after a reverted test boot, as a re-queued job would), the test, the second session unless the cut
        # fell in it or after it (records still in RAM are gone with the power), the last upload
        resumed = chair_cls(base, keys, store, docking, v2, records, rng, flushed)
        for step in [resumed.upload, resumed.transfer, resumed.test_and_confirm,
                     *([lambda: resumed.session(2)] if done < 4 else []), resumed.upload]:
            step()
    else:
        durable = {}
    durable.update(flushed)
    # the dock must hold every record that reached the flash, once, with its content
    stored = {(r["session"], r["seq"]): r for r in store.telemetry("chair")}
    keys_list = store.telemetry_keys("chair")
    if len(keys_list) != len(set(keys_list)):
        counts.rows_duplicated += len(keys_list) - len(set(keys_list))
    for key_, rec in durable.items():
        row = stored.get(key_)
        if row is None:
            counts.rows_lost += 1
            counts.note(f"cut at op {cut_at}: record {key_} lost")
        elif row["spikes"] != rec["spikes"] or row["step"] != rec["step"]:
            counts.rows_mismatched += 1
    refused = store.refused_telemetry("chair")
    counts.rows_refused += len(refused)
    if refused:
        counts.note(f"cut at op {cut_at}: {refused[0]['reason']}")
    bl = Bootloader(base, keys, PROFILE)
    if bl.slot_image(Slot.ACTIVE) != v2 or bl.floor != ImageVersion(2, 0, 0) or Telemetry(base, 16).unsent():
        counts.final_state_wrong += 1
        counts.note(f"cut at op {cut_at}: final state: active v2 {bl.slot_image(Slot.ACTIVE) == v2}, "
                    f"{len(stored)} rows, {len(Telemetry(base, 16).unsent())} unsent")
    store.close()
    return ops


def run(cuts: int, records: int, seed: int, chair_cls: type[Chair] = Chair) -> Counts:
    """``cuts`` trials (``chair_cls``: the scenario's steps, replaceable to check that a wrong order is caught)."""
    rng = random.Random(seed)
    key = SigningKey.generate()
    v1, v2 = signed_image(key, ImageVersion(1, 0, 0), 1), signed_image(key, ImageVersion(2, 0, 0), 2)
    counts = Counts()
    clean = Counts()
    counts.ops_per_scenario = _trial(rng, key, v1, v2, records, None, clean, chair_cls)  # operations to cut among
    if clean.bad:
        raise AssertionError(f"the scenario fails without a cut: {clean.errors}")
    for _ in range(cuts):
        _trial(rng, key, v1, v2, records, rng.randrange(counts.ops_per_scenario), counts, chair_cls)
    return counts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cuts", type=int, default=10_000, help="trials, each cut at one random flash operation (default 10000)")
    ap.add_argument("--records", type=int, default=60, help="telemetry records per session (default 60)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the cut points (default 1)")
    add_results_argument(ap, "power_cut.json")
    args = ap.parse_args(argv)
    if args.cuts < 1 or not 1 <= args.records <= 10_000 or args.seed < 0:
        print("power_cut.py: error: --cuts ≥ 1, --records in [1, 10000], --seed ≥ 0", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    counts = run(args.cuts, args.records, args.seed)
    figures: dict[str, Any] = {**asdict(counts), "records_per_session": args.records, "wall_s": time.perf_counter() - t0}
    print(json.dumps(figures, indent=2))
    write_result(args.results, "benchmarks/power_cut.py", figures, argv)
    return 0 if counts.bad == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
