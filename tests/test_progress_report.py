"""A patient's progress across sessions (dock/report/patients.py, ``neurehab report --db --patient/--device``):
figures measured from the stored telemetry, the verdict, the three formats, and bad input in one line."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import pytest

from dock.finetune.patient_fit import repetitions
from dock.report.document import Document
from dock.report.html import to_html
from dock.report.patients import NoSessions, progress_document, session_progress, write_progress
from dock.station.store import Store
from firmware_sim.config import WheelchairConfig, load_exercise
from firmware_sim.flash import RamFlash
from firmware_sim.session_record import close_session
from firmware_sim.summary import summarise
from firmware_sim.tasks.telemetry import Telemetry
from firmware_sim.wheelchair import Wheelchair
from neurehab.cli import main

DAYS = ("2026-12-21T09:00:00Z", "2026-12-22T09:30:00Z", "2026-12-23T10:00:00Z")


def _session(store: Store, device: str, flash: RamFlash, seed: int, started: str | None, patient: str | None) -> dict:
    ex = replace(load_exercise("shoulder-flexion-quick"), repetitions=1)
    w = Wheelchair(WheelchairConfig(exercise=ex, patient="fatigue"), flash=flash, seed=seed)
    w.run_session()
    summary = summarise(w)
    if started is not None:  # None: a chair from before session records
        close_session(w, summary, patient=patient, started=started)
    else:
        w.firmware.telemetry.flush()
    w.close()
    tel = Telemetry(flash, 16)
    recs = tel.unsent()
    store.store_telemetry(device, store.begin_docking(device, "test"), recs)
    tel.acknowledge(recs[-1]["seq"])
    return summary


@pytest.fixture(scope="module")
def clinic(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("progress")
    db = root / "dock.db"
    summaries = []
    with Store(db, durable=False) as store:
        store.add_device("chair-a", b"k" * 32, patient="P-1")
        store.add_device("chair-b", b"k" * 32)
        flash = RamFlash()
        for i, day in enumerate(DAYS):
            summaries.append(_session(store, "chair-a", flash, i, day, None))  # filed under the device's P-1
        _session(store, "chair-a", flash, 7, None, None)  # no session record: dated by its upload
        _session(store, "chair-b", RamFlash(), 3, "2026-12-22T08:00:00Z", "P-2")
        store.record_finetune("chair-a", "a" * 64, "b" * 64, 1, 2, 750, 100, 0,
                              {"fit": {"profile": {"kind": "fatigue", "effort_nm": 4.2}, "rmse_nm": 0.3},
                               "gate": {"accepted": True}})
    return {"db": db, "root": root, "summaries": summaries}


def test_each_sessions_figures_are_measured_from_its_telemetry(clinic) -> None:
    with Store(clinic["db"], create=False) as store:
        rows = store.sessions(patient="P-1")
        progress = session_progress(store, rows)
        telemetry = list(store.telemetry("chair-a"))
    assert [p.dated_by for p in progress] == ["started"] * 3 + ["uploaded"]
    assert [p.date.strftime("%Y-%m-%dT%H:%M:%SZ") for p in progress[:3]] == list(DAYS)
    for p, summary in zip(progress[:3], clinic["summaries"]):
        mine = [r for r in telemetry if r["session"] == p.session]
        assert p.records == len(mine) == summary["coprocessor"]["inferences"]
        assert p.rom_deg == max(r["angle_deg"] for r in mine)
        # a flexion's time: the stepper's delays of its steps (each record's commanded interval, µs)
        assert math.isclose(p.rep_time_s, sum(json.loads(r["command"])[1] for r in mine) / 1e6, rel_tol=1e-9)
        assert p.repetitions == summary["session"]["repetitions_done"] and p.pace_s == 7.5
        assert p.stops == summary["stop_causes"] and p.actor == summary["image"]["metadata"]["run"]
        tau = repetitions(mine)[0].tau_p
        assert math.isclose(p.effort_nm, float(tau[tau > 0].mean()), rel_tol=1e-9)
        peak = max(abs(r["force_top_n"] - r["force_bottom_n"]) for r in mine)
        assert math.isclose(p.strain_peak_n, peak, rel_tol=1e-12)
    old = progress[3]
    assert old.repetitions is None and old.stops is None and old.actor is None and old.rom_deg is not None


def test_the_progress_report_in_three_formats(clinic, tmp_path) -> None:
    with Store(clinic["db"], create=False) as store:
        result = write_progress(store, tmp_path / "out", patient="P-1")
    data = json.loads(result.json.read_text())
    assert result.sessions == len(data["sessions"]) == 4 and data["patient"] == "P-1"
    assert data["verdict"] == result.verdict and result.verdict.startswith("Patient P-1: 4 session(s)")
    assert "Since the first session (2026-12-21)" in result.verdict and "Since the previous one" in result.verdict
    assert [f["fit"]["profile"]["kind"] for f in data["finetunes"]] == ["fatigue"]
    assert len(result.figures) == 3 and all(p.is_file() and p.stat().st_size > 5000 for p in result.figures)
    html = result.html.read_text()
    assert html.count("data:image/png;base64,") == 3 and "http://" not in html and "https://" not in html
    md = result.markdown.read_text()
    assert result.verdict in md and "| date | device | patient |" in md and "fatigue" in md
    assert "without a session record" in md  # the old session says what it lacks


def test_the_verdict_compares_with_the_first_and_the_previous_session(clinic) -> None:
    with Store(clinic["db"], create=False) as store:
        progress = session_progress(store, store.sessions(patient="P-1"))[:3]
    from dock.report.patients import verdict

    line = verdict("Patient P-1", progress)
    first, prev, last = progress
    d_first, d_prev = last.rom_deg - first.rom_deg, last.rom_deg - prev.rom_deg
    assert f"range of motion {last.rom_deg:.1f}° ({'+' if d_first >= 0 else '−'}{abs(d_first):.1f}°)" in line
    assert f"time per repetition {last.rep_time_s:.2f} s" in line and f"prescribed {last.pace_s:.2f} s" in line
    since_prev = line.split("Since the previous one")[1]
    assert f"range of motion {last.rom_deg:.1f}° ({'+' if d_prev >= 0 else '−'}{abs(d_prev):.1f}°)" in since_prev
    assert "One session so far" in verdict("Patient P-1", progress[:1])
    same_day = [replace(p, date=p.date.replace(day=21)) for p in progress]  # then the times tell them apart
    assert "3 session(s) from 2026-12-21 09:00 UTC to 2026-12-21 10:00 UTC" in verdict("Patient P-1", same_day)
    assert "Since the first (and previous) session (2026-12-22)" in verdict("Patient P-1", progress[1:])


def test_a_device_and_the_document_interface(clinic) -> None:
    with Store(clinic["db"], create=False) as store:
        doc = progress_document(store, device="chair-b")
        both = progress_document(store, patient="P-2", device="chair-b")
    assert isinstance(doc, Document) and doc.title == "NeuRehab progress: device chair-b"
    assert both.title == "NeuRehab progress: patient P-2 on device chair-b"
    html = to_html(doc)
    assert html.startswith("<!DOCTYPE html>") and html.count("data:image/png;base64,") == 3


def test_unknown_patients_and_devices_are_one_line_naming_the_known_ones(clinic) -> None:
    with Store(clinic["db"], create=False) as store:
        with pytest.raises(NoSessions, match=r"unknown patient 'P-9' .*known patients: P-1, P-2$"):
            progress_document(store, patient="P-9")
        with pytest.raises(NoSessions, match=r"unknown device 'chair-z' .*known devices: chair-a, chair-b$"):
            progress_document(store, device="chair-z")
        with pytest.raises(NoSessions, match="no sessions stored for patient 'P-2' and device 'chair-a'"):
            progress_document(store, patient="P-2", device="chair-a")


def test_the_command(clinic, tmp_path, capsys) -> None:
    out = tmp_path / "cli"
    assert main(["report", "--db", str(clinic["db"]), "--patient", "P-1", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert cap.out.startswith("Patient P-1: 4 session(s)") and (out / "progress.html").is_file()
    assert "neurehab report: [1/4] reading the dock's store" in cap.err and "\r" not in cap.err
    assert main(["report", "--db", str(clinic["db"]), "--patient", "P-9", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown patient 'P-9'" in err and "P-1, P-2" in err and "Traceback" not in err


@pytest.mark.parametrize("args, words", [
    (["--db", "x.db"], "--db needs --patient ID or --device ID"),
    (["--db", "x.db", "--patient", "Jane Doe"], "--patient 'Jane Doe' holds characters other than"),
    (["--db", "x.db", "--patient", "P\x01"], "control characters"),
    (["--db", "x.db", "--device", "a/b"], "is not a device id"),
    (["--from", "x.json", "--patient", "P-1"], "--patient and --device go with --db"),
    (["--from", "x.json", "--db", "x.db", "--patient", "P-1"], "give either --from"),
    ([], "give either --from"),
])
def test_usage_errors_are_one_line(args, words, tmp_path, capsys) -> None:
    with pytest.raises(SystemExit) as e:
        main(["report", *args, "--out", str(tmp_path)])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err


def test_a_missing_store_is_one_line(tmp_path: Path, capsys) -> None:
    assert main(["report", "--db", str(tmp_path / "none.db"), "--patient", "P-1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "none.db" in err and "Traceback" not in err


def test_stops_by_cause_and_fine_tunes_on_the_sessions_time_line(tmp_path) -> None:
    from tests.test_session_identity import info

    with Store(tmp_path / "d.db", durable=False) as store:
        store.add_device("c", b"k" * 32)
        steps = [{"seq": i, "session": 1, "t_us": 1000 * i, "repetition": 1, "step": i - 1, "angle_deg": float(i),
                  "force_top_n": 1.0, "force_bottom_n": 3.0 + i} for i in range(1, 4)]
        d1 = store.begin_docking("c", "p")
        store.store_telemetry("c", d1, [*steps, info(4, session=1, started="2026-12-21T09:00:00Z")])
        d2 = store.begin_docking("c", "p")
        store.store_telemetry("c", d2, [info(5, session=2, started="2026-12-22T09:00:00Z", stops=3, stops_operator=2)])
        store.record_finetune("c", "a" * 64, "b" * 64, None, d1, 3, 10, 0,
                              {"fit": {"profile": {"kind": "resistance", "effort_nm": 1.0, "resistance_nm": 2.5}}})
        result = write_progress(store, tmp_path / "o", patient="P-007")
    data = json.loads(result.json.read_text())
    s1, s2 = data["sessions"]
    assert s1["stops"] == {"force_limit": 1, "operator": 1} and s1["rom_deg"] == 3.0 and s1["strain_peak_n"] == 5.0
    assert s2["stops"] == {"force_limit": 1, "operator": 2} and s2["records"] == 0 and s2["rom_deg"] is None
    # the fine-tune used docking d1's telemetry: it sits at that session's date (the chair's clock), not its own
    assert data["finetunes"][0]["after_session_of"] == "2026-12-21T09:00:00Z"
    md = result.markdown.read_text()
    assert "force_limit 1, operator 2" in md and "no RL-step records at the dock" in md
    assert "protective stops 3 (+1)" in result.verdict


def test_progress_html_opens_in_headless_chromium(clinic, tmp_path) -> None:
    """As report.html (tests/test_report_browser.py): every image decodes, nothing errors or asks the network."""
    from benchmarks import browser

    why = browser.missing()
    if why is not None:
        pytest.skip(why)
    with Store(clinic["db"], create=False) as store:
        result = write_progress(store, tmp_path / "out", patient="P-1")
    shot = tmp_path / "progress_screenshot.png"
    with browser.Browser(tmp_path / "user-data", viewport=(1200, 900)) as b:
        b.visit(result.html.resolve().as_uri())
        images, broken = browser.images(b.page)
        first = b.page.evaluate("document.querySelector('body p').textContent")
        b.page.screenshot(path=str(shot), full_page=True)
    assert len(images) == len(result.figures) == 3
    assert [i.alt for i in broken] == []
    assert b.problems == [] and first == result.verdict  # the verdict is the page's first paragraph
    assert shot.is_file() and shot.stat().st_size > 0


def test_sessions_at_the_ends_of_the_years_a_record_may_name_render(tmp_path) -> None:
    # a chair whose clock was never set (1970) beside one far ahead: the date axes still draw (a year 9999 or
    # 0001 did not: matplotlib's padding went past its calendar, a traceback; such records are now kept aside)
    from rehab_link.records import STARTED_YEARS
    from tests.test_session_identity import info

    with Store(tmp_path / "d.db", durable=False) as store:
        store.add_device("c", b"k" * 32)
        for n, year in enumerate(STARTED_YEARS, start=1):
            steps = [{"seq": 10 * n + i, "session": n, "t_us": 1000 * i, "repetition": 1, "step": i,
                      "angle_deg": float(i), "force_top_n": 1.0, "force_bottom_n": 2.0} for i in range(3)]
            got = store.store_telemetry("c", store.begin_docking("c", "p"),
                                        [*steps, info(10 * n + 5, session=n, started=f"{year}-06-01T00:00:00Z")])
            assert got.refused == 0
        result = write_progress(store, tmp_path / "o", patient="P-007")
    assert [s["date"][:4] for s in json.loads(result.json.read_text())["sessions"]] == ["1970", "2999"]
    assert result.html.stat().st_size > 0


def test_a_hostile_chairs_huge_figures_read_short_in_the_verdict(tmp_path) -> None:
    # a force of 1e300 N is a finite number the store keeps; the verdict printed it with 300 digits
    from tests.test_session_identity import info

    with Store(tmp_path / "d.db", durable=False) as store:
        store.add_device("c", b"k" * 32)
        for n, force in ((1, 2.0), (2, -1e300)):
            steps = [{"seq": 10 * n + i, "session": n, "t_us": 1000 * i, "repetition": 1, "step": i,
                      "angle_deg": 1e300 * n, "force_top_n": force, "force_bottom_n": 1.0} for i in range(3)]
            store.store_telemetry("c", store.begin_docking("c", "p"),
                                  [*steps, info(10 * n + 5, session=n, started=f"2026-12-2{n}T09:00:00Z")])
        result = write_progress(store, tmp_path / "o", patient="P-007")
    assert "peak strain 1e+300 N (+1e+300 N)" in result.verdict and "range of motion 2e+300°" in result.verdict
    assert len(result.verdict) < 400 and "000000000000" not in result.markdown.read_text()


def test_a_stored_start_beyond_the_years_is_dated_by_its_upload(tmp_path) -> None:
    # a row stored before the years were checked (or written by hand): the report does not draw year 9999
    import sqlite3

    from dock.report.patients import BAD_START
    from tests.test_session_identity import info

    db = tmp_path / "d.db"
    with Store(db, durable=False) as store:
        store.add_device("c", b"k" * 32)
        for n in (1, 2):
            store.store_telemetry("c", store.begin_docking("c", "p"), [info(n, session=n)])
    with sqlite3.connect(db) as con:
        con.execute("UPDATE sessions SET started = '9999-12-31T23:59:59Z' WHERE session = 1")
        con.execute("UPDATE sessions SET started = '0001-01-01T00:00:00Z' WHERE session = 2")
    with Store(db, durable=False) as store:
        result = write_progress(store, tmp_path / "o", patient="P-007")
    assert [s["dated_by"] for s in json.loads(result.json.read_text())["sessions"]] == [BAD_START] * 2
    assert "2 session(s) hold a start time outside the years" in result.markdown.read_text()
