"""The dock database's schema: :data:`MIGRATIONS`, applied in order by :class:`dock.station.store.Store`.

Each entry is ``(version, SQL)``: statements separated by ``;``, written in SQLite's words (PostgreSQL's types
come from :func:`dock.station.backends.postgres_ddl`). A migration is never edited once released: a change is
a new entry. The store reads ``dock.station.store.MIGRATIONS`` (re-exported from here) when it opens a database.
"""

from __future__ import annotations

_V1 = """
CREATE TABLE devices (
    device_id TEXT PRIMARY KEY,
    secret BLOB NOT NULL,
    label TEXT NOT NULL DEFAULT '',
    added_at TEXT NOT NULL,
    last_seen_at TEXT,
    active_sha256 TEXT,
    active_version TEXT,
    candidate_sha256 TEXT,
    pending TEXT
);
CREATE TABLE auth_nonces (
    device_id TEXT NOT NULL REFERENCES devices(device_id) ON DELETE CASCADE,
    nonce TEXT NOT NULL,
    seen_at TEXT NOT NULL,
    PRIMARY KEY (device_id, nonce)
) WITHOUT ROWID;
CREATE TABLE images (
    sha256 TEXT PRIMARY KEY,
    size INTEGER NOT NULL,
    version TEXT NOT NULL,
    key_id TEXT NOT NULL,
    source TEXT NOT NULL DEFAULT '',
    added_at TEXT NOT NULL,
    data BLOB NOT NULL
);
CREATE TABLE flash_jobs (
    job_id INTEGER PRIMARY KEY AUTOINCREMENT,
    device_id TEXT NOT NULL REFERENCES devices(device_id) ON DELETE CASCADE,
    sha256 TEXT NOT NULL REFERENCES images(sha256),
    force INTEGER NOT NULL DEFAULT 0,
    state TEXT NOT NULL,
    acked_offset INTEGER NOT NULL DEFAULT 0,
    attempts INTEGER NOT NULL DEFAULT 0,
    reason TEXT NOT NULL DEFAULT '',
    queued_at TEXT NOT NULL,
    updated_at TEXT NOT NULL
);
CREATE INDEX flash_jobs_device ON flash_jobs (device_id, state);
CREATE TABLE dockings (
    docking_id INTEGER PRIMARY KEY AUTOINCREMENT,
    device_id TEXT NOT NULL REFERENCES devices(device_id) ON DELETE CASCADE,
    peer TEXT NOT NULL,
    started_at TEXT NOT NULL,
    ended_at TEXT,
    outcome TEXT,
    rows_stored INTEGER NOT NULL DEFAULT 0,
    rows_duplicate INTEGER NOT NULL DEFAULT 0,
    image_sha256 TEXT,
    image_outcome TEXT
);
CREATE TABLE sessions (
    device_id TEXT NOT NULL REFERENCES devices(device_id) ON DELETE CASCADE,
    session INTEGER NOT NULL,
    rows INTEGER NOT NULL,
    first_seq INTEGER NOT NULL,
    last_seq INTEGER NOT NULL,
    first_t_us INTEGER,
    last_t_us INTEGER,
    first_uploaded_at TEXT NOT NULL,
    last_uploaded_at TEXT NOT NULL,
    PRIMARY KEY (device_id, session)
) WITHOUT ROWID;
CREATE TABLE telemetry (
    device_id TEXT NOT NULL REFERENCES devices(device_id) ON DELETE CASCADE,
    session INTEGER NOT NULL,
    seq INTEGER NOT NULL,
    docking_id INTEGER NOT NULL,
    t_us INTEGER, repetition INTEGER, step INTEGER, obs TEXT, action TEXT, command TEXT,
    force_top_n REAL, force_bottom_n REAL, angle_deg REAL, latency_us REAL, spikes INTEGER, time_steps INTEGER,
    energy_uj REAL, response_us INTEGER, extra TEXT,
    PRIMARY KEY (device_id, session, seq)
) WITHOUT ROWID;
CREATE TABLE events (
    event_id INTEGER PRIMARY KEY AUTOINCREMENT,
    at TEXT NOT NULL,
    kind TEXT NOT NULL,
    peer TEXT NOT NULL,
    device_id TEXT,
    detail TEXT NOT NULL
)
"""

# The torch actor an image was exported from (a fine-tune continues it: the image's int8 weights are not
# enough to train), and one row per fine-tune. ``upto_docking_id``: the newest docking whose telemetry it used,
# so 'neurehab dock finetune --all' picks the devices with telemetry stored since.
_V2 = """
CREATE TABLE actors (
    sha256 TEXT PRIMARY KEY,
    run_config TEXT NOT NULL,
    weights BLOB NOT NULL,
    parent_sha256 TEXT,
    source TEXT NOT NULL DEFAULT '',
    added_at TEXT NOT NULL
);
CREATE TABLE finetunes (
    finetune_id INTEGER PRIMARY KEY AUTOINCREMENT,
    device_id TEXT NOT NULL REFERENCES devices(device_id) ON DELETE CASCADE,
    from_sha256 TEXT NOT NULL,
    to_sha256 TEXT NOT NULL,
    job_id INTEGER,
    upto_docking_id INTEGER NOT NULL,
    rows_used INTEGER NOT NULL,
    steps INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    finished_at TEXT NOT NULL,
    summary TEXT NOT NULL
);
CREATE INDEX finetunes_device ON finetunes (device_id, finetune_id)
"""

# The critics of the run an actor came from (Q networks, targets, log α as ``critics.safetensors`` bytes; NULL for
# an actor shipped without them): a fine-tune continues them rather than learning new critics from one session.
_V3 = """
ALTER TABLE actors ADD COLUMN critics BLOB
"""

# Telemetry records the dock keeps aside instead of storing (issue 25): one that breaks the protocol's per-record
# limits (rehab_link.messages.record_problem) or the store's column kinds, or whose key (session, seq) already
# holds a different record. The record as received (JSON), the reason, where it came from: nothing a wheelchair
# sends is dropped, and one bad record never blocks the batches behind it. ``devices.trusted_keys``: the public
# keys (hex, comma-separated) provisioned into the wheelchair at add-device, which 'dock flash' checks images by.
_V4 = """
CREATE TABLE telemetry_refused (
    refused_id INTEGER PRIMARY KEY AUTOINCREMENT,
    device_id TEXT NOT NULL REFERENCES devices(device_id) ON DELETE CASCADE,
    docking_id INTEGER NOT NULL,
    session INTEGER NOT NULL,
    seq INTEGER NOT NULL,
    reason TEXT NOT NULL,
    record TEXT NOT NULL,
    received_at TEXT NOT NULL
);
CREATE INDEX telemetry_refused_device ON telemetry_refused (device_id, session, seq);
ALTER TABLE devices ADD COLUMN trusted_keys TEXT
"""

#: ``(version, SQL)``: applied in order to bring a database up to :data:`SCHEMA_VERSION`. Written in SQLite's
#: words; :func:`dock.station.backends.postgres_ddl` maps the types for PostgreSQL.
MIGRATIONS: tuple[tuple[int, str], ...] = ((1, _V1), (2, _V2), (3, _V3), (4, _V4))
SCHEMA_VERSION = MIGRATIONS[-1][0]
