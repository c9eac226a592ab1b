"""``neurehab dock finetune`` and ``neurehab dock fit-critics``: the fine-tune wing's commands (a leaf: nothing
imports this module but the dispatcher). The work is :mod:`dock.finetune.device` (one device),
:mod:`dock.cluster.fanout` (the devices of ``--all``, here or on Ray) and :mod:`dock.finetune.critic_fit`.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from dock.cli_args import db_arg, device_id, positive_int
from dock.cluster.executor import LocalExecutor
from dock.cluster.fanout import finetune_devices, finetune_fanout, finetune_one
from dock.finetune.critic_fit import DEFAULT_EXPLORE, DEFAULT_STEPS, CriticFitError, fit_critics
from dock.finetune.device import FinetuneError, summary_line
from dock.finetune.training import FinetuneConfig, GateResult
from dock.progress import Stages
from dock.station.store import Store, StoreError
from dock.train.layout import FINETUNE_FILE
from envs.config import ConfigError, seed_arg
from envs.patients import load_patient


def main(argv: list[str]) -> int:
    """``neurehab dock finetune (--device ID | --all) --db FILE|URL --key KEY [--steps N] [--seed S] …``.

    Prints one JSON line per fine-tuned device (:meth:`FinetuneResult.as_dict`). Exit codes: 0 done (``--all``
    with nothing new: 0, saying so), 1 a device of ``--all`` failed (the others still ran), 2 usage error.
    """
    prog = "neurehab dock finetune"
    defaults = FinetuneConfig()
    ap = argparse.ArgumentParser(prog=prog, description="Fine-tune a wheelchair's actor for its patient from the "
                                 "uploaded telemetry, optimise (SPTTQ), sign and queue the image for its next docking.")
    which = ap.add_mutually_exclusive_group(required=True)
    which.add_argument("--device", type=device_id, help="the wheelchair's device id")
    which.add_argument("--all", action="store_true", help="every device with telemetry stored since its last fine-tune")
    db_arg(ap)
    ap.add_argument("--key", type=Path, required=True, help="the dock's private key (from 'neurehab keygen'); "
                    "the wheelchair must trust KEY.pub (--trusted-key)")
    ap.add_argument("--steps", type=positive_int, default=defaults.steps, help=f"environment steps of training (default {defaults.steps})")
    ap.add_argument("--seed", type=int, default=1, help="training seed (default 1)")
    ap.add_argument("--out", type=Path, default=Path("runs") / "finetune", help="where runs and images go (default runs/finetune)")
    ap.add_argument("--actor", type=Path, default=None, metavar="RUN_DIR",
                    help="the run the device's active image came from, if the dock does not know it yet")
    ap.add_argument("--true-patient", default=None, metavar="PROFILE",
                    help="simulated patients: the true profile (shipped name or YAML) to report the fit error "
                    "against (default: a shipped name in the device's label as 'patient NAME', if any)")
    ap.add_argument("--critic-warmup", type=int, default=None, metavar="N",
                    help=f"steps with the actor frozen first (default {defaults.critic_warmup_fraction:g} of --steps with the "
                    f"actor's critics, {defaults.new_critics_warmup_fraction:g} with new ones)")
    ap.add_argument("--optimize-episodes", "--episodes", dest="optimize_episodes", type=positive_int,
                    default=defaults.optimize_episodes,
                    help=f"SPTTQ episodes per cut-off (default {defaults.optimize_episodes})")
    ap.add_argument("--gate-episodes", type=positive_int, default=defaults.gate_episodes, metavar="N",
                    help=f"episodes per actor on the fitted patient for the acceptance gate (default {defaults.gate_episodes})")
    ap.add_argument("--force", action="store_true", help="queue the fine-tuned image even if the gate would keep the current actor")
    ap.add_argument("--optimize-max-steps", type=positive_int, default=None, metavar="N",
                    help="cap SPTTQ episodes at N RL steps (quick checks)")
    ap.add_argument("--progress", action="store_true", help="progress bars on stderr")
    ap.add_argument("--ray-address", default=None, metavar="ADDR", help="--all: one task per device on this Ray "
                    "cluster ('local': a Ray on this machine; pip install 'neurehab[cluster]'); see dock/cluster/fanout.py")
    ns = ap.parse_args(argv)
    if ns.ray_address is not None and not ns.all:
        ap.error("--ray-address fans out --all; one --device runs here")
    if ns.critic_warmup is not None and ns.critic_warmup < 0:
        ap.error(f"--critic-warmup {ns.critic_warmup} must be 0 or more")
    kw = dict(steps=ns.steps, seed=ns.seed, out_dir=ns.out, key=ns.key, actor_dir=ns.actor, true_patient=ns.true_patient,
              critic_warmup=ns.critic_warmup, optimize_episodes=ns.optimize_episodes,
              optimize_max_steps=ns.optimize_max_steps, progress=ns.progress, force=ns.force,
              config=replace(defaults, gate_episodes=ns.gate_episodes))
    try:
        if ns.true_patient is not None:
            load_patient(ns.true_patient)  # a bad name is a usage error before any work
        if ns.all:
            with Store(ns.db, create=False) as store:
                devices = store.devices_with_new_telemetry()
            if ns.ray_address is None:
                results = finetune_devices(ns.db, devices, LocalExecutor(), **kw, on_stage=Stages(prog))
            else:
                results = finetune_fanout(ns.db, devices, ns.ray_address, **kw)
            if not results:
                print(f"{prog}: no device has telemetry stored since its last fine-tune", file=sys.stderr)
            failed = 0
            for r in results:
                if isinstance(r, FinetuneError):
                    print(f"{prog}: error: {r}", file=sys.stderr)
                    failed += 1
                else:
                    print(json.dumps(r.as_dict()))
            return 1 if failed else 0
        result = finetune_one(ns.db, ns.device, {**kw, "on_stage": Stages(prog)})
        doc = {**result.as_dict(), "summary": summary_line(result)}
        if not result.accepted:
            print(f"{prog}: {GateResult(**result.gate).line()}", file=sys.stderr)
        (Path(ns.out) / FINETUNE_FILE).write_text(json.dumps(doc, indent=2) + "\n")  # the latest, beside the runs
        print(json.dumps(doc))
    except (FinetuneError, StoreError, ConfigError, ValueError, OSError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    return 0


def fit_critics_main(argv: list[str]) -> int:
    """``neurehab dock fit-critics RUN_DIR [--steps N] [--seed S]``: one JSON line, exit 0; 2 on bad input."""
    prog = "neurehab dock fit-critics"
    ap = argparse.ArgumentParser(prog=prog, description="Fit critics to a trained actor that was shipped without "
                                 "them (soft policy evaluation, the actor frozen), so that 'neurehab dock finetune' "
                                 "can continue them.")
    ap.add_argument("run", type=Path, metavar="RUN_DIR", help="a finished training run (e.g. dock/artifacts/kenv-hsac-s1)")
    ap.add_argument("--steps", type=positive_int, default=DEFAULT_STEPS, help=f"environment steps (default {DEFAULT_STEPS})")
    ap.add_argument("--seed", type=seed_arg, default=1, help="seed of the evaluation episodes (default 1)")
    ap.add_argument("--explore", type=float, default=DEFAULT_EXPLORE,
                    help=f"fraction of steps with a uniform random action (default {DEFAULT_EXPLORE:g})")
    ap.add_argument("--progress", action="store_true", help="a progress bar on stderr")
    ns = ap.parse_args(argv)
    if not 0.0 <= ns.explore <= 1.0:
        ap.error(f"--explore {ns.explore}: give a fraction in [0, 1]")
    try:
        doc = fit_critics(ns.run, ns.steps, ns.seed, ns.explore, ns.progress)
    except (ConfigError, CriticFitError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(doc))
    return 0
