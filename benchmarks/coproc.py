"""Benchmark of the coprocessor emulator: speed beside the torch actor, float32 parity, int8 returns.

1. **Speed.** µs per RL step of :class:`neuromorphic_coproc.Emulator` at the paper's sizes (obs 5 as KENV,
   512-512-384, 1 action) for float32 and int8 images, Leaky at T = 16 and SLeaky at τ = 6 (first RL step
   of an episode T = 16), beside the torch actor's batch-1 inference in the same process: the dock's
   ``SpikingActor.act`` (``dock/train/networks.py``) when ``dock`` imports, a hand-written per-time-step torch
   LIF loop, and snnTorch's ``Leaky`` when installed. Each figure: the mean over ``--steps`` RL steps of an
   observation sequence recorded from KENV, best of ``--repeats`` runs. Target: int8 at τ = 6 ≤ 500 µs and
   ≥ 3× faster than the torch actor.
2. **float32 parity with torch** (needs ``dock``): the emulator and the dock's actor, loaded with the same
   weights, run in lockstep on 1000 random observations (10 episodes of 100, i.i.d. uniform over the
   observation box) and 1000 on-policy KENV observations; max |Δaction|, RL steps whose spike counts
   differ, and membranes within 1e-5 of the threshold (where float rounding may flip a spike).
3. **int8 against float32 returns** on KENV and DENV over ``--episodes`` episodes (seeds 0..N-1): the
   return of each image closed-loop, and the action error of int8 shadowing the float32 trajectory.
   Actors are untrained (``SpikingActorSpec.random``, gain 3) unless ``--run-kenv`` / ``--run-denv`` name
   trained dock runs (converted with :func:`spec_from_dock_actor`) or ``--image-kenv`` / ``--image-denv``
   give float32 images. Every network goes through ``build_image`` / ``load_image``; int8 images are
   quantised with on-policy calibration observations. Rows: Leaky at T = 16 and SLeaky at τ = 6.

   (Untrained actors' DENV returns are bimodal per episode, so their float32/int8 difference says little
   about the 2 % criterion: pass ``--run-denv`` with a trained spiking run.)

Usage: ``python benchmarks/coproc.py [--steps N] [--repeats R] [--episodes E] [--threads 1] [--isa avx2] [--accumulation]
[--skip-speed] [--skip-parity] [--skip-returns] [--envs kenv,denv] [--run-kenv DIR --run-denv DIR | --image-kenv F --image-denv F
--trusted-key K.pub] [--results benchmarks/results] [--out REPORT.md] [--json]``.
Each section that runs is written to ``--results`` as its own JSON file (``coproc_speed-KIND.json``, KIND the
CPU's kind from ``benchmarks.record.cpu_kind``, recorded in the figures with its vector extensions,
``coproc_parity.json``, ``coproc_returns.json``, with the command line), so a run of one section leaves the
others' files alone; ``benchmarks/results.py`` renders RESULTS.md's tables from them, and ``--out`` writes the
same tables as a markdown report. Episodes run through :func:`envs.episode.run_episode`.
The torch import lives only here, never in ``neuromorphic_coproc``.

``--isa avx2`` (:mod:`benchmarks.isa`) re-executes the script with numpy, OpenBLAS, torch and the C kernels
capped at AVX2: an AVX2-only CPU emulated on this one, recorded as the kind ``…-avx2-emulated`` (every section's
file then carries the kind, ``coproc_parity-KIND.json`` too, so no native file is overwritten). The figures
record what the process ran with (``isa_check``); where the cap did not take effect nothing is written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import isa  # noqa: E402  (standard library only: numpy is not loaded yet)
from benchmarks.record import pin_blas_threads  # noqa: E402

THREADS = pin_blas_threads()  # BLAS threads must be fixed before numpy loads
ISA = isa.apply()  # --isa avx2: re-executes with the caps set, before numpy and torch load

import json  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from benchmarks.record import RESULTS_DIR, ROOT, provenance, write_result  # noqa: E402
from neuromorphic_coproc import (  # noqa: E402
    Accumulation,
    Emulator,
    NeuronKind,
    Quantisation,
    SigningKey,
    SpikingActorSpec,
    build_image,
    load_image,
    load_profile,
    load_public_key,
    quantise,
)

PAPER = (512, 512, 384)
F32 = load_profile("reference-fp32")
LOIHI = load_profile("loihi")


# ----------------------------------------------------------------------------------------- helpers
def env_normalisation(space: Any) -> tuple[np.ndarray, np.ndarray]:
    """The dock's observation normalisation (bounded box → [−1, 1], identity where unbounded)."""
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)
    bounded = np.isfinite(low) & np.isfinite(high) & (high - low < 1e6) & (high > low)
    offset = np.where(bounded, (high + low) / 2.0, 0.0)
    scale = np.where(bounded, 2.0 / np.where(bounded, high - low, 1.0), 1.0)
    return offset.astype(np.float32), scale.astype(np.float32)


def actor_for_env(env: Any, neuron: NeuronKind, tau: int, seed: int) -> SpikingActorSpec:
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    spec = SpikingActorSpec.random(obs_dim, act_dim, PAPER, seed=seed, neuron=neuron, tau=tau)
    off, sc = env_normalisation(env.observation_space)
    high, low = env.action_space.high.astype(np.float32), env.action_space.low.astype(np.float32)
    return spec.replace(obs_offset=off, obs_scale=sc, action_scale=(high - low) / 2, action_bias=(high + low) / 2)


def display_path(path: Path) -> str:
    """``path`` relative to the repository root when inside it: the name a table row shows."""
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def make_env(name: str) -> Any:
    """``kenv``/``denv`` (or a Gymnasium id) through the one name table, :func:`envs.resolve_env_id`."""
    import gymnasium as gym

    import envs

    return gym.make(envs.resolve_env_id(name))


class EmulatorPolicy:
    """``act(obs) -> action`` of a bare emulator for :func:`envs.episode.run_episode`; ``reset()`` (called by the
    runner before each episode) resets its membranes."""

    def __init__(self, em: Emulator) -> None:
        self.em = em

    def reset(self) -> None:
        self.em.reset()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.em.step(obs).action


def collect_observations(env: Any, act: Any, n: int, first_seed: int, next_seed: Any) -> np.ndarray:
    """``n`` observations (those each action was chosen on) of ``act`` closed around ``env``, episode after
    episode; ``next_seed(first_seed, episodes_done, observations_so_far)`` seeds each episode after the first."""
    from envs.episode import run_episode

    out: list[np.ndarray] = []
    seed, episodes = first_seed, 0
    while len(out) < n:
        run_episode(env, act, seed=seed, on_step=lambda step: out.append(step.obs), max_steps=n - len(out))
        episodes += 1
        seed = next_seed(first_seed, episodes, len(out))
    return np.asarray(out, np.float32)


def kenv_observations(n: int, seed: int = 0) -> np.ndarray:
    """Observations of KENV under uniformly random actions (raw, un-normalised); episode k > 0 starts from
    ``seed + observations so far``."""
    env = make_env("kenv")
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    out = collect_observations(env, lambda _obs: rng.uniform(low, high).astype(np.float32), n, seed,
                               lambda first, _eps, so_far: first + so_far)
    env.close()
    return out


# ------------------------------------------------------------------------------------------ torch side
def torch_available() -> bool:
    try:
        import torch  # noqa: F401

        return True
    except ImportError:
        return False


def dock_actor(spec: SpikingActorSpec, env: Any) -> Any:
    """The dock's SpikingActor with ``spec``'s weights, β, V_th, decoders and buffers."""
    import torch

    from dock.train.networks import SpikingActor
    from dock.train.snn import NeuronKind as DockNeuron
    from dock.train.snn import SpikingParams

    actor = SpikingActor(env.observation_space, env.action_space, spec.hidden, SpikingParams(time_steps=spec.T, readout=spec.readout))
    with torch.no_grad():
        for fc, lif, layer in zip(actor.snn.fcs, actor.snn.lifs, spec.layers):
            fc.weight.copy_(torch.from_numpy(np.array(layer.weight)))
            fc.bias.copy_(torch.from_numpy(np.array(layer.bias)))
            lif.beta.fill_(layer.beta)
            lif.threshold.fill_(layer.threshold)
        for dec, w, b in ((actor.dec_mean, spec.mean_weight, spec.mean_bias), (actor.dec_logstd, spec.log_std_weight, spec.log_std_bias)):
            dec.weight.copy_(torch.from_numpy(np.array(w)))
            dec.bias.copy_(torch.from_numpy(np.array(b)))
        for name in ("obs_offset", "obs_scale", "action_scale", "action_bias"):
            getattr(actor, name).copy_(torch.from_numpy(np.array(getattr(spec, name))))
    actor.eval()
    actor.set_neuron(DockNeuron(spec.neuron.value), spec.tau)
    return actor


def spec_from_dock_actor(actor: Any) -> SpikingActorSpec:
    """The numpy description of a trained dock actor, as ``neurehab export`` packs it (Leaky, τ = T)."""
    from dock.image.export import actor_to_spec

    return actor_to_spec(actor, NeuronKind.LEAKY, actor.params.time_steps)


class HandTorchActor:
    """A hand-written torch LIF actor (per time step: Linear, reset, leak, integrate, fire), batch 1."""

    def __init__(self, spec: SpikingActorSpec) -> None:
        import torch

        self.torch = torch
        self.spec = spec
        self.fcs = [torch.nn.Linear(layer.in_features, layer.out_features) for layer in spec.layers]
        with torch.no_grad():
            for fc, layer in zip(self.fcs, spec.layers):
                fc.weight.copy_(torch.from_numpy(np.array(layer.weight)))
                fc.bias.copy_(torch.from_numpy(np.array(layer.bias)))
        self.beta = [torch.tensor(layer.beta_clamped) for layer in spec.layers]
        self.thr = [torch.tensor(layer.threshold) for layer in spec.layers]
        self.dec = torch.nn.Linear(spec.hidden[-1], spec.act_dim)
        with torch.no_grad():
            self.dec.weight.copy_(torch.from_numpy(np.array(spec.mean_weight)))
            self.dec.bias.copy_(torch.from_numpy(np.array(spec.mean_bias)))
        self.off, self.sc = torch.from_numpy(np.array(spec.obs_offset)), torch.from_numpy(np.array(spec.obs_scale))
        self.a_sc, self.a_b = torch.from_numpy(np.array(spec.action_scale)), torch.from_numpy(np.array(spec.action_bias))
        self.reset()

    def reset(self) -> None:
        self.mem = [self.torch.zeros(1, n) for n in self.spec.hidden]
        self.first = True

    def act(self, obs: np.ndarray) -> np.ndarray:
        torch, spec = self.torch, self.spec
        with torch.no_grad():
            x = (torch.from_numpy(obs).unsqueeze(0) - self.off) * self.sc
            k = spec.time_steps(self.first)
            mem = [torch.zeros_like(m) for m in self.mem] if spec.neuron is NeuronKind.LEAKY else self.mem
            s = x
            for _ in range(k):
                s = x
                for i, fc in enumerate(self.fcs):
                    cur = fc(s)
                    reset = (mem[i] > self.thr[i]).float()
                    mem[i] = self.beta[i] * (1 - reset) * mem[i] + cur
                    s = (mem[i] > self.thr[i]).float()
            if spec.neuron is NeuronKind.SLEAKY:
                self.mem = [m.clamp_min(0) for m in mem]
            self.first = False
            return (torch.tanh(self.dec(s)) * self.a_sc + self.a_b)[0].numpy()


class SnnTorchActor(HandTorchActor):
    """The same actor with snnTorch 1.0 ``Leaky(reset_mechanism="zero")`` neurons."""

    def __init__(self, spec: SpikingActorSpec) -> None:
        import snntorch as snn

        super().__init__(spec)
        self.lifs = [snn.Leaky(beta=layer.beta, threshold=layer.threshold, reset_mechanism="zero") for layer in spec.layers]

    def act(self, obs: np.ndarray) -> np.ndarray:
        torch, spec = self.torch, self.spec
        with torch.no_grad():
            x = (torch.from_numpy(obs).unsqueeze(0) - self.off) * self.sc
            k = spec.time_steps(self.first)
            mem = [torch.zeros_like(m) for m in self.mem] if spec.neuron is NeuronKind.LEAKY else self.mem
            s = x
            for _ in range(k):
                s = x
                for i, (fc, lif) in enumerate(zip(self.fcs, self.lifs)):
                    s, mem[i] = lif(fc(s), mem[i])
            if spec.neuron is NeuronKind.SLEAKY:
                self.mem = [m.clamp_min(0) for m in mem]
            self.first = False
            return (torch.tanh(self.dec(s)) * self.a_sc + self.a_b)[0].numpy()


# ------------------------------------------------------------------------------------------- 1. speed
@dataclass
class SpeedRow:
    what: str
    config: str
    us_per_step: float
    spikes_per_step: float | None = None
    median_us: float | None = None


def time_once(step: Any, reset: Any, obs: np.ndarray) -> float:
    """Seconds per RL step over ``obs[1:]`` after a reset and an untimed first RL step."""
    reset()
    step(obs[0])  # the episode's first RL step (T under SLeaky) is not timed
    t0 = time.perf_counter()
    for o in obs[1:]:
        step(o)
    return (time.perf_counter() - t0) / (len(obs) - 1)


def speed(args: argparse.Namespace, obs: np.ndarray, report: dict[str, Any]) -> list[SpeedRow]:
    """Round-robin timing: every implementation of a configuration runs once per repeat, in turn, so a
    change in machine load affects them alike; each figure is the best of the repeats."""
    rows: list[SpeedRow] = []
    configs = [(NeuronKind.LEAKY, 16), (NeuronKind.SLEAKY, 6)]
    have_torch = torch_available()
    if have_torch:
        import torch

        torch.set_num_threads(THREADS)
    env = make_env("kenv")
    for neuron, tau in configs:
        cfg = f"{neuron.value} T=16 τ={tau}"
        spec = actor_for_env(env, neuron, tau, seed=1)
        impls: dict[str, tuple[Any, Any, float | None]] = {}
        for quant in Quantisation:
            net = spec if quant is Quantisation.FLOAT32 else quantise(spec, calibration=obs)
            modes = [Accumulation.AUTO] + ([Accumulation.EVENT, Accumulation.DENSE] if args.accumulation else [])
            for mode in modes:
                em = Emulator(net, F32 if quant is Quantisation.FLOAT32 else LOIHI, accumulation=mode)
                em.reset()
                em.step(obs[0])
                spikes = float(np.mean([em.step(o).counters.total_spikes for o in obs[1:50]]))
                impls[f"emulator {quant.value} ({mode.value})"] = (em.step, em.reset, spikes)
        if have_torch:
            try:
                actor = dock_actor(spec, env)

                def dock_step(o: np.ndarray, actor: Any = actor) -> None:
                    actor.act(torch.from_numpy(o).unsqueeze(0))

                impls["torch dock SpikingActor.act"] = (dock_step, actor.reset_mem, None)
            except ImportError as exc:
                report.setdefault("notes", []).append(f"dock actor unavailable: {exc}")
            hand = HandTorchActor(spec)
            impls["torch hand-written LIF loop"] = (hand.act, hand.reset, None)
            try:
                snt = SnnTorchActor(spec)
                impls["torch snnTorch Leaky"] = (snt.act, snt.reset, None)
            except ImportError:
                pass
        times: dict[str, list[float]] = {name: [] for name in impls}
        for _ in range(args.repeats):
            for name, (step, reset, _s) in impls.items():
                times[name].append(time_once(step, reset, obs))
        for name, (_st, _r, spikes) in impls.items():
            best = min(times[name]) * 1e6
            rows.append(SpeedRow(name, cfg, best, spikes, float(np.median(times[name])) * 1e6))
            extra = f"  ({spikes:.0f} spikes/step)" if spikes is not None else ""
            print(f"  {name:<32} {cfg:<20} {best:8.1f} µs/RL step (median {rows[-1].median_us:.1f}){extra}", flush=True)
    env.close()
    return rows


# ------------------------------------------------------------------------------------------ 2. parity
#: RL steps compared per (actor, observation source)
PARITY_STEPS = 1000


class Lockstep:
    """The float32 emulator and the dock's torch actor on the same observations; ``__call__`` returns the
    emulator's action (applied on-policy) and tallies max |Δaction|, RL steps whose spike counts differ (and of
    those, steps with a membrane near threshold), and near-threshold membranes."""

    def __init__(self, em: Emulator, actor: Any) -> None:
        self.em, self.actor = em, actor
        self.worst, self.steps, self.differ, self.differ_near, self.near_total = 0.0, 0, 0, 0, 0

    def reset(self) -> None:
        self.em.reset()
        self.actor.reset_mem()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        import torch

        r = self.em.step(obs)
        a_t, rec, _k = self.actor.act(torch.from_numpy(np.asarray(obs, np.float32)).unsqueeze(0), record=True)
        self.worst = max(self.worst, float(np.max(np.abs(r.action - a_t[0].numpy()))))
        torch_spikes = np.stack([c.numpy() for c in rec.counts], axis=1).astype(np.int64)
        ours = np.asarray(r.counters.spikes)
        self.near_total += r.counters.near_threshold or 0
        if torch_spikes.shape != ours.shape or not np.array_equal(torch_spikes, ours):
            self.differ += 1
            self.differ_near += int(bool(r.counters.near_threshold))
        self.steps += 1
        return r.action


def parity(args: argparse.Namespace) -> list[dict[str, Any]]:
    import torch  # noqa: F401  (ImportError → skipped)

    from dock.train.snn import NeuronKind as _  # noqa: F401  (ImportError → skipped)
    from envs.episode import run_episode

    cases: list[tuple[str, str, SpikingActorSpec]] = []
    kenv = make_env("kenv")
    for neuron, tau in ((NeuronKind.LEAKY, 16), (NeuronKind.SLEAKY, 6)):
        cases.append(("untrained 512-512-384", "kenv", actor_for_env(kenv, neuron, tau, seed=1)))
    kenv.close()
    for env_name, run_dir in (("kenv", args.run_kenv), ("denv", args.run_denv)):
        if run_dir is not None:
            from dock.train.run_folder import load_actor

            actor, meta, _ = load_actor(Path(run_dir))
            trained = spec_from_dock_actor(actor)
            label = f"trained {meta['algo']} {'-'.join(map(str, trained.hidden))}"
            cases += [(label, env_name, trained), (label, env_name, trained.replace(neuron=NeuronKind.SLEAKY, tau=6))]
    results = []
    rng = np.random.default_rng(123)
    for label, env_name, spec in cases:
        env = make_env(env_name)
        actor = dock_actor(spec, env)
        low, high = env.observation_space.low, env.observation_space.high
        for source in ("random", "on-policy"):
            lock = Lockstep(Emulator(spec, F32, near_threshold_eps=1e-5), actor)
            if source == "random":  # 10 sequences of 100 i.i.d. observations, not an episode: no env steps
                for seq in [rng.uniform(low, high, size=(100, len(low))).astype(np.float32) for _ in range(10)]:
                    lock.reset()
                    for obs in seq[: PARITY_STEPS - lock.steps]:
                        lock(obs)
            else:  # on-policy episodes (seeds 0, 1, …) until PARITY_STEPS RL steps, the emulator's action applied
                ep = 0
                while lock.steps < PARITY_STEPS:
                    run_episode(env, lock, seed=ep, max_steps=PARITY_STEPS - lock.steps)
                    ep += 1
            results.append(
                {
                    "actor": label,
                    "env": env_name,
                    "config": f"{spec.neuron.value} τ={spec.tau}",
                    "observations": source,
                    "rl_steps": lock.steps,
                    "max_abs_action_diff": lock.worst,
                    "action_range": float(2 * np.max(spec.action_scale)),
                    "steps_with_spike_count_diff": lock.differ,
                    "of_which_near_threshold": lock.differ_near,
                    "near_threshold_membranes": lock.near_total,
                }
            )
            print(f"  parity {results[-1]}", flush=True)
        env.close()
    return results


# ----------------------------------------------------------------------------------------- 3. returns
def closed_loop(image: bytes, public_key: bytes, profile: Any, env: Any, episodes: int,
                shadows: list[Emulator] | None = None) -> dict[str, Any]:
    """``episodes`` episodes of the signed ``image`` on the emulated coprocessor closed around ``env`` (seeds
    0..episodes−1, :func:`dock.image.closed_loop.run_image_closed_loop`): return, length, and per RL step the mean
    spikes, modelled latency and energy; with ``shadows`` (emulators fed the same observations, reset at each
    episode's first step), their mean and max action error max |a_shadow − a| in env units."""
    from dock.image.closed_loop import run_image_closed_loop

    errors: list[list[float]] = [[] for _ in shadows or []]

    def shadow(inf: Any) -> None:
        for errs, s in zip(errors, shadows or []):
            if inf.step == 0:
                s.reset()
            errs.append(float(np.max(np.abs(s.step(inf.obs).action - inf.result.action))))

    run = run_image_closed_loop(image, env, episodes, seed=0, trusted_keys=[public_key], profile=profile,
                                on_inference=shadow if shadows else None)
    out: dict[str, Any] = {
        "mean_return": float(np.mean(run.returns)),
        "std_return": float(np.std(run.returns)),
        "mean_length": float(np.mean([e.rl_steps for e in run.episodes])),
        "spikes_per_step": float(np.mean(run.spikes)),
        "latency_us": float(np.mean(run.latency_us)),
        "energy_uj": float(np.mean(run.energy_uj)),
    }
    if shadows:
        out["shadow_action_err_mean"] = [float(np.mean(e)) for e in errors]
        out["shadow_action_err_max"] = [float(np.max(e)) for e in errors]
    return out


def calibration_obs(spec: SpikingActorSpec, env: Any, n: int = 2000) -> np.ndarray:
    """``n`` on-policy observations of the float32 emulator of ``spec``, episodes seeded 1000, 1001, …"""
    return collect_observations(env, EmulatorPolicy(Emulator(spec, F32)), n, 1000, lambda first, eps, _n: first + eps)


def returns(args: argparse.Namespace, report: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    keys = [load_public_key(p) for p in args.trusted_key]
    for env_name, image_path, run_dir in (("kenv", args.image_kenv, args.run_kenv), ("denv", args.image_denv, args.run_denv)):
        if env_name not in args.envs:
            continue
        env = make_env(env_name)
        if run_dir is not None:
            from dock.train.run_folder import load_actor

            actor, meta, _ = load_actor(Path(run_dir))
            trained = spec_from_dock_actor(actor)
            origin = f"trained {meta['algo']} ({display_path(Path(run_dir))})"
            specs = [(origin, trained), (origin, trained.replace(neuron=NeuronKind.SLEAKY, tau=6))]
        elif image_path is not None:
            img = load_image(Path(image_path).read_bytes(), keys or None, None)
            if not isinstance(img.network, SpikingActorSpec):
                raise SystemExit(f"{image_path}: give a float32 image (its int8 twin is made here)")
            specs = [("image", img.network)]
        else:
            specs = [
                ("untrained", actor_for_env(env, NeuronKind.LEAKY, 16, seed=7)),
                ("untrained", actor_for_env(env, NeuronKind.SLEAKY, 6, seed=7)),
            ]
        for origin, spec in specs:
            cal = calibration_obs(spec, env)
            # every network goes through the signed image format, as it would to the wheelchair
            key = SigningKey.generate()
            images = {
                "float32": build_image(spec, Quantisation.FLOAT32, key),
                "int8 per-layer": build_image(spec, Quantisation.INT8, key, calibration=cal),
                "int8 per-channel": build_image(spec, Quantisation.INT8, key, calibration=cal, per_channel=True),
            }
            nets = {name: load_image(data, [key.public_key], F32 if name == "float32" else LOIHI).network for name, data in images.items()}
            spec = nets["float32"]
            profile = {k: (F32 if k == "float32" else LOIHI) for k in nets}
            t0 = time.perf_counter()
            base = closed_loop(images["float32"], key.public_key, F32, env, args.episodes,
                               shadows=[Emulator(nets[k], LOIHI) for k in ("int8 per-layer", "int8 per-channel")])
            for name in nets:
                res = base if name == "float32" else closed_loop(images[name], key.public_key, profile[name], env, args.episodes)
                row = {"env": env_name, "actor": origin, "config": f"{spec.neuron.value} T={spec.T} τ={spec.tau}", "image": name, **res}
                if name != "float32":
                    j = 0 if name == "int8 per-layer" else 1
                    row["return_rel_diff"] = abs(res["mean_return"] - base["mean_return"]) / max(abs(base["mean_return"]), 1e-9)
                    row["action_err_mean"] = base["shadow_action_err_mean"][j]
                    row["action_err_max"] = base["shadow_action_err_max"][j]
                    row["action_range"] = float(2 * np.max(spec.action_scale))
                row.pop("shadow_action_err_mean", None)
                row.pop("shadow_action_err_max", None)
                rows.append(row)
                print(f"  {env_name} {row['config']} {name}: return {res['mean_return']:.2f} ± {res['std_return']:.2f}"
                      + (f"  rel diff {row['return_rel_diff'] * 100:.2f} %, action err mean {row['action_err_mean']:.4f}" if name != "float32" else ""),
                      flush=True)  # fmt: skip
            report.setdefault("timing_s", {})[f"returns {env_name} {spec.neuron.value}"] = time.perf_counter() - t0
        env.close()
    return rows


# ------------------------------------------------------------------------------------------ reporting
#: section of the report → the JSON file it is written to and the RESULTS.md table that renders it
SECTIONS = {"speed": "coproc_speed", "parity": "coproc_parity", "returns": "coproc_returns"}


def markdown(docs: dict[str, dict[str, Any]], where: str) -> str:
    """The report as markdown, with the tables of ``benchmarks/results.py`` (one renderer per table)."""
    from benchmarks.results import render_table

    titles = {
        "speed": "Speed per RL step (batch 1, paper sizes 5-512-512-384-1)",
        "parity": "float32 image against the dock's torch actor (same weights, lockstep)",
        "returns": "int8 against float32, closed loop",
    }
    lines = ["# Coprocessor emulator benchmark"]
    for section, doc in docs.items():
        lines += ["", f"## {titles[section]}", "", *render_table(SECTIONS[section], [doc], where)]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=300, help="RL steps per timing run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    isa.add_argument(ap)
    ap.add_argument("--accumulation", action="store_true", help="also time EVENT and DENSE accumulation")
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument("--skip-parity", action="store_true")
    ap.add_argument("--skip-returns", action="store_true")
    ap.add_argument("--run-kenv", default=None, help="a trained spiking run directory (dock) for KENV")
    ap.add_argument("--run-denv", default=None, help="a trained spiking run directory (dock) for DENV")
    ap.add_argument("--image-kenv", default=None)
    ap.add_argument("--image-denv", default=None)
    ap.add_argument("--trusted-key", action="append", default=[])
    ap.add_argument("--envs", default="kenv,denv", type=lambda v: v.split(","),
                    help="environments of the returns section, comma-separated (default kenv,denv)")
    ap.add_argument("--out", type=Path, default=None, help="also write the markdown report here")
    ap.add_argument("--results", default=str(RESULTS_DIR), metavar="DIR",
                    help="write each section run as JSON here: coproc_speed.json, coproc_parity.json, "
                         "coproc_returns.json (default benchmarks/results; 'none' writes nothing)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args()
    if min(args.steps, args.repeats, args.episodes, args.threads) < 1 or args.steps < 2:
        ap.error(f"--steps {args.steps} --repeats {args.repeats} --episodes {args.episodes} --threads {args.threads}:"
                 " give at least 2 steps and at least 1 of the others")
    if not args.envs or set(args.envs) - {"kenv", "denv"}:
        ap.error(f"--envs {','.join(args.envs)}: give kenv, denv or kenv,denv")
    figures: dict[str, dict[str, Any]] = {}
    obs = kenv_observations(args.steps + 1)
    if not args.skip_speed:
        print("speed:", flush=True)
        notes: dict[str, Any] = {}
        rows = speed(args, obs, notes)
        figures["speed"] = {"steps": args.steps, "repeats": args.repeats, "threads": THREADS, "cpu": isa.recorded_cpu(),
                            "accumulation_modes": args.accumulation, "rows": [r.__dict__ for r in rows], **notes}
    if not args.skip_parity:
        print("parity:", flush=True)
        try:
            figures["parity"] = {"rl_steps_per_case": PARITY_STEPS, "rows": parity(args)}
        except ImportError as exc:
            print(f"parity skipped: {exc}", file=sys.stderr)
    if not args.skip_returns:
        print("returns:", flush=True)
        timing: dict[str, Any] = {}
        figures["returns"] = {"episodes": args.episodes, "rows": returns(args, timing), **timing}
    check = isa.verify(ISA)  # what numpy, OpenBLAS, torch and the C kernels ran with
    isa.refuse(check, "benchmarks/coproc.py")
    docs = {}
    for section, fig in figures.items():
        fig["isa_check"] = check
        docs[section] = {"provenance": provenance("benchmarks/coproc.py"), "figures": fig}
        if args.results.lower() != "none":
            # speed depends on the CPU: one file (and one RESULTS.md table) per CPU kind; under a cap every
            # section's file names the emulated kind, so none overwrites the native kind's
            kind = isa.recorded_cpu()["kind"]
            name = (f"{SECTIONS[section]}-{kind}" if section == "speed" or ISA is not isa.Isa.NATIVE
                    else SECTIONS[section])
            write_result(Path(args.results) / f"{name}.json", "benchmarks/coproc.py", fig)
    text = markdown(docs, args.results)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    print(json.dumps(figures, indent=2, default=str) if args.json else text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
