"""Command-line entry points of the dock: ``neurehab train``, ``evaluate``, ``keygen``, ``export``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def positive_int(text: str) -> int:
    """argparse type: an integer ≥ 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be at least 1")
    return value


def train_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="neurehab train", description="Train SAC with an ANN or spiking actor.")
    ap.add_argument("--env", default=None, help="kenv, denv or any Gymnasium id with a bounded Box action space (default kenv)")
    ap.add_argument("--algo", default=None, choices=["asac", "hsac", "ssac"], help="default hsac")
    ap.add_argument("--config", default=None, help="shipped config name (paper, cpu, smoke) or a YAML path (default cpu)")
    ap.add_argument("--steps", type=positive_int, default=None, help="total environment steps (overrides the config)")
    ap.add_argument("--seed", type=int, default=None, help="default 1")
    ap.add_argument("--device", default=None, choices=["cpu", "cuda"], help="default cpu (a resumed run: its own)")
    ap.add_argument("--out", type=Path, default=None, help="run directory (default runs/ENV-ALGO-sSEED)")
    ap.add_argument("--resume", type=Path, default=None, metavar="RUN_DIR", help="continue a stopped run")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if args.resume is not None:
        fixed = [f"--{k}" for k in ("env", "algo", "config", "seed", "out") if getattr(args, k) is not None]
        if fixed:
            ap.error(f"{', '.join(fixed)} cannot change a run being resumed (it keeps its config.yaml); "
                     "only --steps and --device apply with --resume")

    import gymnasium as gym

    from dock.checkpoint import CheckpointError
    from dock.config import Algo, load_train_config
    from dock.sac import EnvSpaceError, Trainer
    from envs.config import ConfigError

    try:
        if args.resume is not None:
            trainer = Trainer.resume(args.resume, device=args.device, total_steps=args.steps)
        else:
            env, algo, seed = args.env or "kenv", args.algo or "hsac", 1 if args.seed is None else args.seed
            overrides = {} if args.steps is None else {"total_steps": args.steps}
            cfg = load_train_config(args.config or "cpu", **overrides)
            out = args.out or Path("runs") / f"{env.replace('/', '_')}-{algo}-s{seed}"
            trainer = Trainer.create(out, env, Algo(algo), cfg, seed, args.device or "cpu")
    except gym.error.Error as exc:
        print(f"neurehab train: error: cannot make the environment: {exc} "
              "(kenv, denv, or a registered Gymnasium id; MuJoCo tasks need 'pip install mujoco')", file=sys.stderr)
        return 2
    except (ConfigError, EnvSpaceError, FileExistsError, RuntimeError, CheckpointError) as exc:
        print(f"neurehab train: error: {exc}", file=sys.stderr)
        return 2
    result = trainer.train(progress=not args.no_progress)
    print(json.dumps({"run_dir": str(trainer.run_dir), **result}))
    return 0


def evaluate_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="neurehab evaluate", description="Evaluate a run's deterministic policy.")
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--episodes", type=positive_int, default=10)
    ap.add_argument("--neuron", choices=["leaky", "sleaky"], default=None, help="spiking actors: the neuron to run")
    ap.add_argument("--timesteps", type=positive_int, default=None, help="spiking actors: SPTTQ cut-off τ (default T)")
    ap.add_argument("--seed", type=int, default=10_000, help="first evaluation episode's seed")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    from dock.checkpoint import CheckpointError
    from dock.sac import evaluate, load_actor
    from envs.config import ConfigError

    import gymnasium as gym

    try:
        actor, meta, env = load_actor(args.run_dir)
        result = evaluate(actor, env, args.episodes, args.seed, args.neuron, args.timesteps)
    except (ConfigError, CheckpointError, ValueError, gym.error.Error) as exc:
        print(f"neurehab evaluate: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({k: v for k, v in result.items() if k != "returns"}))
    else:
        extra = ""
        if result["spikes_per_step"] is not None:
            extra = f", {result['spikes_per_step']:.0f} spikes and {result['timesteps_per_step']:.2f} time steps per RL step"
        print(f"{meta['algo']} on {meta['env']}: return {result['mean_return']:.1f} ± {result['std_return']:.1f} "
              f"over {args.episodes} episodes, length {result['mean_length']:.0f}{extra}")
    return 0


def keygen_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="neurehab keygen", description="Make an Ed25519 key pair for a docking station.")
    ap.add_argument("--out", type=Path, required=True, help="KEY: the private key file; the public key goes to KEY.pub")
    ap.add_argument("--force", action="store_true", help="overwrite an existing key pair")
    args = ap.parse_args(argv)
    from neuromorphic_coproc.keys import generate_keypair, key_id_hex, public_key_from_private_pem, save_keypair

    pem, _ = generate_keypair()
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        priv, pub = save_keypair(args.out, pem, overwrite=args.force)
    except FileExistsError as exc:
        print(f"neurehab keygen: error: {exc} (pass --force to replace it)", file=sys.stderr)
        return 2
    print(json.dumps({"private_key": str(priv), "public_key": str(pub), "key_id": key_id_hex(public_key_from_private_pem(pem))}))
    return 0


def export_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="neurehab export", description="Export a run's spiking actor as a signed coprocessor image.")
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--out", type=Path, required=True, help="image file to write")
    ap.add_argument("--key", type=Path, required=True, help="the dock's private key (from 'neurehab keygen')")
    ap.add_argument("--quant", choices=["int8", "float32"], default="int8")
    ap.add_argument("--neuron", choices=["leaky", "sleaky"], default=None, help="neuron the device runs (default: Leaky)")
    ap.add_argument("--tau", type=positive_int, default=None, help="SPTTQ cut-off τ ≤ T (default: the trained T)")
    args = ap.parse_args(argv)
    from dock.checkpoint import CheckpointError
    from dock.export import ExportError, export_run
    from envs.config import ConfigError
    from neuromorphic_coproc.errors import CoprocError
    from neuromorphic_coproc.quant import Quantisation

    try:
        summary = export_run(args.run_dir, args.out, args.key, Quantisation(args.quant), args.neuron, args.tau)
    except (ExportError, ConfigError, CheckpointError, CoprocError, OSError) as exc:
        print(f"neurehab export: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(summary))
    return 0
