"""The ``neurehab`` command: help, dispatch, the env roll-out and the end-to-end demo on embedded defaults."""

from __future__ import annotations

import json
import subprocess
import sys

from neurehab.cli import SUBCOMMANDS, main
from neurehab.demo import SHIPPED_RUNS


def test_help_lists_every_subcommand(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    for name in SUBCOMMANDS:
        assert name in out


def test_unknown_subcommand_is_refused():
    proc = subprocess.run([sys.executable, "-m", "neurehab", "fly"], capture_output=True, text=True)
    assert proc.returncode == 2 and "unknown command 'fly'" in proc.stderr


def test_env_rollout_json(capsys):
    assert main(["env", "--env", "kenv", "--controller", "tracking", "--episodes", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["env"] == "NeuRehab/Kinematic-v0" and out["mean_length"] == 750 and out["mean_return"] > 4000


def test_demo_runs_the_closed_loop_on_shipped_actors(capsys, tmp_path):
    out_dir = tmp_path / "demo"
    assert main(["demo", "--out", str(out_dir), "--episodes", "1", "--finetune-steps", "300"]) == 0
    out = capsys.readouterr().out
    numbers = [int(line.split(".")[0][3:]) for line in out.splitlines() if line.startswith("== ") and line[3].isdigit()]
    assert numbers == list(range(1, 11))  # every stage numbered once, in order
    assert "test boot of the candidate image, confirmed" in out  # the dock's image was flashed and confirmed
    assert "against the 16-step Leaky baseline" in out and "per RL step: spikes" in out
    for name in ("dock.db", "dock.key", "dock.key.pub", "kenv-leaky-T16.img", "kenv-optimised.img", "session-1.json",
                 "session-2.json", "report/report.html", "report/report.md",
                 f"runs/{SHIPPED_RUNS['kenv']}/spttq/choice.json"):
        assert (out_dir / name).is_file(), name
    rows = int(out.split("telemetry rows stored at the dock: ")[1].split()[0])
    assert rows == 2 * 750  # two sessions of one 750-step KENV repetition each, stored once
    # it ends with the patient's progress over its two sessions and the dock view's command and URL
    progress = json.loads((out_dir / "progress" / "progress.json").read_text())
    assert progress["patient"] == "demo-patient-01" and len(progress["sessions"]) == 2
    assert all(s["repetitions"] == 1 and s["exercise"] == "shoulder-flexion-quick" for s in progress["sessions"])
    assert progress["verdict"].startswith("Patient demo-patient-01: 2 session(s)") and progress["verdict"] in out
    tail = out.rstrip().splitlines()[-2:]
    assert tail == [f"    neurehab dock serve --db {out_dir / 'dock.db'} --http 127.0.0.1:8420",
                    "  dock view: http://127.0.0.1:8420/"]

def test_the_denv_demo_closes_the_loop_on_a_resisting_patient(tmp_path, capsys) -> None:
    """``neurehab demo --env denv``: the population actor reaches the target on ``resistance`` (the constant-trained
    actor hovered there), the dock fine-tunes it from the DENV upload, and both sessions report a return and score."""
    out_dir = tmp_path / "demo"
    assert main(["demo", "--env", "denv", "--patient", "resistance", "--out", str(out_dir), "--episodes", "1",
                 "--finetune-steps", "100"]) == 0
    out = capsys.readouterr().out
    assert "test boot of the candidate image, confirmed" in out
    for i in (1, 2):
        session = json.loads((out_dir / f"session-{i}.json").read_text())["session"]
        assert session["repetitions_done"] == session["repetitions_target"] == 1
        assert len(session["returns"]) == 1 and len(session["scores"]) == 1
    finetune = json.loads((out_dir / "finetune" / "finetune.json").read_text())
    assert finetune["fit"]["profile"]["kind"] == "resistance" and finetune["transitions_seeded"] > 0
