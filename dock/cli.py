"""Command-line entry points of the dock: ``neurehab train``, ``evaluate``, ``keygen``, ``export`` (an image,
or ``--format nir`` a NIR graph), ``coproc run``.

Every default an option shows comes from :mod:`dock.train.config` (or the enum it is a value of), so code and help
never disagree. Bad input gets one line on stderr: exit 2 for a usage error, 1 for a refused image.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import gymnasium as gym

from dock.cli_args import positive_int
from dock.image.closed_loop import ImageRunError, run_image_closed_loop
from dock.progress import Stages
from dock.train.config import (DEFAULT_ALGO, DEFAULT_CONFIG, DEFAULT_ENV, DEFAULT_SEED, DEVICES, EVAL_EPISODES,
                               EVAL_SEED, VALIDATION_EPISODES, VALIDATION_SEED, Algo, load_train_config,
                               shipped_configs)
from envs.config import ConfigError, seed_arg
from neuromorphic_coproc import ImageVersion
from neuromorphic_coproc.emulator import Accumulation
from neuromorphic_coproc.errors import CoprocError, ImageError, SpecError
from neuromorphic_coproc.files import read_regular_file
from neuromorphic_coproc.image import verify_image
from neuromorphic_coproc.keys import (TRUSTED_KEYS_ENV, generate_keypair, key_id_hex, public_key_from_private_pem,
                                      save_keypair, trusted_keys)
from neuromorphic_coproc.network import EarlyExit, NeuronKind
from neuromorphic_coproc.profiles import load_profile
from neuromorphic_coproc.quant import Quantisation


def _image_version(text: str):
    """``--version M.m.r[+b]`` (each part within the image header's limits)."""
    try:
        return ImageVersion.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r} is not an image version M.m.r[+b]: {exc}") from None


def _error(prog: str, exc: object, code: int = 2) -> int:
    print(f"{prog}: error: {exc}", file=sys.stderr)
    return code


def train_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="neurehab train", description="Train SAC with an ANN or spiking actor.")
    ap.add_argument("--env", default=None, help=f"kenv, denv or any Gymnasium id with a bounded Box action space (default {DEFAULT_ENV})")
    ap.add_argument("--algo", default=None, choices=[a.value for a in Algo], help=f"default {DEFAULT_ALGO.value}")
    ap.add_argument("--config", default=None, help=f"shipped config name ({', '.join(shipped_configs())}) or a YAML path (default {DEFAULT_CONFIG})")
    ap.add_argument("--steps", type=positive_int, default=None, help="total environment steps (overrides the config)")
    ap.add_argument("--seed", type=seed_arg, default=None, help=f"default {DEFAULT_SEED}")
    ap.add_argument("--device", default=None, choices=list(DEVICES), help=f"default {DEVICES[0]} (a resumed run: its own)")
    ap.add_argument("--out", type=Path, default=None, help="run directory (default runs/ENV-ALGO-sSEED)")
    ap.add_argument("--resume", type=Path, default=None, metavar="RUN_DIR", help="continue a stopped run")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if args.resume is not None:
        fixed = [f"--{k}" for k in ("env", "algo", "config", "seed", "out") if getattr(args, k) is not None]
        if fixed:
            ap.error(f"{', '.join(fixed)} cannot change a run being resumed (it keeps its config.yaml); "
                     "only --steps and --device apply with --resume")

    # lazy: torch (the training stack) for this command only; keygen and coproc run stay torch-free
    from dock.train.checkpoint import CheckpointError
    from dock.train.run_folder import default_run_dir
    from dock.train.sac import EnvSpaceError, Trainer

    try:
        if args.resume is not None:
            trainer = Trainer.resume(args.resume, device=args.device, total_steps=args.steps)
        else:
            env = args.env or DEFAULT_ENV
            algo = Algo(args.algo) if args.algo else DEFAULT_ALGO
            seed = DEFAULT_SEED if args.seed is None else args.seed
            overrides = {} if args.steps is None else {"total_steps": args.steps}
            cfg = load_train_config(args.config or DEFAULT_CONFIG, **overrides)
            out = args.out or default_run_dir(env, algo, seed)
            trainer = Trainer.create(out, env, algo, cfg, seed, args.device or DEVICES[0])
    except gym.error.Error as exc:
        return _error("neurehab train", f"cannot make the environment: {exc} "
                      "(kenv, denv, or a registered Gymnasium id; MuJoCo tasks need 'pip install mujoco')")
    except (ConfigError, EnvSpaceError, FileExistsError, RuntimeError, CheckpointError) as exc:
        return _error("neurehab train", exc)
    result = trainer.train(progress=not args.no_progress)
    print(json.dumps({"run_dir": str(trainer.run_dir), **result}))
    return 0


def evaluate_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="neurehab evaluate", description="Evaluate a run's deterministic policy.")
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--episodes", type=positive_int, default=EVAL_EPISODES, help=f"default {EVAL_EPISODES}")
    ap.add_argument("--neuron", choices=[n.value for n in NeuronKind], default=None,
                    help=f"spiking actors: the neuron to run (default {NeuronKind.LEAKY.value})")
    ap.add_argument("--timesteps", type=positive_int, default=None, help="spiking actors: SPTTQ cut-off τ (default T)")
    ap.add_argument("--seed", type=seed_arg, default=EVAL_SEED, help=f"first evaluation episode's seed (default {EVAL_SEED})")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    # lazy: torch (the training stack) for this command only; keygen and coproc run stay torch-free
    from dock.train.checkpoint import CheckpointError
    from dock.train.evaluation import evaluate
    from dock.train.run_folder import load_actor

    try:
        actor, meta, env = load_actor(args.run_dir)
        result = evaluate(actor, env, args.episodes, args.seed, args.neuron, args.timesteps)
    except (ConfigError, CheckpointError, ValueError, gym.error.Error) as exc:
        return _error("neurehab evaluate", exc)
    if args.json:
        print(json.dumps({k: v for k, v in result.items() if k != "returns"}))
    else:
        extra = ""
        if result["spikes_per_step"] is not None:
            extra = f", {result['spikes_per_step']:.0f} spikes and {result['timesteps_per_step']:.2f} time steps per RL step"
        print(f"{meta['algo']} on {meta['env']}: return {result['mean_return']:.1f} ± {result['std_return']:.1f} "
              f"over {args.episodes} episodes, length {result['mean_length']:.0f}{extra}")
    return 0


def select_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(
        prog="neurehab select",
        description="Make the best of a run's kept actors (actors/, one per checkpoint) its actor.safetensors, "
                    "judged on validation episodes apart from the evaluation seeds; writes selection.json.")
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--every", type=positive_int, default=None,
                    help="only the kept actors of steps that are multiples of this, and the final one (default: all)")
    ap.add_argument("--episodes", type=positive_int, default=VALIDATION_EPISODES, help=f"default {VALIDATION_EPISODES}")
    ap.add_argument("--seed", type=seed_arg, default=VALIDATION_SEED, help=f"first validation episode's seed (default {VALIDATION_SEED})")
    ap.add_argument("--pace", action="store_true",
                    help="DENV: prefer the actor with the most validation episodes at the prescribed pace, then the return")
    args = ap.parse_args(argv)

    # lazy: torch (the training stack) for this command only; keygen and coproc run stay torch-free
    from dock.train.checkpoint import CheckpointError
    from dock.train.selection import SelectionError, select_actor

    try:
        doc = select_actor(args.run_dir, args.every or 0, args.episodes, args.seed, args.pace)
    except (ConfigError, CheckpointError, SelectionError, gym.error.Error) as exc:
        return _error("neurehab select", exc)
    best = next(c for c in doc["candidates"] if c["step"] == doc["selected_step"])
    final = doc["candidates"][-1]
    paced = "" if best["at_pace"] is None else f", {best['at_pace']}/{doc['episodes']} episodes at the pace"
    print(f"{args.run_dir}: step {doc['selected_step']} of {len(doc['candidates'])} kept actors "
          f"(validation return {best['mean_return']:.1f} ± {best['std_return']:.1f}{paced}; the final actor's "
          f"{final['mean_return']:.1f}) is now actor.safetensors; every candidate in selection.json")
    return 0


def keygen_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="neurehab keygen", description="Make an Ed25519 key pair for a docking station.")
    ap.add_argument("--out", type=Path, required=True, help="KEY: the private key file; the public key goes to KEY.pub")
    ap.add_argument("--force", action="store_true", help="overwrite an existing key pair")
    args = ap.parse_args(argv)
    pem, _ = generate_keypair()
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        priv, pub = save_keypair(args.out, pem, overwrite=args.force)
    except FileExistsError as exc:
        return _error("neurehab keygen", f"{exc} (pass --force to replace it)")
    except OSError as exc:  # /proc/k, a read-only or missing place, a directory named like the key
        return _error("neurehab keygen", f"cannot write the key to {str(args.out)!r}: {exc.strerror or exc}")
    print(json.dumps({"private_key": str(priv), "public_key": str(pub), "key_id": key_id_hex(public_key_from_private_pem(pem))}))
    return 0


def export_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="neurehab export", description="Export a run's spiking actor as a signed coprocessor image.")
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--out", type=Path, required=True, help="image file to write (a .nir file with --format nir)")
    ap.add_argument("--format", choices=["image", "nir"], default="image",
                    help="image: a signed coprocessor image (default); nir: a NIR graph for other neuromorphic stacks "
                    "(pip install 'neurehab[nir]'; docs/nir.md)")
    ap.add_argument("--key", type=Path, default=None, help="the dock's private key (from 'neurehab keygen'; images only)")
    ap.add_argument("--version", type=_image_version, default=None, metavar="M.m.r[+b]",
                    help="the image's version (default 0.0.0+0): the wheelchair refuses an image older than the "
                         "one it runs or has confirmed, so give each release a higher one")
    ap.add_argument("--quant", choices=[q.value for q in Quantisation], default=Quantisation.INT8.value,
                    help=f"default {Quantisation.INT8.value} (images only: a NIR graph holds the float32 weights)")
    ap.add_argument("--neuron", choices=[n.value for n in NeuronKind], default=None,
                    help="neuron the device runs (default: RUN_DIR/spttq/choice.json from 'neurehab optimize', else Leaky)")
    ap.add_argument("--tau", type=positive_int, default=None,
                    help="SPTTQ cut-off τ ≤ T (default: RUN_DIR/spttq/choice.json, else the trained T)")
    ee = ap.add_mutually_exclusive_group()
    ee.add_argument("--early-exit", nargs=2, metavar=("EPS", "M"), default=None,
                    help="adaptive early exit (a format-2 image; format 3 with the rate readout): an RL step stops once the decoded action changed by "
                    "< EPS (fraction of its half-range, 0..2) for M consecutive time steps, bounded by τ (default: "
                    "the one in RUN_DIR/spttq/choice.json when it saves time steps over τ, else none)")
    ee.add_argument("--no-early-exit", action="store_true", help="no early exit, whatever choice.json says")
    args = ap.parse_args(argv)
    if args.format == "image" and args.key is None:
        ap.error("the following arguments are required: --key (or --format nir, which signs nothing)")
    # lazy: torch (the training stack) for this command only; keygen and coproc run stay torch-free
    from dock.image.export import ExportError, export_run
    from dock.train.checkpoint import CheckpointError
    from dock.train.run_folder import ChoiceFileError, read_choice

    neuron, tau, early_exit = args.neuron, args.tau, None
    if args.early_exit is not None:
        eps_text, m_text = args.early_exit
        try:
            early_exit = EarlyExit(eps=float(eps_text), m=int(m_text))
        except (ValueError, SpecError) as exc:
            ap.error(f"--early-exit {eps_text} {m_text}: {exc} (give EPS a number in [0, 2] and M an integer ≥ 1)")
    try:
        # the optimiser's choice applies unless the command line sets the neuron, the cut-off or the exit itself
        pinned = neuron is not None or tau is not None or early_exit is not None
        choice = read_choice(args.run_dir) if not pinned else None
        adopted = choice.get("early_exit") if choice is not None and not args.no_early_exit else None
        if adopted is not None:
            neuron, tau, source = adopted["neuron"], adopted["tau"], choice["path"]
            early_exit = EarlyExit(eps=adopted["eps"], m=adopted["m"])
            print(f"neurehab export: using {source}: {neuron} with the early exit {early_exit}, bounded by τ = {tau} "
                  f"(fewer time steps than its τ choice, {choice['neuron']} τ = {choice['tau']}); "
                  "--neuron/--tau/--early-exit/--no-early-exit override it", file=sys.stderr)
        elif choice is not None:
            neuron, tau, source = choice["neuron"], choice["tau"], choice["path"]
            print(f"neurehab export: using {source}: {neuron} τ = {tau} (rule {choice['rule']}, δ = {choice['delta']}); "
                  "--neuron/--tau override it", file=sys.stderr)
        elif pinned:
            source = "command line"
            print("neurehab export: using --neuron/--tau/--early-exit from the command line (not RUN_DIR/spttq/choice.json)",
                  file=sys.stderr)
        else:
            source = "defaults"
            print("neurehab export: no RUN_DIR/spttq/choice.json: Leaky at the trained T "
                  "('neurehab optimize RUN_DIR' chooses τ and the neuron)", file=sys.stderr)
        if args.format == "nir":
            # lazy: torch (the training stack) for this command only; keygen and coproc run stay torch-free
            from dock.image.nir import export_run_nir
            summary = export_run_nir(args.run_dir, args.out, neuron, tau, early_exit)
        else:
            stages = Stages("neurehab export", 4 if Quantisation(args.quant) is Quantisation.INT8 else 3)
            summary = export_run(args.run_dir, args.out, args.key, Quantisation(args.quant), neuron, tau,
                                 early_exit=early_exit, **({"version": args.version} if args.version else {}),
                                 on_stage=stages)
    except (ExportError, ConfigError, CheckpointError, CoprocError, ChoiceFileError, OSError) as exc:
        return _error("neurehab export", exc)
    print(json.dumps({**summary, "settings_from": source}))
    return 0


def coproc_run_main(argv: list[str]) -> int:
    """``neurehab coproc run``: an image closed-loop in an environment on the emulator (:mod:`dock.image.closed_loop`).

    Trusted keys: ``--trusted-key`` (repeatable), else ``NEUREHAB_TRUSTED_KEYS``; without either the run is
    refused unless ``--insecure-trust-embedded-key`` (development only). An image exported for another
    environment is refused unless ``--force``. Exit codes: 0 ok, 1 image refused, 2 usage error.
    """
    prog = "neurehab coproc run"
    ap = argparse.ArgumentParser(prog=prog, description="Run an actor image closed-loop in an environment on the coprocessor emulator.")
    ap.add_argument("file", type=Path, help="actor image (from neurehab export)")
    ap.add_argument("--env", required=True, help="kenv, denv, or a Gymnasium id")
    ap.add_argument("--episodes", type=positive_int, default=1, help="default 1")
    ap.add_argument("--seed", type=seed_arg, default=0, help="seed of the first episode's reset (episode i uses seed + i; default 0)")
    ap.add_argument("--max-steps", type=positive_int, default=None, help="stop an episode after this many RL steps")
    ap.add_argument("--accumulation", choices=[a.value for a in Accumulation], default=Accumulation.AUTO.value)
    ap.add_argument("--profile", default=None, help="chip profile name or YAML path (default: loihi for int8, reference-fp32 for float32)")
    ap.add_argument("--trusted-key", action="append", default=[], type=Path, metavar="PUBKEY", help="trusted public key file (repeatable)")
    ap.add_argument("--insecure-trust-embedded-key", action="store_true", help="trust the image's own key (development only)")
    ap.add_argument("--force", action="store_true", help="run an image exported for another environment anyway")
    ap.add_argument("--json", action="store_true", help="print JSON")
    ns = ap.parse_args(argv)


    try:
        keys = trusted_keys(ns.trusted_key)
        data = read_regular_file(ns.file, "image")
        if not keys:
            if not ns.insecure_trust_embedded_key:
                return _error(prog, f"no trusted keys: pass --trusted-key KEY.pub (the dock's public key), set "
                              f"{TRUSTED_KEYS_ENV}, or --insecure-trust-embedded-key for development")
            _, _, pub = verify_image(data, None)
            keys = [pub]
            print(f"warning: trusting the image's own key {key_id_hex(pub)} (--insecure-trust-embedded-key)", file=sys.stderr)
        profile = load_profile(ns.profile) if ns.profile is not None else None
        run = run_image_closed_loop(data, ns.env, ns.episodes, ns.seed, trusted_keys=keys, profile=profile,
                                    accumulation=Accumulation(ns.accumulation), max_steps=ns.max_steps, force_env=ns.force)
    except ImageError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 1
    except (ImageRunError, CoprocError, OSError) as exc:
        return _error(prog, exc)
    report = run.to_dict(file=str(ns.file))
    if ns.json:
        print(json.dumps(report, indent=2))
        return 0
    img = report["image"]
    print(f"image {img['file']}: {img['quant']} {img['neuron']} T={img['T']} tau={img['tau']} hidden={img['hidden']} "
          f"key {img['key_id']} profile {img['profile']}")
    for e in report["episodes"]:
        print(f"episode {e['episode']}: return {e['return']:.2f} over {e['rl_steps']} RL steps "
              f"({e['time_steps']} time steps, {e['energy_uj']:.1f} µJ)")
    r, s = report["return"], report["per_rl_step"]
    print(f"return: mean {r['mean']:.2f} ± {r['std']:.2f} over {ns.episodes} episode(s) on {report['env']}")
    print(f"per RL step: {s['spikes']['mean']:.1f} spikes, {s['time_steps']['mean']:.2f} time steps, "
          f"latency {s['latency_us']['mean']:.1f} µs (max {s['latency_us']['max']:.1f}), energy {s['energy_uj']['mean']:.3f} µJ")
    return 0
