"""A dock store for the web-view tests: one real wheelchair session uploaded as the link would store it, a
device whose id and label are hostile markup, an image queued, a docking, a fine-tune-free history.

``build(tmp)`` runs ``neurehab wheelchair --seconds 2`` (virtual time: about a second), then writes what a
docking stores — the device's status and active image, the session's telemetry, a queued flash job — through
:class:`dock.store.Store`'s own methods, so the view reads exactly what a served dock would hold.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from dock.store import Store
from neurehab.cli import main
from neuromorphic_coproc.image import verify_image
from neuromorphic_coproc.keys import key_id_hex
from rehab_link import new_secret

#: ids and labels that are markup: the view must show them as text
HOSTILE_ID = '<script>alert("id")</script>'
HOSTILE_LABEL = '<img src=x onerror=alert(1)>&amp;'
CHAIR = "chair-01"


@dataclass(frozen=True)
class ViewData:
    db: str
    chair_session: int          # the real session of CHAIR
    hostile_session: int        # a two-record session of HOSTILE_ID
    image_sha256: str


def _records(state: Path) -> list[dict]:
    return [json.loads(line) for line in (state / "telemetry.jsonl").read_text().splitlines() if line.strip()]


def build(tmp: Path) -> ViewData:
    state = tmp / "chair"
    assert main(["wheelchair", "--seconds", "2", "--quiet", "--state-dir", str(state)]) == 0
    records = _records(state)
    data = (state / "slot-active.img").read_bytes()
    header, _digest, public_key = verify_image(data, None)  # inspection only: its own key
    sha = hashlib.sha256(data).hexdigest()
    db = str(tmp / "dock.db")
    with Store(db) as store:
        store.add_device(CHAIR, new_secret(), "ward 3")
        store.add_device(HOSTILE_ID, new_secret(), HOSTILE_LABEL)
        docking = store.begin_docking(CHAIR, "127.0.0.1:50000")
        store.update_status(CHAIR, sha, str(header.version), None, "none")
        assert store.store_telemetry(CHAIR, docking, records)[0] == len(records)
        store.add_image(sha, data, str(header.version), key_id_hex(public_key), str(state / "slot-active.img"))
        store.queue_flash(CHAIR, sha)
        store.end_docking(docking, "completed")
        hostile = store.begin_docking(HOSTILE_ID, '<b>peer</b>')
        store.store_telemetry(HOSTILE_ID, hostile, [{**r, "session": 5} for r in records[:2]])
        store.end_docking(hostile, '<i>outcome</i>')
    return ViewData(db, int(records[0]["session"]), 5, sha)
