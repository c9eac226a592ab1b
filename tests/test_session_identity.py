"""Sessions know what they were: the wheelchair's session record (rehab_link.records), stored on the session's row
at the dock (schema 5) on both engines, validated field by field, and old databases read with None for it."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest

from dock.station.store import MIGRATIONS, SCHEMA_VERSION, Store
from dock.station.telemetry import TELEMETRY_FIELDS
from firmware_sim.flash import RamFlash
from firmware_sim.tasks.telemetry import RLStepRecord, Telemetry
from rehab_link.flash_layout import TELEMETRY_LOG
from rehab_link.records import (
    SESSION_KIND,
    STEP_FIELDS,
    RecordError,
    check_patient_id,
    check_started,
    session_problem,
)
from tests.test_dock_store import NOW, Databases, db, rec  # noqa: F401 - db: the two-engine fixture

SHA = "ab" * 32


def info(seq: int, session: int = 1, **over) -> dict:
    base = {"seq": seq, "session": session, "kind": SESSION_KIND, "patient": "P-007", "exercise": "shoulder-flexion",
            "image_sha256": SHA, "image_version": "1.2.0+3", "actor": "kenv-hsac-clinic-s1",
            "started": "2026-12-21T09:30:00.000Z", "pace_s": 7.5, "repetitions_asked": 5, "repetitions": 4,
            "timed_out": 1, "stops": 2, "stops_force_limit": 1, "stops_operator": 1, "faults": 0, "outcome": "protective_stop"}
    base.update(over)
    return {k: v for k, v in base.items() if v is not None}


@pytest.fixture()
def store(db: Databases):  # noqa: F811
    s = Store(db.url(), now=lambda: NOW, durable=False)
    s.add_device("chair-01", b"k" * 32, "ward 3", patient="P-default")
    s.add_device("chair-02", b"k" * 32)
    yield s
    s.close()


def test_the_step_record_is_declared_once() -> None:
    assert TELEMETRY_FIELDS is STEP_FIELDS
    from dataclasses import fields
    assert tuple(f.name for f in fields(RLStepRecord)) == STEP_FIELDS


def test_a_session_record_lands_on_its_session_row_and_is_no_telemetry_row(store: Store) -> None:
    d = store.begin_docking("chair-01", "p")
    got = store.store_telemetry("chair-01", d, [rec(1), rec(2), rec(3), info(4)])
    assert (got.stored, got.duplicates, got.refused) == (4, 0, 0)
    assert [r["seq"] for r in store.telemetry("chair-01")] == [1, 2, 3]  # the steps only
    [s] = store.sessions("chair-01")
    assert (s.rows, s.first_seq, s.last_seq) == (3, 1, 3)
    assert (s.patient, s.exercise, s.image_sha256, s.image_version, s.actor) == (
        "P-007", "shoulder-flexion", SHA, "1.2.0+3", "kenv-hsac-clinic-s1")
    assert (s.started, s.pace_s, s.repetitions_asked, s.repetitions, s.timed_out) == (
        "2026-12-21T09:30:00.000Z", 7.5, 5, 4, 1)
    assert s.stops == {"force_limit": 1, "operator": 1} and s.stop_count == 2
    assert (s.faults, s.outcome) == (0, "protective_stop")


def test_a_resent_session_record_is_a_duplicate_and_a_different_one_is_kept_aside(store: Store) -> None:
    d = store.begin_docking("chair-01", "p")
    store.store_telemetry("chair-01", d, [rec(1), info(2)])
    again = store.store_telemetry("chair-01", d, [rec(1), info(2)])
    assert (again.stored, again.duplicates, again.refused) == (0, 2, 0)
    other = store.store_telemetry("chair-01", d, [info(3, repetitions=5)])
    assert other.refused == 1 and "already has its session record (seq 2)" in other.reasons[0]
    assert store.sessions("chair-01")[0].repetitions == 4  # the stored one stands
    assert json.loads(store.refused_telemetry("chair-01")[0]["record"])["repetitions"] == 5  # nothing lost


def test_the_patient_is_the_records_or_the_devices_default(store: Store) -> None:
    d = store.begin_docking("chair-01", "p")
    store.store_telemetry("chair-01", d, [rec(1, session=1), info(2, session=1, patient=None),
                                          rec(3, session=2), info(4, session=2, patient="P-xyz")])
    store.store_telemetry("chair-01", d, [rec(5, session=3)])  # a chair that sends no session record
    store.store_telemetry("chair-02", store.begin_docking("chair-02", "p"), [rec(1, session=9)])
    by = {s.session: s for s in store.sessions()}
    assert (by[1].patient, by[2].patient, by[3].patient, by[9].patient) == ("P-default", "P-xyz", "P-default", None)
    assert by[3].exercise is None and by[3].stops is None and by[9].started is None
    assert store.patients() == ["P-default", "P-xyz"]
    assert [s.session for s in store.sessions(patient="P-default")] == [1, 3]
    assert [s.session for s in store.sessions("chair-01", patient="P-xyz")] == [2]
    assert store.sessions(patient="nobody") == []
    store.set_device_patient("chair-01", "P-new")  # a re-assigned device does not rewrite its history
    assert store.sessions(patient="P-default") and store.device("chair-01").patient == "P-new"


def test_a_session_record_without_steps_makes_its_row(store: Store) -> None:
    store.store_telemetry("chair-01", store.begin_docking("chair-01", "p"), [info(7, session=5, repetitions=0)])
    [s] = store.sessions()
    assert (s.session, s.rows, s.first_seq, s.last_seq, s.repetitions) == (5, 0, 7, 7, 0)


@pytest.mark.parametrize("field, value, words", [
    ("patient", "Jane\tDoe", "control characters"),
    ("patient", "x" * 65, "65 characters"),
    ("patient", "Jürgen", "non-ASCII"),
    ("patient", "a/b", "other than"),
    ("patient", 7, "must be a string"),
    ("image_sha256", "AB" * 32, "64 lowercase hex"),
    ("image_version", "one", "MAJOR.MINOR.PATCH"),
    ("started", "yesterday", "ISO-8601"),
    ("started", "2026-02-30T00:00:00Z", "not a real date"),
    ("started", "9999-12-31T23:59:59Z", "outside the years 1970-2999"),
    ("started", "0001-01-01T00:00:00Z", "outside the years 1970-2999"),
    ("repetitions", -1, "integer in [0"),
    ("repetitions", True, "integer in [0"),
    ("pace_s", float("nan"), "finite number"),
    ("stops_Force", 1, "not a stop cause"),
    ("stops_force_limit", -2, "stop count"),
    ("stops", 1, "add up to 2"),
    ("exercise", "", "1 to 120 printable"),
    ("actor", "a\nb", "1 to 120 printable"),
    ("colour", "red", "not a session record field"),
])
def test_a_bad_session_record_is_kept_aside_in_one_line_and_the_batch_goes_on(store: Store, field, value, words) -> None:
    bad = info(2, **{field: value})
    assert words in (session_problem(bad) or "")
    got = store.store_telemetry("chair-01", store.begin_docking("chair-01", "p"), [rec(1), bad, rec(3)])
    # one line naming the field (the link's own limits, e.g. no booleans, may word it first)
    assert (got.stored, got.refused) == (2, 1) and field in got.reasons[0] and "\n" not in got.reasons[0]
    assert store.sessions()[0].exercise is None  # nothing of it was stored


def test_patient_ids_are_checked_in_one_line() -> None:
    assert check_patient_id("P-001.a_b") == "P-001.a_b"
    for bad in ("", "x" * 65, "naïve", "a b", "a\x00", "../etc"):
        with pytest.raises(RecordError) as e:
            check_patient_id(bad)
        assert "\n" not in str(e.value) and "pseudonym" in str(e.value)
    assert check_started("2026-12-24T09:30:00Z") and check_started("2026-12-24T09:30:00.125Z")
    with Store(":memory:") as s:
        with pytest.raises(RecordError, match="'Mr Smith' holds characters other than"):
            s.add_device("c", b"k" * 32, patient="Mr Smith")
        assert not s.has_device("c")


# The dock's schema before issue 26 (version 4), as an older neurehab left it: written out here, not taken from
# MIGRATIONS, so that an edit of the released migrations cannot hide from this test.
_OLD_SESSIONS = """CREATE TABLE sessions (device_id TEXT NOT NULL REFERENCES devices(device_id) ON DELETE CASCADE,
    session INTEGER NOT NULL, rows INTEGER NOT NULL, first_seq INTEGER NOT NULL, last_seq INTEGER NOT NULL,
    first_t_us INTEGER, last_t_us INTEGER, first_uploaded_at TEXT NOT NULL, last_uploaded_at TEXT NOT NULL,
    PRIMARY KEY (device_id, session)) WITHOUT ROWID"""


def test_a_database_of_the_old_schema_opens_and_its_rows_read_none(tmp_path: Path) -> None:
    path = tmp_path / "old.db"
    con = sqlite3.connect(path)
    for version, sql in MIGRATIONS[:4]:  # the released DDL, with the sessions table checked against the copy above
        for statement in (s.strip() for s in sql.split(";")):
            if statement:
                con.execute(statement)
    con.execute("CREATE TABLE schema_version (version INTEGER NOT NULL)")
    con.execute("INSERT INTO schema_version VALUES (4)")
    cols = [r[1] for r in con.execute("PRAGMA table_info(sessions)")]
    assert cols == ["device_id", "session", "rows", "first_seq", "last_seq", "first_t_us", "last_t_us",
                    "first_uploaded_at", "last_uploaded_at"]
    con.execute("DROP TABLE sessions")
    con.execute(_OLD_SESSIONS)
    con.execute("INSERT INTO devices (device_id, secret, label, added_at) VALUES ('old-chair', x'00', '', '2025-01-01')")
    con.execute("INSERT INTO sessions VALUES ('old-chair', 4294967297, 10, 1, 10, 0, 900, '2025-01-02', '2025-01-02')")
    con.commit()
    con.close()
    with Store(path) as s:
        assert s.schema_version == SCHEMA_VERSION
        [row] = s.sessions()
        assert (row.device_id, row.rows, row.last_seq) == ("old-chair", 10, 10)
        assert all(getattr(row, f) is None for f in ("patient", "exercise", "image_sha256", "image_version", "actor",
                                                     "started", "repetitions", "timed_out", "stops", "faults"))
        assert s.patients() == [] and s.device("old-chair").patient is None
        # and the old chair's session goes on being filled, now with its record
        s.store_telemetry("old-chair", s.begin_docking("old-chair", "p"), [info(11, session=4294967297)])
        assert s.sessions()[0].patient == "P-007" and s.sessions()[0].rows == 10


def test_an_old_schema_database_migrates_on_both_engines(db: Databases, monkeypatch) -> None:  # noqa: F811
    monkeypatch.setattr("dock.station.store.MIGRATIONS", MIGRATIONS[:4])
    monkeypatch.setattr("dock.station.store.SCHEMA_VERSION", 4)
    with Store(db.url(), durable=False) as s:
        s.add_device("chair-01", b"k" * 32)
        s.store_telemetry("chair-01", s.begin_docking("chair-01", "p"), [rec(1), rec(2)])
        assert s.schema_version == 4 and s.sessions()[0].patient is None
    monkeypatch.undo()
    with Store(db.url(), durable=False) as s:
        assert s.schema_version == SCHEMA_VERSION
        assert s.sessions()[0].rows == 2 and s.sessions()[0].exercise is None
        s.store_telemetry("chair-01", s.begin_docking("chair-01", "p"), [info(3)])
        assert s.sessions(patient="P-007")[0].rows == 2


def test_the_chair_appends_its_session_record_after_unchanged_step_records() -> None:
    flash = RamFlash()
    t = Telemetry(flash, ram_records=64)
    step = RLStepRecord(10, 1, 0, (0.5,), (1.0,), (1, 500), 0.1, 0.2, 3.0, 90.0, 7, 6, 0.5, 150)
    t.record(step)
    t.flush()
    before = flash.read(TELEMETRY_LOG)
    seq = t.close_session({"exercise": "shoulder-flexion", "patient": "P-1", "actor": None})
    after = flash.read(TELEMETRY_LOG)
    assert after.startswith(before) and seq == 2 and t.closed_seq == 2
    last = json.loads(after.splitlines()[-1])
    assert last == {"seq": 2, "session": t.session, "kind": "session", "exercise": "shoulder-flexion", "patient": "P-1"}
    assert [r["seq"] for r in t.unsent()] == [1, 2]


def test_the_commands_take_patient_ids_and_refuse_bad_ones_in_one_line(tmp_path: Path, capsys) -> None:
    from neurehab.cli import main

    db = str(tmp_path / "dock.db")
    assert main(["dock", "add-device", "--db", db, "--id", "c1", "--identity-out", str(tmp_path / "c1.json"),
                 "--patient-id", "P-5"]) == 0
    assert json.loads(capsys.readouterr().out)["patient"] == "P-5"
    assert main(["dock", "devices", "--db", db, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)[0]["patient"] == "P-5"
    assert main(["dock", "sessions", "--db", db, "--patient", "P-6"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown patient 'P-6'; known: P-5" in err
    for command in (["dock", "add-device", "--db", db, "--id", "c2", "--identity-out", str(tmp_path / "c2.json")],
                    ["wheelchair"], ["dock", "sessions", "--db", db]):
        for bad in ("Jane Doe", "x" * 65, "ü", "a\x1b[31m"):
            with pytest.raises(SystemExit) as e:
                main([*command, "--patient-id" if command[0] != "dock" or command[1] == "add-device" else "--patient", bad])
            err = capsys.readouterr().err
            assert e.value.code == 2 and "pseudonym" in err and "Traceback" not in err
    with pytest.raises(SystemExit):
        main(["wheelchair", "--started", "2026-12-24 09:00"])
    assert "not an ISO-8601 UTC time" in capsys.readouterr().err


def test_set_patient_moves_a_chair_to_another_patient_and_old_sessions_keep_theirs(tmp_path: Path, capsys) -> None:
    from neurehab.cli import main

    db = str(tmp_path / "dock.db")
    assert main(["dock", "add-device", "--db", db, "--id", "c1", "--identity-out", str(tmp_path / "c1.json"),
                 "--patient-id", "P-5"]) == 0
    with Store(db, create=False) as s:
        s.store_telemetry("c1", s.begin_docking("c1", "p"), [rec(1, session=1), info(2, session=1, patient=None)])
    capsys.readouterr()
    assert main(["dock", "set-patient", "--db", db, "--id", "c1", "--patient-id", "P-9"]) == 0
    assert json.loads(capsys.readouterr().out) == {"device_id": "c1", "patient": "P-9", "was": "P-5"}
    with Store(db, create=False) as s:
        s.store_telemetry("c1", s.begin_docking("c1", "p"), [rec(1, session=2), info(2, session=2, patient=None)])
        filed = {row.session: row.patient for row in s.sessions(device_id="c1")}
        assert s.device("c1").patient == "P-9"
    assert filed == {1: "P-5", 2: "P-9"}  # the stored session keeps the patient it was filed under
    assert main(["dock", "set-patient", "--db", db, "--id", "c1", "--none"]) == 0
    assert json.loads(capsys.readouterr().out)["patient"] is None
    assert main(["dock", "set-patient", "--db", db, "--id", "nope", "--patient-id", "P-1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown device 'nope'" in err
    with pytest.raises(SystemExit) as e:
        main(["dock", "set-patient", "--db", db, "--id", "c1", "--patient-id", "Jane Doe"])
    assert e.value.code == 2 and "pseudonym" in capsys.readouterr().err
    assert main(["dock", "set-patient", "--db", str(tmp_path / "none.db"), "--id", "c1", "--none"]) == 2
    assert "no dock database" in capsys.readouterr().err


def test_a_session_record_the_engine_refuses_costs_that_record_not_the_batch(store: Store, monkeypatch) -> None:
    from dock.station.backends import BackendError

    def broken(*_a, **_k):
        raise BackendError("disk says no")

    monkeypatch.setattr(Store, "_store_session_record", broken)
    got = store.store_telemetry("chair-01", store.begin_docking("chair-01", "p"), [rec(1), info(2)])
    assert (got.stored, got.refused) == (1, 1) and "the store refused it: disk says no" in got.reasons[0]
    assert [r["seq"] for r in store.telemetry("chair-01")] == [1] and store.refused_telemetry()[0]["seq"] == 2


def test_a_session_record_and_a_step_record_of_one_key_are_a_conflict_kept_aside(store: Store) -> None:
    # the link's key (session, seq) names one record: a chair that reuses it (lost counters) has its second record
    # kept aside, whichever kind comes second, in the same batch or a later one; the first stands
    d = store.begin_docking("chair-01", "p")
    got = store.store_telemetry("chair-01", d, [rec(1), rec(2), info(2)])
    assert (got.stored, got.refused) == (2, 1) and "already a step record" in got.reasons[0]
    assert store.sessions("chair-01")[0].exercise is None
    got = store.store_telemetry("chair-01", d, [info(5, session=2)])
    later = store.store_telemetry("chair-01", d, [rec(5, session=2), rec(6, session=2)])
    assert (later.stored, later.refused) == (1, 1) and "session 2 seq 5" in later.reasons[0]
    assert "already its session record" in later.reasons[0] and "\n" not in later.reasons[0]
    assert [r["seq"] for r in store.telemetry("chair-01", 2)] == [6]
    assert len(store.refused_telemetry("chair-01")) == 2  # nothing lost
    again = store.store_telemetry("chair-01", d, [rec(1), rec(2), info(5, session=2)])  # a re-sent batch
    assert (again.duplicates, again.refused) == (3, 0)
