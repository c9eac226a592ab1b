"""Gymnasium's MuJoCo tasks through the dock's CLI: a smoke training run on InvertedPendulum-v5, and the one
line (exit 2) naming the extra to install when MuJoCo is missing."""

from __future__ import annotations

import csv
import importlib.util
import json
import sys

import numpy as np
import pytest
import yaml

from dock.cli import evaluate_main, train_main

ENV = "InvertedPendulum-v5"
HAS_MUJOCO = importlib.util.find_spec("mujoco") is not None
needs_mujoco = pytest.mark.skipif(not HAS_MUJOCO, reason="MuJoCo is not installed (pip install 'neurehab[mujoco]')")


@needs_mujoco
@pytest.mark.parametrize("algo", ["asac", "hsac"])
def test_inverted_pendulum_smoke_run_trains_and_evaluates(tmp_path, capsys, algo):
    out = tmp_path / algo
    assert train_main(["--env", ENV, "--algo", algo, "--config", "smoke", "--steps", "300", "--seed", "3",
                       "--out", str(out), "--no-progress"]) == 0
    for name in ("config.yaml", "metrics.csv", "checkpoint.safetensors", "actor.safetensors"):
        assert (out / name).is_file(), name
    meta = yaml.safe_load((out / "config.yaml").read_text())
    assert meta["env"] == ENV and meta["algo"] == algo and meta["train"]["total_steps"] == 300
    with (out / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    # a random cart-pole falls within a few dozen steps: 300 steps are many episodes, the last one ending at 300
    assert len(rows) > 1 and int(rows[-1]["global_step"]) <= 300
    # reward 1 for each step that leaves the pole upright (v5: 0 on the step that ends the episode)
    assert all(float(r["episode_return"]) in (int(r["episode_length"]) - 1, int(r["episode_length"])) for r in rows)

    from dock.train.run_folder import load_actor

    actor, _, env = load_actor(out)
    # Box(−3, 3) actions: scale 3, bias 0; the (−inf, inf) observation box: identity normalisation
    assert np.array_equal(actor.action_scale.numpy(), env.action_space.high)
    assert np.array_equal(actor.action_bias.numpy(), np.zeros(1, np.float32))
    assert np.array_equal(actor.obs_offset.numpy(), np.zeros(4, np.float32))
    assert np.array_equal(actor.obs_scale.numpy(), np.ones(4, np.float32))
    env.close()

    capsys.readouterr()
    assert evaluate_main([str(out), "--episodes", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert 1 <= result["mean_length"] <= 1000 and result["mean_length"] - 1 <= result["mean_return"] <= result["mean_length"]
    assert (result["spikes_per_step"] is None) == (algo == "asac")


@needs_mujoco
def test_halfcheetah_config_trains_a_few_steps(tmp_path):
    """``dock/configs/halfcheetah.yaml`` (the HalfCheetah-v5 runs' config) with a tiny budget: 17-d observation,
    6-d action in [−1, 1], one 1000-step episode logged."""
    from pathlib import Path

    from dock.train.run_folder import load_actor

    cfg = Path(__file__).resolve().parents[1] / "dock" / "configs" / "halfcheetah.yaml"
    out = tmp_path / "hc"
    assert train_main(["--env", "HalfCheetah-v5", "--algo", "hsac", "--config", str(cfg), "--steps", "1000", "--seed", "1",
                       "--out", str(out), "--no-progress"]) == 0
    meta = yaml.safe_load((out / "config.yaml").read_text())
    assert meta["train"]["hidden"] == [128, 128] and meta["train"]["learning_starts"] == 5000
    with (out / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["episode_length"]) for r in rows] == [1000]  # HalfCheetah never ends early: truncated at 1000
    actor, _, env = load_actor(out)
    assert env.observation_space.shape == (17,) and np.array_equal(actor.action_scale.numpy(), np.ones(6, np.float32))
    env.close()


@pytest.fixture
def without_mujoco(monkeypatch):
    """Make ``import mujoco`` fail (as on a machine without it) and forget gymnasium's MuJoCo modules, so the
    next ``gym.make`` of a MuJoCo task imports them again and meets the missing package."""
    monkeypatch.setitem(sys.modules, "mujoco", None)
    for name in [m for m in sys.modules if m.startswith("gymnasium.envs.mujoco")]:
        monkeypatch.delitem(sys.modules, name)


def test_train_without_mujoco_names_the_extra_in_one_line(tmp_path, capsys, without_mujoco):
    out = tmp_path / "run"
    assert train_main(["--env", ENV, "--algo", "hsac", "--config", "smoke", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert ENV in err and "pip install 'neurehab[mujoco]'" in err
    assert not out.exists()


def test_evaluate_without_mujoco_names_the_extra_in_one_line(tmp_path, capsys, without_mujoco):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text(yaml.safe_dump({"env": ENV, "algo": "asac", "seed": 1, "train": {"hidden": [8]}}))
    assert evaluate_main([str(run)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'neurehab[mujoco]'" in err
