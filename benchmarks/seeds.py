"""Several seeds of one training configuration: each run's final return, and the aggregate per env and algo.

    python benchmarks/seeds.py RUN_DIR [RUN_DIR ...] [--episodes 20] [--figures benchmarks/figures]
        [--results benchmarks/results/seeds.json]

Each run is evaluated as ``benchmarks/train_report.py`` does (deterministic policy, ``--episodes`` episodes
from seed 10000; last-10 training return from ``metrics.csv``). Runs are grouped by (env, algo, the ANN
products' precision ``ann_matmul``, actor lr, critic lr, steps trained): one group is one configuration
over its seeds. Per group: the final eval return of
each seed (in seed order), their mean and population standard deviation (``numpy.std``, ddof 0) and median,
and the mean of the seeds' last-10 training returns. Curves go to ``FIGURES/train_seeds_ENV.png``.

The three-seed runs of RESULTS.md are made with
``neurehab train --env ENV --algo ALGO --config cpu --seed S --out runs/ENV-ALGO-cpu-sS`` (seed 1 is shipped
as ``dock/artifacts/ENV-ALGO-s1``).
"""

from __future__ import annotations

import statistics
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.record import write_result  # noqa: E402
from benchmarks.train_report import draw_curves, parse_run_args, report_runs  # noqa: E402

GROUP_KEYS = ("env", "algo", "ann_matmul", "policy_lr", "q_lr", "steps_trained")


def aggregate(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Group ``train_report`` rows by :data:`GROUP_KEYS`; one summary per group, in first-seen order.

    ``mean``: arithmetic mean of the seeds' final eval returns; ``std``: population standard deviation
    (√(Σ(x − mean)² / n)); ``median``: the middle value (mean of the two middle ones for an even count).
    """
    groups: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[tuple(r[k] for k in GROUP_KEYS)].append(r)
    out = []
    for key, members in groups.items():
        members = sorted(members, key=lambda r: (r["seed"] is None, r["seed"]))
        finals = [m["eval_mean_return"] for m in members]
        lasts = [m["last10_train_return"] for m in members if m["last10_train_return"] is not None]
        out.append({
            **dict(zip(GROUP_KEYS, key)),
            "seeds": [m["seed"] for m in members],
            "runs": [m["path"] for m in members],
            "final_returns": finals,
            "mean": statistics.fmean(finals),
            "std": statistics.pstdev(finals),
            "median": statistics.median(finals),
            "last10_train_mean": statistics.fmean(lasts) if lasts else None,
        })
    return out


def main() -> int:
    args = parse_run_args(__doc__, "seeds.json")
    rows = report_runs(args.runs, args.episodes)
    groups = aggregate(rows)
    print("| env | algo | seeds | final eval return per seed | mean ± std | median | last-10 training, mean |")
    print("|---|---|---|---|---:|---:|---:|")
    for g in groups:
        per_seed = ", ".join(f"{x:.1f}" for x in g["final_returns"])
        last = f"{g['last10_train_mean']:.1f}" if g["last10_train_mean"] is not None else "—"
        print(f"| {g['env']} | {g['algo']} | {', '.join(map(str, g['seeds']))} | {per_seed} | "
              f"{g['mean']:.1f} ± {g['std']:.1f} | {g['median']:.1f} | {last} |")
    write_result(args.results, "benchmarks/seeds.py", {"runs": rows, "groups": groups})
    if str(args.figures).lower() != "none":
        draw_curves(args.runs, args.figures, prefix="train_seeds")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
