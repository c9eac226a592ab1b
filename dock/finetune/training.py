"""A fine-tune's training and its acceptance gate (steps 3 and 4 of :mod:`dock.finetune.device`).

**Training** continues SAC (:class:`dock.train.sac.Trainer`, the actor's own run config) from a trained actor in its env
(KENV or DENV) with the fitted patient — the run's ``patient.yaml``, named by the run config's ``train.patient`` so
that the trainer builds its env with it and every later reader of the run (``neurehab optimize``, ``select``,
``report``) meets the same patient — (:class:`FinetuneConfig`, one field per choice):

1. the replay buffer is seeded with the uploaded transitions, the actor's own behaviour on this patient;
2. **the critics.** Where the store keeps the actor's critics (its training run's ``critics.safetensors``, or
   fitted to a shipped actor by ``neurehab dock fit-critics``, :mod:`dock.finetune.critic_fit`), SAC continues them:
   ``critic_warmup_fraction`` of the steps with the actor frozen (``Trainer.actor_frozen_until``) while they
   meet the patient, then plain SAC at the run's own actor rate (``policy_lr`` 1e-4, ``bc_weight`` 0). This is
   what makes a fine-tune gain anything: with the same settings and new critics the actor collapsed to half
   its return in 3 000 steps (3 of 3 seeds, benchmarks/RESULTS.md);
3. **without them** the critics are new and the actor moves hardly at all (the ``new_critics_*`` fields):
   ``critic_pretrain_updates`` updates on the uploaded repetitions' discounted returns, half the steps with
   the actor frozen, then a learning rate of 2e-7 and a behaviour-cloning term toward the starting actor
   (``Trainer.actor_penalty``)::

       J = E[α log π(a|s) − min_i Q_i(s, a)] + λ·E[((μ(s) − μ₀(s)) / s_a)²]

   μ the actor's deterministic action, μ₀ the starting actor's, s_a the action scale (so the term is in
   normalised action units, [−1, 1]); λ = ``bc_weight``. That is safe and gains nothing (the gate refused 3 of
   3 such candidates, 0.3 % below the generic actor);
4. α is held at the value the actor's own run ended with (``fixed_alpha``).

**Gate** (:func:`gate`): the dock does not know the true patient, only the fitted one. Both the candidate and
the current actor run ``gate_episodes`` deterministic episodes (Leaky neurons over all T time steps, as
``neurehab evaluate``) with the fitted patient, the same seeds for both (``gate_seed`` + i, apart from
training's seeds and ``dock.train.config.EVAL_SEED``'s); the candidate is queued only if its mean return is at
least the current actor's.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import yaml

from dock.train.checkpoint import checkpoint_from_bytes
from dock.train.config import Algo, load_train_config
from dock.train.layout import PATIENT_FILE
from dock.train.evaluation import evaluate
from dock.train.sac import Trainer
from envs import KINEMATIC_ID
from envs.config import param, to_dict
from envs.patients import PatientProfile



def patient_yaml(profile: PatientProfile) -> str:
    """``patient.yaml``'s text: the fitted profile's fields."""
    return ("# fitted by neurehab dock finetune from the device's telemetry (dock/finetune/patient_fit.py)\n"
            + yaml.safe_dump(to_dict(profile), sort_keys=False))


@dataclass(frozen=True)
class FinetuneConfig:
    """How ``neurehab dock finetune`` trains, gates and optimises (defaults: the evidence in benchmarks/RESULTS.md)."""

    steps: int = param(6000, "environment steps of training with the fitted patient", low=1, high=10**8)
    critic_pretrain_updates: int = param(1000, "new critics: updates on the seeded buffer before the first step", low=0, high=10**7)
    critic_warmup_fraction: float = param(0.2, "continued critics: fraction of the steps with the actor frozen (the critics meet the patient)", low=0.0, high=1.0)
    policy_lr: float = param(1e-4, "continued critics: actor learning rate (Adam), the cpu config's own", low=0.0, high=1.0, low_open=True)
    bc_weight: float = param(0.0, "continued critics: λ, weight of the behaviour-cloning term toward the starting actor", low=0.0, high=1e6)
    new_critics_warmup_fraction: float = param(0.5, "new critics: fraction of the steps with the actor frozen", low=0.0, high=1.0)
    new_critics_policy_lr: float = param(2e-7, "new critics: actor learning rate (Adam)", low=0.0, high=1.0, low_open=True)
    new_critics_bc_weight: float = param(10.0, "new critics: λ of the behaviour-cloning term", low=0.0, high=1e6)
    fixed_alpha: bool = param(True, "hold α at the actor's run's final α (no autotune)")
    decoder_only: bool = param(False, "train only the actor's decoders (μ and log σ heads); the spiking layers stay as they are")
    mc_pretrain: bool = param(True, "new critics: pretrain them on the uploaded repetitions' discounted returns (else TD updates)")
    gate_episodes: int = param(3, "deterministic episodes per actor on the fitted patient for the acceptance gate", low=1, high=1000)
    gate_seed: int = param(20_000, "seed of the gate's first episode (episode i: gate_seed + i)", low=0, high=2**31 - 1)
    optimize_episodes: int = param(3, "SPTTQ episodes per cut-off (the full 'neurehab optimize' default is 50)", low=1, high=10_000)
    reuse_critics: bool = param(True, "continue the actor's run's critics where the store has them (no pretraining); else new critics")

    def critic_warmup(self) -> int:
        """Steps with the actor frozen: ``critic_warmup_fraction`` of ``steps``."""
        return round(self.critic_warmup_fraction * self.steps)

    def for_new_critics(self) -> "FinetuneConfig":
        """The settings a fine-tune with new critics trains with: the ``new_critics_*`` fields in place of the
        continued critics' ones."""
        return replace(self, critic_warmup_fraction=self.new_critics_warmup_fraction, policy_lr=self.new_critics_policy_lr,
                       bc_weight=self.new_critics_bc_weight)


@dataclass(frozen=True)
class GateResult:
    """The acceptance gate's verdict: mean returns on the fitted patient, per-episode returns, and whether the
    candidate is queued (``accepted``) or the current actor kept."""

    candidate_return: float
    current_return: float
    candidate_returns: list[float]
    current_returns: list[float]
    episodes: int
    seed: int
    accepted: bool
    forced: bool

    def line(self) -> str:
        """One sentence for the summary."""
        if self.accepted:
            how = "forced past the gate" if self.forced and self.candidate_return < self.current_return else "passed the gate"
            return (f"{how}: fine-tuned return {self.candidate_return:.1f} vs current {self.current_return:.1f} "
                    f"on the fitted patient ({self.episodes} episodes)")
        return (f"kept the current actor: fine-tuned return {self.candidate_return:.1f} < current "
                f"{self.current_return:.1f} on the fitted patient ({self.episodes} episodes)")


def episode_returns(actor: Any, patient: PatientProfile | str, episodes: int, seed: int, env_id: str = KINEMATIC_ID
                    ) -> list[float]:
    """Returns of ``episodes`` deterministic episodes of ``env_id`` (seeds ``seed`` + i) with ``patient``; Leaky
    neurons over all T time steps for a spiking actor, as ``neurehab evaluate`` (the same evaluation); the actor's
    neuron and training mode are restored."""

    previous = getattr(actor, "neuron", None)
    was_training = actor.training
    actor.eval()
    env = gym.make(env_id, patient=patient)
    try:
        return evaluate(actor, env, episodes, seed)["returns"]
    finally:
        env.close()
        actor.train(was_training)
        if previous is not None and hasattr(actor, "set_neuron"):
            actor.set_neuron(previous)


def gate(candidate: Any, current: Any, patient: PatientProfile, cfg: FinetuneConfig, force: bool = False,
         env_id: str = KINEMATIC_ID) -> GateResult:
    """Both actors on the fitted patient, the same seeds (module docstring); ``force`` accepts regardless."""
    cand = episode_returns(candidate, patient, cfg.gate_episodes, cfg.gate_seed, env_id)
    cur = episode_returns(current, patient, cfg.gate_episodes, cfg.gate_seed, env_id)
    c, k = float(np.mean(cand)), float(np.mean(cur))
    return GateResult(c, k, cand, cur, cfg.gate_episodes, cfg.gate_seed, accepted=force or c >= k, forced=force)


def behaviour_cloning(reference: Any, weight: float):
    """``Trainer.actor_penalty`` for λ·E[((μ − μ₀)/s_a)²] (module docstring), μ₀ from a frozen copy of the actor."""
    for p in reference.parameters():
        p.requires_grad_(False)

    def penalty(obs: torch.Tensor, mean_action: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            target = reference.deterministic(obs)
        return weight * (((mean_action - target) / reference.action_scale) ** 2).mean()

    return penalty


def discounted_returns(transitions: list, gamma: float) -> np.ndarray:
    """G_k = r_k + γ·G_{k+1} along the transitions in order, restarting after each terminal one (a repetition
    cut short has no terminal transition: its returns are truncated there, at the next repetition's start
    when its s′ is not the next s)."""
    out = np.zeros(len(transitions), np.float32)
    g = 0.0
    for k in range(len(transitions) - 1, -1, -1):
        _, s2, _, r, done = transitions[k]
        nxt = transitions[k + 1][0] if k + 1 < len(transitions) else None
        if done or nxt is None or not np.array_equal(s2, nxt):
            g = 0.0
        g = float(r) + gamma * g
        out[k] = g
    return out


def pretrain_critics(trainer: Any, transitions: list, updates: int) -> float:
    """``updates`` Adam steps of both critics toward the discounted returns of ``transitions`` (the current
    actor's own behaviour: Monte Carlo policy evaluation, no bootstrapping), then the targets copied; the
    last loss (:meth:`~dock.train.sac.Trainer.regress_critics`)."""
    if not transitions or updates < 1:
        return float("nan")
    obs = torch.as_tensor(np.stack([t[0] for t in transitions]), dtype=torch.float32, device=trainer.device)
    act = torch.as_tensor(np.stack([t[2] for t in transitions]), dtype=torch.float32, device=trainer.device)
    ret = torch.as_tensor(discounted_returns(transitions, trainer.cfg.gamma), device=trainer.device).unsqueeze(1)
    return trainer.regress_critics(obs, act, ret, updates)


def prepare(trainer: Trainer, cfg: FinetuneConfig, reference: Any | None, transitions: list) -> None:
    """Configure a :class:`~dock.train.sac.Trainer` whose actor (a copy in ``reference``) is loaded and whose buffer is
    seeded with ``transitions``, through its extension points: the actor's trainable part, the frozen steps, the
    behaviour-cloning term, then the critic pretraining (no environment steps)."""
    if cfg.decoder_only and hasattr(trainer.actor, "snn"):
        for p in trainer.actor.snn.parameters():
            p.requires_grad_(False)
    trainer.actor_frozen_until = cfg.critic_warmup()
    if reference is not None and cfg.bc_weight > 0:
        trainer.actor_penalty = behaviour_cloning(reference, cfg.bc_weight)
    if cfg.mc_pretrain:
        trainer.losses["qf_loss"] = pretrain_critics(trainer, transitions, cfg.critic_pretrain_updates)
    elif len(trainer.rb) >= trainer.cfg.batch_size:
        trainer.critic_updates(cfg.critic_pretrain_updates)


def train_candidate(meta: dict[str, Any], weights: bytes, patient: PatientProfile | str, transitions: list,
                    cfg: FinetuneConfig, seed: int, run_dir: Any, progress: bool = False, critics: bytes | None = None
                    ) -> tuple[Any, Any, dict[str, Any]]:
    """Train a candidate from the actor ``weights`` of run config ``meta`` in its env with ``patient`` (module
    docstring): a fitted profile (written to the run's :data:`~dock.train.layout.PATIENT_FILE`) or a profile or population name
    (the control arm that continues the generic actor on its population). ``(trainer, starting actor, training
    summary)``. ``run_dir`` becomes a training run directory (``config.yaml`` with the fine-tune's settings and
    its patient, ``metrics.csv``, ``actor.safetensors``)."""
    run_dir = Path(run_dir)
    warm = critics is not None and cfg.reuse_critics
    # continued critics already know this actor's values (on the generic patients): no pretraining
    cfg = replace(cfg, mc_pretrain=False, critic_pretrain_updates=0) if warm else cfg.for_new_critics()
    if isinstance(patient, PatientProfile):
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / PATIENT_FILE).write_text(patient_yaml(patient))
        patient = str((run_dir / PATIENT_FILE).resolve())
    train = dict(meta["train"])
    train.update(total_steps=cfg.steps, learning_starts=0, checkpoint_every=cfg.steps, policy_lr=cfg.policy_lr,
                 buffer_size=max(int(train.get("buffer_size", 30_000)), len(transitions) + cfg.steps), patient=patient)
    if meta.get("final_alpha"):
        train["alpha"] = float(meta["final_alpha"])
        train["autotune"] = bool(train.get("autotune", True)) and not cfg.fixed_alpha
    few = len(transitions) < int(train["batch_size"])
    if few:  # too few uploaded steps to sample a batch: gather some first (recorded in config.yaml as trained)
        train["learning_starts"] = int(train["batch_size"])
    tcfg = load_train_config(train)
    # the env and its patient are set at creation and recorded in the run's config.yaml
    trainer = Trainer.create(run_dir, str(meta["env"]), Algo(meta["algo"]), tcfg, seed, "cpu")
    trainer.load_actor(checkpoint_from_bytes(weights, "of the stored actor")[0])
    if warm:
        trainer.load_critics(checkpoint_from_bytes(critics, "of the stored critics")[0])
    start = copy.deepcopy(trainer.actor).eval()
    trainer.seed_buffer(transitions)
    if few:
        trainer.exploration = policy_action  # the trained actor explores, not uniform noise
    prepare(trainer, cfg, start, transitions)
    trainer.restart_episode(seed)
    summary = trainer.train(progress=progress)
    summary["final_alpha"] = trainer.alpha
    summary["critics"] = "continued" if warm else "new"
    return trainer, start, summary


def policy_action(trainer: Trainer) -> np.ndarray:
    """A sample of the trainer's actor at its current observation (the trained actor explores, not uniform noise)."""
    with torch.no_grad():
        obs_t = torch.as_tensor(trainer.obs, dtype=torch.float32, device=trainer.device).unsqueeze(0)
        action, _, _ = trainer.actor.get_action(obs_t)
    return action[0].cpu().numpy()
