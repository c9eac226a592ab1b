"""``neurehab report``: input detection, the budget check, the written report, and the flash gate.

Inputs are made here: a 2-second ``neurehab wheelchair`` session (summary + state dir) and a copy of a
shipped training run; the report reads them exactly as a user's files.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest
import yaml

from rehab_link.messages import session_ordinal
from dock.spttq.budget import Metric, Statistic, budget_from_dict
from dock.report import write_report
from dock.report.budget_check import check, measurements
from dock.report.gate import GateError, refusal
from dock.report.sessions import loose_telemetry
from dock.report.sources import SourceError, SourceKind, load_sources
from neurehab.cli import main

ARTIFACTS = Path(__file__).resolve().parents[1] / "dock" / "artifacts"

pytest.importorskip("matplotlib")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("report-inputs")
    state, summary = root / "state", root / "summary.json"
    rc = main(["wheelchair", "--seconds", "2", "--quiet", "--state-dir", str(state), "--summary", str(summary)])
    assert rc == 0
    run = root / "kenv-hsac-s1"
    shutil.copytree(ARTIFACTS / "kenv-hsac-s1", run)
    return {"root": root, "state": state, "summary": summary, "run": run}


@pytest.fixture(scope="module")
def report(inputs, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    return write_report([inputs["summary"], inputs["state"], inputs["run"]], out, None)


def _budget_file(path: Path, doc: dict) -> Path:
    path.write_text(yaml.safe_dump(doc))
    return path


# ------------------------------------------------------------------------------------------- detection
def test_each_input_kind_is_detected(inputs):
    kinds = [s.kind for s in load_sources([inputs["summary"], inputs["state"], inputs["run"]])]
    assert kinds == [SourceKind.WHEELCHAIR_SUMMARY, SourceKind.WHEELCHAIR_STATE, SourceKind.TRAINING_RUN]
    # a folder that is none of the kinds stands for its children (the demo's --out)
    assert {s.kind for s in load_sources([inputs["root"]])} == set(kinds)


def test_a_path_that_is_no_input_is_one_line_and_exit_2(tmp_path, capsys):
    junk = tmp_path / "notes.txt"
    junk.write_text("hello")
    with pytest.raises(SourceError, match="notes.txt"):
        load_sources([junk])
    assert main(["report", "--from", str(junk), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("neurehab report: error:") and "notes.txt" in err[0]
    assert main(["report", "--from", str(tmp_path / "missing"), "--out", str(tmp_path / "r")]) == 2


def test_a_bad_budget_file_is_exit_2(inputs, tmp_path, capsys):
    bad = _budget_file(tmp_path / "b.yaml", {"version": 1, "latency": 5})
    assert main(["report", "--from", str(inputs["summary"]), "--out", str(tmp_path / "r"), "--budget", str(bad)]) == 2
    assert "unknown key 'latency'" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------- budget check
def test_measurements_are_the_summarys_figures(inputs):
    srcs = load_sources([inputs["summary"]])
    s = json.loads(inputs["summary"].read_text())
    m = measurements(srcs, [])[srcs[0].label]
    assert m[(Metric.LATENCY_US, Statistic.MAX)] == s["coprocessor"]["latency_us"]["max"]
    assert m[(Metric.SPIKES_PER_RL_STEP, Statistic.MEAN)] == s["coprocessor"]["spikes_per_rl_step"]["mean"]
    assert m[(Metric.DEADLINE_MISSES, Statistic.TOTAL)] == s["control"]["deadline_misses"]
    assert m[(Metric.BUS_LOAD, Statistic.MAX)] == s["bus"]["load"]


def test_budget_check_fails_exactly_the_limits_tightened_below_the_measurement(inputs):
    srcs = load_sources([inputs["summary"], inputs["state"]])
    measured = measurements(srcs, loose_telemetry(srcs))
    label = srcs[0].label
    m = measured[label]
    lat, energy = m[(Metric.LATENCY_US, Statistic.MEAN)], m[(Metric.ENERGY_UJ, Statistic.MAX)]
    at = budget_from_dict({"version": 1, "latency_us": lat, "energy_uj": {"max": energy}})
    assert check(at, measured) == ([], [])  # a limit equal to the measurement passes (inclusive)
    tight = budget_from_dict({"version": 1, "latency_us": lat * 0.99, "energy_uj": {"max": energy}, "bus_load": 1.0})
    findings, unchecked = check(tight, measured)
    assert [(f.source, f.metric, f.statistic, f.measured) for f in findings] == [
        (label, Metric.LATENCY_US, Statistic.MEAN, lat)]
    assert unchecked == []


def test_budget_limits_no_input_measures_are_listed_unchecked(inputs):
    run_only = load_sources([inputs["run"]])
    findings, unchecked = check(budget_from_dict({"version": 1, "bus_load": 0.0}), measurements(run_only, []))
    assert findings == [] and unchecked == [(Metric.BUS_LOAD, Statistic.MAX)]


def test_cli_budget_gate(inputs, tmp_path, capsys):
    s = json.loads(inputs["summary"].read_text())
    spikes = s["coprocessor"]["spikes_per_rl_step"]["mean"]
    ok = _budget_file(tmp_path / "ok.yaml", {"version": 1, "spikes_per_rl_step": spikes, "deadline_misses": 0,
                                             "bus_load": {"max": 1.0}})
    assert main(["report", "--from", str(inputs["summary"]), "--out", str(tmp_path / "ok"), "--budget", str(ok)]) == 0
    assert "within budget" in capsys.readouterr().out
    tight = _budget_file(tmp_path / "tight.yaml", {"version": 1, "spikes_per_rl_step": spikes / 2,
                                                   "bus_load": {"max": s["bus"]["load"] / 2}})
    assert main(["report", "--from", str(inputs["summary"]), "--out", str(tmp_path / "bad"), "--budget", str(tight)]) == 1
    out = capsys.readouterr().out
    assert "over budget" in out and "spikes_per_rl_step (mean)" in out and "bus_load (max)" in out
    md = (tmp_path / "bad" / "report.md").read_text()
    assert "## Budget check" in md and "FAILS" in md
    verdict = json.loads((tmp_path / "bad" / "report.json").read_text())["budget"]
    assert verdict["passed"] is False and {o["metric"] for o in verdict["over"]} == {"spikes_per_rl_step", "bus_load"}


# ------------------------------------------------------------------------------------------- the report
def test_report_has_every_section_filled_from_the_inputs(report):
    md = report.markdown.read_text()
    for title in ("## Timing", "## Spike budget", "## Behaviour", "### Training curves"):
        assert title in md
    names = {p.name for p in report.figures}
    for stem in ("timing1-response.png", "timing1-cpu.png", "timing1-bus.png", "timing1-control.png",
                 "spikes1-distributions.png", "spikes1-layers.png", "spikes1-margin.png", "behaviour1-exercise.png",
                 "kenvSimComps.png", "kenvRewComps.png", "kenv-repetition.gif", "training.png"):
        assert stem in names
    for p in report.figures:
        assert p.is_file() and p.stat().st_size > 0
    linked = set(re.findall(r"!\[[^]]*\]\(([^)]+)\)", md))
    assert linked == names
    # the replay agreed with the recorded totals, so per-layer spikes are reported, not marked absent
    assert "Spikes per layer and synaptic operations: not recorded" not in md
    assert report.exit_code == 0 and report.passed is None


def test_html_is_self_contained(report):
    html = report.html.read_text()
    srcs = re.findall(r'src="([^"]*)"', html)
    assert len(srcs) == len(report.figures)
    assert all(s.startswith(("data:image/png;base64,", "data:image/gif;base64,")) for s in srcs)
    assert not re.search(r"(href|src)=\"(https?:|//)", html) and "<script" not in html


def test_the_animation_is_several_frames_of_the_envs_renderer(report):
    from PIL import Image

    gif = next(p for p in report.figures if p.suffix == ".gif")
    with Image.open(gif) as im:
        assert im.n_frames > 10 and im.size == (320, 320)


# ------------------------------------------------------------------------------------------- flash gate
def _passing_and_failing(inputs, tmp_path) -> tuple[Path, Path]:
    s = json.loads(inputs["summary"].read_text())
    lat = s["coprocessor"]["latency_us"]["mean"]
    dirs = []
    for name, limit in (("pass", lat), ("fail", lat / 2)):
        b = _budget_file(tmp_path / f"{name}.yaml", {"version": 1, "latency_us": limit})
        write_report([inputs["summary"]], tmp_path / name, b)
        dirs.append(tmp_path / name)
    return dirs[0], dirs[1]


def test_gate_refuses_a_failed_report_and_another_image(inputs, tmp_path, report):
    ok, bad = _passing_and_failing(inputs, tmp_path)
    sha = json.loads(inputs["summary"].read_text())["image"]["sha256"]
    assert refusal(ok, sha) is None
    assert "fails budget" in refusal(bad, sha)
    assert "not this one" in refusal(ok, "0" * 64)
    with pytest.raises(GateError, match="without --budget"):
        refusal(report.out_dir, sha)
    with pytest.raises(GateError, match="does not exist"):
        refusal(tmp_path / "nowhere", sha)


def test_dock_flash_refuses_an_image_whose_report_fails_unless_forced(inputs, tmp_path, capsys):
    ok, bad = _passing_and_failing(inputs, tmp_path)
    db = tmp_path / "dock.db"
    assert main(["dock", "add-device", "--db", str(db), "--id", "chair-1", "--identity-out", str(tmp_path / "id")]) == 0
    image = inputs["state"] / "slot-active.img"
    shipped_pub = Path(__file__).resolve().parents[1] / "firmware_sim" / "images" / "shipped.pub"
    flash = ["dock", "flash", str(image), "--device", "chair-1", "--db", str(db), "--trusted-key", str(shipped_pub)]
    capsys.readouterr()
    assert main([*flash, "--report", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "fails budget" in err and "latency_us" in err
    assert main([*flash, "--report", str(bad), "--force-report"]) == 0
    assert main([*flash, "--report", str(ok)]) == 0
    assert main([*flash, "--report", str(tmp_path / "nowhere")]) == 2


def test_the_dock_store_is_an_input(inputs, tmp_path):
    from dock.report.sources import read_telemetry_log
    from dock.station.store import Store

    records = read_telemetry_log(inputs["state"] / "telemetry.jsonl")
    db = tmp_path / "dock.db"
    with Store(db, durable=False) as store:
        store.add_device("chair-1", b"k" * 32)
        store.store_telemetry("chair-1", store.begin_docking("chair-1", "test"), records)
    (src,) = load_sources([db])
    assert src.kind is SourceKind.STORE
    (tel,) = loose_telemetry([src])
    assert [r["spikes"] for r in tel.records] == [r["spikes"] for r in records]
    m = measurements([src], [tel])[tel.label]
    assert m[(Metric.SPIKES_PER_RL_STEP, Statistic.MAX)] == max(r["spikes"] for r in records)
    # an SQLite file that is not a dock store is refused without being touched
    import sqlite3

    other = tmp_path / "other.db"
    sqlite3.connect(other).execute("CREATE TABLE t (x)").connection.commit()
    before = other.read_bytes()
    with pytest.raises(SourceError, match="not a dock store"):
        load_sources([other])
    assert other.read_bytes() == before


# ------------------------------------------------------------------------------------------- two sessions
@pytest.fixture(scope="module")
def two_sessions(tmp_path_factory) -> dict[str, Path]:
    """Two short sessions on one state dir: the shipped image, then another image (test-booted; the shipped one
    stays in the other slot), and a dock store holding both sessions' records and both images as 'dock flash'
    stores them (keyed by the file's SHA-256)."""
    import hashlib

    import numpy as np

    from dock.station.store import Store
    from neuromorphic_coproc import (
        NeuronKind,
        Quantisation,
        SigningKey,
        SpikingActorSpec,
        build_image,
    )
    from neuromorphic_coproc.keys import public_key_pem

    root = tmp_path_factory.mktemp("two-sessions")
    key = SigningKey.generate()
    spec = SpikingActorSpec.random(5, 1, (16, 16), seed=3, neuron=NeuronKind.SLEAKY, T=8, tau=3, action_scale=24.0,
                                   action_bias=26.0).replace(metadata={"env": "NeuRehab/Kinematic-v0"})
    img, pub = root / "other.img", root / "other.pub"
    img.write_bytes(build_image(spec, Quantisation.INT8, key, calibration=np.zeros((4, 5), np.float32)))
    pub.write_bytes(public_key_pem(key.public_key))
    state = root / "state"
    quick = ["wheelchair", "--exercise", "shoulder-flexion-quick", "--seconds", "1", "--quiet", "--state-dir", str(state)]
    assert main([*quick, "--summary", str(root / "s1.json")]) == 0
    assert main([*quick, "--summary", str(root / "s2.json"), "--image", str(img), "--trusted-key", str(pub)]) == 0
    from dock.report.sources import read_telemetry_log

    db = root / "dock.db"
    with Store(db, durable=False) as store:
        store.add_device("chair-1", b"k" * 32)
        store.store_telemetry("chair-1", store.begin_docking("chair-1", "test"),
                              read_telemetry_log(state / "telemetry.jsonl"))
        for slot in sorted(state.glob("slot-*.img")):
            data = slot.read_bytes()
            sha = hashlib.sha256(data).hexdigest()
            store.add_image(sha, data, "0.0.0+0", "test", str(slot))
            store.queue_flash("chair-1", sha)
    return {"root": root, "state": state, "db": db, "s1": root / "s1.json", "s2": root / "s2.json"}


def test_each_summary_pairs_with_its_own_session_and_image(two_sessions):
    from dock.report.replay import replay
    from dock.report.sessions import pair
    from dock.report.sources import read_telemetry_log

    log = read_telemetry_log(two_sessions["state"] / "telemetry.jsonl")
    summaries = [json.loads(two_sessions[k].read_text()) for k in ("s1", "s2")]
    assert [session_ordinal(s["telemetry"]["session"]) for s in summaries] == [1, 2]  # boots 1 and 2
    assert summaries[0]["image"]["sha256"] != summaries[1]["image"]["sha256"]
    for where in ("state", "db"):  # the state dir keeps both slots; the store keys images by the file's SHA-256
        p = pair(load_sources([two_sessions["s1"], two_sessions["s2"], two_sessions[where]]))
        assert p.loose == []
        for n, (ses, summ) in enumerate(zip(p.sessions, summaries), start=1):
            tel = ses.telemetry
            own = [r["seq"] for r in log if r["session"] == summ["telemetry"]["session"]]
            assert tel is not None and [r["seq"] for r in tel.records] == own and own
            assert own[0] == summ["telemetry"]["first_seq"] and own[-1] <= summ["telemetry"]["last_seq"]
            assert tel.image_sha256 == summ["image"]["sha256"] and tel.image is not None
            rp = replay(tel.records, tel.image)
            assert rp.spikes_per_layer is not None, rp.reason
            assert rp.spikes_per_layer.sum(axis=1).tolist() == [r["spikes"] for r in tel.records]
    # each image replays only its own session: the other session's records disagree with it
    p = pair(load_sources([two_sessions["s1"], two_sessions["s2"], two_sessions["state"]]))
    (a, b) = (s.telemetry for s in p.sessions)
    assert replay(a.records, b.image).spikes_per_layer is None and replay(b.records, a.image).spikes_per_layer is None


def test_unclaimed_sessions_get_the_image_whose_replay_reproduces_them(two_sessions):
    sums = [json.loads(two_sessions[k].read_text())["image"]["sha256"] for k in ("s1", "s2")]
    loose = loose_telemetry(load_sources([two_sessions["db"]]))
    assert [t.image_sha256 for t in loose] == sums and all("session" in t.label for t in loose)
    assert [t.replayed.spikes_per_layer is not None for t in loose] == [True, True]


def test_an_older_summary_pairs_only_with_records_that_are_exactly_its_steps(two_sessions, tmp_path):
    from dock.report.sessions import pair
    from dock.report.sources import read_telemetry_log

    log = read_telemetry_log(two_sessions["state"] / "telemetry.jsonl")
    old = json.loads(two_sessions["s2"].read_text())
    for k in ("session", "first_seq", "last_seq"):
        del old["telemetry"][k]
    older = tmp_path / "older.json"
    older.write_text(json.dumps(old))
    # the session ended with records still in RAM: the flash holds fewer than its steps, so nothing pairs
    (ses,) = pair(load_sources([older, two_sessions["state"]])).sessions
    assert ses.telemetry is None and "does not name its records" in ses.note
    # a summary whose steps are exactly the session's flashed records pairs with them
    recs = [r for r in log if session_ordinal(r["session"]) == 2]
    for key, name in (("spikes_per_rl_step", "spikes"), ("time_steps_per_rl_step", "time_steps"), ("latency_us", "latency_us")):
        v = [float(r[name]) for r in recs]
        old["coprocessor"][key].update(min=min(v), max=max(v), mean=sum(v) / len(v))
    old["coprocessor"]["inferences"] = len(recs)
    older.write_text(json.dumps(old))
    (ses,) = pair(load_sources([older, two_sessions["state"]])).sessions
    assert ses.telemetry is not None and [r["seq"] for r in ses.telemetry.records] == [r["seq"] for r in recs]


def test_the_timing_section_of_each_session_has_its_telemetry(two_sessions, tmp_path):
    from dock.report.sessions import pair
    from dock.report.timing import timing_section

    p = pair(load_sources([two_sessions["s1"], two_sessions["s2"], two_sessions["db"]]))
    sec = timing_section(p.sessions, tmp_path)
    assert {f.path.name for f in sec.figures()} >= {"timing1-control.png", "timing2-control.png"}
    assert not [a for a in sec.absences() if "No telemetry paired" in a]
