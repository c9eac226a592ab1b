"""Benchmark of the coprocessor emulator: speed beside the torch actor, float32 parity, int8 returns.

1. **Speed.** µs per RL step of :class:`neuromorphic_coproc.Emulator` at the paper's sizes (obs 5 as KENV,
   512-512-384, 1 action) for float32 and int8 images, Leaky at T = 16 and SLeaky at τ = 6 (first RL step
   of an episode T = 16), beside the torch actor's batch-1 inference in the same process: the dock's
   ``SpikingActor.act`` (``dock/networks.py``) when ``dock`` imports, a hand-written per-time-step torch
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

Usage: ``python benchmarks/coproc.py [--steps N] [--repeats R] [--episodes E] [--threads 1] [--skip-returns]
[--run-kenv DIR --run-denv DIR | --image-kenv F --image-denv F --trusted-key K.pub] [--accumulation]
[--out benchmarks/results/coproc.md] [--json]``.
The torch import lives only here, never in ``neuromorphic_coproc``.
"""

from __future__ import annotations

import argparse
import os
import sys


def _early_threads() -> int:
    """BLAS threads must be fixed before numpy loads: parse --threads by hand first."""
    n = 1
    for i, a in enumerate(sys.argv):
        if a == "--threads" and i + 1 < len(sys.argv):
            n = int(sys.argv[i + 1])
        elif a.startswith("--threads="):
            n = int(a.split("=", 1)[1])
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(n)
    return n


THREADS = _early_threads()

import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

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


def make_env(name: str) -> Any:
    import gymnasium as gym

    import envs  # noqa: F401

    return gym.make({"kenv": "NeuRehab/Kinematic-v0", "denv": "NeuRehab/Dynamic-v0"}[name])


def kenv_observations(n: int, seed: int = 0) -> np.ndarray:
    """Observations of KENV under uniformly random actions (raw, un-normalised)."""
    env = make_env("kenv")
    rng = np.random.default_rng(seed)
    out = []
    obs, _ = env.reset(seed=seed)
    while len(out) < n:
        out.append(obs)
        a = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            obs, _ = env.reset(seed=seed + len(out))
    env.close()
    return np.asarray(out, np.float32)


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

    from dock.networks import SpikingActor
    from dock.snn import NeuronKind as DockNeuron
    from dock.snn import SpikingParams

    actor = SpikingActor(env.observation_space, env.action_space, spec.hidden, SpikingParams(time_steps=spec.T))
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
    from dock.export import actor_to_spec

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
def parity(args: argparse.Namespace, report: dict[str, Any]) -> list[dict[str, Any]]:
    import torch

    from dock.snn import NeuronKind as _  # noqa: F401  (ImportError → skipped)

    cases: list[tuple[str, str, SpikingActorSpec]] = []
    kenv = make_env("kenv")
    for neuron, tau in ((NeuronKind.LEAKY, 16), (NeuronKind.SLEAKY, 6)):
        cases.append(("untrained 512-512-384", "kenv", actor_for_env(kenv, neuron, tau, seed=1)))
    kenv.close()
    for env_name, run_dir in (("kenv", args.run_kenv), ("denv", args.run_denv)):
        if run_dir is not None:
            from dock.sac import load_actor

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
            em = Emulator(spec, F32, near_threshold_eps=1e-5)
            worst, steps, differ, differ_near, near_total = 0.0, 0, 0, 0, 0
            if source == "random":
                episodes: list[Any] = [rng.uniform(low, high, size=(100, len(low))).astype(np.float32) for _ in range(10)]
            else:
                episodes = [None] * 200  # on-policy episodes until 1000 RL steps
            for ep_i, seq in enumerate(episodes):
                if steps >= 1000:
                    break
                em.reset()
                actor.reset_mem()
                obs = seq[0] if seq is not None else env.reset(seed=ep_i)[0]
                i = 0
                while steps < 1000:
                    r = em.step(obs)
                    a_t, rec, k = actor.act(torch.from_numpy(np.asarray(obs, np.float32)).unsqueeze(0), record=True)
                    worst = max(worst, float(np.max(np.abs(r.action - a_t[0].numpy()))))
                    torch_spikes = np.stack([c.numpy() for c in rec.counts], axis=1).astype(np.int64)
                    ours = np.asarray(r.counters.spikes)
                    near_total += r.counters.near_threshold or 0
                    if torch_spikes.shape != ours.shape or not np.array_equal(torch_spikes, ours):
                        differ += 1
                        differ_near += int(bool(r.counters.near_threshold))
                    steps += 1
                    i += 1
                    if seq is not None:
                        if i >= len(seq):
                            break
                        obs = seq[i]
                    else:
                        obs, _, term, trunc, _ = env.step(r.action)
                        if term or trunc:
                            break
            results.append(
                {
                    "actor": label,
                    "env": env_name,
                    "config": f"{spec.neuron.value} τ={spec.tau}",
                    "observations": source,
                    "rl_steps": steps,
                    "max_abs_action_diff": worst,
                    "action_range": float(2 * np.max(spec.action_scale)),
                    "steps_with_spike_count_diff": differ,
                    "of_which_near_threshold": differ_near,
                    "near_threshold_membranes": near_total,
                }
            )
            print(f"  parity {results[-1]}", flush=True)
        env.close()
    return results


# ----------------------------------------------------------------------------------------- 3. returns
def closed_loop(em: Emulator, env: Any, episodes: int, shadows: list[Emulator] | None = None) -> dict[str, Any]:
    returns, lengths, spikes, errs = [], [], [], [[] for _ in (shadows or [])]
    lat, en = [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=ep)
        em.reset()
        for s in shadows or []:
            s.reset()
        total, n = 0.0, 0
        while True:
            r = em.step(obs)
            for j, s in enumerate(shadows or []):
                errs[j].append(float(np.max(np.abs(s.step(obs).action - r.action))))
            spikes.append(r.counters.total_spikes)
            lat.append(r.latency_us)
            en.append(r.energy_uj)
            obs, rew, term, trunc, _ = env.step(r.action)
            total += float(rew)
            n += 1
            if term or trunc:
                break
        returns.append(total)
        lengths.append(n)
    out: dict[str, Any] = {
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "mean_length": float(np.mean(lengths)),
        "spikes_per_step": float(np.mean(spikes)),
        "latency_us": float(np.mean(lat)),
        "energy_uj": float(np.mean(en)),
    }
    if shadows:
        out["shadow_action_err_mean"] = [float(np.mean(e)) for e in errs]
        out["shadow_action_err_max"] = [float(np.max(e)) for e in errs]
    return out


def calibration_obs(spec: SpikingActorSpec, env: Any, n: int = 2000) -> np.ndarray:
    em = Emulator(spec, F32)
    out: list[np.ndarray] = []
    ep = 1000
    while len(out) < n:
        obs, _ = env.reset(seed=ep)
        em.reset()
        while len(out) < n:
            out.append(obs)
            obs, _, term, trunc, _ = env.step(em.step(obs).action)
            if term or trunc:
                break
        ep += 1
    return np.asarray(out, np.float32)


def returns(args: argparse.Namespace, report: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    keys = [load_public_key(p) for p in args.trusted_key]
    for env_name, image_path, run_dir in (("kenv", args.image_kenv, args.run_kenv), ("denv", args.image_denv, args.run_denv)):
        env = make_env(env_name)
        if run_dir is not None:
            from dock.sac import load_actor

            actor, meta, _ = load_actor(Path(run_dir))
            trained = spec_from_dock_actor(actor)
            origin = f"trained {meta['algo']} ({Path(run_dir).name})"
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
            base = closed_loop(
                Emulator(spec, F32), env, args.episodes, shadows=[Emulator(nets[k], LOIHI) for k in ("int8 per-layer", "int8 per-channel")]
            )
            for name, net in nets.items():
                res = base if name == "float32" else closed_loop(Emulator(net, profile[name]), env, args.episodes)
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
def markdown(report: dict[str, Any]) -> str:
    m = report["machine"]
    lines = [
        "# Coprocessor emulator benchmark",
        "",
        f"Measured with `python benchmarks/coproc.py {' '.join(report['argv'])}` on {m['cpu']} "
        f"({m['cores']} cores), Python {m['python']}, numpy {m['numpy']}, torch {m.get('torch', '-')}, "
        f"{report['threads']} BLAS / torch thread(s). Date: {report['date']}.",
        "",
        "## Speed per RL step (batch 1, paper sizes 5-512-512-384-1)",
        "",
        "µs per RL step: mean over an observation sequence recorded from KENV; implementations run in turn,",
        "once per repeat (so load changes hit them alike); best and median of the repeats. The",
        "episode's first RL step (T = 16 under SLeaky) is excluded: τ = 6 rows are steady-state RL steps.",
        "",
        "| implementation | neuron, T, τ | µs per RL step (best) | median | spikes per RL step |",
        "|---|---|---:|---:|---:|",
    ]
    for r in report["speed"]:
        sp = f"{r['spikes_per_step']:.0f}" if r["spikes_per_step"] is not None else ""
        lines.append(f"| {r['what']} | {r['config']} | {r['us_per_step']:.0f} | {r['median_us']:.0f} | {sp} |")
    if report.get("targets"):
        lines += ["", "Targets (int8 at τ = 6): " + "; ".join(report["targets"])]
    if report.get("parity"):
        lines += [
            "",
            "## float32 image against the dock's torch actor (same weights, lockstep)",
            "",
            "| actor | env | neuron, τ | observations | RL steps | max abs action diff (action range) | steps with spike-count diff | of which near threshold | membranes within 1e-5 of V_th |",
            "|---|---|---|---|---:|---:|---:|---:|---:|",
        ]
        for p in report["parity"]:
            lines.append(
                f"| {p['actor']} | {p['env']} | {p['config']} | {p['observations']} | {p['rl_steps']} | "
                f"{p['max_abs_action_diff']:.2e} ({p['action_range']:.0f}) | "
                f"{p['steps_with_spike_count_diff']} | {p['of_which_near_threshold']} | {p['near_threshold_membranes']} |"
            )
    if report.get("returns"):
        lines += [
            "",
            f"## int8 against float32, closed loop ({report['episodes']} episodes, seeds 0..{report['episodes'] - 1})",
            "",
            "Action error: int8 emulators shadowing the float32 run on its own observations (env units).",
            "",
            "| env | actor | neuron, T, τ | image | mean return ± std | rel. diff to float32 | action err mean / max (range) | spikes / RL step | latency µs | energy µJ |",
            "|---|---|---|---|---:|---:|---:|---:|---:|---:|",
        ]
        for r in report["returns"]:
            rel = f"{r['return_rel_diff'] * 100:.2f} %" if "return_rel_diff" in r else "—"
            err = f"{r['action_err_mean']:.3f} / {r['action_err_max']:.3f} ({r['action_range']:.0f})" if "action_err_mean" in r else "—"
            lines.append(
                f"| {r['env']} | {r['actor']} | {r['config']} | {r['image']} | {r['mean_return']:.2f} ± {r['std_return']:.2f} | {rel} | "
                f"{err} | {r['spikes_per_step']:.0f} | {r['latency_us']:.0f} | {r['energy_uj']:.2f} |"
            )
    for note in report.get("notes", []):
        lines += ["", f"Note: {note}"]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=300, help="RL steps per timing run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--accumulation", action="store_true", help="also time EVENT and DENSE accumulation")
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument("--skip-parity", action="store_true")
    ap.add_argument("--skip-returns", action="store_true")
    ap.add_argument("--run-kenv", default=None, help="a trained spiking run directory (dock) for KENV")
    ap.add_argument("--run-denv", default=None, help="a trained spiking run directory (dock) for DENV")
    ap.add_argument("--image-kenv", default=None)
    ap.add_argument("--image-denv", default=None)
    ap.add_argument("--trusted-key", action="append", default=[])
    ap.add_argument("--out", type=Path, default=None, help="write the markdown report here")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    report: dict[str, Any] = {
        "argv": sys.argv[1:],
        "threads": THREADS,
        "episodes": args.episodes,
        "date": time.strftime("%Y-%m-%d"),
        "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__},
    }
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    report["machine"]["cpu"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    if torch_available():
        import torch

        report["machine"]["torch"] = torch.__version__
    obs = kenv_observations(args.steps + 1)
    if not args.skip_speed:
        print("speed:", flush=True)
        rows = speed(args, obs, report)
        report["speed"] = [r.__dict__ for r in rows]
        by = {(r.what, r.config): r.us_per_step for r in rows}
        cfg = "sleaky T=16 τ=6"
        i8 = by.get(("emulator int8 (auto)", cfg))
        if i8 is not None:
            targets = [f"int8 {i8:.0f} µs {'≤' if i8 <= 500 else '>'} 500 µs"]
            for name in ("torch dock SpikingActor.act", "torch hand-written LIF loop", "torch snnTorch Leaky"):
                ref = by.get((name, cfg))
                if ref is not None:
                    targets.append(f"{ref / i8:.1f}× faster than {name.removeprefix('torch ')} ({ref:.0f} µs; target ≥ 3×)")
            report["targets"] = targets
    else:
        report["speed"] = []
    if not args.skip_parity:
        print("parity:", flush=True)
        try:
            report["parity"] = parity(args, report)
        except ImportError as exc:
            report.setdefault("notes", []).append(f"parity skipped: {exc}")
    if not args.skip_returns:
        print("returns:", flush=True)
        report["returns"] = returns(args, report)
    report.setdefault("notes", []).append(
        f"1-minute load average {os.getloadavg()[0]:.1f} at the end of the run on {os.cpu_count()} cores: timings move by"
        " ±20 % with other jobs; compare rows of one run only."
    )
    if any(r["actor"] == "untrained" for r in report.get("returns", [])):
        report["notes"].append(
            "Untrained (random, gain 3) actors: DENV returns are bimodal per episode, so their float32/int8 return"
            " difference says little about the 2 % criterion; pass --run-denv with a trained spiking run."
        )
    text = markdown(report)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    print(json.dumps(report, indent=2, default=str) if args.json else text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
