"""Steps per second of KENV and DENV beside Gymnasium's Pendulum-v1, in one run, actions pre-sampled.

    python benchmarks/env_step.py [--steps 20000] [--repeats 5] [--json] [--results benchmarks/results/env_step.json]

All three are made with ``gymnasium.make`` (so each carries the same wrappers: order enforcing, the passive
env checker, and Pendulum's TimeLimit); each env's actions are sampled before timing; episodes are reset
when they end, inside the timed loop. The best of ``--repeats`` interleaved rounds is reported, and the
ratio to Pendulum-v1 is the figure the target (≥ 0.7×) is about. Every round's rate goes to ``--results``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import gymnasium as gym

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import envs  # noqa: E402  (registers the NeuRehab ids)
from benchmarks.record import add_results_argument, write_result  # noqa: E402

IDS = ("Pendulum-v1", envs.KINEMATIC_ID, envs.DYNAMIC_ID)


def steps_per_second(env_id: str, steps: int, seed: int) -> float:
    env = gym.make(env_id)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(steps)]
    env.reset(seed=seed)
    step, reset = env.step, env.reset
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = step(a)
        if term or trunc:
            reset()
    dt = time.perf_counter() - t0
    env.close()
    return steps / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    add_results_argument(ap, "env_step.json")
    args = ap.parse_args()
    if args.steps < 1 or args.repeats < 1:
        ap.error(f"--steps {args.steps} --repeats {args.repeats}: give at least 1 of each")
    rounds: dict[str, list[float]] = {i: [] for i in IDS}
    for r in range(args.repeats):
        for env_id in IDS:
            rounds[env_id].append(steps_per_second(env_id, args.steps, seed=r))
    best = {i: max(v) for i, v in rounds.items()}
    ref = best["Pendulum-v1"]
    result = {i: {"steps_per_s": round(v), "ratio_to_pendulum": round(v / ref, 3)} for i, v in best.items()}
    write_result(args.results, "benchmarks/env_step.py", {
        "steps": args.steps, "repeats": args.repeats, "reference": "Pendulum-v1", "best": result,
        "rounds_steps_per_s": {i: [round(x) for x in v] for i, v in rounds.items()},
    })
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"{'env':<24}{'steps/s':>12}{'× Pendulum-v1':>16}")
        for env_id, v in result.items():
            print(f"{env_id:<24}{v['steps_per_s']:>12}{v['ratio_to_pendulum']:>16.2f}")


if __name__ == "__main__":
    main()
