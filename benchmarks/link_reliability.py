"""Reliability of the dock link under cuts: telemetry rows lost / duplicated, unverified images made active,
wheelchairs left without a runnable actor. All counts should be 0.

One dock (a real :class:`dock.station.server.DockServer` on loopback, SQLite store in a temporary directory) serves
every trial through a cutting proxy. A trial is one wheelchair (its own device id and emulated flash) with

* an active image A (version 1.0.0) and a queued image B (1.1.0), both signed by a key it trusts;
* 1–3 sessions of 20–200 telemetry records in its flash (written with the firmware's own ``Telemetry``);
* ``--cuts`` dockings each cut after a random number of bytes (both directions counted), each by a freshly
  built client and bootloader on the same flash (the wheelchair restarted). Before each, the bytes the
  docking would still move are estimated from the wheelchair's state (unsent records, image bytes not yet
  received); half the cut points are uniform over all of them, half over the image transfer's share (15 %
  of them reach 10 % past the estimate, into the last frames), so cuts land in the handshake, telemetry
  batches, acknowledgements, image chunks, the image result, mid-frame and between frames. A docking the cut point lies beyond completes and is not counted as a cut; a trial stops cutting
  when nothing is left to transfer;
* then one docking without a cut.

After every cut: the active slot still holds A; booting a copy of the flash runs A, or B in test mode only
if B was fully received and verified (anything else is an *unverified image active*; no runnable image is
a *stop not by design*); every record is either stored at the dock or still unsent in the flash (else
*lost*), the dock holds no (session, seq) twice (else *duplicated*) and each stored row equals the record
sent. After the final docking: every record at the dock exactly once, none left unsent, B the candidate
with a test boot pending.

Usage: ``python benchmarks/link_reliability.py [--trials N] [--cuts K] [--seed S] [--flash ram|dir]
[--results benchmarks/results/link_reliability.json]`` (defaults: 300 trials, up to 4 cuts each; a trial
stops cutting once a docking went through, so the run makes about 1000 cuts).
The test suite runs the same code with fewer trials (``tests/test_link_reliability.py``).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import hashlib
import json
import logging
import random
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from benchmarks.record import add_results_argument, write_result  # noqa: E402
from dock.station.server import DockServer, ServerConfig  # noqa: E402
from dock.station.store import JobState, Store  # noqa: E402
from rehab_link import IDENTITY_BLOB, Identity, LinkError, Timeouts, new_secret  # noqa: E402
from firmware_sim.bootloader import Bootloader, Pending, Slot  # noqa: E402
from rehab_link.flash_layout import BOOT_RECORDS, SLOT_ACTIVE, SLOT_CANDIDATE  # noqa: E402
from firmware_sim.flash import DirectoryFlash, Flash, RamFlash  # noqa: E402
from firmware_sim.link import DockClient, DockReport  # noqa: E402
from firmware_sim.tasks.telemetry import RLStepRecord, Telemetry  # noqa: E402
from neuromorphic_coproc import (  # noqa: E402
    ImageVersion,
    NeuronKind,
    Quantisation,
    SigningKey,
    SpikingActorSpec,
    build_image,
    load_profile,
)

PROFILE = load_profile("loihi")
#: Short timeouts: a cut closes both ends at once, nothing here waits on a timeout to pass.
TIMEOUTS = Timeouts(connect_s=5.0, handshake_s=5.0, frame_s=5.0, idle_s=10.0, write_s=5.0, keepalive_s=2.0, session_s=60.0)


def signed_image(key: SigningKey, version: ImageVersion, seed: int, hidden: tuple[int, ...] = (24, 24)) -> bytes:
    """A small signed SLeaky image for the KENV observation / action sizes."""
    spec = SpikingActorSpec.random(5, 1, hidden, seed=seed, neuron=NeuronKind.SLEAKY, T=8, tau=3)
    spec = spec.replace(metadata={"env": "NeuRehab/Kinematic-v0"})
    calibration = np.random.default_rng(seed).uniform(-1, 1, size=(64, 5)).astype(np.float32)
    return build_image(spec, Quantisation.INT8, key, version=version, calibration=calibration)


def write_sessions(flash: Flash, rng: random.Random, sessions: int, per_session: tuple[int, int]) -> list[dict[str, Any]]:
    """Record telemetry as the firmware does (one ``Telemetry`` per boot) and return the records in flash."""
    for _ in range(sessions):
        tel = Telemetry(flash, ram_records=100_000)
        for step in range(rng.randint(*per_session)):
            tel.record(RLStepRecord(
                t_us=10_000 * (step + 1), repetition=1 + step // 100, step=step % 100,
                obs=tuple(round(rng.uniform(-1, 1), 6) for _ in range(5)), action=(round(rng.uniform(-60, 60), 4),),
                command=(1, rng.randint(1000, 60000)), force_top_n=round(rng.uniform(0, 20), 3),
                force_bottom_n=round(rng.uniform(0, 5), 3), angle_deg=round(step * 0.12, 3),
                latency_us=round(rng.uniform(50, 260), 2), spikes=rng.randint(0, 1000), time_steps=6,
                energy_uj=round(rng.uniform(0.1, 2), 4), response_us=rng.randint(100, 400)))
        tel.flush()
    return Telemetry(flash, ram_records=16).unsent()


class CutProxy:
    """A loopback TCP proxy to the dock that closes a connection after ``budget`` bytes (both directions), and
    can flip one byte of what the dock sends (``flip``: its offset in the dock → wheelchair stream)."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        self.budget: int | None = None
        self.flip: int | None = None
        self.forwarded = 0
        self.downstream = 0
        self.cut = False
        self._server: asyncio.base_events.Server | None = None

    async def start(self) -> int:
        self._server = await asyncio.start_server(self._serve, "127.0.0.1", 0)
        return int(self._server.sockets[0].getsockname()[1])

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()

    def arm(self, budget: int | None, flip: int | None = None) -> None:
        self.budget, self.flip, self.forwarded, self.downstream, self.cut = budget, flip, 0, 0, False

    async def _serve(self, c_reader: asyncio.StreamReader, c_writer: asyncio.StreamWriter) -> None:
        d_reader, d_writer = await asyncio.open_connection(*self.target)
        done = asyncio.Event()

        async def pump(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, downstream: bool) -> None:
            with contextlib.suppress(ConnectionError, OSError):
                while not done.is_set():
                    data = await reader.read(65536)
                    if not data:
                        break
                    if self.budget is not None and self.forwarded + len(data) >= self.budget:
                        data = data[: max(0, self.budget - self.forwarded)]
                        self.cut = True
                        done.set()
                    if downstream and self.flip is not None and self.downstream <= self.flip < self.downstream + len(data):
                        i = self.flip - self.downstream
                        data = data[:i] + bytes([data[i] ^ 0x01]) + data[i + 1:]
                    self.forwarded += len(data)
                    if downstream:
                        self.downstream += len(data)
                    writer.write(data)
                    await writer.drain()
            done.set()

        tasks = [asyncio.create_task(pump(c_reader, d_writer, False)), asyncio.create_task(pump(d_reader, c_writer, True))]
        await done.wait()
        for w in (c_writer, d_writer):
            if self.cut:
                w.transport.abort()  # the cable is pulled: no orderly shutdown, bytes in flight are lost
            else:
                w.close()
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)


@dataclass
class Counts:
    """What the run measured (see the module docstring); ``*_errors`` list the first few failures."""

    trials: int = 0
    cut_attempts: int = 0
    cuts: int = 0
    cuts_by_phase: dict[str, int] = field(default_factory=dict)
    resumed_uploads: int = 0
    dockings_completed: int = 0
    telemetry_records: int = 0
    rows_lost: int = 0
    rows_duplicated: int = 0
    rows_mismatched: int = 0
    unverified_active: int = 0
    stops_not_by_design: int = 0
    previous_actor_replaced: int = 0
    final_state_wrong: int = 0
    errors: list[str] = field(default_factory=list)
    seconds: float = 0.0

    def bad(self) -> int:
        return (self.rows_lost + self.rows_duplicated + self.rows_mismatched + self.unverified_active
                + self.stops_not_by_design + self.previous_actor_replaced + self.final_state_wrong)

    def note(self, what: str) -> None:
        if len(self.errors) < 20:
            self.errors.append(what)


def _snapshot(flash: Flash) -> RamFlash:
    copy = RamFlash()
    for name in (SLOT_ACTIVE, SLOT_CANDIDATE, *BOOT_RECORDS):
        data = flash.read(name)
        if data is not None:
            copy.write(name, data)
    return copy


def _remaining_bytes(flash: Flash, image: bytes, chunk_size: int) -> tuple[int, int] | None:
    """Estimated bytes a whole docking would still move from this state: (handshake + telemetry, image);
    None when nothing is left (all telemetry acknowledged, the image installed)."""
    unsent = Telemetry(flash, ram_records=16).unsent()
    telemetry = sum(len(json.dumps(r, separators=(",", ":"))) + 1 for r in unsent) + 700
    bl = Bootloader(_snapshot(flash), [], None)
    installed = bl.slot_image(Slot.CANDIDATE) == image and bl.pending is Pending.TEST
    meta = flash.read("link-rx.json")
    offset = json.loads(meta)["offset"] if meta else 0
    left = 0 if installed else len(image) - offset + 250 * ((len(image) - offset) // chunk_size + 1)
    if not unsent and installed:
        return None
    return telemetry, left


def _phase(report: DockReport) -> str:
    """Where a cut landed, from how far the wheelchair's side got."""
    if report.docking_id < 0:
        return "handshake"
    if report.image_sha256 is None:
        return "status and telemetry"
    return "image transfer" if report.image_outcome is None else "after the image result"


async def run(trials: int, cuts: int, seed: int, workdir: Path, flash_kind: str = "ram",
              records: tuple[int, int] = (20, 200), chunk_size: int = 512) -> Counts:
    """Run the trials (module docstring); returns the counts."""
    t0 = time.perf_counter()
    counts = Counts()
    key = SigningKey.generate()
    img_a = signed_image(key, ImageVersion(1, 0, 0), seed=1)
    img_b = signed_image(key, ImageVersion(1, 1, 0), seed=2)
    sha_b = hashlib.sha256(img_b).hexdigest()
    store = Store(workdir / "dock.db", durable=False)
    store.add_image(sha_b, img_b, "1.1.0", "bench")
    server = DockServer(store, ServerConfig(port=0, chunk_size=chunk_size, timeouts=TIMEOUTS))
    proxy = CutProxy(await server.start())
    port = await proxy.start()
    try:
        for trial in range(trials):
            rng = random.Random(seed * 1_000_003 + trial)
            counts.trials += 1
            device = f"chair-{seed}-{trial}"
            flash: Flash = DirectoryFlash(workdir / device) if flash_kind == "dir" else RamFlash()
            identity = Identity(device, new_secret())
            store.add_device(device, identity.secret)
            flash.write(IDENTITY_BLOB, identity.to_json())
            Bootloader(flash, [key.public_key], PROFILE).provision(img_a)
            sent = {(r["session"], r["seq"]): r for r in write_sessions(flash, rng, rng.randint(1, 3), records)}
            counts.telemetry_records += len(sent)
            store.queue_flash(device, sha_b)
            done = 0
            while done < cuts:
                remaining = _remaining_bytes(flash, img_b, chunk_size)
                if remaining is None:
                    break  # everything went through already: nothing left to cut
                telemetry_bytes, image_bytes = remaining
                counts.cut_attempts += 1
                # Half the cuts anywhere in the docking, half inside the image transfer (a smaller share of
                # the bytes than the telemetry, and the part where a cut could leave a bad image).
                lo = 1 if rng.random() < 0.5 or not image_bytes else telemetry_bytes
                hi = telemetry_bytes + image_bytes
                if rng.random() < 0.15:  # sometimes past the estimate: the last frames (result, BYE) and no cut at all
                    hi = int(hi * 1.1) + 300
                proxy.arm(rng.randint(lo, hi))
                client = DockClient(flash, Bootloader(flash, [key.public_key], PROFILE), timeouts=TIMEOUTS,
                                    batch_records=rng.choice((32, 128, 500)))
                report = DockReport()
                try:
                    await client.dock("127.0.0.1", port, report)
                    counts.dockings_completed += 1
                except LinkError:
                    pass
                if proxy.cut:
                    done += 1
                    counts.cuts += 1
                    phase = _phase(report)
                    counts.cuts_by_phase[phase] = counts.cuts_by_phase.get(phase, 0) + 1
                _check(counts, store, device, flash, key, img_a, img_b, sent, final=False)
            proxy.arm(None)
            client = DockClient(flash, Bootloader(flash, [key.public_key], PROFILE), timeouts=TIMEOUTS)
            try:
                report = await client.dock("127.0.0.1", port)
                counts.dockings_completed += 1
                if report.resumed_from:
                    counts.resumed_uploads += 1
            except LinkError as exc:
                counts.final_state_wrong += 1
                counts.note(f"{device}: final docking failed: {exc}")
            _check(counts, store, device, flash, key, img_a, img_b, sent, final=True)
    finally:
        await proxy.close()
        await server.close()
        store.close()
    counts.seconds = time.perf_counter() - t0
    return counts


def _check(counts: Counts, store: Store, device: str, flash: Flash, key: SigningKey, img_a: bytes, img_b: bytes,
           sent: dict[tuple[int, int], dict[str, Any]], *, final: bool) -> None:
    bl = Bootloader(flash, [key.public_key], PROFILE)
    if bl.slot_image(Slot.ACTIVE) != img_a:
        counts.previous_actor_replaced += 1
        counts.note(f"{device}: the active slot changed")
    boot = Bootloader(_snapshot(flash), [key.public_key], PROFILE).boot()
    if boot.data is None:
        counts.stops_not_by_design += 1
        counts.note(f"{device}: nothing runnable: {boot.reason}")
    elif not (boot.data == img_a and boot.slot is Slot.ACTIVE) and not (boot.data == img_b and boot.testing):
        counts.unverified_active += 1
        counts.note(f"{device}: booted {boot.slot.value} {hashlib.sha256(boot.data).hexdigest()[:12]}")
    rows = list(store.telemetry(device))
    keys = [(r["session"], r["seq"]) for r in rows]
    counts.rows_duplicated += len(keys) - len(set(keys))
    unsent = {(r.get("session", 0), r["seq"]) for r in Telemetry(flash, ram_records=16).unsent()}
    lost = set(sent) - set(keys) - unsent
    counts.rows_lost += len(lost)
    if lost:
        counts.note(f"{device}: {len(lost)} records lost")
    for r in rows:
        original = sent.get((r["session"], r["seq"]))
        if original is None or r["t_us"] != original["t_us"] or r["spikes"] != original["spikes"] \
                or json.loads(r["obs"]) != list(original["obs"]):
            counts.rows_mismatched += 1
    if final:
        jobs = store.jobs(device)
        ok = (set(keys) == set(sent) and not unsent and bl.slot_image(Slot.CANDIDATE) == img_b
              and bl.pending is Pending.TEST and jobs and jobs[-1].state is JobState.INSTALLED)
        if not ok:
            counts.final_state_wrong += 1
            counts.note(f"{device}: final state: {len(keys)}/{len(sent)} rows, {len(unsent)} unsent, "
                        f"pending {bl.pending.value}, job {jobs[-1].state.value if jobs else None}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=300, help="wheelchairs (default 300)")
    ap.add_argument("--cuts", type=int, default=4, help="cut dockings per wheelchair before the clean one (default 4)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the cut points and telemetry (default 0)")
    ap.add_argument("--flash", choices=["ram", "dir"], default="ram", help="emulated flash: RAM or a state directory (default ram)")
    add_results_argument(ap, "link_reliability.json")
    args = ap.parse_args(argv)
    if args.trials < 1 or args.cuts < 1:
        print("link_reliability.py: error: --trials and --cuts must be at least 1", file=sys.stderr)
        return 2
    logging.getLogger("neurehab.dock").setLevel(logging.ERROR)  # thousands of expected "peer closed" warnings
    with tempfile.TemporaryDirectory(prefix="neurehab-link-") as tmp:
        counts = asyncio.run(run(args.trials, args.cuts, args.seed, Path(tmp), args.flash))
    figures = asdict(counts)
    print(json.dumps(figures, indent=2))
    write_result(args.results, "benchmarks/link_reliability.py", figures, argv)
    return 0 if counts.bad() == 0 and counts.cuts >= 1 else 1


if __name__ == "__main__":
    raise SystemExit(main())
