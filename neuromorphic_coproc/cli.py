"""``neurehab coproc``: inspect an actor image, or run it closed-loop in an environment on the emulator.

Usage::

    neurehab coproc info FILE [--trusted-key PUBKEY ...] [--profile NAME|PATH] [--json]
    neurehab coproc run FILE --env {kenv,denv,GYM_ID} --episodes N [--json] [--profile NAME|PATH]
                        [--trusted-key PUBKEY ...] [--insecure-trust-embedded-key] [--seed S]
                        [--max-steps M] [--accumulation {auto,event,dense}]

Trusted keys: ``--trusted-key`` (repeatable; ``KEY.pub`` files from ``neurehab keygen``), else the files
listed in the environment variable ``NEUREHAB_TRUSTED_KEYS`` (separated by ``os.pathsep``). ``run``
refuses to start without one unless ``--insecure-trust-embedded-key`` is given (development only).
``info`` without trusted keys verifies the signature against the image's own key and says so.

``run`` drives the :class:`~neuromorphic_coproc.interface.Coprocessor` command interface in virtual time
(write observation, start, wait until done, read action) and reports per episode the return and RL steps,
and per RL step the spikes, time steps, modelled latency (µs) and energy (µJ).
Exit codes: 0 success, 1 image refused, 2 usage / environment error.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from neuromorphic_coproc.emulator import Accumulation
from neuromorphic_coproc.errors import CoprocError, ImageError, KeyFormatError, ProfileError
from neuromorphic_coproc.image import describe, load_image, verify_image
from neuromorphic_coproc.interface import Coprocessor
from neuromorphic_coproc.keys import key_id_hex, load_public_key
from neuromorphic_coproc.profiles import ChipProfile, default_profile, load_profile

ENV_IDS: dict[str, str] = {"kenv": "NeuRehab/Kinematic-v0", "denv": "NeuRehab/Dynamic-v0"}
TRUSTED_KEYS_ENV = "NEUREHAB_TRUSTED_KEYS"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="neurehab coproc", description="Inspect or run an actor image on the coprocessor emulator.")
    sub = p.add_subparsers(dest="cmd", required=True)

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("file", type=Path, help="actor image (from neurehab export)")
        sp.add_argument("--trusted-key", action="append", default=[], type=Path, metavar="PUBKEY", help="trusted public key file (repeatable)")
        sp.add_argument("--profile", default=None, help="chip profile name or YAML path (default: loihi for int8, reference-fp32 for float32)")
        sp.add_argument("--json", action="store_true", help="print JSON")

    info = sub.add_parser("info", help="show an image's header, network and verification result")
    common(info)
    run = sub.add_parser("run", help="run an image closed-loop in an environment")
    common(run)
    run.add_argument("--env", required=True, help="kenv, denv, or a Gymnasium id")
    run.add_argument("--episodes", type=int, default=1)
    run.add_argument("--seed", type=int, default=0, help="seed of the first episode's reset (episode i uses seed + i)")
    run.add_argument("--max-steps", type=int, default=None, help="stop an episode after this many RL steps")
    run.add_argument("--accumulation", choices=[a.value for a in Accumulation], default=Accumulation.AUTO.value)
    run.add_argument("--insecure-trust-embedded-key", action="store_true", help="trust the image's own key (development only)")
    return p


def _trusted_keys(paths: Sequence[Path]) -> list[bytes]:
    if not paths and os.environ.get(TRUSTED_KEYS_ENV):
        paths = [Path(p) for p in os.environ[TRUSTED_KEYS_ENV].split(os.pathsep) if p]
    return [load_public_key(p) for p in paths]


def _profile(arg: str | None) -> ChipProfile | None:
    return None if arg is None else load_profile(arg)


def _describe_network(net: Any) -> dict[str, Any]:
    desc = describe(net)  # the image's own network description, one place
    return {k: desc[k] for k in ("obs_dim", "act_dim", "hidden", "neuron", "T", "tau")}


def _info(ns: argparse.Namespace) -> int:
    data = ns.file.read_bytes()
    keys = _trusted_keys(ns.trusted_key)
    report: dict[str, Any] = {"file": str(ns.file), "size": len(data)}
    try:
        header, digest, pub = verify_image(data, keys if keys else None)
    except ImageError as exc:
        report["verified"] = False
        report["error"] = str(exc)
        _emit(ns, report)
        return 1
    report.update(
        format_version=header.format_version,
        image_version=str(header.version),
        quant=header.quant.value,
        per_channel=header.per_channel,
        sha256=digest.hex(),
        key_id=key_id_hex(pub),
        trust="trusted key" if keys else "signature valid for the image's own key; trust NOT checked (no --trusted-key)",
    )
    try:
        image = load_image(data, keys if keys else None, None)
        profile = _profile(ns.profile) or default_profile(image.quant)
        report["network"] = _describe_network(image.network)
        report["description"] = image.description
        report["profile"] = profile.name
        try:
            profile.check(image.shape)
            report["fits_profile"] = True
            layer_cores, dec_cores = profile.mapping(image.shape)
            report["cores"] = {"layers": list(layer_cores), "decoder": dec_cores}
        except ImageError as exc:
            report["fits_profile"] = False
            report["error"] = str(exc)
    except ImageError as exc:
        report["verified"] = False
        report["error"] = str(exc)
        _emit(ns, report)
        return 1
    report["verified"] = True
    _emit(ns, report)
    return 0 if report.get("fits_profile") else 1


def _emit(ns: argparse.Namespace, report: dict[str, Any]) -> None:
    if ns.json:
        print(json.dumps(report, indent=2, default=str))
        return
    for key, value in report.items():
        if isinstance(value, dict):
            print(f"{key}:")
            for k, v in value.items():
                print(f"  {k}: {v}")
        else:
            print(f"{key}: {value}")


def _make_env(name: str) -> Any:
    import gymnasium as gym  # lazily: the device package itself needs only numpy

    env_id = ENV_IDS.get(name, name)
    if env_id.startswith("NeuRehab/"):
        try:
            import envs  # noqa: F401  (registers the NeuRehab environments)
        except ImportError as exc:
            raise RuntimeError(f"cannot import envs to make {env_id}: {exc}") from None
    return gym.make(env_id), env_id


def run_closed_loop(
    device: Coprocessor,
    env: Any,
    episodes: int,
    *,
    seed: int = 0,
    max_steps: int | None = None,
) -> dict[str, Any]:
    """Run ``episodes`` episodes through the command interface in virtual time; return the report."""
    now = 0
    per_episode = []
    spikes, steps_t, latency, energy = [], [], [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        device.reset_state(now)
        ret, n, done = 0.0, 0, False
        ep_energy = 0.0
        ep_time_steps = 0
        while not done:
            device.write_observation(obs, now)
            now = device.start(now)
            res = device.read_counters(now)
            obs, reward, terminated, truncated, _ = env.step(res.action)
            ret += float(reward)
            n += 1
            c = res.counters
            spikes.append(c.total_spikes)
            steps_t.append(c.time_steps)
            latency.append(res.latency_us)
            energy.append(res.energy_uj)
            ep_energy += res.energy_uj
            ep_time_steps += c.time_steps
            done = bool(terminated or truncated) or (max_steps is not None and n >= max_steps)
        per_episode.append({"episode": ep, "seed": seed + ep, "return": ret, "rl_steps": n, "time_steps": ep_time_steps, "energy_uj": ep_energy})
    returns = [e["return"] for e in per_episode]

    def stats(xs: list[float]) -> dict[str, float]:
        return {"mean": float(np.mean(xs)), "std": float(np.std(xs)), "min": float(np.min(xs)), "max": float(np.max(xs))}

    return {
        "episodes": per_episode,
        "return": stats(returns),
        "per_rl_step": {
            "spikes": stats(spikes),
            "time_steps": stats(steps_t),
            "latency_us": stats(latency),
            "energy_uj": stats(energy),
        },
        "virtual_time_us": now,
    }


def _run(ns: argparse.Namespace) -> int:
    if ns.episodes < 1:
        print("neurehab coproc run: --episodes must be at least 1", file=sys.stderr)
        return 2
    keys = _trusted_keys(ns.trusted_key)
    data = ns.file.read_bytes()
    if not keys:
        if not ns.insecure_trust_embedded_key:
            print(
                "neurehab coproc run: no trusted keys: pass --trusted-key KEY.pub (the dock's public key), set "
                f"{TRUSTED_KEYS_ENV}, or --insecure-trust-embedded-key for development",
                file=sys.stderr,
            )
            return 2
        _, _, pub = verify_image(data, None)
        keys = [pub]
        print(f"warning: trusting the image's own key {key_id_hex(pub)} (--insecure-trust-embedded-key)", file=sys.stderr)
    device = Coprocessor(keys, _profile(ns.profile), accumulation=Accumulation(ns.accumulation))
    summary = device.load_image(data, 0)
    env, env_id = _make_env(ns.env)
    try:
        obs_shape = env.observation_space.shape
        act_shape = env.action_space.shape
        if obs_shape != (summary.obs_dim,) or act_shape != (summary.act_dim,):
            print(
                f"neurehab coproc run: image expects obs ({summary.obs_dim},) / action ({summary.act_dim},), "
                f"{env_id} has {obs_shape} / {act_shape}",
                file=sys.stderr,
            )
            return 2
        report = run_closed_loop(device, env, ns.episodes, seed=ns.seed, max_steps=ns.max_steps)
    finally:
        env.close()
    report = {
        "image": {
            "file": str(ns.file),
            "key_id": summary.key_id,
            "version": str(summary.version),
            "quant": summary.quant.value,
            "neuron": summary.neuron,
            "T": summary.T,
            "tau": summary.tau,
            "hidden": list(summary.hidden),
            "profile": summary.profile,
        },
        "env": env_id,
        **report,
    }
    if ns.json:
        print(json.dumps(report, indent=2))
    else:
        img = report["image"]
        print(f"image {img['file']}: {img['quant']} {img['neuron']} T={img['T']} tau={img['tau']} hidden={img['hidden']} key {img['key_id']} profile {img['profile']}")
        for e in report["episodes"]:
            print(f"episode {e['episode']}: return {e['return']:.2f} over {e['rl_steps']} RL steps ({e['time_steps']} time steps, {e['energy_uj']:.1f} µJ)")
        r, s = report["return"], report["per_rl_step"]
        print(f"return: mean {r['mean']:.2f} ± {r['std']:.2f} over {ns.episodes} episode(s) on {env_id}")
        print(
            f"per RL step: {s['spikes']['mean']:.1f} spikes, {s['time_steps']['mean']:.2f} time steps, "
            f"latency {s['latency_us']['mean']:.1f} µs (max {s['latency_us']['max']:.1f}), energy {s['energy_uj']['mean']:.3f} µJ"
        )
    return 0


def main(argv: list[str]) -> int:
    """Entry point of ``neurehab coproc``."""
    ns = _parser().parse_args(argv)
    try:
        if ns.cmd == "info":
            return _info(ns)
        return _run(ns)
    except ImageError as exc:
        print(f"neurehab coproc: {exc}", file=sys.stderr)
        return 1
    except (KeyFormatError, ProfileError, OSError, RuntimeError) as exc:
        print(f"neurehab coproc: {exc}", file=sys.stderr)
        return 2
    except CoprocError as exc:
        print(f"neurehab coproc: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main(sys.argv[1:]))
