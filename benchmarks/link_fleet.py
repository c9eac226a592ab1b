"""A clinic's fleet docking at once: ``--wheelchairs`` emulated wheelchairs connect to one ``neurehab dock
serve`` process on loopback at the same moment, each uploading a session of ``--records`` telemetry records
and receiving a queued image.

Measured: docking time per wheelchair (connect to BYE, wall clock, p50 / p99 / max), the whole run, and the
server's peak resident memory (``VmHWM`` of its process, from ``/proc``). Checked: every record stored
exactly once, every image installed as the wheelchair's candidate, no docking failed (so none starved).
The server runs in its own process with its durable store (``synchronous=FULL``); the wheelchairs run in
this one, each with RAM flash.

Usage: ``python benchmarks/link_fleet.py [--wheelchairs N] [--records R] [--results
benchmarks/results/link_fleet.json]`` (defaults 100 and 300).
"""

from __future__ import annotations

import argparse
import asyncio
import hashlib
import json
import random
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.link_reliability import PROFILE, signed_image, write_sessions  # noqa: E402
from benchmarks.record import add_results_argument, write_result  # noqa: E402
from dock.station.store import JobState, Store  # noqa: E402
from rehab_link import IDENTITY_BLOB, Identity, LinkError, Timeouts, new_secret  # noqa: E402
from firmware_sim.bootloader import Bootloader, Pending, Slot  # noqa: E402
from firmware_sim.flash import RamFlash  # noqa: E402
from firmware_sim.link import DockClient  # noqa: E402
from firmware_sim.tasks.telemetry import Telemetry  # noqa: E402
from neuromorphic_coproc import ImageVersion, SigningKey  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _peak_rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _percentile(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, max(0, round(q * (len(xs) - 1))))]


async def _fleet(port: int, flashes: list[RamFlash], key: SigningKey) -> tuple[list[float], list[str]]:
    timeouts = Timeouts(connect_s=30, handshake_s=60, idle_s=60, frame_s=30, session_s=300)
    times: list[float] = []
    errors: list[str] = []

    async def one(flash: RamFlash) -> None:
        client = DockClient(flash, Bootloader(flash, [key.public_key], PROFILE), timeouts=timeouts)
        t0 = time.perf_counter()
        try:
            await client.dock("127.0.0.1", port)
            times.append(time.perf_counter() - t0)
        except LinkError as exc:
            errors.append(f"{client.identity.device_id}: {exc}")

    await asyncio.gather(*(one(f) for f in flashes))
    return times, errors


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--wheelchairs", type=int, default=100, help="wheelchairs docking at once (default 100)")
    ap.add_argument("--records", type=int, default=300, help="telemetry records each uploads (default 300)")
    add_results_argument(ap, "link_fleet.json")
    args = ap.parse_args(argv)
    if args.wheelchairs < 1 or args.records < 1:
        print("link_fleet.py: error: --wheelchairs and --records must be at least 1", file=sys.stderr)
        return 2
    key = SigningKey.generate()
    img_a, img_b = signed_image(key, ImageVersion(1, 0, 0), 1), signed_image(key, ImageVersion(1, 1, 0), 2)
    sha_b = hashlib.sha256(img_b).hexdigest()
    with tempfile.TemporaryDirectory(prefix="neurehab-fleet-") as tmp:
        db = Path(tmp) / "dock.db"
        flashes: list[RamFlash] = []
        with Store(db) as store:
            store.add_image(sha_b, img_b, "1.1.0", "bench")
            for i in range(args.wheelchairs):
                ident = Identity(f"chair-{i:04d}", new_secret())
                store.add_device(ident.device_id, ident.secret)
                store.queue_flash(ident.device_id, sha_b)
                flash = RamFlash()
                flash.write(IDENTITY_BLOB, ident.to_json())
                Bootloader(flash, [key.public_key], PROFILE).provision(img_a)
                write_sessions(flash, random.Random(i), 1, (args.records, args.records))
                flashes.append(flash)
        server = subprocess.Popen([sys.executable, "-m", "neurehab", "dock", "serve", "--db", str(db), "--listen",
                                   "127.0.0.1:0", "--quiet", "--max-connections", str(args.wheelchairs + 16),
                                   # every wheelchair here shares loopback's one address and they all knock at once
                                   "--max-preauth", str(args.wheelchairs + 16),
                                   "--max-preauth-per-peer", str(args.wheelchairs + 16), "--preauth-timeout", "60"],
                                  cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            line = server.stdout.readline() if server.stdout else ""
            if "listening on" not in line:
                print(f"link_fleet.py: error: the dock did not start: {line.strip()}", file=sys.stderr)
                return 1
            port = int(line.split("listening on ")[1].split()[0].rsplit(":", 1)[1])
            rss_idle = _peak_rss_kib(server.pid)
            t0 = time.perf_counter()
            times, errors = asyncio.run(_fleet(port, flashes, key))
            wall = time.perf_counter() - t0
            rss_peak = _peak_rss_kib(server.pid)
        finally:
            server.terminate()
            server.communicate(timeout=60)
        with Store(db, create=False) as store:
            rows = store.db.execute("SELECT count(*), count(DISTINCT device_id || ':' || session || ':' || seq) FROM telemetry").fetchone()
            installed = sum(1 for j in store.jobs() if j.state is JobState.INSTALLED)
    candidates = sum(1 for f in flashes if Bootloader(f, [key.public_key], PROFILE).slot_image(Slot.CANDIDATE) == img_b
                     and Bootloader(f, [key.public_key], PROFILE).pending is Pending.TEST)
    unsent = sum(len(Telemetry(f, 16).unsent()) for f in flashes)
    figures = {
        "wheelchairs": args.wheelchairs, "records_each": args.records, "image_bytes": len(img_b),
        "dockings_completed": len(times), "dockings_failed": len(errors), "errors": errors[:10],
        "rows_expected": args.wheelchairs * args.records, "rows_stored": rows[0], "rows_distinct": rows[1],
        "rows_left_unsent": unsent, "images_installed": installed, "candidates_ready": candidates,
        "docking_s": {"p50": _percentile(times, 0.5), "p99": _percentile(times, 0.99), "max": max(times, default=0.0),
                      "mean": statistics.fmean(times) if times else None},
        "wall_s": wall, "server_peak_rss_mib": rss_peak / 1024 if rss_peak else None,
        "server_idle_rss_mib": rss_idle / 1024 if rss_idle else None,
    }
    print(json.dumps(figures, indent=2))
    write_result(args.results, "benchmarks/link_fleet.py", figures, argv)
    ok = (not errors and rows[0] == rows[1] == figures["rows_expected"] and unsent == 0
          and installed == candidates == args.wheelchairs)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
