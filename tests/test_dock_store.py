"""The dock's SQLite store: schema version and migrations, exactly-once telemetry, sessions, flash jobs."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from dock.store import MIGRATIONS, SCHEMA_VERSION, JobState, Store, StoreError, iso


def rec(seq: int, session: int = 1, **extra) -> dict:
    return {"seq": seq, "session": session, "t_us": 1000 * seq, "obs": [0.1 * seq, float("nan")], "action": [2.0],
            "command": [1, 500], "spikes": seq, "latency_us": float("nan"), **extra}


@pytest.fixture()
def store(tmp_path: Path) -> Store:
    s = Store(tmp_path / "dock.db", now=lambda: 1_700_000_000.25, durable=False)
    s.add_device("chair-01", b"k" * 32, "ward 3")
    yield s
    s.close()


def test_a_new_database_is_at_the_latest_schema_in_wal_mode(tmp_path: Path) -> None:
    with Store(tmp_path / "a.db") as s:
        assert s.schema_version == SCHEMA_VERSION == MIGRATIONS[-1][0] and s.journal_mode == "wal"
        assert s.db.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL: an acknowledged row is on disk
    with Store(tmp_path / "a.db") as s:  # reopening migrates nothing and keeps the version
        assert s.schema_version == SCHEMA_VERSION


def test_migrations_run_in_order_from_an_older_version(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "old.db"
    with Store(path) as s:
        s.add_device("chair-01", b"k" * 32)
    extra = (SCHEMA_VERSION + 1, "CREATE TABLE notes (device_id TEXT, note TEXT); CREATE INDEX notes_d ON notes (device_id)")
    monkeypatch.setattr("dock.store.MIGRATIONS", MIGRATIONS + (extra,))
    monkeypatch.setattr("dock.store.SCHEMA_VERSION", SCHEMA_VERSION + 1)
    with Store(path) as s:
        assert s.schema_version == SCHEMA_VERSION + 1 and s.has_device("chair-01")
        s.db.execute("INSERT INTO notes VALUES ('chair-01', 'x')")


def test_a_failing_migration_leaves_the_previous_version_whole(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "old.db"
    Store(path).close()
    broken = (SCHEMA_VERSION + 1, "CREATE TABLE half (x INTEGER); THIS IS NOT SQL")
    monkeypatch.setattr("dock.store.MIGRATIONS", MIGRATIONS + (broken,))
    monkeypatch.setattr("dock.store.SCHEMA_VERSION", SCHEMA_VERSION + 1)
    with pytest.raises(StoreError):
        Store(path)
    monkeypatch.undo()
    with Store(path) as s:
        assert s.schema_version == SCHEMA_VERSION
        assert s.db.execute("SELECT count(*) FROM sqlite_master WHERE name = 'half'").fetchone()[0] == 0


def test_a_newer_or_foreign_database_is_refused_in_one_line(tmp_path: Path) -> None:
    path = tmp_path / "new.db"
    Store(path).close()
    con = sqlite3.connect(path)
    con.execute("UPDATE schema_version SET version = 99")
    con.commit()
    con.close()
    with pytest.raises(StoreError, match="schema version 99, newer than"):
        Store(path)
    other = tmp_path / "other.db"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE cats (name TEXT)")
    con.commit()
    con.close()
    with pytest.raises(StoreError, match="not a dock database"):
        Store(other)
    (tmp_path / "junk.db").write_bytes(b"not sqlite at all" * 100)
    with pytest.raises(StoreError, match="not a usable dock database"):
        Store(tmp_path / "junk.db")
    with pytest.raises(StoreError, match="no dock database"):
        Store(tmp_path / "missing.db", create=False)


def test_telemetry_is_stored_exactly_once(store: Store) -> None:
    d1 = store.begin_docking("chair-01", "peer")
    assert store.store_telemetry("chair-01", d1, [rec(1), rec(2), rec(3)]) == (3, 0)
    d2 = store.begin_docking("chair-01", "peer")
    assert store.store_telemetry("chair-01", d2, [rec(2), rec(3), rec(4, session=2)]) == (1, 2)  # a re-sent batch
    assert store.telemetry_keys("chair-01") == [(1, 1), (1, 2), (1, 3), (2, 4)]
    rows = list(store.telemetry("chair-01"))
    assert rows[0]["obs"] == "[0.1,null]" and rows[0]["latency_us"] is None  # NaN: SQLite has none
    assert rows[1]["docking_id"] == d1  # the first copy is kept
    assert [(d["rows_stored"], d["rows_duplicate"]) for d in store.dockings("chair-01")] == [(3, 0), (1, 2)]


def test_unknown_fields_go_to_extra(store: Store) -> None:
    d = store.begin_docking("chair-01", "peer")
    store.store_telemetry("chair-01", d, [rec(1, patient_effort=0.5)])
    assert next(store.telemetry())["extra"] == '{"patient_effort":0.5}'


def test_a_failing_batch_stores_nothing(store: Store) -> None:
    d = store.begin_docking("chair-01", "peer")
    with pytest.raises(sqlite3.IntegrityError):
        store.store_telemetry("nobody", d, [rec(1)])  # foreign key: not a registered device
    assert list(store.telemetry()) == [] and store.sessions() == []


def test_sessions_count_new_rows_and_their_ranges(store: Store) -> None:
    d = store.begin_docking("chair-01", "peer")
    store.store_telemetry("chair-01", d, [rec(1), rec(2)])
    store.store_telemetry("chair-01", d, [rec(2), rec(3), rec(7, session=2)])
    s1, s2 = store.sessions("chair-01")
    assert (s1.session, s1.rows, s1.first_seq, s1.last_seq, s1.first_t_us, s1.last_t_us) == (1, 3, 1, 3, 1000, 3000)
    assert (s2.session, s2.rows, s2.first_seq, s2.last_seq) == (2, 1, 7, 7)
    assert s1.first_uploaded_at == iso(1_700_000_000.25) == "2023-11-14T22:13:20.250Z"


def test_nonces_are_single_use(store: Store) -> None:
    assert store.use_nonce("chair-01", "ab" * 32)
    assert not store.use_nonce("chair-01", "ab" * 32)
    assert store.use_nonce("chair-01", "cd" * 32)


def test_devices_are_unique(store: Store) -> None:
    with pytest.raises(StoreError, match="already exists"):
        store.add_device("chair-01", b"x" * 32)
    assert [d.device_id for d in store.devices()] == ["chair-01"] and store.device_secret("chair-01") == b"k" * 32
    assert store.device_secret("chair-02") is None


def test_flash_job_life(store: Store) -> None:
    store.add_image("aa" * 32, b"A" * 100, "1.0.0", "key")
    store.add_image("bb" * 32, b"B" * 120, "1.1.0", "key")
    first = store.queue_flash("chair-01", "aa" * 32)
    second = store.queue_flash("chair-01", "bb" * 32, force=True)
    jobs = store.jobs("chair-01")
    assert [j.state for j in jobs] == [JobState.SUPERSEDED, JobState.QUEUED] and jobs[1].force and jobs[1].size == 120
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


def test_removing_a_device_removes_its_rows(store: Store) -> None:
    d = store.begin_docking("chair-01", "peer")
    store.store_telemetry("chair-01", d, [rec(1)])
    store.remove_device("chair-01")
    assert list(store.telemetry()) == [] and store.sessions() == [] and store.devices() == []
