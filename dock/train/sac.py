"""Soft Actor-Critic in three modes — ASAC, HSAC, SSAC — with one training loop (after CleanRL's SAC).

Read top to bottom: :func:`make_critic` (and :func:`dock.train.run_folder.make_actor`) build the networks for a mode,
:class:`Trainer` owns the loop; reading a finished run, evaluating and exporting it live in :mod:`dock.train.run_folder`,
:mod:`dock.train.evaluation` and :mod:`dock.image.export`.
Per environment step (CleanRL's ``sac_continuous_action.py``):

1. act: uniform random actions until ``learning_starts``, then a sample of the squashed Gaussian policy;
2. store (s, a, r, s', terminated) — truncation is not termination, so it bootstraps;
3. critic update: y = r + γ(1 − d)(min_i Q'_i(s', a') − α log π(a'|s')), a' ~ π(s'); MSE on both Q_i;
4. every ``policy_frequency`` steps, that many actor updates (CleanRL's delayed, compensated updates):
   J_π = E[α log π(a|s) − min_i Q_i(s, a)], and with autotuning J_α = E[−log α (log π + H_target)],
   H_target = −|A|; the α loss reuses the actor step's log π (detached) rather than a second actor pass;
5. every ``target_network_frequency`` steps, Polyak: θ' ← τθ + (1 − τ)θ'.

Critics see normalised inputs: the actor's observation normalisation and actions mapped back to [−1, 1].
HSAC differs from ASAC only in the actor's class; SSAC also swaps the critics — the loss is always applied
to decoded real values, so nothing else changes (paper, Algorithm 1).

Resume is exact on CPU: a checkpoint holds the networks, optimisers, α, replay buffer, every RNG state, and
the current episode as (RNG state at its reset, actions so far), which is replayed into a fresh env.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import yaml
from torch import nn

from dock.progress import progress_bar
from dock.train.checkpoint import (CRITIC_MODULES, CRITIC_SCALARS, CheckpointError, flatten_optimizer, load_checkpoint,
                                   load_module, module_tensors, save_checkpoint, unflatten_optimizer)
from dock.train.config import DEVICES, Algo, TrainConfig, load_train_config
from dock.train.mixed_precision import native_bf16_matmul, recast_after_step
from dock.train.networks import TwinQ, TwinSpikingQ
from dock.train.layout import (ACTOR_FILE, CHECKPOINT_FILE, CRITICS_FILE, METRICS_FILE, RUN_CONFIG,
                               critics_history_path, history_path)
from dock.train.run_folder import make_actor, make_env, read_run_config, spiking_params
from dock.train.snn import track_spike_weights
from envs.config import to_dict

METRIC_FIELDS = [
    "global_step", "episode", "episode_return", "episode_length", "qf_loss", "actor_loss", "alpha", "alpha_loss",
    "steps_per_s", "wall_s",
]


class EnvSpaceError(ValueError):
    """The environment's spaces cannot be trained with continuous-action SAC."""


def check_spaces(env: gym.Env) -> None:
    act, obs = env.action_space, env.observation_space
    if not isinstance(act, gym.spaces.Box):
        raise EnvSpaceError(
            f"SAC needs a continuous (Box) action space; {env.spec.id if env.spec else env} has {act}. "
            "Use a discrete-action algorithm such as DQN for this environment."
        )
    if not (np.all(np.isfinite(act.low)) and np.all(np.isfinite(act.high))):
        raise EnvSpaceError(
            f"the action space {act} is unbounded; SAC squashes actions into [low, high] and needs finite bounds "
            "(wrap the env with gymnasium.wrappers.RescaleAction or ClipAction)."
        )
    if not isinstance(obs, gym.spaces.Box) or len(obs.shape) != 1:
        raise EnvSpaceError(f"the observation space must be a flat Box, got {obs}; flatten it with gymnasium.wrappers.FlattenObservation")


def make_critic(algo: Algo, cfg: TrainConfig, obs_dim: int, act_dim: int) -> nn.Module:
    if algo.spiking_critic:
        return TwinSpikingQ(obs_dim, act_dim, cfg.hidden, spiking_params(cfg))
    return TwinQ(obs_dim, act_dim, cfg.hidden)


@dataclass
class ReplayBuffer:
    """A ring buffer of transitions in preallocated numpy arrays."""

    capacity: int
    obs_dim: int
    act_dim: int
    obs: np.ndarray = field(init=False)
    next_obs: np.ndarray = field(init=False)
    actions: np.ndarray = field(init=False)
    rewards: np.ndarray = field(init=False)
    dones: np.ndarray = field(init=False)
    pos: int = 0
    full: bool = False

    def __post_init__(self) -> None:
        self.obs = np.zeros((self.capacity, self.obs_dim), np.float32)
        self.next_obs = np.zeros((self.capacity, self.obs_dim), np.float32)
        self.actions = np.zeros((self.capacity, self.act_dim), np.float32)
        self.rewards = np.zeros((self.capacity, 1), np.float32)
        self.dones = np.zeros((self.capacity, 1), np.float32)

    def __len__(self) -> int:
        return self.capacity if self.full else self.pos

    def add(self, obs, next_obs, action, reward: float, done: bool) -> None:
        i = self.pos
        self.obs[i] = obs
        self.next_obs[i] = next_obs
        self.actions[i] = action
        self.rewards[i, 0] = reward
        self.dones[i, 0] = float(done)
        self.pos = (i + 1) % self.capacity
        self.full = self.full or self.pos == 0

    def sample(self, rng: np.random.Generator, batch: int, device: torch.device):
        idx = rng.integers(0, len(self), size=batch)
        as_t = lambda a: torch.from_numpy(a[idx]).to(device)  # noqa: E731
        return as_t(self.obs), as_t(self.actions), as_t(self.rewards), as_t(self.next_obs), as_t(self.dones)

    def tensors(self) -> dict[str, torch.Tensor]:
        n = len(self)
        return {f"rb.{k}": torch.from_numpy(getattr(self, k)[:n].copy()) for k in ("obs", "next_obs", "actions", "rewards", "dones")}

    def load(self, tensors: dict[str, torch.Tensor], pos: int, full: bool) -> None:
        for k in ("obs", "next_obs", "actions", "rewards", "dones"):
            data = tensors[f"rb.{k}"].numpy()
            getattr(self, k)[: len(data)] = data
        self.pos, self.full = pos, full


def rng_state_json(rng: np.random.Generator) -> dict:
    return rng.bit_generator.state


def set_rng_state(rng: np.random.Generator, state: dict) -> None:
    rng.bit_generator.state = state


class Trainer:
    """One SAC run: networks, buffer, env and the loop. ``Trainer.create`` starts one, ``Trainer.resume`` continues."""

    def __init__(self, run_dir: Path, env_name: str, algo: Algo, cfg: TrainConfig, seed: int, device: str) -> None:
        self.run_dir = Path(run_dir)
        self.env_name, self.algo, self.cfg, self.seed = env_name, algo, cfg, seed
        self.device = torch.device(device)
        if device == "cuda" and not torch.cuda.is_available():
            raise RuntimeError("--device cuda was asked for but torch sees no CUDA device; use --device cpu")
        if cfg.torch_threads:
            torch.set_num_threads(cfg.torch_threads)
        torch.manual_seed(seed)
        self.rng = np.random.default_rng(seed)
        self.env = make_env(env_name, cfg.patient)
        check_spaces(self.env)
        obs_space, act_space = self.env.observation_space, self.env.action_space
        self.obs_dim, self.act_dim = int(obs_space.shape[0]), int(np.prod(act_space.shape))
        self.act_low, self.act_high = act_space.low.astype(np.float32), act_space.high.astype(np.float32)
        self.actor = make_actor(algo, cfg, obs_space, act_space).to(self.device)
        self.qf = make_critic(algo, cfg, self.obs_dim, self.act_dim).to(self.device)
        self.qf_target = make_critic(algo, cfg, self.obs_dim, self.act_dim).to(self.device)
        self.qf_target.load_state_dict(self.qf.state_dict())
        for net in (self.actor, self.qf, self.qf_target):
            for m in net.modules():
                if hasattr(m, "low_precision"):
                    m.low_precision = cfg.spike_matmul_bf16
        # ANN products in bfloat16 only where the CPU multiplies bf16 natively; elsewhere float32 (dock.train.mixed_precision)
        self.ann_bf16 = cfg.ann_matmul_bf16 and native_bf16_matmul(self.device)
        if cfg.ann_matmul_bf16 and not self.ann_bf16:
            print(f"ann_matmul_bf16: this {self.device.type} has no native bfloat16 products (AMX / AVX-512-BF16); "
                  "ANN products run in float32", file=sys.stderr)
        for net in (self.actor, self.qf, self.qf_target):
            if hasattr(net, "use_bf16_matmul"):
                net.use_bf16_matmul(self.ann_bf16)
        for p in self.qf_target.parameters():
            p.requires_grad_(False)
        # fused Adam: one kernel per step instead of a dozen per parameter (CPU and CUDA)
        self.q_opt = torch.optim.Adam(self.qf.parameters(), lr=cfg.q_lr, fused=True)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.policy_lr, fused=True)
        self.target_entropy = -float(self.act_dim)
        self.log_alpha = torch.tensor([math.log(cfg.alpha) if cfg.alpha > 0 else -20.0], device=self.device, requires_grad=cfg.autotune)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.q_lr, fused=True) if cfg.autotune else None
        self.alpha = float(self.log_alpha.detach().exp())
        recast_after_step(self.q_opt, getattr(self.qf, "bf16", None))
        recast_after_step(self.actor_opt, getattr(self.actor, "bf16", None))
        track_spike_weights(self.qf, self.q_opt)  # spiking layers' bf16 weight copies: re-cast once per step
        track_spike_weights(self.actor, self.actor_opt)
        self.rb = ReplayBuffer(cfg.buffer_size, self.obs_dim, self.act_dim)
        # loop state
        self.global_step = 0
        self.episode = 0
        self.ep_return = 0.0
        self.ep_len = 0
        self.ep_actions: list[np.ndarray] = []
        self.ep_reset: dict[str, Any] = {"seed": seed}
        self.metric_rows = 0
        self.losses: dict[str, float] = {"qf_loss": math.nan, "actor_loss": math.nan, "alpha_loss": math.nan}
        self.recent_returns: list[float] = []
        self.wall_s = 0.0
        self.obs: np.ndarray | None = None
        # Extension points (set after construction, before train(); none changes a run trained from scratch).
        # They, the methods under "extension points" below and train()'s on_checkpoint are the whole surface the
        # fine-tune, the critic fit, Ray Tune and the benchmarks use: none of them patches the trainer.
        #
        # The actor frozen until a step: critic-only updates up to ``actor_frozen_until``, so that a fresh critic
        # learns a loaded actor's values before its gradients move that actor (dock.finetune, dock.finetune.critic_fit).
        self.actor_frozen_until = 0
        # ``actor_penalty(obs, mean_action)`` is added to the actor's loss (dock.finetune.training's
        # behaviour-cloning term toward the actor it started from). None: no penalty.
        self.actor_penalty: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None
        # The behaviour policy, ``exploration(trainer) -> action`` at every step in place of SAC's (uniform until
        # learning_starts, then the actor's sample). dock.finetune.training lets the trained actor explore;
        # dock.finetune.critic_fit mixes its samples with uniform ones. None: SAC's own.
        self.exploration: Callable[["Trainer"], np.ndarray] | None = None

    # -- construction --------------------------------------------------------------------------
    @classmethod
    def create(cls, run_dir: Path, env_name: str, algo: Algo, cfg: TrainConfig, seed: int, device: str) -> "Trainer":
        run_dir = Path(run_dir)
        if (run_dir / CHECKPOINT_FILE).exists():
            raise FileExistsError(f"{str(run_dir)!r} already holds a run; continue it with --resume {run_dir} or choose another --out")
        trainer = cls(run_dir, env_name, algo, cfg, seed, device)  # builds the env first: a bad id leaves no directory
        run_dir.mkdir(parents=True, exist_ok=True)
        trainer.write_run_config()
        with (run_dir / METRICS_FILE).open("w", newline="") as fh:
            csv.writer(fh).writerow(METRIC_FIELDS)
        trainer._reset_env(seed=seed)
        return trainer

    @classmethod
    def resume(cls, run_dir: Path, device: str | None = None, total_steps: int | None = None) -> "Trainer":
        run_dir = Path(run_dir)
        meta_cfg = read_run_config(run_dir)
        cfg = load_train_config(meta_cfg["train"])
        if total_steps is not None:
            cfg = load_train_config(to_dict(cfg), total_steps=total_steps)
        trainer = cls(run_dir, meta_cfg["env"], Algo(meta_cfg["algo"]), cfg, int(meta_cfg["seed"]), device or meta_cfg.get("device", DEVICES[0]))
        trainer.load_state(run_dir / CHECKPOINT_FILE)
        trainer.write_run_config()
        return trainer

    def write_run_config(self) -> None:
        doc = {"env": self.env_name, "env_id": self.env.spec.id if self.env.spec else self.env_name, "algo": self.algo.value,
               "seed": self.seed, "device": str(self.device.type),
               "ann_matmul": "bfloat16" if self.ann_bf16 else "float32", "train": to_dict(self.cfg)}
        (self.run_dir / RUN_CONFIG).write_text(yaml.safe_dump(doc, sort_keys=False))

    # -- extension points ------------------------------------------------------------------------
    def load_actor(self, tensors: dict[str, torch.Tensor]) -> None:
        """The actor's weights from an ``actor.safetensors``'s (or a checkpoint's) tensors: continue a trained actor."""
        load_module("actor", self.actor, tensors)

    def seed_buffer(self, transitions: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray, float, bool]]) -> int:
        """Add recorded transitions ``(s, s′, a, r, terminated)`` to the replay buffer before training (the
        uploaded telemetry of a fine-tune); how many the buffer holds now."""
        for s, s2, a, r, done in transitions:
            self.rb.add(s, s2, a, r, done)
        return len(self.rb)

    def restart_episode(self, seed: int | None = None) -> None:
        """Start the current episode afresh from ``reset(seed)``, as :meth:`create` does (after the extension
        points that precede training have used the trainer's RNGs)."""
        self._reset_env(seed=seed)

    def critic_inputs(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """What the critics see of an observation and an action: both normalised as the actor normalises them."""
        return self.actor.normalise(obs), (act - self.actor.action_bias) / self.actor.action_scale

    def critic_updates(self, updates: int) -> None:
        """``updates`` SAC updates of the critics alone (TD targets, then Polyak averaging every update), the actor
        and α untouched, from the replay buffer; no environment step, no step counted."""
        for _ in range(updates):
            obs, act, rew, next_obs, done = self.rb.sample(self.rng, self.cfg.batch_size, self.device)
            self._critic_step(obs, act, rew, next_obs, done)
            self._polyak()

    def regress_critics(self, obs: torch.Tensor, act: torch.Tensor, targets: torch.Tensor, updates: int) -> float:
        """``updates`` Adam steps of both critics toward fixed ``targets`` (one value per (obs, act) row, batches
        of ``batch_size`` drawn with the trainer's RNG), then the targets copied; the last loss. Monte Carlo policy
        evaluation of a loaded actor (dock.finetune.training) goes through here."""
        loss = torch.tensor(float("nan"))
        for _ in range(updates):
            idx = torch.as_tensor(self.rng.integers(0, len(obs), size=self.cfg.batch_size), device=self.device)
            q = self.qf(*self.critic_inputs(obs[idx], act[idx]))
            loss = ((q - targets[idx].unsqueeze(0)) ** 2).mean(dim=(1, 2)).sum()
            self.q_opt.zero_grad(set_to_none=True)
            loss.backward()
            self.q_opt.step()
        self.qf_target.load_state_dict(self.qf.state_dict())
        return float(loss.detach())

    # -- env handling (every reset and step goes through here so an episode can be replayed) ---------
    def _reset_env(self, seed: int | None = None) -> None:
        base = self.env.unwrapped
        self.ep_reset = {"seed": seed, "rng": None if seed is not None else base.np_random.bit_generator.state,
                         "session": base.session_state() if hasattr(base, "session_state") else None}
        self.obs, _ = self.env.reset(seed=seed)
        self.ep_actions = []
        self.ep_return, self.ep_len = 0.0, 0

    def _replay_episode(self, reset: dict[str, Any], actions: np.ndarray) -> None:
        base = self.env.unwrapped
        self.env.reset(seed=self.seed)
        if reset["seed"] is None:
            base.np_random.bit_generator.state = reset["rng"]
            if reset["session"] is not None:
                base.restore_session(reset["session"])
            self.ep_reset = reset
            self.obs, _ = self.env.reset()
        else:
            self.ep_reset = reset
            self.obs, _ = self.env.reset(seed=reset["seed"])
        self.ep_actions, self.ep_return, self.ep_len = [], 0.0, 0
        for a in actions:
            self.obs, r, *_ = self.env.step(a)
            self.ep_actions.append(a)
            self.ep_return += float(r)
            self.ep_len += 1

    # -- the loop ------------------------------------------------------------------------------
    def select_action(self) -> np.ndarray:
        if self.exploration is not None:
            return self.exploration(self)
        if self.global_step < self.cfg.learning_starts:
            return self.rng.uniform(self.act_low, self.act_high).astype(np.float32)
        with torch.no_grad():
            obs_t = torch.as_tensor(self.obs, dtype=torch.float32, device=self.device).unsqueeze(0)
            action, _, _ = self.actor.get_action(obs_t)
        return action[0].cpu().numpy()

    def update(self) -> None:
        """One SAC update at the current step: critics, then (every ``policy_frequency`` steps once the actor is
        no longer frozen) the actor and α, then the targets every ``target_network_frequency`` steps."""
        cfg = self.cfg
        obs, act, rew, next_obs, done = self.rb.sample(self.rng, cfg.batch_size, self.device)
        self._critic_step(obs, act, rew, next_obs, done)
        if self.global_step % cfg.policy_frequency == 0 and self.global_step > self.actor_frozen_until:
            self._actor_step(obs)
        if self.global_step % cfg.target_network_frequency == 0:
            self._polyak()

    def _critic_step(self, obs: torch.Tensor, act: torch.Tensor, rew: torch.Tensor, next_obs: torch.Tensor,
                     done: torch.Tensor) -> None:
        with torch.no_grad():
            next_a, next_logp, _ = self.actor.get_action(next_obs)
            q_next = self.qf_target(*self.critic_inputs(next_obs, next_a)).min(0).values - self.alpha * next_logp
            target = rew + (1.0 - done) * self.cfg.gamma * q_next
        q = self.qf(*self.critic_inputs(obs, act))
        qf_loss = ((q - target.unsqueeze(0)) ** 2).mean(dim=(1, 2)).sum()
        self.q_opt.zero_grad(set_to_none=True)
        qf_loss.backward()
        self.q_opt.step()
        _keep_beta_in_range(self.qf)
        self.losses["qf_loss"] = qf_loss.detach().item()

    def _actor_step(self, obs: torch.Tensor) -> None:
        # The critic only passes gradients through to the action here; skip its weight gradients.
        for p in self.qf.parameters():
            p.requires_grad_(False)
        for _ in range(self.cfg.policy_frequency):
            pi, logp, mean_pi = self.actor.get_action(obs)
            q_pi = self.qf(*self.critic_inputs(obs, pi)).min(0).values
            actor_loss = (self.alpha * logp - q_pi).mean()
            if self.actor_penalty is not None:
                actor_loss = actor_loss + self.actor_penalty(obs, mean_pi)
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()
            _keep_beta_in_range(self.actor)
            self.losses["actor_loss"] = actor_loss.detach().item()
            if self.alpha_opt is not None:
                alpha_loss = (-self.log_alpha.exp() * (logp.detach() + self.target_entropy)).mean()
                self.alpha_opt.zero_grad(set_to_none=True)
                alpha_loss.backward()
                self.alpha_opt.step()
                self.alpha = float(self.log_alpha.detach().exp())
                self.losses["alpha_loss"] = alpha_loss.detach().item()
        for p in self.qf.parameters():
            p.requires_grad_(True)

    def _polyak(self) -> None:
        with torch.no_grad():
            torch._foreach_lerp_(list(self.qf_target.parameters()), list(self.qf.parameters()), self.cfg.tau)

    def train(self, progress: bool = True, stop_at: int | None = None,
              on_checkpoint: Callable[["Trainer"], None] | None = None, save: bool = True) -> dict[str, Any]:
        """Run until ``cfg.total_steps`` (or ``stop_at``, to emulate an interrupted run); checkpoint on the way.

        ``on_checkpoint(trainer)`` is called after each periodic checkpoint (``neurehab tune`` evaluates and
        reports there). It must leave the trainer's networks, env and RNGs alone, so a run is the same with or
        without it. ``save=False`` skips the end-of-run files (checkpoint, actor, critics): for a benchmark that
        times the loop alone.
        """
        cfg = self.cfg
        end = min(cfg.total_steps, stop_at) if stop_at is not None else cfg.total_steps
        bar = None
        if progress:  # a tqdm bar on a terminal, whole lines in a log or pipe (dock.progress)
            bar = progress_bar(cfg.total_steps, initial=self.global_step, unit="step", mininterval=1.0)
        writer = _tensorboard(self.run_dir, self.global_step)
        t_start = time.perf_counter()
        wall0 = self.wall_s
        steps0 = self.global_step
        metrics = (self.run_dir / METRICS_FILE).open("a", newline="")
        log = csv.writer(metrics)
        try:
            while self.global_step < end:
                action = self.select_action()
                next_obs, reward, terminated, truncated, _ = self.env.step(action)
                self.ep_actions.append(action)
                self.rb.add(self.obs, next_obs, action, float(reward), bool(terminated))
                self.obs = next_obs
                self.ep_return += float(reward)
                self.ep_len += 1
                self.global_step += 1
                if self.global_step > cfg.learning_starts:
                    self.update()
                if terminated or truncated:
                    self.episode += 1
                    self.wall_s = wall0 + time.perf_counter() - t_start
                    sps = (self.global_step - steps0) / max(1e-9, time.perf_counter() - t_start)
                    row = [self.global_step, self.episode, self.ep_return, self.ep_len, self.losses["qf_loss"],
                           self.losses["actor_loss"], self.alpha, self.losses["alpha_loss"], round(sps, 2), round(self.wall_s, 2)]
                    log.writerow(row)
                    metrics.flush()
                    self.metric_rows += 1
                    self.recent_returns = (self.recent_returns + [self.ep_return])[-10:]
                    if writer is not None:
                        writer.add_scalar("charts/episodic_return", self.ep_return, self.global_step)
                        writer.add_scalar("charts/SPS", sps, self.global_step)
                        writer.add_scalar("losses/alpha", self.alpha, self.global_step)
                    if bar is not None:
                        bar.set_postfix(ret=f"{np.mean(self.recent_returns):.1f}", sps=f"{sps:.1f}")
                    self._reset_env()
                if self.global_step % cfg.checkpoint_every == 0:
                    self.save_state()
                    self.save_actor(history_path(self.run_dir, self.global_step))
                    self.save_critics(critics_history_path(self.run_dir, self.global_step))
                    if on_checkpoint is not None:
                        on_checkpoint(self)
                if bar is not None:
                    bar.update(1)
        finally:
            metrics.close()
            if bar is not None:
                bar.close()
            if writer is not None:
                writer.close()
        self.wall_s = wall0 + time.perf_counter() - t_start
        if save:
            self._save_end()
        sps = (self.global_step - steps0) / max(1e-9, time.perf_counter() - t_start)
        return {"global_step": self.global_step, "episodes": self.episode, "steps_per_s": sps,
                "recent_return": float(np.mean(self.recent_returns)) if self.recent_returns else None}

    def _save_end(self) -> None:
        """The end-of-run files: the checkpoint, the final actor and critics and their kept copies."""
        self.save_state()
        self.save_actor()
        self.save_actor(history_path(self.run_dir, self.global_step))
        self.save_critics()
        self.save_critics(critics_history_path(self.run_dir, self.global_step))

    # -- persistence ---------------------------------------------------------------------------
    def save_actor(self, path: Path | None = None) -> None:
        """``actor.safetensors`` (or ``path``: the kept actor of a checkpoint, :mod:`dock.train.selection`)."""
        tensors: dict[str, torch.Tensor] = {}
        module_tensors("actor", self.actor, tensors)
        save_checkpoint(path or self.run_dir / ACTOR_FILE, tensors, {"kind": "actor", "algo": self.algo.value, "global_step": self.global_step})

    def save_critics(self, path: Path | None = None) -> None:
        """``critics.safetensors`` (or ``path``): the Q networks, their targets and log α, without the replay
        buffer (a few hundred kB), so that a fine-tune can continue the run's critics rather than learn new ones."""
        tensors: dict[str, torch.Tensor] = {}
        self._critic_state(tensors)
        save_checkpoint(path or self.run_dir / CRITICS_FILE, tensors, {"kind": "critics", "algo": self.algo.value,
                                                                       "global_step": self.global_step})

    def _critic_state(self, tensors: dict[str, torch.Tensor]) -> None:
        """The critics' tensors (one list for the checkpoint and ``critics.safetensors``: :data:`CRITIC_MODULES`)."""
        for name in CRITIC_MODULES:
            module_tensors(name, getattr(self, name), tensors)
        for name in CRITIC_SCALARS:
            tensors[name] = getattr(self, name).detach()

    def load_critics(self, tensors: dict[str, torch.Tensor]) -> None:
        """Q networks and targets from ``critics.safetensors``'s (or a checkpoint's) tensors; α is left as set."""
        for name in CRITIC_MODULES:
            load_module(name, getattr(self, name), tensors)

    def save_state(self) -> None:
        tensors: dict[str, torch.Tensor] = {}
        module_tensors("actor", self.actor, tensors)
        self._critic_state(tensors)
        tensors["torch_rng"] = torch.get_rng_state()
        tensors.update(self.rb.tensors())
        tensors["episode_actions"] = torch.from_numpy(np.asarray(self.ep_actions, np.float32).reshape(-1, self.act_dim))
        meta = {
            "global_step": self.global_step, "episode": self.episode, "metric_rows": self.metric_rows,
            "rb_pos": self.rb.pos, "rb_full": self.rb.full, "rng": rng_state_json(self.rng), "ep_reset": self.ep_reset,
            "alpha": self.alpha, "losses": self.losses, "recent_returns": self.recent_returns, "wall_s": self.wall_s,
            "opt_q": flatten_optimizer("opt.q", self.q_opt.state_dict(), tensors),
            "opt_actor": flatten_optimizer("opt.actor", self.actor_opt.state_dict(), tensors),
            "opt_alpha": flatten_optimizer("opt.alpha", self.alpha_opt.state_dict(), tensors) if self.alpha_opt else None,
        }
        save_checkpoint(self.run_dir / CHECKPOINT_FILE, tensors, meta)

    def load_state(self, path: Path) -> None:
        """The trainer as the checkpoint at ``path`` left it; :class:`CheckpointError` (one line) for a checkpoint
        whose state does not fit this run (a damaged or hand-edited file: its metadata is a deep structure of
        optimiser, buffer and RNG states, so a missing or mistyped entry surfaces here, not in a traceback)."""
        tensors, meta = load_checkpoint(path)
        try:
            self._load_state(tensors, meta)
        except (KeyError, TypeError, ValueError, IndexError, AttributeError, RuntimeError, ArithmeticError,
                gym.error.Error) as exc:
            if isinstance(exc, CheckpointError):
                raise
            what = str(exc).splitlines()[0][:120] if str(exc) else ""
            raise CheckpointError(f"checkpoint {str(path)!r} cannot be resumed ({type(exc).__name__}: {what}); it is "
                                  "damaged: restore it, or train again") from None

    def _load_state(self, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
        load_module("actor", self.actor, tensors)
        load_module("qf", self.qf, tensors)
        load_module("qf_target", self.qf_target, tensors)
        with torch.no_grad():
            self.log_alpha.copy_(tensors["log_alpha"])
        self.q_opt.load_state_dict(unflatten_optimizer(meta["opt_q"], tensors))
        self.actor_opt.load_state_dict(unflatten_optimizer(meta["opt_actor"], tensors))
        if self.alpha_opt is not None and meta["opt_alpha"] is not None:
            self.alpha_opt.load_state_dict(unflatten_optimizer(meta["opt_alpha"], tensors))
        self.rb.load(tensors, meta["rb_pos"], meta["rb_full"])
        self.global_step, self.episode, self.metric_rows = meta["global_step"], meta["episode"], meta["metric_rows"]
        self.alpha, self.losses, self.recent_returns = meta["alpha"], meta["losses"], meta["recent_returns"]
        self.wall_s = meta["wall_s"]
        # Episode first (its reset consumes nothing of ours), then our RNGs as they were at the checkpoint.
        self._replay_episode(meta["ep_reset"], tensors["episode_actions"].numpy())
        set_rng_state(self.rng, meta["rng"])
        torch.set_rng_state(tensors["torch_rng"])
        _truncate_metrics(self.run_dir / METRICS_FILE, self.metric_rows)


def _keep_beta_in_range(net: nn.Module) -> None:
    """Project trainable decays back into [0, 1] after an optimiser step.

    The forward pass clamps β anyway (as snnTorch does), but a β that Adam pushed above 1 would sit where the
    clamp passes no gradient and never train again; β starts at exactly 1.0, the edge.
    """
    with torch.no_grad():
        for m in net.modules():
            beta = getattr(m, "beta", None)
            if isinstance(beta, nn.Parameter):
                beta.clamp_(0.0, 1.0)


def _truncate_metrics(path: Path, rows: int) -> None:
    """Drop metric rows logged after the checkpoint: the resumed run logs them again, identically."""
    lines = path.read_text().splitlines(keepends=True) if path.exists() else []
    header = lines[:1] or [",".join(METRIC_FIELDS) + "\n"]
    path.write_text("".join(header + lines[1 : 1 + rows]))


def _tensorboard(run_dir: Path, step: int):
    try:  # lazy: tensorboard is an optional extra ('tensorboard'); training runs without it
        from torch.utils.tensorboard import SummaryWriter
    except Exception:  # tensorboard is optional (the 'tensorboard' extra)
        return None
    # purge_step drops events logged after the checkpoint we resume from: they are logged again
    return SummaryWriter(str(run_dir / "tb"), purge_step=step or None)
