"""Reproduction table and learning curves of training runs (paper figures kenvTrain, denvTrain).

    python benchmarks/train_report.py RUN_DIR [RUN_DIR ...] [--episodes 20] [--figures benchmarks/figures]
        [--results benchmarks/results/train_report.json]

For each run directory (a ``neurehab train`` output or a ``dock/artifacts`` folder): the final
deterministic-policy return over ``--episodes`` evaluation episodes (seeds 10000…, as ``neurehab evaluate``),
spikes per RL step of a spiking actor (Leaky, T of its config), the mean of the last 10 training episodes'
returns (stochastic policy, from ``metrics.csv``), the steps trained and the training wall time recorded in
``metrics.csv``; then one PNG per environment with every run's training curve (episode return against
global step, 10-episode running mean). The figures go to ``--results`` as JSON (``benchmarks/results.py``
renders the table from it) and a markdown table is printed.
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.record import ROOT, add_results_argument, write_result  # noqa: E402
from dock.train.layout import METRICS_FILE, RUN_CONFIG  # noqa: E402

#: First seed of the evaluation episodes (``neurehab evaluate``'s default).
EVAL_SEED = 10_000


def read_metrics(run: Path) -> tuple[np.ndarray, np.ndarray, float]:
    """Global steps and returns of the training episodes, and the wall seconds at the last one."""
    with (run / METRICS_FILE).open() as fh:
        rows = list(csv.DictReader(fh))
    steps = np.array([int(r["global_step"]) for r in rows])
    rets = np.array([float(r["episode_return"]) for r in rows])
    wall = float(rows[-1]["wall_s"]) if rows else float("nan")
    return steps, rets, wall


def display_path(run: Path) -> str:
    """The run's path relative to the repository root when inside it (as a table row names it)."""
    p = run.resolve()
    try:
        return str(p.relative_to(ROOT))
    except ValueError:
        return str(run)


def report_run(run: Path, episodes: int) -> dict[str, Any]:
    """Evaluate one run directory; the JSON record of one table row (see the module docstring)."""
    from dock.train.evaluation import evaluate
    from dock.train.run_folder import load_actor, read_run_config

    meta = read_run_config(run)
    steps, rets, wall = read_metrics(run)
    actor, _, env = load_actor(run)
    try:
        res = evaluate(actor, env, episodes, seed=EVAL_SEED)
    finally:
        env.close()
    command = run / "COMMAND.txt"
    train = meta["train"]
    return {
        "run": run.name,
        "path": display_path(run),
        "command": command.read_text().splitlines()[0] if command.is_file() else None,
        "env": meta["env"],
        "algo": meta["algo"],
        "seed": meta.get("seed"),
        "policy_lr": train["policy_lr"],
        "q_lr": train["q_lr"],
        "hidden": train.get("hidden"),
        "time_steps": train.get("time_steps"),
        "readout": train.get("readout", "last") if meta["algo"] != "asac" else None,
        "ann_matmul": meta.get("ann_matmul", "float32"),
        "total_steps": train["total_steps"],
        "steps_trained": int(steps[-1]) if len(steps) else 0,
        "eval_episodes": episodes,
        "eval_first_seed": EVAL_SEED,
        "eval_mean_return": res["mean_return"],
        "eval_std_return": res["std_return"],
        "eval_mean_length": res["mean_length"],
        "eval_returns": res["returns"],
        "spikes_per_step": res["spikes_per_step"],
        "last10_train_return": float(rets[-10:].mean()) if len(rets) else None,
        "train_episodes": int(len(rets)),
        "wall_s": wall,
    }


def markdown_row(r: dict[str, Any]) -> str:
    last = f"{r['last10_train_return']:.1f}" if r["last10_train_return"] is not None else "—"
    return (f"| {r['path']} | {r['env']} | {r['algo']} | {r['policy_lr']:g} / {r['q_lr']:g} | {r['steps_trained']} | "
            f"{r['eval_mean_return']:.1f} ± {r['eval_std_return']:.1f} | {last} | {r['wall_s'] / 60:.1f} |")


def draw_curves(runs: list[Path], figures: Path, prefix: str = "train") -> list[Path]:
    """One PNG per environment (``FIGURES/PREFIX_ENV.png``) with each run's 10-episode running mean."""
    from dock.train.run_folder import read_run_config

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("(matplotlib not installed: no figures; pip install 'neurehab[plots]')")
        return []
    by_env: dict[str, list[tuple[str, np.ndarray, np.ndarray]]] = defaultdict(list)
    for run in runs:
        steps, rets, _ = read_metrics(run)
        by_env[read_run_config(run)["env"]].append((run.name, steps, rets))
    figures.mkdir(parents=True, exist_ok=True)
    paths = []
    for env, curves in by_env.items():
        fig, ax = plt.subplots(figsize=(6, 3.6), dpi=110)
        for name, steps, rets in curves:
            if len(rets) == 0:
                continue
            k = min(10, len(rets))
            smooth = np.convolve(rets, np.ones(k) / k, mode="valid")
            ax.plot(steps[k - 1 :], smooth, label=name)
        ax.set_xlabel("global step")
        ax.set_ylabel("episode return (10-episode mean)")
        ax.set_title(f"{env}: training reward vs global step")
        ax.legend()
        ax.grid(alpha=0.3)
        fig.tight_layout()
        path = figures / f"{prefix}_{env.replace('/', '_')}.png"
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
        print(f"figure: {path}")
    return paths


def check_runs(parser: argparse.ArgumentParser, runs: list[Path]) -> None:
    for run in runs:
        if not (run / RUN_CONFIG).is_file() or not (run / METRICS_FILE).is_file():
            parser.error(f"{run} is not a run directory (no config.yaml and metrics.csv): give neurehab train's --out")


def parse_run_args(doc: str | None, results_default: str) -> argparse.Namespace:
    """The options train_report.py and seeds.py share: run folders, ``--episodes``, ``--figures``, ``--results``."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--figures", type=Path, default=Path("benchmarks/figures"), help="'none' draws no figures")
    add_results_argument(ap, results_default)
    args = ap.parse_args()
    if args.episodes < 1:
        ap.error(f"--episodes {args.episodes}: give at least 1")
    check_runs(ap, args.runs)
    return args


def report_runs(runs: list[Path], episodes: int) -> list[dict[str, Any]]:
    """:func:`report_run` for each run, printing each row as it is done."""
    rows = []
    for run in runs:
        rows.append(report_run(run, episodes))
        print(markdown_row(rows[-1]), flush=True)
    return rows


def main() -> int:
    args = parse_run_args(__doc__, "train_report.json")
    print("| run | env | algo | actor lr / critic lr | steps | final eval return (mean ± std) | last-10 training return | wall (min) |")
    print("|---|---|---|---|---:|---:|---:|---:|")
    rows = report_runs(args.runs, args.episodes)
    write_result(args.results, "benchmarks/train_report.py", {"runs": rows})
    if str(args.figures).lower() != "none":
        draw_curves(args.runs, args.figures)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
