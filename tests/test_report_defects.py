"""The report's defects found by a new user (issue 26), each pinned: the input's label, the verdict line, a sweep
given twice, a run with no finished episode, the integer histogram, the axis of a histogram with a far-off
reference, the terminal reward terms, the bus load's unit, the budget paragraph's grammar and count, the
budget file's name in ``report.json``, and the wall-clock WCRT column.

Inputs: one 2-second ``neurehab wheelchair`` session, a copy of a shipped training run, and a small sweep
folder written here in ``neurehab optimize``'s column names.
"""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from dock.report import write_report
from dock.report.sources import SourceKind, load_sources
from neurehab.cli import main

pytest.importorskip("matplotlib")

ARTIFACTS = Path(__file__).resolve().parents[1] / "dock" / "artifacts"
SWEEP_CSV = ("neuron,cutoff,mean_return,std_return,mean_length,spikes_per_rl_step\n"
             "leaky,16,10.0,1.0,70,300\nsleaky,6,9.5,1.0,70,200\n")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("defects")
    state, summary = root / "state", root / "session.json"
    assert main(["wheelchair", "--seconds", "2", "--quiet", "--state-dir", str(state), "--summary", str(summary)]) == 0
    run = root / "kenv-hsac-s1"
    shutil.copytree(ARTIFACTS / "kenv-hsac-s1", run)
    (run / "spttq").mkdir()
    (run / "spttq" / "sweep.csv").write_text(SWEEP_CSV)
    return {"root": root, "state": state, "summary": summary, "run": run}


def _budget(path: Path, doc: dict) -> Path:
    path.write_text(yaml.safe_dump(doc))
    return path


def test_a_summary_is_labelled_by_its_own_identity_not_session_session(inputs, tmp_path):
    (src,) = load_sources([inputs["summary"]])
    assert "session session" not in src.label
    assert "shoulder-flexion" in src.label and "patient constant" in src.label and "session.json" in src.label
    doc = json.loads(inputs["summary"].read_text())
    doc.update(device="chair-7", started_at="2026-12-24T01:00:00Z")
    other = tmp_path / "session.json"
    other.write_text(json.dumps(doc))
    (src,) = load_sources([other])
    assert "device chair-7" in src.label and "2026-12-24T01:00:00Z" in src.label
    # a summary with none of its identity keys: the file name, without the doubled word
    for key in ("patient", "exercise"):
        doc[key] = ""
    doc.pop("device"), doc.pop("started_at")
    other.write_text(json.dumps(doc))
    (src,) = load_sources([other])
    assert src.label == "session"
    # two summaries of one identity stay distinct inputs
    twin = tmp_path / "twin" / "session.json"
    twin.parent.mkdir()
    shutil.copy(inputs["summary"], twin)
    a, b = load_sources([inputs["summary"], twin])
    assert a.label != b.label


def test_the_report_opens_with_a_one_line_verdict(inputs, tmp_path):
    b = _budget(tmp_path / "b.yaml", {"version": 1, "deadline_misses": 0})
    r = write_report([inputs["summary"], inputs["state"]], tmp_path / "r", b)
    md = r.markdown.read_text().splitlines()
    first = next(line for line in md[1:] if line.strip())
    assert first.startswith("Verdict: passes budget") and "schedulable" in first and "deadline miss" in first
    assert json.loads(r.json.read_text())["verdict"] == first == r.verdict
    html = r.html.read_text()
    assert html.index("Verdict: passes budget") < html.index("<table>")


def test_a_sweep_given_with_its_run_appears_once(inputs, tmp_path):
    srcs = load_sources([inputs["run"], inputs["run"] / "spttq", inputs["run"]])
    assert [s.kind for s in srcs].count(SourceKind.SWEEP) == 1
    assert [s.kind for s in srcs].count(SourceKind.TRAINING_RUN) == 1
    r = write_report([inputs["run"], inputs["run"] / "spttq"], tmp_path / "r", None)
    md = r.markdown.read_text()
    assert md.count("Table II: every (neuron, cut-off)") == 2  # once under Spike budget, once under Optimiser
    assert md.count(": cost per cut-off") == 1


def test_a_run_with_no_finished_episode_says_what_it_holds(inputs, tmp_path):
    run = tmp_path / "fresh-run"
    shutil.copytree(inputs["run"], run)
    header = (run / "metrics.csv").read_text().splitlines()[0]
    (run / "metrics.csv").write_text(header + "\n")
    r = write_report([run], tmp_path / "r", None)
    md = r.markdown.read_text()
    assert "No training run among the inputs" not in md
    assert "no finished episode" in md and "actor.safetensors" in md and "30000 steps planned" in md


def _axes():
    from dock.report.figures import new_figure

    fig, (ax,) = new_figure()
    return ax


@pytest.mark.parametrize("values", [[6] * 9, [6] * 9 + [16], [2, 3, 3, 4, 20]])
def test_integer_values_get_one_unit_bars_centred_on_them(values):
    from dock.report.figures import distribution

    ax = _axes()
    distribution(ax, values, "time steps per RL step")
    bars = [(p.get_x(), p.get_x() + p.get_width()) for p in ax.patches]
    assert sorted((a + b) / 2 for a, b in bars) == pytest.approx(sorted(set(values)))
    assert all(b - a <= 1.0 for a, b in bars)
    lo, hi = ax.get_xlim()
    assert lo >= min(values) - 1 and hi <= max(values) + 1


def test_the_axis_spans_the_data_and_names_a_far_reference():
    from dock.report.figures import distribution

    resp = [155 + (i % 7) for i in range(80)] + [341]
    ax = _axes()
    distribution(ax, resp, "control response (µs)", refs={"deadline µs": 3000.0})
    lo, hi = ax.get_xlim()
    assert 140 < lo < 155 and 341 < hi < 400
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any("deadline" in t and "3000" in t and "off the axis" in t for t in texts)
    ax = _axes()  # a reference within the data is drawn where it is
    distribution(ax, resp, "control response (µs)", refs={"deadline µs": 200.0})
    assert [ln.get_xdata()[0] for ln in ax.get_lines() if ln.get_color() == "tab:red"] == [200.0]


def test_terminal_reward_terms_are_drawn_apart(tmp_path):
    from dock.report.behaviour import reward_figure, terminal_terms
    from dock.report.episode import Trace

    n = 50
    info = {"r_progress": np.full(n, 5.0), "r_sp": -np.linspace(0, 2, n), "r_final": np.r_[np.zeros(n - 1), 278.0],
            "r_fall": np.zeros(n), "theta": np.zeros(n)}
    assert terminal_terms(info) == ["r_final", "r_fall"]  # r_final by its data, r_fall as DENV declares it
    tr = Trace("NeuRehab/Kinematic-v0", "test", 0, 0.1, info["r_progress"] + info["r_sp"] + info["r_final"], info)
    fig = reward_figure(tr, tmp_path)
    assert fig.path.is_file() and "r_final" in fig.caption and "278.0" in fig.caption


def test_bus_load_is_one_unit_percent_and_the_budget_file_name_is_plain(inputs, tmp_path):
    s = json.loads(inputs["summary"].read_text())
    pct = f"{100 * s['bus']['load']:.2f}"
    b = _budget(tmp_path / "bus.yaml", {"version": 1, "bus_load": 0.6, "latency_us": 1e6})
    r = write_report([inputs["summary"]], tmp_path / "r", b)
    md = r.markdown.read_text()
    budget_part = md[md.index("## Budget check"):md.index("## Timing")]
    row = next(line for line in budget_part.splitlines() if "bus_load (max)" in line)
    assert f"| {pct} | 60.00 | % of the bit rate |" in row
    assert f"load {pct} %" in md  # the Timing section's figure, the same number in the same unit
    assert budget_part.count("% of the bit rate throughout") == 1
    doc = json.loads(r.json.read_text())
    assert doc["budget"]["file"] == str(b)


def test_the_budget_paragraph_has_a_subject_and_counts_the_budgeted_figures(inputs, tmp_path):
    s = json.loads(inputs["summary"].read_text())
    b = _budget(tmp_path / "tight.yaml", {"version": 1, "latency_us": s["coprocessor"]["latency_us"]["mean"] / 2,
                                          "deadline_misses": 0})
    r = write_report([inputs["summary"], inputs["run"]], tmp_path / "r", b)
    md = r.markdown.read_text()
    assert "The inputs FAILS" not in md and "inputs fail budget" in md
    assert "1 of the 2 budgeted figure(s) measured" in md
    assert r.exit_code == 1


def test_a_wall_clock_task_over_its_wcrt_says_why(inputs):
    from dock.report.timing import _task_table

    s = json.loads(inputs["summary"].read_text())
    virtual = _task_table(s)
    wall = copy.deepcopy(s)
    wall["time"].update(clock="wall", lateness={"count": 10, "mean_us": 50.0, "p99_us": 900, "max_us": 900})
    for t in wall["tasks"]:
        if t.get("response") and t.get("predicted_wcrt_us") is not None:
            t["response"]["max_us"] = t["predicted_wcrt_us"] + 900
    table = _task_table(wall)
    col = table.header.index("max ≤ WCRT")
    cells = {r[col] for r in table.rows}
    assert cells == {"NO: host lateness in the max"}
    assert "host's lateness" in table.caption and "host's lateness" not in virtual.caption
    assert {r[col] for r in virtual.rows} <= {"yes", "-"}


def test_a_sessions_report_over_step_records_with_null_fields(tmp_path) -> None:
    # a chair that writes null for a step's repetition, time or angle (the store keeps them as NULL): the session's
    # report (and its page in the dock's view) was a TypeError in the exercise figure
    from dock.report.web_pages import session_report_html
    from dock.station.store import Store

    with Store(tmp_path / "d.db", durable=False) as store:
        store.add_device("c", b"k" * 32)
        nulls = [{"seq": 1, "session": 3, "t_us": 1000, "repetition": None, "step": None, "angle_deg": None},
                 {"seq": 2, "session": 3, "t_us": None, "repetition": 1, "step": 0, "angle_deg": 4.0},
                 {"seq": 3, "session": 3, "t_us": 3000, "repetition": 1, "step": 1, "angle_deg": None,
                  "force_top_n": 2.0},
                 {"seq": 1, "session": 4, "repetition": None}]
        store.store_telemetry("c", store.begin_docking("c", "p"), nulls)
        html = session_report_html(store, "c", 3)
        assert "The exercise on the wheelchair" in html
        assert "no RL-step record names its repetition and time" in session_report_html(store, "c", 4)
