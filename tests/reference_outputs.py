"""Reference outputs of fixed-seed wheelchair sessions: what an optimisation of the per-event path must not change.

:func:`record` runs a session (KENV with the shipped image, DENV with the checked-in clinic image) with a CAN
log in both the candump ``.log`` and the Vector ``.asc`` format (python-can's writers) and returns every
artifact as bytes: the two logs, the telemetry JSONL from the emulated flash, the session summary as JSON and
the safety chain's reaction times per trigger (``benchmarks/safety_reaction.py``'s measurement). The test
(``tests/test_firmware_reference.py``) compares their SHA-256 with ``tests/data/reference/reference.json``,
recorded on the code before the per-event path was optimised.

The ``.asc`` writer puts the wall-clock date in its header (``date …``, ``Begin Triggerblock …``); those lines
are dropped before hashing. A telemetry session id carries 32 random bits beside the boot ordinal; it is
compared by its ordinal. The summary's wall time and real-time factor are dropped. Nothing else.

Regenerate (only when a change of behaviour is intended, and say so in the commit):
``python -m tests.reference_outputs --write``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import sys
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "reference"
REFERENCE = DATA / "reference.json"
DENV_IMAGE = DATA / "denv-clinic.img"
DENV_KEY = DATA / "denv-clinic.pub"
#: The sessions: name → (image, public key, patient); None is the wheelchair's default (shipped KENV image).
SESSIONS: dict[str, tuple[Path | None, Path | None, str | None]] = {
    "kenv": (None, None, None),
    "denv": (DENV_IMAGE, DENV_KEY, "resistance"),
}
#: Keys of the summary that are not the session's behaviour: the host's wall time.
_SUMMARY_DROP: tuple[tuple[str, str], ...] = (("time", "wall_s"), ("time", "real_time_factor"))


# A telemetry session id is ``ordinal << 32 | r`` with 32 random bits (firmware_sim.tasks.telemetry: a key the
# dock never sees twice); the random part is not behaviour, so the id is compared by its ordinal.
_SESSION_ID = re.compile(rb'("session": ?)(\d+)')


def _session_stable(raw: bytes) -> bytes:
    """``raw`` with every telemetry session id replaced by its ordinal (the boot count it holds)."""
    return _SESSION_ID.sub(lambda m: m.group(1) + str(int(m.group(2)) >> 32).encode(), raw)


def _asc_stable(raw: bytes) -> bytes:
    """The ``.asc`` file without its wall-clock date lines."""
    keep = [line for line in raw.splitlines(keepends=True)
            if not line.startswith(b"date ") and not line.startswith(b"Begin Triggerblock")]
    return b"".join(keep)


def record(session: str, seed: int = 0) -> dict[str, bytes]:
    """Run ``session`` (a key of :data:`SESSIONS`) and return its artifacts by name."""
    from firmware_sim.bus_config import BusConfig
    from firmware_sim.config import WheelchairConfig, load_exercise
    from firmware_sim.summary import summarise
    from rehab_link.flash_layout import TELEMETRY_LOG
    from firmware_sim.wheelchair import Wheelchair
    from neuromorphic_coproc import load_public_key

    image_path, key_path, patient = SESSIONS[session]
    ex = replace(load_exercise("shoulder-flexion-quick"), repetitions=1)
    cfg = WheelchairConfig(exercise=ex) if patient is None else WheelchairConfig(exercise=ex, patient=patient)
    image = image_path.read_bytes() if image_path is not None else None
    keys = [load_public_key(key_path)] if key_path is not None else None
    out: dict[str, bytes] = {}
    with tempfile.TemporaryDirectory() as tmp:
        # without a log too: a bus with no writer must behave exactly as one with a writer
        for suffix in (".log", ".asc", ""):
            log = Path(tmp) / f"can{suffix}"
            bus = BusConfig(log_file=str(log)) if suffix else None
            w = Wheelchair(cfg, image=image, trusted_keys=keys, seed=seed, bus=bus)
            w.run_session()
            summary = summarise(w)
            telemetry = w.flash.read(TELEMETRY_LOG) or b""
            w.close()
            if suffix:
                raw = log.read_bytes()
                out[f"can{suffix}"] = _asc_stable(raw) if suffix == ".asc" else raw
            out[f"telemetry{suffix or '.nolog'}.jsonl"] = _session_stable(telemetry)
            for section, key in _SUMMARY_DROP:
                summary[section].pop(key)
            out[f"summary{suffix or '.nolog'}.json"] = _session_stable(
                json.dumps(summary, sort_keys=True, default=str).encode())
    return out


def reactions() -> dict[str, Any]:
    """Every trigger of ``benchmarks/safety_reaction.py``: onset, trip, stop frame and pulses after the trip."""
    sys.path.insert(0, str(ROOT))
    from benchmarks.safety_reaction import TRIGGERS, run_trigger

    rows = {}
    for name in TRIGGERS:
        r = run_trigger(name, 1.5, 0.5)
        rows[name] = {k: r[k] for k in ("cause", "onset_us", "trip_us", "frame_us", "reaction_us", "pulses_after_trip")}
    return rows


def digest(artifacts: dict[str, bytes]) -> dict[str, dict[str, Any]]:
    return {name: {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)} for name, data in sorted(artifacts.items())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help=f"write {REFERENCE.relative_to(ROOT)}")
    ns = ap.parse_args(argv)
    ref = {"sessions": {name: digest(record(name)) for name in SESSIONS}, "reactions": reactions()}
    text = json.dumps(ref, indent=1, sort_keys=True) + "\n"
    if ns.write:
        REFERENCE.write_text(text)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
