"""SAC training from the command line: three modes, three configs, exact resume, evaluation, bad input."""

from __future__ import annotations

import csv
import json

import pytest
import torch
from safetensors.torch import load_file

from dock.cli import evaluate_main, train_main
from dock.train.config import TrainConfig, load_train_config, shipped_configs
from envs.config import ConfigError


def _metrics(run_dir):
    with (run_dir / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    # wall-clock columns differ between runs by nature
    return [{k: v for k, v in r.items() if k not in ("steps_per_s", "wall_s")} for r in rows]


def _train(tmp_path, name, *args):
    out = tmp_path / name
    assert train_main(["--config", "smoke", "--no-progress", "--out", str(out), *args]) == 0
    return out


@pytest.mark.parametrize("algo", ["asac", "hsac", "ssac"])
def test_each_mode_trains_writes_its_run_and_evaluates(tmp_path, capsys, algo):
    run = _train(tmp_path, algo, "--env", "denv", "--algo", algo, "--seed", "2")
    for f in ("config.yaml", "metrics.csv", "checkpoint.safetensors", "actor.safetensors"):
        assert (run / f).is_file(), f
    rows = _metrics(run)
    assert rows and set(rows[0]) >= {"global_step", "episode_return", "episode_length", "qf_loss", "alpha"}
    capsys.readouterr()
    assert evaluate_main([str(run), "--episodes", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result) >= {"mean_return", "std_return", "mean_length", "spikes_per_step"}
    if algo == "asac":
        assert result["spikes_per_step"] is None
    else:
        assert result["spikes_per_step"] > 0


def test_resumed_run_matches_an_uninterrupted_one(tmp_path):
    full = _train(tmp_path, "full", "--env", "Pendulum-v1", "--algo", "hsac", "--steps", "650", "--seed", "4")
    part = _train(tmp_path, "part", "--env", "Pendulum-v1", "--algo", "hsac", "--steps", "333", "--seed", "4")
    assert train_main(["--resume", str(part), "--steps", "650", "--no-progress"]) == 0
    a, b = load_file(str(full / "actor.safetensors")), load_file(str(part / "actor.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert _metrics(full) == _metrics(part) and len(_metrics(full)) == 3


def test_evaluate_with_sleaky_and_a_cut_off(tmp_path, capsys):
    run = _train(tmp_path, "h", "--env", "kenv", "--algo", "hsac", "--steps", "150")
    capsys.readouterr()
    assert evaluate_main([str(run), "--episodes", "1", "--neuron", "sleaky", "--timesteps", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    # first RL step runs T = 4 (smoke), the other 749 run τ = 2
    assert result["timesteps_per_step"] == pytest.approx((4 + 749 * 2) / 750)
    assert result["mean_length"] == 750


def test_shipped_configs_and_the_paper_table():
    assert {"paper", "cpu", "smoke", "denv"} <= set(shipped_configs())
    from dataclasses import replace

    # DENV's config is the cpu config trained twice as long, nothing else
    assert load_train_config("denv") == replace(load_train_config("cpu"), total_steps=60_000, buffer_size=60_000)
    # the -rate configs are their base with the spiking actor's rate readout, nothing else
    from neuromorphic_coproc.network import Readout

    for base in ("denv", "halfcheetah"):
        assert load_train_config(f"{base}-rate") == replace(load_train_config(base), readout=Readout.RATE)
    paper = load_train_config("paper")
    assert paper == TrainConfig()  # the dataclass defaults are the appendix table
    assert (paper.total_steps, paper.buffer_size, paper.batch_size, paper.learning_starts) == (500_000, 50_000, 256, 5_000)
    assert (paper.policy_lr, paper.q_lr, paper.hidden, paper.time_steps) == (3e-4, 1e-4, (512, 512, 384), 16)


def test_config_errors_are_clear(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("total_step: 10\n")
    with pytest.raises(ConfigError, match="unknown config key 'total_step'"):
        load_train_config(bad)
    with pytest.raises(ConfigError, match="'gamma' = 1.5 is out of range"):
        load_train_config({"gamma": 1.5})
    assert train_main(["--config", "nope", "--out", str(tmp_path / "x"), "--no-progress"]) == 2
    assert "unknown training config 'nope'" in capsys.readouterr().err


def test_discrete_and_unbounded_action_spaces_are_refused(tmp_path, capsys):
    assert train_main(["--env", "CartPole-v1", "--config", "smoke", "--out", str(tmp_path / "c"), "--no-progress"]) == 2
    assert "continuous (Box) action space" in capsys.readouterr().err


def test_existing_run_is_not_overwritten(tmp_path, capsys):
    run = _train(tmp_path, "once", "--env", "denv", "--algo", "asac", "--steps", "120")
    assert train_main(["--config", "smoke", "--out", str(run), "--no-progress"]) == 2
    assert "--resume" in capsys.readouterr().err


def test_float64_observations_train(tmp_path):
    import gymnasium as gym

    gym.register("Float64Pendulum-v0", entry_point=lambda: gym.wrappers.TransformObservation(
        gym.make("Pendulum-v1"), lambda o: o.astype("float64"),
        gym.spaces.Box(-8.0, 8.0, (3,), dtype="float64")))
    _train(tmp_path, "f64", "--env", "Float64Pendulum-v0", "--algo", "asac", "--steps", "160")


def test_trainable_beta_stays_in_range(tmp_path):
    run = _train(tmp_path, "beta", "--env", "denv", "--algo", "hsac", "--steps", "200")
    tensors = load_file(str(run / "actor.safetensors"))
    betas = [float(v) for k, v in tensors.items() if k.endswith(".beta")]
    assert betas and all(0.0 <= b <= 1.0 for b in betas)


def test_bad_env_id_and_resume_conflicts_are_clear(tmp_path, capsys):
    assert train_main(["--env", "Nosuch-v0", "--config", "smoke", "--out", str(tmp_path / "n"), "--no-progress"]) == 2
    assert "cannot make the environment" in capsys.readouterr().err
    assert not (tmp_path / "n").exists()
    with pytest.raises(SystemExit):
        train_main(["--resume", str(tmp_path / "n"), "--algo", "asac"])
    assert "cannot change a run being resumed" in capsys.readouterr().err
