"""Reference episode returns of KENV and DENV over 20 seeds: constant, random and a tracking controller.

    python benchmarks/reference_returns.py [--seeds 20] [--json] [--results benchmarks/results/reference_returns.json]

The yardstick a trained policy is measured against: (a) the middle of the action range every step,
(b) uniformly random actions, (c) the hand-written tracking controllers of :mod:`envs.controllers`
(KENV: the minimum-jerk delay at the observed progress; DENV: gravity compensation + PD on a
minimum-jerk reference). Patient: the default ``constant`` profile with its ±25 % effort jitter.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import envs  # noqa: E402
from benchmarks.record import add_results_argument, write_result  # noqa: E402
from envs.controllers import make_controller, rollout  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--json", action="store_true")
    add_results_argument(ap, "reference_returns.json")
    args = ap.parse_args()
    if args.seeds < 1:
        ap.error(f"--seeds {args.seeds}: give at least 1")
    out = {}
    for name, env_id in (("kenv", envs.KINEMATIC_ID), ("denv", envs.DYNAMIC_ID)):
        env = gym.make(env_id)
        out[name] = {}
        for ctrl in ("constant", "random", "tracking"):
            res = [rollout(env, make_controller(ctrl, env, seed=s), seed=s)[:2] for s in range(args.seeds)]
            rets = np.array([r for r, _ in res])
            lens = np.array([n for _, n in res])
            out[name][ctrl] = {"mean": float(rets.mean()), "std": float(rets.std()), "min": float(rets.min()),
                               "max": float(rets.max()), "mean_length": float(lens.mean())}
        env.close()
    write_result(args.results, "benchmarks/reference_returns.py", {"seeds": args.seeds, "returns": out})
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print("| env | controller | mean return | std | min | max | mean length |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for name, rows in out.items():
        for ctrl, v in rows.items():
            print(f"| {name} | {ctrl} | {v['mean']:.1f} | {v['std']:.1f} | {v['min']:.1f} | {v['max']:.1f} | {v['mean_length']:.1f} |")


if __name__ == "__main__":
    main()
