"""Reproduction table and learning curves of the training runs (paper figures kenvTrain, denvTrain).

    python benchmarks/train_report.py RUN_DIR [RUN_DIR ...] [--episodes 20] [--figures benchmarks/figures]

For each run: the final deterministic-policy return over ``--episodes`` evaluation episodes (seeds
10000…), the last-10-episode training return, the steps trained and the wall time; then one PNG per
environment with every run's training curve (episode return against global step, 10-episode running
mean). Prints a markdown table for benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict
from pathlib import Path

import numpy as np


def read_metrics(run: Path) -> tuple[np.ndarray, np.ndarray, float]:
    with (run / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    steps = np.array([int(r["global_step"]) for r in rows])
    rets = np.array([float(r["episode_return"]) for r in rows])
    wall = float(rows[-1]["wall_s"]) if rows else float("nan")
    return steps, rets, wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--figures", type=Path, default=Path("benchmarks/figures"))
    args = ap.parse_args()
    from dock.sac import evaluate, load_actor, read_run_config

    by_env: dict[str, list[tuple[str, np.ndarray, np.ndarray]]] = defaultdict(list)
    print("| run | env | algo | actor lr / critic lr | steps | final eval return (mean ± std) | last-10 training return | wall (min) |")
    print("|---|---|---|---|---:|---:|---:|---:|")
    for run in args.runs:
        meta = read_run_config(run)
        steps, rets, wall = read_metrics(run)
        actor, _, env = load_actor(run)
        res = evaluate(actor, env, args.episodes)
        last = rets[-10:].mean() if len(rets) else float("nan")
        lrs = f"{meta['train']['policy_lr']:g} / {meta['train']['q_lr']:g}"
        print(f"| {run.name} | {meta['env']} | {meta['algo']} | {lrs} | {meta['train']['total_steps']} | "
              f"{res['mean_return']:.1f} ± {res['std_return']:.1f} | {last:.1f} | {wall / 60:.1f} |")
        by_env[meta["env"]].append((run.name, steps, rets))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("(matplotlib not installed: no figures; pip install 'neurehab[plots]')")
        return
    args.figures.mkdir(parents=True, exist_ok=True)
    for env, curves in by_env.items():
        fig, ax = plt.subplots(figsize=(6, 3.6), dpi=110)
        for algo, steps, rets in curves:
            if len(rets) == 0:
                continue
            k = min(10, len(rets))
            smooth = np.convolve(rets, np.ones(k) / k, mode="valid")
            ax.plot(steps[k - 1 :], smooth, label=algo)
        ax.set_xlabel("global step")
        ax.set_ylabel("episode return (10-episode mean)")
        ax.set_title(f"{env}: training reward vs global step")
        ax.legend()
        ax.grid(alpha=0.3)
        fig.tight_layout()
        path = args.figures / f"train_{env.replace('/', '_')}.png"
        fig.savefig(path)
        print(f"figure: {path}")


if __name__ == "__main__":
    main()
