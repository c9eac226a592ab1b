"""``neurehab dock …``: the docking station's link commands (server, devices, sessions, telemetry, flashing).

Usage::

    neurehab dock serve --db FILE|postgresql://… [--listen HOST:PORT] [--chunk-size N] [--exit-after N]
                        [--max-connections N] [--max-preauth N] [--max-preauth-per-peer N] [--preauth-timeout S]
                        [--http HOST:PORT [--http-token TOKEN]]
    neurehab dock add-device --db FILE --id ID (--state-dir DIR | --identity-out FILE) [--label TEXT] [--force]
                             [--patient-id ID]
    neurehab dock set-patient --db FILE --id ID (--patient-id ID | --none)
    neurehab dock devices --db FILE [--json]
    neurehab dock sessions --db FILE [--device ID] [--patient ID] [--json]
    neurehab dock export-telemetry --db FILE [--format csv|parquet] [--device ID] [--out FILE]
    neurehab dock flash FILE --device ID --db FILE [--trusted-key KEY.pub] [--report DIR [--force-report]]
                        [--actor RUN_DIR]
    neurehab dock finetune (--device ID | --all) --db FILE|URL --key KEY [--steps N] [--seed S]   (dock.finetune.device)

``serve`` listens on loopback (``127.0.0.1:7420``) unless ``--listen`` says otherwise; every frame after the
handshake is authenticated and encrypted (``docs/link-protocol.md``). It stops on SIGINT /
SIGTERM, or after ``--exit-after`` completed dockings. ``--http HOST:PORT`` also serves the dock's read-only
web view (:mod:`dock.station.web`) in the same event loop, printing ``dock view: http://HOST:PORT/``; with
``--http`` and no ``--listen`` it serves the view alone. The view refuses a non-loopback address unless
``--http-token`` is given (then every request must carry the token). ``add-device`` makes the device's secret and writes
the wheelchair's identity file into its ``--state-dir`` (the emulated flash) or to ``--identity-out``.
``flash`` verifies the image (hash and Ed25519 signature; with ``--trusted-key``, the signer too) and queues
it for the device's next docking; the wheelchair verifies it again against its own keys and chip profile.
Exit codes: 0 done, 1 image refused, 2 usage error (one line on stderr naming the bad value).
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import json
import logging
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from dock.station.flash import queue_image
from dock.station.server import DockServer, ServerConfig
from dock.station.store import JobState, Store, StoreError
from dock.station.telemetry import TELEMETRY_COLUMNS
from dock.station.web.exposure import check_exposure, view_url
from dock.station.web.reports import Reports
from rehab_link import IDENTITY_BLOB, MAX_IMAGE, Identity, IdentityError, Timeouts, new_secret, parse_hostport
from rehab_link.provision import TRUSTED_KEYS_BLOB, merge_trusted_keys
from neuromorphic_coproc import CoprocError, ImageError, load_image
from neuromorphic_coproc.files import read_regular_file
from neuromorphic_coproc.image import IMAGE_METADATA_ENV
from neuromorphic_coproc.keys import key_id_hex, parse_public_key
from rehab_link.messages import session_ordinal
from dock.cli_args import (db_arg as _db_arg, device_id as _device_id, patient_id as _patient_id, positive_int as _positive,
                           seconds as _seconds)

DEFAULT_LISTEN = "127.0.0.1:7420"
CSV_COLUMNS = TELEMETRY_COLUMNS


class UsageError(Exception):
    """A bad command-line value: one line, exit code 2."""


def _fail(prog: str, exc: object, code: int = 2) -> int:
    print(f"{prog}: error: {exc}", file=sys.stderr)
    return code


def _print_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    cells = [[str(c) for c in header]] + [["-" if c is None else str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    for r in cells:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip())


# ------------------------------------------------------------------------------------------------ serve
def serve_main(argv: list[str]) -> int:
    prog = "neurehab dock serve"
    ap = argparse.ArgumentParser(prog=prog, description="Serve wheelchair dockings: authenticate, store telemetry, flash queued images.")
    _db_arg(ap)
    ap.add_argument("--listen", default=None, metavar="HOST:PORT", help=f"the link's address (default {DEFAULT_LISTEN}, "
                    "unless --http alone is given; port 0 picks a free one)")
    ap.add_argument("--http", default=None, metavar="HOST:PORT", help="also serve the read-only web view here (e.g. "
                    "127.0.0.1:7421; port 0 picks a free one); loopback only unless --http-token is given")
    ap.add_argument("--http-token", default=None, metavar="TOKEN", help="required of every web-view request "
                    "(Authorization: Bearer TOKEN, or ?token=TOKEN); needed to serve the view on a non-loopback address")
    ap.add_argument("--chunk-size", type=_positive, default=16 * 1024, help="image bytes per chunk (default 16384)")
    ap.add_argument("--idle-timeout", type=_seconds, default=30.0, help="seconds a docked wheelchair may stay silent (default 30)")
    ap.add_argument("--max-connections", type=_positive, default=512, help="concurrent dockings (default 512)")
    ap.add_argument("--max-preauth", type=_positive, default=128,
                    help="connections still authenticating at once, in all (default 128)")
    ap.add_argument("--max-preauth-per-peer", type=_positive, default=32,
                    help="connections still authenticating at once from one address (default 32)")
    ap.add_argument("--preauth-timeout", type=_seconds, default=5.0,
                    help="seconds a connection has to authenticate (default 5)")
    ap.add_argument("--exit-after", type=_positive, default=None, metavar="N", help="stop after N completed dockings")
    ap.add_argument("--quiet", action="store_true", help="log warnings only")
    ns = ap.parse_args(argv)
    view = None
    try:
        if ns.http_token is not None and ns.http is None:
            raise ValueError("--http-token protects the web view: give --http HOST:PORT too")
        if ns.http is not None:
            view = _http_address(ns.http, ns.http_token)
        link = ns.listen is not None or ns.http is None
        if not link and ns.exit_after is not None:
            raise ValueError("--exit-after counts dockings: give --listen HOST:PORT too (the view alone has none)")
        host, port = parse_hostport(ns.listen or DEFAULT_LISTEN)
        config = None if not link else ServerConfig(host=host, port=port, chunk_size=ns.chunk_size, max_connections=ns.max_connections,
                              max_preauth=ns.max_preauth, max_preauth_per_peer=ns.max_preauth_per_peer,
                              preauth_s=ns.preauth_timeout,
                              timeouts=Timeouts(handshake_s=max(Timeouts().handshake_s, ns.preauth_timeout),
                                                idle_s=ns.idle_timeout,
                                                keepalive_s=min(Timeouts().keepalive_s, ns.idle_timeout / 4)))
        store = Store(ns.db)
    except (ValueError, StoreError) as exc:
        return _fail(prog, exc)
    logging.basicConfig(level=logging.WARNING if ns.quiet else logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(message)s")
    try:
        return asyncio.run(_serve(prog, store, config, ns.exit_after, store.path, view, ns.http_token,
                                  ns.db))  # store.path: a URL's password is not shown
    finally:
        store.close()


def _http_address(text: str, token: str | None) -> tuple[str, int]:
    """``--http HOST:PORT``, checked against the view's exposure rules (ValueError: one line)."""
    host, port = parse_hostport(text)
    check_exposure(host, token)
    return host, port


async def _serve(prog: str, store: Store, config: Any, exit_after: int | None, db: str,
                 view: tuple[str, int] | None = None, token: str | None = None, db_arg: str = "") -> int:
    """Run the link server (``config``; None: not) and the web view (``view``; None: not) in this event loop."""
    server = DockServer(store, config) if config is not None else None
    web = None
    try:
        if server is not None:
            try:
                host, port = await server.start()
            except OSError as exc:
                return _fail(prog, f"cannot listen on {config.host}:{config.port}: {exc.strerror or exc}; choose another --listen")
        if view is not None:
            try:  # lazy: aiohttp is an optional extra ('web'), needed only with --http
                from dock.station.web.app import WebView, make_app
            except ImportError as exc:  # aiohttp: the 'web' extra
                return _fail(prog, f"--http needs aiohttp, which is not installed ({exc}): pip install 'neurehab[web]'")
            # the command wires the view to the report code (the station's library imports no report)
            # lazy: the report loads gymnasium; the station is gymnasium-free unless it serves report pages
            from dock.report.web_pages import progress_html, session_report_html

            web = WebView(make_app(db_arg or db, reports=Reports(session_report_html, progress_html), token=token))
            try:
                vhost, vport = await web.start(*view)
            except OSError as exc:
                web = None
                return _fail(prog, f"cannot serve the dock view on {view[0]}:{view[1]}: {exc.strerror or exc}; "
                                   "choose another --http")
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):  # before the lines below: whoever reads them may stop us at once
            loop.add_signal_handler(sig, stop.set)
        if server is not None:
            print(f"{prog}: listening on {host}:{port} (database {db})", flush=True)
        if web is not None:
            print(f"dock view: {view_url(vhost, vport)}" + (" (every request needs the --http-token)" if token else ""),
                  flush=True)
        waiters = [asyncio.create_task(stop.wait())]
        if exit_after is not None and server is not None:
            waiters.append(asyncio.create_task(server.wait_completed(exit_after)))
        await asyncio.wait(waiters, return_when=asyncio.FIRST_COMPLETED)
        for w in waiters:
            w.cancel()
    finally:
        if web is not None:
            await web.close()
        if server is not None:
            await server.close()
    if server is None:
        print(f"{prog}: stopped (database {db})", flush=True)
        return 0
    s = server.stats
    print(f"{prog}: stopped after {s.completed} completed dockings of {s.connections} connections "
          f"({s.auth_refused} refused, {s.link_errors} link errors); {s.rows_stored} telemetry rows stored, "
          f"{s.rows_duplicate} duplicates ignored, {s.images_installed} images installed", flush=True)
    return 0


# ------------------------------------------------------------------------------------------------ devices
def add_device_main(argv: list[str]) -> int:
    prog = "neurehab dock add-device"
    ap = argparse.ArgumentParser(prog=prog, description="Register a wheelchair and provision its link identity (device id + secret).")
    _db_arg(ap)
    ap.add_argument("--id", type=_device_id, required=True, help="device id (1-64 of A-Z a-z 0-9 _ . -)")
    ap.add_argument("--label", default="", help="a note for people (e.g. the patient's clinic number)")
    where = ap.add_mutually_exclusive_group(required=True)
    where.add_argument("--state-dir", type=Path, help=f"the wheelchair's emulated flash: writes {IDENTITY_BLOB} there")
    where.add_argument("--identity-out", type=Path, help="write the identity file here instead")
    ap.add_argument("--force", action="store_true", help="replace an identity file already there")
    ap.add_argument("--patient-id", type=_patient_id, default=None, metavar="ID",
                    help="the device's default patient: a pseudonymous id (1-64 of A-Z a-z 0-9 _ . -; never a name) "
                         "its sessions are filed under unless the chair names one ('neurehab wheelchair --patient-id')")
    ap.add_argument("--trusted-key", type=Path, action="append", default=[], metavar="KEY.pub",
                    help="the public key of the dock that signs this wheelchair's images (repeatable): provisioned into "
                         f"its --state-dir ({TRUSTED_KEYS_BLOB}, added to any there) and what 'dock flash' checks by")
    ns = ap.parse_args(argv)
    target = ns.identity_out if ns.identity_out is not None else ns.state_dir / IDENTITY_BLOB
    keys_blob = ns.state_dir / TRUSTED_KEYS_BLOB if ns.state_dir is not None else None
    try:
        keys = [parse_public_key(read_regular_file(k, "--trusted-key", 1 << 16), f"--trusted-key {str(k)!r}") for k in ns.trusted_key]
        if keys and keys_blob is None:
            raise UsageError("--trusted-key provisions keys into the wheelchair's --state-dir; give --state-dir")
        if target.exists() and not ns.force:
            raise UsageError(f"{str(target)!r} already holds an identity; pass --force to replace it")
        target.parent.mkdir(parents=True, exist_ok=True)
        identity = Identity(ns.id, new_secret())
        keys_text = None
        if keys_blob is not None and keys:  # added to any keys already provisioned there, never replacing them
            old = read_regular_file(keys_blob, "trusted keys", 1 << 20) if keys_blob.exists() else None
            keys_text = merge_trusted_keys(old, keys, str(keys_blob))
        with Store(ns.db) as store:
            store.add_device(ns.id, identity.secret, ns.label, keys, patient=ns.patient_id)
            try:
                _write_private(target, identity.to_json())
                if keys_text is not None:
                    _write_private(keys_blob, keys_text)
            except OSError:
                store.remove_device(ns.id)  # no half-provisioned device
                raise
    except (UsageError, StoreError, IdentityError, CoprocError) as exc:
        return _fail(prog, exc)
    except OSError as exc:
        return _fail(prog, f"cannot write {str(target)!r}: {exc.strerror or exc}")
    print(json.dumps({"device_id": ns.id, "identity": str(target), "db": str(ns.db),
                      "trusted_keys": [key_id_hex(k) for k in keys], "patient": ns.patient_id}))
    return 0


def set_patient_main(argv: list[str]) -> int:
    """``neurehab dock set-patient``: the device's default patient, changed (a chair moves to another patient).

    Sessions already stored keep the patient they were filed under; later sessions whose chair names none are
    filed under the new one. ``--none`` clears it (later sessions without a patient id stay unassigned)."""
    prog = "neurehab dock set-patient"
    ap = argparse.ArgumentParser(prog=prog, description="Set or clear a registered wheelchair's default patient.")
    _db_arg(ap)
    ap.add_argument("--id", type=_device_id, required=True, help="device id (1-64 of A-Z a-z 0-9 _ . -)")
    who = ap.add_mutually_exclusive_group(required=True)
    who.add_argument("--patient-id", type=_patient_id, metavar="ID",
                     help="the new default patient: a pseudonymous id (1-64 of A-Z a-z 0-9 _ . -; never a name)")
    who.add_argument("--none", action="store_true", help="clear the device's default patient")
    ns = ap.parse_args(argv)
    try:
        with Store(ns.db, create=False) as store:
            device = store.device(ns.id)
            if device is None:
                raise StoreError(f"unknown device {ns.id!r}; add it with 'neurehab dock add-device --id {ns.id}'")
            store.set_device_patient(ns.id, ns.patient_id)
    except StoreError as exc:
        return _fail(prog, exc)
    print(json.dumps({"device_id": ns.id, "patient": ns.patient_id, "was": device.patient}))
    return 0


def _write_private(path: Path, data: bytes) -> None:
    """Write ``path`` atomically, mode 0600."""
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


def devices_main(argv: list[str]) -> int:
    prog = "neurehab dock devices"
    ap = argparse.ArgumentParser(prog=prog, description="List the registered wheelchairs, their images and flash jobs.")
    _db_arg(ap)
    ap.add_argument("--json", action="store_true", help="print JSON")
    ns = ap.parse_args(argv)
    try:
        with Store(ns.db, create=False) as store:
            devices = store.devices()
            last_job = {j.device_id: j for j in store.jobs()}  # by job id: each device's last stays (one query)
    except StoreError as exc:
        return _fail(prog, exc)
    out = []
    for d in devices:
        last = last_job.get(d.device_id)
        out.append({"device_id": d.device_id, "label": d.label, "added_at": d.added_at, "last_seen_at": d.last_seen_at,
                    "active_version": d.active_version, "active_sha256": d.active_sha256,
                    "candidate_sha256": d.candidate_sha256, "pending": d.pending, "patient": d.patient,
                    "last_job": None if last is None else {"job_id": last.job_id, "sha256": last.sha256,
                                                           "version": last.version, "state": last.state.value,
                                                           "acked_offset": last.acked_offset, "size": last.size,
                                                           "reason": last.reason}})
    if ns.json:
        print(json.dumps(out, indent=2))
        return 0
    if not out:
        print("no devices; add one with 'neurehab dock add-device'")
        return 0
    _print_table(["device", "label", "last seen", "active", "pending", "last flash job"],
                 [[o["device_id"], o["label"] or None, o["last_seen_at"],
                   (o["active_version"] or "?") + (f" ({o['active_sha256'][:12]})" if o["active_sha256"] else "") if o["last_seen_at"] else None,
                   o["pending"],
                   None if o["last_job"] is None else f"{o['last_job']['version']} {o['last_job']['state']} "
                                                       f"({o['last_job']['acked_offset']}/{o['last_job']['size']} B)"]
                  for o in out])
    return 0


def sessions_main(argv: list[str]) -> int:
    prog = "neurehab dock sessions"
    ap = argparse.ArgumentParser(prog=prog, description="List the uploaded sessions (one per wheelchair boot that recorded telemetry).")
    _db_arg(ap)
    ap.add_argument("--device", type=_device_id, default=None, help="only this device")
    ap.add_argument("--patient", type=_patient_id, default=None, metavar="ID", help="only this patient's sessions")
    ap.add_argument("--json", action="store_true", help="print JSON")
    ns = ap.parse_args(argv)
    try:
        with Store(ns.db, create=False) as store:
            if ns.device is not None and not store.has_device(ns.device):
                raise StoreError(f"unknown device {ns.device!r}; 'neurehab dock devices --db {ns.db}' lists them")
            patients = store.patients() if ns.patient is not None else []
            if ns.patient is not None and ns.patient not in patients:
                known = ", ".join(patients) or "none yet"
                raise StoreError(f"unknown patient {ns.patient!r}; known: {known}")
            rows = store.sessions(ns.device, patient=ns.patient)
    except StoreError as exc:
        return _fail(prog, exc)
    if ns.json:  # "boot": the wheelchair's boot number inside the session id (rehab_link.messages)
        print(json.dumps([{**vars(r), "boot": session_ordinal(r.session)} for r in rows], indent=2))
        return 0
    if not rows:
        print("no sessions uploaded yet")
        return 0
    _print_table(["device", "boot", "session", "rows", "seq", "kernel time (s)", "last upload", "patient", "started",
                  "exercise", "actor", "reps", "stops"],
                 [[r.device_id, session_ordinal(r.session), r.session, r.rows, f"{r.first_seq}-{r.last_seq}",
                   None if r.first_t_us is None else f"{r.first_t_us / 1e6:.2f}-{(r.last_t_us or 0) / 1e6:.2f}",
                   r.last_uploaded_at, r.patient, r.started, r.exercise, r.actor,
                   None if r.repetitions is None else f"{r.repetitions}/{r.repetitions_asked}", r.stop_count]
                  for r in rows])
    return 0


def export_telemetry_main(argv: list[str]) -> int:
    prog = "neurehab dock export-telemetry"
    ap = argparse.ArgumentParser(prog=prog, description="Export the stored per-step telemetry.")
    _db_arg(ap)
    ap.add_argument("--format", choices=["csv", "parquet"], default="csv", help="csv (default) or parquet (needs pyarrow)")
    ap.add_argument("--device", type=_device_id, default=None, help="only this device")
    ap.add_argument("--out", type=Path, default=None, help="output file (default: standard output; required for parquet)")
    ns = ap.parse_args(argv)
    try:
        if ns.format == "parquet":
            try:
                import pyarrow  # noqa: F401  # lazy: pyarrow is optional (only --format parquet)
            except ImportError:
                raise UsageError("--format parquet needs pyarrow, which is not installed: pip install pyarrow, or use --format csv") from None
            if ns.out is None:
                raise UsageError("--format parquet writes a file: give --out FILE.parquet")
        store = Store(ns.db, create=False)
    except (UsageError, StoreError) as exc:
        return _fail(prog, exc)
    with store:
        rows = store.telemetry(ns.device)
        try:
            n = _write_parquet(rows, ns.out) if ns.format == "parquet" else _write_csv(rows, ns.out)
        except BrokenPipeError:
            raise  # `... | head`: the reader left; neurehab's entry point ends quietly
        except OSError as exc:
            return _fail(prog, f"cannot write {str(ns.out)!r}: {exc.strerror or exc}")
    if ns.out is not None:
        print(f"{prog}: {n} rows written to {ns.out}", file=sys.stderr)
    return 0


def _write_csv(rows: Any, out: Path | None) -> int:
    fh = open(out, "w", newline="", encoding="utf-8") if out is not None else sys.stdout
    try:
        writer = csv.DictWriter(fh, fieldnames=list(CSV_COLUMNS), extrasaction="ignore", lineterminator="\n")
        writer.writeheader()
        n = 0
        for row in rows:
            writer.writerow(row)
            n += 1
        return n
    finally:
        if out is not None:
            fh.close()


def _write_parquet(rows: Any, out: Path) -> int:
    # lazy: pyarrow is optional (only --format parquet), checked by the command before this runs
    import pyarrow as pa
    import pyarrow.parquet as pq

    data = list(rows)
    table = pa.Table.from_pylist([{c: r.get(c) for c in CSV_COLUMNS} for r in data])
    pq.write_table(table, out)
    return len(data)


# ------------------------------------------------------------------------------------------------ flash
def flash_main(argv: list[str]) -> int:
    from envs import DYNAMIC_ID, KINEMATIC_ID  # lazy: envs loads gymnasium; the station's other commands stay free of it

    WHEELCHAIR_ENVS = (KINEMATIC_ID, DYNAMIC_ID)

    prog = "neurehab dock flash"
    ap = argparse.ArgumentParser(prog=prog, description="Queue a signed actor image for a wheelchair's next docking.")
    ap.add_argument("image", type=Path, metavar="FILE", help="the image (from 'neurehab export')")
    ap.add_argument("--device", type=_device_id, required=True, help="the wheelchair's device id")
    _db_arg(ap)
    ap.add_argument("--trusted-key", type=Path, action="append", default=[], metavar="KEY.pub",
                    help="a key the image may be signed by (repeatable), besides those provisioned into the device at "
                         "add-device; with neither, the image is refused")
    ap.add_argument("--report", type=Path, default=None, metavar="DIR", help="refuse the image (exit 1) if this "
                    "'neurehab report --budget' folder fails its budget or measured another image")
    ap.add_argument("--force-report", action="store_true", help="queue the image even though --report refuses it")
    ap.add_argument("--actor", type=Path, default=None, metavar="RUN_DIR", help="the training run the image was "
                    "exported from: its actor is stored with the image, so 'neurehab dock finetune' can continue it")
    ns = ap.parse_args(argv)
    try:
        data = read_regular_file(ns.image, "image", MAX_IMAGE)
        keys = [parse_public_key(read_regular_file(k, "--trusted-key", 1 << 16), f"--trusted-key {str(k)!r}") for k in ns.trusted_key]
        with Store(ns.db, create=False) as store:
            if not store.has_device(ns.device):
                raise StoreError(f"unknown device {ns.device!r}; add it with 'neurehab dock add-device --id {ns.device}'")
            keys += [k for k in store.device_keys(ns.device) if k not in keys]
        if not keys:  # a trust decision is required: never "any signer"
            raise UsageError(f"no trusted key for {ns.device!r}: pass --trusted-key KEY.pub (the key the wheelchair "
                             "trusts), or provision it with 'neurehab dock add-device --trusted-key'")
    except (CoprocError, StoreError, UsageError) as exc:
        return _fail(prog, exc)
    try:
        image = load_image(data, keys)
    except ImageError as exc:
        return _fail(prog, f"image {str(ns.image)!r} refused: {exc}", 1)
    env = (image.description.get("metadata") or {}).get(IMAGE_METADATA_ENV)
    if env not in WHEELCHAIR_ENVS:  # a wheelchair runs KENV or DENV actors only: anything else could never pass its test
        return _fail(prog, f"image {str(ns.image)!r} refused: it was exported for env {env!r}; a wheelchair runs "
                           f"{' or '.join(WHEELCHAIR_ENVS)} actors", 1)
    if ns.report is not None:
        from dock.report.gate import GateError, refusal  # lazy: the report loads gymnasium (only --report)
        try:
            why = refusal(ns.report, image.sha256.hex())
        except GateError as exc:
            return _fail(prog, exc)
        if why and not ns.force_report:
            return _fail(prog, f"image {str(ns.image)!r} refused: {why} (--force-report queues it anyway)", 1)
    actor = None
    if ns.actor is not None:
        # lazy: the training stack (torch) only when --actor names a run; the station is torch-free otherwise
        from dock.train.run_folder import actor_from_run

        try:
            actor = actor_from_run(ns.actor)
        except ValueError as exc:  # not a finished training run (ConfigError)
            return _fail(prog, exc)
    try:
        with Store(ns.db, create=False) as store:
            sha, job = queue_image(store, ns.device, data, version=str(image.header.version),
                                   key_id=key_id_hex(image.public_key), source=str(ns.image), actor=actor,
                                   actor_source=str(ns.actor))
    except StoreError as exc:
        return _fail(prog, exc)
    print(json.dumps({"job_id": job, "device_id": ns.device, "sha256": sha, "version": str(image.header.version),
                      "bytes": len(data), "key_id": key_id_hex(image.public_key),
                      "state": JobState.QUEUED.value}))
    return 0
