"""Gymnasium's MuJoCo tasks: our SAC variants' final returns beside published SAC figures.

    python benchmarks/mujoco_tasks.py [RUN_DIR ...] [--merge] [--episodes 10] [--figures benchmarks/figures]
        [--results benchmarks/results/mujoco.json]

Runs default to ``runs/InvertedPendulum-v5-*-mujoco-s*`` (made with ``neurehab train --env
InvertedPendulum-v5 --algo ALGO --config mujoco --seed S --out runs/InvertedPendulum-v5-ALGO-mujoco-sS``).
Each run is evaluated by ``benchmarks/train_report.py``'s :func:`report_run` (``dock.train.evaluation.evaluate``:
deterministic policy, ``--episodes`` episodes from seed 10000, as ``neurehab evaluate``). Per (env, algo):
each seed's final return, their mean and population standard deviation, and whether the goal of
:data:`GOALS` is met (every seed's mean return at least the threshold). Per run also the training wall
time (``metrics.csv``) and, where the run folder holds ``LOAD.txt`` (lines ``HH:MM:SS LOAD1``, sampled
while it trained), the mean and maximum 1-minute load average over the run.

:data:`PUBLISHED` holds the published SAC figures this file sets the returns beside, each with its source,
environment version, step count and evaluation protocol. None of them is at our step count (the tables
report 1M steps); ``same_step_count`` says so for each row rather than inventing a figure.

HalfCheetah-v5 runs are made with ``neurehab train --env HalfCheetah-v5 --algo ALGO --config
dock/configs/halfcheetah.yaml --seed 1 --out runs/halfcheetah-ALGO-s1`` (continued with ``--resume RUN --steps
N``) and given with ``--merge``, which keeps the results file's InvertedPendulum rows (their run folders need not
exist any more). Its goal is relative (:data:`RELATIVE_GOALS`: HSAC's mean within 15 % of ASAC's at the same
steps). Without HalfCheetah runs, the budget line says how many steps :data:`HALFCHEETAH_MINUTES` of training
would buy at each algorithm's measured rate.

The file is not named ``mujoco.py``: run as a script, its folder comes first on ``sys.path`` and it would
shadow the ``mujoco`` package.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.record import ROOT, add_results_argument, write_result  # noqa: E402
from benchmarks.train_report import check_runs, draw_curves, report_runs  # noqa: E402
from dock.train.config import EVAL_EPISODES  # noqa: E402

DEFAULT_RUNS = "runs/InvertedPendulum-v5-*-mujoco-s*"
#: (env, minimum mean return of every seed): the issue's goal
GOALS = {"InvertedPendulum-v5": 950.0}
#: env: (algo, reference algo, largest shortfall): HSAC's mean within 15 % of ASAC's at the same steps
RELATIVE_GOALS = {"HalfCheetah-v5": ("hsac", "asac", 0.15)}
#: training minutes per HalfCheetah run the issue allows
HALFCHEETAH_MINUTES = 45.0
LOAD_FILE = "LOAD.txt"

_CLEANRL = "https://docs.cleanrl.dev/rl-algorithms/sac/#experiment-results"
_CLEANRL_PROTOCOL = ("training episodic return (stochastic policy), 3 seeds (benchmark/sac.sh --num-seeds 3), "
                     "256-256 networks, batch 256, lr 3e-4 / 1e-3")
#: Published SAC figures (facts from the cited pages; none at our step count).
PUBLISHED: list[dict[str, Any]] = [
    {"task": "InvertedPendulum", "source": "CleanRL sac_continuous_action.py, docs table 'Experiment results'",
     "url": _CLEANRL, "env_version": "InvertedPendulum-v4", "steps": 1_000_000, "mean": 909.37, "std": 55.66,
     "protocol": _CLEANRL_PROTOCOL},
    {"task": "InvertedPendulum", "source": "Tianshou MuJoCo benchmark, SAC table (examples/mujoco/README.md)",
     "url": "https://github.com/thu-ml/tianshou/tree/master/examples/mujoco", "env_version": "InvertedPendulum-v2",
     "steps": 1_000_000, "mean": 1000.0, "std": 0.0,
     "protocol": "max over the first 1M steps of the 10-seed mean of deterministic test returns (10 episodes each)"},
    {"task": "HalfCheetah", "source": "SB3 RL Zoo benchmark.md, row 'sac HalfCheetah-v3'",
     "url": "https://github.com/DLR-RM/rl-baselines3-zoo/blob/master/benchmark.md", "env_version": "HalfCheetah-v3",
     "steps": 1_000_000, "mean": 9535.451, "std": 100.470,
     "protocol": "deterministic policy, one trained agent, 150 evaluation episodes"},
    {"task": "HalfCheetah", "source": "CleanRL sac_continuous_action.py, docs table 'Experiment results'",
     "url": _CLEANRL, "env_version": "HalfCheetah-v2", "steps": 1_000_000, "mean": 9634.89, "std": 1423.73,
     "protocol": _CLEANRL_PROTOCOL},
]
def not_found(groups: list[dict[str, Any]]) -> str:
    """What was looked for and not found, said in the results rather than filled in."""
    steps = {}
    for g in groups:
        steps.setdefault(g["env"], set()).update(g["total_steps"])
    at = ", ".join(f"{', '.join(f'{n // 1000}k' for n in sorted(v))} on {env}" for env, v in steps.items())
    return (f"No published SAC figure at our step counts ({at}) was found: CleanRL's, Tianshou's and the SB3 RL "
            "Zoo's tables report 1M steps (the zoo has no SAC InvertedPendulum row); CleanRL's learning curves "
            "(Open RL Benchmark) are plots, from which no figure is read here.")


def read_load(run: Path) -> dict[str, float] | None:
    """Mean and maximum of the 1-minute load averages in ``RUN/LOAD.txt`` (None without the file or samples)."""
    path = run / LOAD_FILE
    if not path.is_file():
        return None
    samples = [float(parts[1]) for parts in (line.split() for line in path.read_text().splitlines()) if len(parts) == 2]
    if not samples:
        return None
    return {"mean": statistics.fmean(samples), "max": max(samples), "samples": len(samples)}


def variant(row: dict[str, Any]) -> str:
    """A run's algorithm as the table groups it: ``hsac``, or ``hsac (rate readout)`` for a spiking actor
    trained with ``readout: rate`` (rows of earlier results files have no ``readout``: the paper's)."""
    return row["algo"] + (" (rate readout)" if row.get("readout") == "rate" else "")


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (env, :func:`variant`, step budget ``total_steps``), in first-seen order: seeds, final returns, mean,
    population std, goal and its verdict, and the training rate (steps up to each run's last finished episode /
    the trainer's wall seconds there, summed over the seeds; random-action steps included)."""
    groups: dict[tuple[str, str, int], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[(r["env"], variant(r), r["total_steps"])].append(r)
    out = []
    for (env, label, _), members in groups.items():
        members.sort(key=lambda r: (r["seed"] is None, r["seed"]))
        finals = [m["eval_mean_return"] for m in members]
        goal = GOALS.get(env)
        out.append({
            "env": env, "algo": members[0]["algo"], "variant": label, "seeds": [m["seed"] for m in members],
            "final_returns": finals,
            "mean": statistics.fmean(finals), "std": statistics.pstdev(finals),
            "total_steps": sorted({m["total_steps"] for m in members}),
            "steps_per_s": sum(m["steps_trained"] for m in members) / sum(m["wall_s"] for m in members),
            "goal": goal, "goal_met": None if goal is None else all(x >= goal for x in finals),
        })
    return out


def relative_goals(groups: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """:data:`RELATIVE_GOALS` checked where both algorithms were trained for the same steps."""
    out = []
    by = {(g["env"], g.get("variant", g["algo"]), tuple(g["total_steps"])): g for g in groups}
    for (env, label, steps), a in by.items():
        if env not in RELATIVE_GOALS or a["algo"] != RELATIVE_GOALS[env][0]:
            continue
        ref, shortfall = RELATIVE_GOALS[env][1], RELATIVE_GOALS[env][2]
        b = by.get((env, ref, steps))  # the same step budget only
        if b is None:
            continue
        ratio = a["mean"] / b["mean"] if b["mean"] > 0 else None
        out.append({"env": env, "algo": label, "reference": ref, "steps": list(steps), "same_steps": True,
                    "ratio": ratio, "shortfall_allowed": shortfall,
                    "met": bool(ratio is not None and ratio >= 1.0 - shortfall)})
    return out


def merge_kept(rows: list[dict[str, Any]], path: Path) -> list[dict[str, Any]]:
    """``rows`` plus the rows of ``path`` (an earlier results file) for the envs not evaluated now, each marked
    with the date it was evaluated (their run folders need not exist any more)."""
    import json

    if not path.is_file():
        return rows
    doc = json.loads(path.read_text())
    now = {r["env"] for r in rows}
    kept = [{**r, "kept_from": r.get("kept_from") or doc["provenance"]["date"]} for r in doc["figures"]["runs"]
            if r["env"] not in now]
    return kept + rows


def halfcheetah_budget(groups: list[dict[str, Any]]) -> dict[str, Any]:
    """The HalfCheetah runs' steps and wall time where they were trained; else the steps a
    :data:`HALFCHEETAH_MINUTES`-minute run would get, per algorithm, at the measured rate."""
    trained = {f"{g['algo']} {g['total_steps'][0]}": g for g in groups if g["env"] == "HalfCheetah-v5"}
    if trained:
        return {"env": "HalfCheetah-v5", "trained": True, "minutes_per_run": HALFCHEETAH_MINUTES,
                "per_algo": {a: {"steps": g["total_steps"], "steps_per_s_measured": g["steps_per_s"]} for a, g in trained.items()},
                "reason": "trained"}
    seconds = HALFCHEETAH_MINUTES * 60.0
    per_algo = {g["algo"]: {"steps_per_s_measured": g["steps_per_s"], "steps_in_budget": int(g["steps_per_s"] * seconds)}
                for g in groups}
    return {"env": "HalfCheetah-v5", "trained": False, "minutes_per_run": HALFCHEETAH_MINUTES, "per_algo": per_algo,
            "reason": "not run this session: no core free for 45-minute runs beside the background training"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="*", type=Path, help=f"run folders (default {DEFAULT_RUNS})")
    ap.add_argument("--episodes", type=int, default=EVAL_EPISODES, help=f"evaluation episodes per run (default {EVAL_EPISODES})")
    ap.add_argument("--figures", type=Path, default=Path("benchmarks/figures"), help="'none' draws no figures")
    ap.add_argument("--merge", action="store_true", help="keep the results file's rows for the envs not evaluated now")
    add_results_argument(ap, "mujoco.json")
    args = ap.parse_args()
    if args.episodes < 1:
        ap.error(f"--episodes {args.episodes}: give at least 1")
    runs = args.runs or sorted(p for p in ROOT.glob(DEFAULT_RUNS) if p.is_dir())
    if not runs:
        ap.error(f"no runs given and none match {DEFAULT_RUNS}: train them first (see the module docstring)")
    check_runs(ap, runs)
    rows = report_runs(runs, args.episodes)
    for run, row in zip(runs, rows):
        row["load_1min"] = read_load(run)
        row["variant"] = variant(row)  # the table's grouping, stored for benchmarks/results.py
    if args.merge and str(args.results).lower() != "none":
        rows = merge_kept(rows, Path(args.results))
    groups = summarise(rows)
    for g in groups:
        verdict = "" if g["goal"] is None else f"; goal ≥ {g['goal']:g}: {'met' if g['goal_met'] else 'NOT met'}"
        print(f"{g['env']} {g['algo']}: {', '.join(f'{x:.1f}' for x in g['final_returns'])} "
              f"(mean {g['mean']:.1f} ± {g['std']:.1f}){verdict}")
    write_result(args.results, "benchmarks/mujoco_tasks.py", {
        "episodes": args.episodes, "runs": rows, "groups": groups, "published": PUBLISHED,
        "published_not_found": not_found(groups), "halfcheetah": halfcheetah_budget(groups),
        "relative_goals": relative_goals(groups),
    })
    if str(args.figures).lower() != "none":
        draw_curves(runs, args.figures, prefix="train_mujoco")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
