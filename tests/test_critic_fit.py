"""``neurehab dock fit-critics``: policy evaluation of a frozen actor writes critics a fine-tune can continue,
and leaves the run's actor, config and metrics as they were."""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch

from dock.train.checkpoint import load_checkpoint
from dock.train.config import Algo, load_train_config
from dock.train.layout import ACTOR_FILE, CRITICS_FILE
from dock.train.sac import Trainer
from neurehab.cli import main as neurehab


def _run(tmp_path: Path) -> Path:
    run = tmp_path / "run"
    Trainer.create(run, "kenv", Algo.HSAC, load_train_config("smoke", total_steps=40, learning_starts=20), 0, "cpu").train(progress=False)
    (run / CRITICS_FILE).unlink()  # as a shipped actor: no critics kept
    return run


def test_fit_critics_writes_critics_and_leaves_the_run_alone(tmp_path: Path, capsys) -> None:
    run = _run(tmp_path)
    before = {p.relative_to(run).as_posix(): p.read_bytes() for p in run.rglob("*") if p.is_file()}
    assert neurehab(["dock", "fit-critics", str(run), "--steps", "200", "--seed", "3"]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert doc["steps"] == 200 and math.isfinite(doc["qf_loss"])
    after = {p.relative_to(run).as_posix(): p.read_bytes() for p in run.rglob("*") if p.is_file()}
    assert set(after) == set(before) | {CRITICS_FILE}
    assert all(after[name] == data for name, data in before.items())  # actor, config, metrics, checkpoint untouched
    critics, meta = load_checkpoint(run / CRITICS_FILE)
    assert meta["kind"] == "critics" and "log_alpha" in critics and not any(k.startswith("actor.") for k in critics)
    fresh = Trainer.create(tmp_path / "fresh", "kenv", Algo.HSAC, load_train_config("smoke"), 0, "cpu")
    fresh.load_critics(critics)  # they fit the run's networks
    assert any(not torch.equal(a, b) for a, b in zip(fresh.qf.state_dict().values(),
                                                         Trainer.create(tmp_path / "f2", "kenv", Algo.HSAC,
                                                                        load_train_config("smoke"), 0, "cpu").qf.state_dict().values()))


def test_fit_critics_refuses_what_is_not_a_finished_run(tmp_path: Path, capsys) -> None:
    assert neurehab(["dock", "fit-critics", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nowhere" in err[0]
    run = _run(tmp_path)
    (run / ACTOR_FILE).unlink()
    assert neurehab(["dock", "fit-critics", str(run)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "has no actor.safetensors" in err[0]
