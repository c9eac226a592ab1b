"""Fine-tuning's training pieces and its gate: discounted returns (exact), the behaviour-cloning term (exact),
the critics' Monte Carlo pretraining, the frozen decoder-only option, the config, and the gate's verdicts on
the shipped actor against a copy of itself and against a broken copy."""

from __future__ import annotations

import copy
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from dock.finetune.training import (FinetuneConfig, GateResult, behaviour_cloning, discounted_returns, episode_returns,
                                 gate, pretrain_critics)
from dock.train.run_folder import load_actor
from envs.config import ConfigError, load_config
from envs.patients import load_patient

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_ACTOR = ROOT / "dock" / "artifacts" / "kenv-hsac-s1"


def _t(r: float, done: bool, s: float, s2: float):
    return (np.array([s], np.float32), np.array([s2], np.float32), np.zeros(1, np.float32), r, done)


def test_discounted_returns_restart_at_terminals_and_at_gaps() -> None:
    g = 0.5
    tr = [_t(1, False, 0, 1), _t(2, False, 1, 2), _t(4, True, 2, 2),  # a repetition to the target
          _t(8, False, 5, 6), _t(16, False, 6, 7),                      # one cut short: s′ = 7 is not the next s
          _t(32, False, 9, 10)]
    np.testing.assert_allclose(discounted_returns(tr, g), [1 + g * (2 + g * 4), 2 + g * 4, 4, 8 + g * 16, 16, 32])


def test_behaviour_cloning_is_zero_at_the_start_and_quadratic_in_normalised_units() -> None:
    actor, _, env = load_actor(SHIPPED_ACTOR)
    penalty = behaviour_cloning(copy.deepcopy(actor), 7.0)
    obs = torch.as_tensor(np.stack([env.observation_space.sample() for _ in range(4)]), dtype=torch.float32)
    mu = actor.deterministic(obs).detach()
    assert float(penalty(obs, mu)) == pytest.approx(0.0, abs=1e-12)
    shifted = mu + 0.5 * actor.action_scale  # half the action scale off: ((0.5 s)/s)² · λ
    assert float(penalty(obs, shifted)) == pytest.approx(7.0 * 0.25, rel=1e-5)


def test_critic_pretraining_fits_the_discounted_returns(tmp_path: Path) -> None:
    from dock.train.config import Algo, load_train_config
    from dock.train.sac import Trainer

    cfg = load_train_config("smoke", batch_size=32, q_lr=3e-3)
    trainer = Trainer.create(tmp_path / "run", "kenv", Algo.HSAC, cfg, 0, "cpu")
    rng = np.random.default_rng(0)
    tr = [(rng.uniform(-1, 1, 5).astype(np.float32), np.zeros(5, np.float32), np.full(1, 10.0, np.float32),
           1.0, True) for _ in range(64)]  # one-step episodes: every return is exactly 1
    first = pretrain_critics(trainer, tr, 1)
    last = pretrain_critics(trainer, tr, 300)
    assert last < 0.1 * first
    for a, b in zip(trainer.qf.parameters(), trainer.qf_target.parameters()):
        assert torch.equal(a, b)  # the targets start from the pretrained critics


def test_the_config_has_one_place_for_its_defaults_and_checks_its_ranges() -> None:
    cfg = FinetuneConfig()
    assert cfg.critic_warmup() == round(cfg.critic_warmup_fraction * cfg.steps)
    assert replace(cfg, steps=1000, critic_warmup_fraction=0.25).critic_warmup() == 250
    with pytest.raises(ConfigError, match="policy_lr"):
        load_config(FinetuneConfig, {"policy_lr": 0.0})
    with pytest.raises(ConfigError, match="critic_warmup_fraction"):
        load_config(FinetuneConfig, {"critic_warmup_fraction": 1.5})


def test_the_gate_accepts_an_equal_actor_and_refuses_a_worse_one() -> None:
    current, _, _ = load_actor(SHIPPED_ACTOR)
    patient = load_patient("resistance")
    cfg = replace(FinetuneConfig(), gate_episodes=1)
    same = gate(copy.deepcopy(current), current, patient, cfg)
    assert same.accepted and same.candidate_returns == same.current_returns
    assert same.line().startswith("passed the gate")
    broken = copy.deepcopy(current)
    with torch.no_grad():
        broken.dec_mean.bias.fill_(-5.0)  # every delay at the bottom of the range: far too fast
    worse = gate(broken, current, patient, cfg)
    assert not worse.accepted and worse.candidate_return < worse.current_return
    assert worse.line().startswith(f"kept the current actor: fine-tuned return {worse.candidate_return:.1f} < current "
                                   f"{worse.current_return:.1f}")
    forced = GateResult(**{**vars(worse), "accepted": True, "forced": True})  # what gate(..., force=True) returns
    assert forced.line().startswith("forced past the gate")
    assert GateResult(**vars(worse)) == worse  # rebuilt from a FinetuneResult's dict


def test_episode_returns_are_deterministic_and_leave_the_neuron_alone() -> None:
    actor, _, _ = load_actor(SHIPPED_ACTOR)
    actor.train()
    before = actor.neuron
    a = episode_returns(actor, load_patient("constant"), 1, 123)
    b = episode_returns(actor, load_patient("constant"), 1, 123)
    assert a == b and math.isfinite(a[0]) and actor.training and actor.neuron is before


def test_a_finished_run_keeps_its_critics_and_a_fine_tune_continues_them(tmp_path: Path) -> None:
    """``critics.safetensors`` holds the run's Q networks (not the buffer); the same bytes come back cut out of an
    older run's checkpoint; ``train_candidate`` starts from them instead of pretraining new ones."""
    import yaml

    from dock.train.checkpoint import load_checkpoint
    from dock.train.config import Algo, load_train_config
    from dock.train.run_folder import actor_from_run
    from dock.train.layout import CRITICS_FILE
    from dock.train.run_folder import critics_bytes
    from dock.train.sac import Trainer
    from dock.finetune.training import train_candidate

    run = tmp_path / "run"
    trainer = Trainer.create(run, "kenv", Algo.HSAC, load_train_config("smoke", total_steps=40, learning_starts=20), 0, "cpu")
    trainer.train(progress=False)
    kept, _ = load_checkpoint(run / CRITICS_FILE)
    assert not any(k.startswith("rb.") for k in kept) and "log_alpha" in kept
    for name, p in trainer.qf.state_dict().items():
        assert torch.equal(kept[f"qf.{name}"], p)
    (run / CRITICS_FILE).unlink()  # a run from before the critics file: cut out of its checkpoint instead
    cut = tmp_path / "cut.safetensors"
    cut.write_bytes(critics_bytes(run))
    again, _ = load_checkpoint(cut)
    assert again.keys() == kept.keys() and all(torch.equal(again[k], kept[k]) for k in kept)

    rec = actor_from_run(run)
    assert rec.critics is not None
    meta = yaml.safe_load(rec.run_config)
    cfg = FinetuneConfig(steps=4, critic_warmup_fraction=1.0, critic_pretrain_updates=50, gate_episodes=1)
    transitions = [(np.zeros(5, np.float32), np.zeros(5, np.float32), np.full(1, 10.0, np.float32), 1.0, False)] * 8
    warm, _, summary = train_candidate(meta, rec.weights, load_patient("constant"), transitions, cfg, 0, tmp_path / "ft",
                                       critics=rec.critics)
    assert summary["critics"] == "continued"
    cold, _, summary = train_candidate(meta, rec.weights, load_patient("constant"), transitions,
                                       replace(cfg, reuse_critics=False), 0, tmp_path / "ft-cold", critics=rec.critics)
    assert summary["critics"] == "new"
    # the same 4 steps from the same seed: only where the critics started differs
    moved_warm = max(float((a - kept[f"qf.{n}"]).abs().max()) for n, a in warm.qf.state_dict().items())
    moved_cold = max(float((a - kept[f"qf.{n}"]).abs().max()) for n, a in cold.qf.state_dict().items())
    assert moved_warm < moved_cold
    assert (tmp_path / "ft" / CRITICS_FILE).is_file()  # the fine-tune keeps its critics for the next one



def test_the_shipped_generic_actor_has_critics_that_fit_its_networks(tmp_path: Path) -> None:
    """``dock/artifacts/kenv-hsac-s1/critics.safetensors`` (fitted by ``neurehab dock fit-critics``) loads into
    critics of the artifact's own config, and ``actor_from_run`` hands it to the store."""
    from dock.train.checkpoint import load_checkpoint
    from dock.train.config import Algo, load_train_config
    from dock.train.run_folder import actor_from_run
    from dock.train.layout import CRITICS_FILE
    from dock.train.run_folder import read_run_config
    from dock.train.sac import Trainer

    rec = actor_from_run(SHIPPED_ACTOR)
    assert rec.critics == (SHIPPED_ACTOR / CRITICS_FILE).read_bytes()
    meta = read_run_config(SHIPPED_ACTOR)
    trainer = Trainer.create(tmp_path / "t", "kenv", Algo.HSAC, load_train_config(meta["train"]), 0, "cpu")
    tensors, info = load_checkpoint(SHIPPED_ACTOR / CRITICS_FILE)
    trainer.load_critics(tensors)
    assert info["kind"] == "critics"
    for name, p in trainer.qf.state_dict().items():
        assert torch.equal(p, tensors[f"qf.{name}"])
