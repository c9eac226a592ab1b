"""``neurehab env`` — roll out KENV or DENV with a reference controller and print the returns."""

from __future__ import annotations

import argparse
import json
import sys

import gymnasium as gym
import numpy as np

import envs
from envs.config import seed_arg
from envs.controllers import make_controller, rollout


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="neurehab env", description="Roll out a shoulder environment with a reference controller.")
    ap.add_argument("--env", default="kenv", help="kenv, denv or a Gymnasium id (default kenv)")
    ap.add_argument("--controller", default="tracking", choices=["constant", "random", "tracking"])
    ap.add_argument("--patient", default=None, help="patient profile name or YAML path (default: the env's)")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--seed", type=seed_arg, default=0)
    ap.add_argument("--json", action="store_true", help="print a JSON object instead of a table")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes must be at least 1, got {args.episodes}")
    kwargs = {} if args.patient is None else {"patient": args.patient}
    try:
        env = gym.make(envs.resolve_env_id(args.env), **kwargs)
        results = [rollout(env, make_controller(args.controller, env, seed=args.seed + i), seed=args.seed + i)[:2]
                   for i in range(args.episodes)]
    except (envs.ConfigError, ValueError, gym.error.Error) as exc:
        print(f"neurehab env: error: {exc}", file=sys.stderr)
        return 2
    rets = np.array([r for r, _ in results])
    out = {"env": env.spec.id, "controller": args.controller, "episodes": args.episodes,
           "mean_return": float(rets.mean()), "std_return": float(rets.std()),
           "mean_length": float(np.mean([n for _, n in results]))}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{out['env']} · {args.controller} controller · {args.episodes} episodes: "
              f"return {out['mean_return']:.1f} ± {out['std_return']:.1f}, length {out['mean_length']:.0f}")
    return 0
