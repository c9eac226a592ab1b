"""Progress of long work (issue 26): a bar only on a terminal, whole lines in a file or pipe, one line per
stage of ``neurehab export``, ``neurehab report`` and the trainer; the trainer's run is the same with or
without its progress."""

from __future__ import annotations

import csv
import io
import json
import shutil
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from dock.cluster.progress import Progress
from dock.progress import LineBar, Stages, interactive, progress_bar

ARTIFACTS = Path(__file__).resolve().parents[1] / "dock" / "artifacts"


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


class _Ticks:
    """An injected clock: one second per reading."""

    def __init__(self) -> None:
        self.t = -1.0

    def __call__(self) -> float:
        self.t += 1.0
        return self.t


def test_a_bar_only_on_a_terminal():
    from tqdm import tqdm

    pipe, tty = io.StringIO(), _Tty()
    assert not interactive(pipe) and interactive(tty)
    assert isinstance(progress_bar(10, stream=pipe), LineBar)
    bar = progress_bar(10, stream=tty)
    assert isinstance(bar, tqdm)
    bar.close()
    closed = io.StringIO()
    closed.close()
    assert not interactive(closed)


def test_a_line_bar_writes_one_line_per_ten_percent_and_per_stage():
    out = io.StringIO()
    bar = LineBar(total=1000, unit="step", stream=out, clock=_Ticks())
    for i in range(1000):
        if i in (0, 500):
            bar.set_description(f"stage {i}")
        bar.update(1)
        bar.set_postfix(ret="1.0")
    bar.close()
    text = out.getvalue()
    lines = text.splitlines()
    assert "\r" not in text
    assert [ln for ln in lines if ln.startswith("stage") and "(at " in ln] == [lines[0], lines[6]]
    counted = [ln for ln in lines if "(at " not in ln]
    assert len(counted) == 10 and counted[-1].startswith("stage 500: 1000/1000 steps (100 %)")
    assert "ret 1.0" in counted[-1]


def test_a_line_bar_without_a_total_writes_its_stages_and_a_last_line():
    out = io.StringIO()
    bar = LineBar(stream=out, clock=_Ticks())
    bar.set_description("leaky k=1")
    bar.update(500)
    bar.total = 2000  # the sweep sizes its bar once a row has finished; the passed 25 % is not replayed
    bar.refresh()
    bar.update(300)
    bar.set_description("leaky k=2")
    bar.update(1200)
    bar.close()
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("leaky k=1 (at 0 steps")
    assert lines[1].startswith("leaky k=1: 800/2000 steps (40 %)")
    assert lines[2].startswith("leaky k=2 (at 800/2000")
    assert lines[-1].startswith("leaky k=2: 2000/2000 steps (100 %)") and len(lines) == 4


def test_stages_are_numbered_lines_with_elapsed_time():
    out = io.StringIO()
    st = Stages("neurehab x", 2, stream=out, clock=_Ticks())
    st("loading")
    st.stage("writing")
    assert out.getvalue().splitlines() == ["neurehab x: [1/2] loading (after 1.0 s)",
                                           "neurehab x: [2/2] writing (after 2.0 s)"]
    quiet = io.StringIO()
    Stages("neurehab x", stream=quiet, enabled=False)("loading")
    assert quiet.getvalue() == ""


def test_a_fan_out_in_a_log_is_its_job_lines_alone():
    out = io.StringIO()
    p = Progress(3, 2, "runs", stream=out)
    p.finished("a", False)
    p.finished("b", True, "boom")
    p.finished("c", False, extra="ok")
    p.close()
    assert out.getvalue().splitlines() == ["[1/3] done a", "[2/3] FAILED b: boom", "[3/3] done c: ok"]


def _metrics(run_dir: Path) -> list[dict]:
    with (run_dir / "metrics.csv").open() as fh:
        return [{k: v for k, v in r.items() if k not in ("steps_per_s", "wall_s")} for r in csv.DictReader(fh)]


def test_the_trainer_writes_lines_into_a_pipe_and_trains_the_same(tmp_path, capsys):
    from dock.cli import train_main

    base = ["--config", "smoke", "--env", "Pendulum-v1", "--algo", "hsac", "--steps", "450", "--seed", "4"]
    assert train_main([*base, "--out", str(tmp_path / "quiet"), "--no-progress"]) == 0
    assert capsys.readouterr().err == ""
    assert train_main([*base, "--out", str(tmp_path / "loud")]) == 0
    err = capsys.readouterr().err
    assert "\r" not in err and "450/450 steps (100 %)" in err and len(err.splitlines()) <= 12
    a, b = (load_file(str(tmp_path / n / "actor.safetensors")) for n in ("quiet", "loud"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert _metrics(tmp_path / "quiet") == _metrics(tmp_path / "loud") and _metrics(tmp_path / "quiet")


def test_export_says_each_stage(tmp_path, capsys):
    from dock.cli import export_main, keygen_main

    key = tmp_path / "dock.key"
    assert keygen_main(["--out", str(key)]) == 0
    run = tmp_path / "run"
    shutil.copytree(ARTIFACTS / "kenv-hsac-s1", run)
    capsys.readouterr()
    assert export_main([str(run), "--out", str(tmp_path / "a.img"), "--key", str(key), "--quant", "float32"]) == 0
    cap = capsys.readouterr()
    stages = [ln for ln in cap.err.splitlines() if ln.startswith("neurehab export: [")]
    assert [s.split("] ")[0] for s in stages] == ["neurehab export: [1/3", "neurehab export: [2/3", "neurehab export: [3/3"]
    assert "loading the actor of run" in stages[0] and "writing" in stages[-1]
    assert json.loads(cap.out)["quant"] == "float32"  # stdout stays the one JSON document


def test_report_says_each_stage_and_quiet_silences_it(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    from neurehab.cli import main

    run = tmp_path / "run"
    shutil.copytree(ARTIFACTS / "kenv-hsac-s1", run)
    capsys.readouterr()
    assert main(["report", "--from", str(run), "--out", str(tmp_path / "r")]) == 0
    err = capsys.readouterr().err.splitlines()
    assert [ln.split("] ")[0] for ln in err] == [f"neurehab report: [{i}/5" for i in range(1, 6)]
    assert main(["report", "--from", str(run), "--out", str(tmp_path / "r2"), "--quiet"]) == 0
    assert capsys.readouterr().err == ""
