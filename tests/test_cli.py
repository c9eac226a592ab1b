"""The ``neurehab`` command: help, dispatch, the env roll-out and the end-to-end demo on embedded defaults."""

from __future__ import annotations

import json
import subprocess
import sys

from neurehab.cli import SUBCOMMANDS, main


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


def test_demo_runs_end_to_end_on_shipped_actors(capsys):
    assert main(["demo", "--episodes", "1"]) == 0
    out = capsys.readouterr().out
    assert "emulated coprocessor" in out
    # the SLeaky τ = 6 image of a 750-step KENV episode runs 16 + 749·6 time steps (paper, Table II)
    assert "(4510 time steps" in out
