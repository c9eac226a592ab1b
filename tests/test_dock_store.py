"""The dock's store on both engines: schema version and migrations, exactly-once telemetry, sessions, flash jobs,
actors and fine-tunes. Every test that takes ``db`` runs on SQLite and on a real PostgreSQL server
(:mod:`tests.pg_fixture`; skipped, saying why, where PostgreSQL is not installed)."""

from __future__ import annotations

import json

import sqlite3
from pathlib import Path

import pytest

from dock.station.store import (
    MIGRATIONS,
    SCHEMA_VERSION,
    IntegrityViolation,
    JobState,
    Store,
    StoreError,
    iso,
)
from dock.station.backends import postgres_ddl, redact

NOW = 1_700_000_000.25


def rec(seq: int, session: int = 1, **extra) -> dict:
    return {"seq": seq, "session": session, "t_us": 1000 * seq, "obs": [0.1 * seq, float("nan")], "action": [2.0],
            "command": [1, 500], "spikes": seq, "latency_us": float("nan"), **extra}


class Databases:
    """Names of databases of one engine for one test: ``url("a")`` is the same database every time it is asked."""

    def __init__(self, engine: str, tmp: Path, request: pytest.FixtureRequest) -> None:
        self.engine, self.tmp, self.request, self.known = engine, tmp, request, {}

    def url(self, name: str = "dock") -> str:
        if name not in self.known:
            if self.engine == "sqlite":
                self.known[name] = str(self.tmp / f"{name}.db")
            else:
                self.known[name] = self.request.getfixturevalue("pg_server").fresh_url()
        return self.known[name]

    def raw(self, name: str, *statements: str) -> None:
        """Run SQL on the database behind the store's back (as another tool, or an older/newer neurehab, would)."""
        if self.engine == "sqlite":
            con = sqlite3.connect(self.url(name))
            for s in statements:
                con.execute(s)
            con.commit()
            con.close()
        else:
            import psycopg

            with psycopg.connect(self.url(name), autocommit=True) as con:
                for s in statements:
                    con.execute(s)


@pytest.fixture(params=["sqlite", "postgresql"])
def db(request: pytest.FixtureRequest, tmp_path: Path) -> Databases:
    return Databases(request.param, tmp_path, request)


@pytest.fixture()
def store(db: Databases) -> Store:
    s = Store(db.url(), now=lambda: NOW, durable=False)
    s.add_device("chair-01", b"k" * 32, "ward 3")
    yield s
    s.close()


def test_a_new_database_is_at_the_latest_schema(db: Databases) -> None:
    with Store(db.url()) as s:
        assert s.schema_version == SCHEMA_VERSION == MIGRATIONS[-1][0] and s.engine == db.engine
    with Store(db.url()) as s:  # reopening migrates nothing and keeps the version
        assert s.schema_version == SCHEMA_VERSION


def test_sqlite_runs_in_wal_mode_with_full_sync(tmp_path: Path) -> None:
    with Store(tmp_path / "a.db") as s:
        assert s.journal_mode == "wal"
        assert s.db.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL: an acknowledged row is on disk


def test_migrations_run_in_order_from_an_older_version(db: Databases, monkeypatch) -> None:
    with Store(db.url()) as s:
        s.add_device("chair-01", b"k" * 32)
    extra = (SCHEMA_VERSION + 1, "CREATE TABLE notes (device_id TEXT, note TEXT, n INTEGER, x REAL, b BLOB); "
                                 "CREATE INDEX notes_d ON notes (device_id)")
    monkeypatch.setattr("dock.station.store.MIGRATIONS", MIGRATIONS + (extra,))
    monkeypatch.setattr("dock.station.store.SCHEMA_VERSION", SCHEMA_VERSION + 1)
    with Store(db.url()) as s:
        assert s.schema_version == SCHEMA_VERSION + 1 and s.has_device("chair-01")
        s._x("INSERT INTO notes VALUES (?, ?, ?, ?, ?)", ("chair-01", "x", 2**40, 0.1, b"\x00\xff"))
        assert s._one("SELECT n, x, b FROM notes") == (2**40, 0.1, b"\x00\xff")


def test_a_version_1_database_is_migrated_keeping_its_rows(db: Databases, monkeypatch) -> None:
    monkeypatch.setattr("dock.station.store.MIGRATIONS", MIGRATIONS[:1])
    monkeypatch.setattr("dock.station.store.SCHEMA_VERSION", 1)
    with Store(db.url(), durable=False) as s:
        s.add_device("chair-01", b"k" * 32)
        s.store_telemetry("chair-01", s.begin_docking("chair-01", "p"), [rec(1), rec(2)])
        assert s.schema_version == 1 and "actors" not in s.backend.tables()
    monkeypatch.undo()
    with Store(db.url()) as s:
        assert s.schema_version == SCHEMA_VERSION and {"actors", "finetunes"} <= s.backend.tables()
        assert s.telemetry_keys("chair-01") == [(1, 1), (1, 2)]


def test_a_failing_migration_leaves_the_previous_version_whole(db: Databases, monkeypatch) -> None:
    Store(db.url()).close()
    broken = (SCHEMA_VERSION + 1, "CREATE TABLE half (x INTEGER); THIS IS NOT SQL")
    monkeypatch.setattr("dock.station.store.MIGRATIONS", MIGRATIONS + (broken,))
    monkeypatch.setattr("dock.station.store.SCHEMA_VERSION", SCHEMA_VERSION + 1)
    with pytest.raises(StoreError):
        Store(db.url())
    monkeypatch.undo()
    with Store(db.url()) as s:
        assert s.schema_version == SCHEMA_VERSION and "half" not in s.backend.tables()


def test_a_newer_or_foreign_database_is_refused_in_one_line(db: Databases) -> None:
    Store(db.url("new")).close()
    db.raw("new", "UPDATE schema_version SET version = 99")
    with pytest.raises(StoreError, match="schema version 99, newer than"):
        Store(db.url("new"))
    db.raw("other", "CREATE TABLE cats (name TEXT)")
    with pytest.raises(StoreError, match="not a dock database"):
        Store(db.url("other"))


def test_sqlite_junk_and_missing_files_are_refused(tmp_path: Path) -> None:
    (tmp_path / "junk.db").write_bytes(b"not sqlite at all" * 100)
    with pytest.raises(StoreError, match="not a usable dock database"):
        Store(tmp_path / "junk.db")
    with pytest.raises(StoreError, match="no dock database"):
        Store(tmp_path / "missing.db", create=False)


def test_postgresql_an_empty_database_or_no_server_is_refused(pg_url: str) -> None:
    with pytest.raises(StoreError, match="no dock database"):
        Store(pg_url, create=False)
    with pytest.raises(StoreError, match=r"cannot open the PostgreSQL database postgresql://dock:\*\*\*@127.0.0.1:9/x"):
        Store("postgresql://dock:secret@127.0.0.1:9/x")


def test_the_dialect_is_translated_in_one_place() -> None:
    assert postgres_ddl("CREATE TABLE t (id INTEGER PRIMARY KEY AUTOINCREMENT, x REAL, b BLOB, n integer) WITHOUT ROWID") == (
        "CREATE TABLE t (id BIGINT GENERATED BY DEFAULT AS IDENTITY PRIMARY KEY, x DOUBLE PRECISION, b BYTEA, n BIGINT)")
    assert redact("postgresql://u:pw@h:5/db?x=1") == "postgresql://u:***@h:5/db?x=1"
    assert redact("postgresql://u@h/db") == "postgresql://u@h/db"


def test_telemetry_is_stored_exactly_once(store: Store) -> None:
    d1 = store.begin_docking("chair-01", "peer")
    assert store.store_telemetry("chair-01", d1, [rec(1), rec(2), rec(3)]) == (3, 0)
    d2 = store.begin_docking("chair-01", "peer")
    assert store.store_telemetry("chair-01", d2, [rec(2), rec(3), rec(4, session=2)]) == (1, 2)  # a re-sent batch
    assert store.telemetry_keys("chair-01") == [(1, 1), (1, 2), (1, 3), (2, 4)]
    rows = list(store.telemetry("chair-01"))
    assert rows[0]["obs"] == "[0.1,null]" and rows[0]["latency_us"] is None  # NaN: stored as NULL on both engines
    assert rows[1]["docking_id"] == d1  # the first copy is kept
    assert [(d["rows_stored"], d["rows_duplicate"]) for d in store.dockings("chair-01")] == [(3, 0), (1, 2)]
    assert store.last_telemetry_docking("chair-01") == d2


def test_large_times_and_exact_floats_survive(store: Store) -> None:
    d = store.begin_docking("chair-01", "peer")
    store.store_telemetry("chair-01", d, [rec(1, t_us=2**40, force_top_n=0.1 + 0.2)])
    row = next(store.telemetry())
    assert row["t_us"] == 2**40 and row["force_top_n"] == 0.1 + 0.2  # 64-bit integers, 8-byte floats


def test_unknown_fields_go_to_extra(store: Store) -> None:
    d = store.begin_docking("chair-01", "peer")
    store.store_telemetry("chair-01", d, [rec(1, patient_effort=0.5)])
    assert next(store.telemetry())["extra"] == '{"patient_effort":0.5}'


def test_a_failing_batch_stores_nothing(store: Store) -> None:
    d = store.begin_docking("chair-01", "peer")
    with pytest.raises(IntegrityViolation):
        store.store_telemetry("nobody", d, [rec(1)])  # foreign key: not a registered device
    assert list(store.telemetry()) == [] and store.sessions() == []
    assert store.store_telemetry("chair-01", d, [rec(1)]) == (1, 0)  # the connection is usable afterwards


@pytest.mark.parametrize("bad, words", [
    ({"spikes": 2**70}, "signed 64-bit"),            # finding 4: SQLite cannot bind it; it used to block the queue
    ({"obs": [0.5, -(2**64)]}, "signed 64-bit"),
    ({"note": "x" * 201}, "at most 200"),
    ({"step": "three"}, "step must be an integer"),
    ({"angle_deg": [1.0]}, "angle_deg must be a number"),
    ({"obs": 0.5}, "obs must be a list"),
    ({"flag": True}, "must be a number, null"),
    ({"Bad": 1}, "field name"),
    ({f"f{i}": i for i in range(70)}, "fields, at most 64"),
])
def test_a_record_beyond_the_limits_is_kept_aside_with_its_reason_and_the_batch_goes_on(store: Store, bad, words) -> None:
    d = store.begin_docking("chair-01", "peer")
    result = store.store_telemetry("chair-01", d, [rec(1), {**rec(2), **bad}, rec(3)])
    assert (result.stored, result.duplicates, result.refused) == (2, 0, 1) and words in result.reasons[0]
    assert store.telemetry_keys("chair-01") == [(1, 1), (1, 3)]
    (kept,) = store.refused_telemetry("chair-01")
    assert (kept["session"], kept["seq"]) == (1, 2) and words in kept["reason"]
    assert json.loads(kept["record"])["seq"] == 2  # the record itself, as received: nothing lost
    assert store.store_telemetry("chair-01", d, [rec(4)]).stored == 1  # the next batch is not stuck behind it


def test_a_reused_key_with_other_content_is_not_called_a_duplicate(store: Store) -> None:
    """Finding 3: a wheelchair that lost its counter files reused (session 1, seq 1..): the dock counted new,
    different records as duplicates, and the wheelchair erased them."""
    d = store.begin_docking("chair-01", "peer")
    store.store_telemetry("chair-01", d, [rec(1), rec(2)])
    again = store.store_telemetry("chair-01", d, [rec(1), rec(2, spikes=999)])  # rec(1) re-sent; rec(2) differs
    assert (again.stored, again.duplicates, again.refused) == (0, 1, 1) and "different content" in again.reasons[0]
    (kept,) = store.refused_telemetry("chair-01")
    assert json.loads(kept["record"])["spikes"] == 999
    assert next(r for r in store.telemetry("chair-01") if r["seq"] == 2)["spikes"] != 999  # the first is kept


def test_sessions_count_new_rows_and_their_ranges(store: Store) -> None:
    d = store.begin_docking("chair-01", "peer")
    store.store_telemetry("chair-01", d, [rec(2), rec(3)])
    store.store_telemetry("chair-01", d, [rec(2), rec(1), rec(7, session=2), rec(8, session=2, t_us=None)])
    s1, s2 = store.sessions("chair-01")
    assert (s1.session, s1.rows, s1.first_seq, s1.last_seq, s1.first_t_us, s1.last_t_us) == (1, 3, 1, 3, 1000, 3000)
    assert (s2.session, s2.rows, s2.first_seq, s2.last_seq, s2.first_t_us, s2.last_t_us) == (2, 2, 7, 8, 7000, 7000)
    assert s1.first_uploaded_at == iso(NOW) == "2023-11-14T22:13:20.250Z"


def test_nonces_are_single_use(store: Store) -> None:
    assert store.use_nonce("chair-01", "ab" * 32)
    assert not store.use_nonce("chair-01", "ab" * 32)
    assert store.use_nonce("chair-01", "cd" * 32) and store.nonce_seen("chair-01", "cd" * 32)


def test_devices_are_unique(store: Store) -> None:
    with pytest.raises(StoreError, match="already exists"):
        store.add_device("chair-01", b"x" * 32)
    assert [d.device_id for d in store.devices()] == ["chair-01"] and store.device_secret("chair-01") == b"k" * 32
    assert store.device_secret("chair-02") is None and store.device("chair-01").label == "ward 3"


def test_flash_job_life(store: Store) -> None:
    store.add_image("aa" * 32, b"A" * 100, "1.0.0", "key")
    store.add_image("aa" * 32, b"A" * 100, "1.0.0", "key")  # the same image twice: one row
    store.add_image("bb" * 32, b"B" * 120, "1.1.0", "key")
    assert store.image_data("bb" * 32) == b"B" * 120 and store.image_data("cc" * 32) is None
    first = store.queue_flash("chair-01", "aa" * 32)
    second = store.queue_flash("chair-01", "bb" * 32)
    jobs = store.jobs("chair-01")
    assert [j.state for j in jobs] == [JobState.SUPERSEDED, JobState.QUEUED] and not jobs[1].force and jobs[1].size == 120
    assert store.next_job("chair-01").job_id == second != first
    store.job_progress(second, 64)
    store.job_result(second, JobState.INSTALLED, "written")
    assert store.next_job("chair-01") is None
    store.update_status("chair-01", "aa" * 32, "1.0.0", "bb" * 32, "test")  # not booted yet
    assert store.jobs("chair-01")[1].state is JobState.INSTALLED
    store.update_status("chair-01", "bb" * 32, "1.1.0", "aa" * 32, "none")  # test boot confirmed it
    assert store.jobs("chair-01")[1].state is JobState.CONFIRMED
    third = store.queue_flash("chair-01", "aa" * 32)
    store.job_result(third, JobState.INSTALLED, "written")
    store.update_status("chair-01", "bb" * 32, "1.1.0", "aa" * 32, "none")  # booted, not confirmed, reverted
    assert store.jobs("chair-01")[2].state is JobState.REVERTED
    with pytest.raises(StoreError, match="unknown device"):
        store.queue_flash("chair-09", "aa" * 32)


def test_events_are_logged_in_order(store: Store) -> None:
    from dock.station.store import EventKind

    store.log_event(EventKind.AUTH_REFUSED, "1.2.3.4:5", None, "unknown device")
    store.log_event(EventKind.IMAGE, "p", "chair-01", "installed")
    assert [e["kind"] for e in store.events()] == ["auth-refused", "image"]
    assert store.events(EventKind.IMAGE)[0]["device_id"] == "chair-01"


def test_actors_and_finetunes_pick_devices_with_new_telemetry(store: Store) -> None:
    assert store.devices_with_new_telemetry() == [] and store.actor("aa" * 32) is None
    store.add_actor("aa" * 32, "env: kenv\n", b"weights", source="dock/artifacts/kenv-hsac-s1")
    store.add_actor("aa" * 32, "env: kenv\n", b"weights2", source="again")  # a later record replaces it
    got = store.actor("aa" * 32)
    assert (got.weights, got.source, got.parent_sha256) == (b"weights2", "again", None)
    d1 = store.begin_docking("chair-01", "peer")
    store.store_telemetry("chair-01", d1, [rec(1), rec(2)])
    assert store.devices_with_new_telemetry() == ["chair-01"]
    fid = store.record_finetune("chair-01", "aa" * 32, "bb" * 32, None, d1, 2, 100, 1, {"fit": {"kind": "constant"}})
    (ft,) = store.finetunes("chair-01")
    assert (ft.finetune_id, ft.upto_docking_id, ft.summary) == (fid, d1, {"fit": {"kind": "constant"}})
    assert store.devices_with_new_telemetry() == []
    d2 = store.begin_docking("chair-01", "peer")
    store.store_telemetry("chair-01", d2, [rec(2)])  # a duplicate: nothing new
    assert store.devices_with_new_telemetry() == []
    store.store_telemetry("chair-01", d2, [rec(3)])
    assert store.devices_with_new_telemetry() == ["chair-01"]


def test_removing_a_device_removes_its_rows(store: Store) -> None:
    d = store.begin_docking("chair-01", "peer")
    store.store_telemetry("chair-01", d, [rec(1)])
    store.record_finetune("chair-01", "aa" * 32, "bb" * 32, None, d, 1, 1, 1, {})
    store.remove_device("chair-01")
    assert list(store.telemetry()) == [] and store.sessions() == [] and store.devices() == [] and store.finetunes() == []


def test_two_stores_on_one_database_see_each_others_commits(db: Databases) -> None:
    with Store(db.url(), durable=False) as a, Store(db.url(), durable=False) as b:
        a.add_device("chair-01", b"k" * 32)
        assert b.has_device("chair-01")
        b.store_telemetry("chair-01", b.begin_docking("chair-01", "p"), [rec(1)])
        assert a.telemetry_keys("chair-01") == [(1, 1)]




def test_an_actor_keeps_its_critics_and_a_version_2_actor_has_none(db: Databases, monkeypatch) -> None:
    monkeypatch.setattr("dock.station.store.MIGRATIONS", MIGRATIONS[:2])
    monkeypatch.setattr("dock.station.store.SCHEMA_VERSION", 2)
    with Store(db.url(), durable=False) as s:
        s._x("INSERT INTO actors (sha256, run_config, weights, parent_sha256, source, added_at) VALUES (?, ?, ?, ?, ?, ?)",
             ("a" * 64, "env: kenv", b"w", None, "old", "2026-01-01"))
    monkeypatch.undo()
    with Store(db.url(), durable=False) as s:
        assert s.schema_version == SCHEMA_VERSION
        old = s.actor("a" * 64)
        assert old is not None and old.weights == b"w" and old.critics is None
        s.add_actor("b" * 64, "env: kenv", b"w2", critics=b"\x00critics\xff")
        assert s.actor("b" * 64).critics == b"\x00critics\xff"
        s.add_actor("b" * 64, "env: kenv", b"w3")  # a later record replaces the earlier, critics too
        assert s.actor("b" * 64).critics is None and s.actor("b" * 64).weights == b"w3"
