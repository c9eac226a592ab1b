"""Do the actors hold on every patient? Each actor beside the tracking controller on the named profiles and on
held-out draws of a patient population.

    python benchmarks/population.py RUN_DIR... [--population clinic] [--draws 100] [--episodes 5]
        [--results benchmarks/results/population.json]

For every env kind among the runs (KENV, DENV) the tracking controller (:mod:`envs.controllers`, the yardstick),
the constant controller (KENV's score's zero) and every run are evaluated on the same episodes:

* **named profiles**: ``--episodes`` deterministic episodes of each shipped profile (``constant``, ``sinusoidal``,
  ``fatigue``, ``resistance``), seeds ``EVAL_SEED + i`` (10000…), as ``neurehab evaluate``;
* **population**: ``--draws`` deterministic episodes with the population, seeds ``POPULATION_SEED + i``
  (30000…): each reset draws its patient from the seed (:mod:`envs.population`), so every controller meets the
  same patients, and none was met in training (the run's seed) or validation (20000…).

Per episode it records the return, the patient's kind and, on DENV, the pace verdict of :mod:`envs.pace`
(θ* reached, on time, within the speed limit). Per actor and group it reports:

* DENV — **held where tracking holds**: of the episodes in which the tracking controller reaches θ* at the
  pace, the fraction in which the actor does too (goal ≥ 0.95), beside how often each reaches θ* at all;
* KENV — the **normalised score** (R − R_constant) / (R_tracking − R_constant) of the mean returns
  (goal ≥ 0.95; above 1 the actor beats the tracking controller), and per episode how often it beats it.

A spiking actor runs as ``neurehab evaluate`` runs it (Leaky neurons over all T time steps).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path
from typing import Any, Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym  # noqa: E402

import envs  # noqa: E402
from benchmarks.record import add_results_argument, write_result  # noqa: E402
from dock.train.config import EVAL_SEED, POPULATION_SEED  # noqa: E402
from envs.controllers import ReferenceReturns  # noqa: E402
from envs.episode import run_episode  # noqa: E402
from envs.pace import paced_episode  # noqa: E402
from envs.patients import shipped_profiles  # noqa: E402

PROFILES = tuple(shipped_profiles())


def episodes_of(env_id: str, patient: str, act: Callable[[np.ndarray], Any], seeds: list[int]) -> list[dict[str, Any]]:
    """Per-episode return, patient kind and (DENV) arrival and pace of ``act`` on ``patient`` at ``seeds``."""
    env = gym.make(env_id, patient=patient)
    out = []
    try:
        for seed in seeds:
            if env_id == envs.DYNAMIC_ID:
                e = paced_episode(env, act, seed)
                row = {"return": e.episode_return, "arrived": e.arrived, "at_pace": e.at_pace, "length": e.length}
            else:
                r = run_episode(env, act, seed)
                row = {"return": r.episode_return, "length": r.length}
            # the patient this seed's reset met (a population's draw; the profile itself otherwise)
            out.append({"seed": seed, "kind": env.unwrapped.patient.profile.kind.value, **row})
    finally:
        env.close()
    return out


def evaluate_all(env_id: str, act_factory: Callable[[gym.Env], Any], population: str, draws: int, episodes: int) -> dict[str, list]:
    """The episodes of one controller: ``{"constant": [...], ..., "population": [...]}``."""
    probe = gym.make(env_id)
    act = act_factory(probe)
    groups = {name: episodes_of(env_id, name, act, [EVAL_SEED + i for i in range(episodes)]) for name in PROFILES}
    groups["population"] = episodes_of(env_id, population, act, [POPULATION_SEED + i for i in range(draws)])
    probe.close()
    return groups


def mean_return(eps: list[dict]) -> float:
    return statistics.fmean(e["return"] for e in eps)


def summary(env_id: str, groups: dict[str, list], tracking: dict[str, list], constant: dict[str, list] | None) -> dict[str, Any]:
    """Per group: mean return and the goal's figure against the tracking controller on the same episodes."""
    out: dict[str, Any] = {}
    for name, eps in groups.items():
        ref = tracking[name]
        row: dict[str, Any] = {"episodes": len(eps), "mean_return": mean_return(eps),
                               "std_return": statistics.pstdev([e["return"] for e in eps])}
        if env_id == envs.DYNAMIC_ID:
            held = [e["at_pace"] for e, t in zip(eps, ref) if t["at_pace"]]
            row.update(arrived=sum(e["arrived"] for e in eps), at_pace=sum(e["at_pace"] for e in eps),
                       tracking_at_pace=len(held), held_where_tracking_holds=sum(held),
                       held_fraction=(sum(held) / len(held)) if held else None)
        else:
            refs = ReferenceReturns(mean_return(constant[name]), mean_return(ref), len(eps))
            row.update(score=refs.score(row["mean_return"]),
                       beats_tracking=sum(e["return"] > t["return"] for e, t in zip(eps, ref)))
        if name == "population":  # where the misses are: by the drawn patient's kind
            kinds = sorted({e["kind"] for e in eps})
            row["by_kind"] = {}
            for k in kinds:
                sub = [(e, t) for e, t in zip(eps, ref) if e["kind"] == k]
                cell: dict[str, Any] = {"episodes": len(sub), "mean_return": statistics.fmean(e["return"] for e, _ in sub)}
                if env_id == envs.DYNAMIC_ID:
                    hk = [e["at_pace"] for e, t in sub if t["at_pace"]]
                    cell.update(tracking_at_pace=len(hk), held=sum(hk))
                else:
                    cs = [c for c, e in zip(constant[name], eps) if e["kind"] == k]
                    refs = ReferenceReturns(mean_return(cs), mean_return([t for _, t in sub]), len(sub))
                    cell["score"] = refs.score(cell["mean_return"])
                row["by_kind"][k] = cell
        out[name] = row
    return out


def run_identity(run_dir: Path, meta: dict[str, Any]) -> dict[str, Any]:
    """A result row's first columns for a trained run: its folder, algorithm, training patient and readout."""
    train = meta.get("train") or {}
    return {"name": str(run_dir), "algo": meta["algo"], "patient": train.get("patient") or "constant",
            "readout": train.get("readout", "last")}


def run_actor_factory(run_dir: Path) -> tuple[str, dict[str, Any], Callable[[gym.Env], Any]]:
    from dock.train.evaluation import evaluation_policy
    from dock.train.run_folder import load_actor

    actor, meta, _ = load_actor(run_dir)
    return envs.resolve_env_id(meta["env"]), meta, lambda env: evaluation_policy(actor)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run directories (KENV and/or DENV)")
    ap.add_argument("--population", default="clinic", help="population name or YAML path (default clinic)")
    ap.add_argument("--draws", type=int, default=100, help="held-out population episodes (default 100)")
    ap.add_argument("--episodes", type=int, default=5, help="episodes per named profile (default 5)")
    add_results_argument(ap, "population.json")
    args = ap.parse_args(argv)
    if args.draws < 1 or args.episodes < 1:
        ap.error("--draws and --episodes must be at least 1")
    from envs.controllers import ConstantController, make_controller

    actors = [(run, *run_actor_factory(run)) for run in args.runs]
    figures: dict[str, Any] = {"population": args.population, "draws": args.draws, "episodes": args.episodes,
                               "profiles": list(PROFILES), "envs": {}}
    for env_id in sorted({a[1] for a in actors}):
        tracking = evaluate_all(env_id, lambda env: make_controller("tracking", env), args.population, args.draws, args.episodes)
        constant = (evaluate_all(env_id, ConstantController, args.population, args.draws, args.episodes)
                    if env_id == envs.KINEMATIC_ID else None)
        rows = [{"name": "tracking controller", "algo": "tracking", "patient": "—",
                 "groups": summary(env_id, tracking, tracking, constant)}]
        for run, eid, meta, factory in actors:
            if eid != env_id:
                continue
            groups = evaluate_all(env_id, factory, args.population, args.draws, args.episodes)
            rows.append({**run_identity(run, meta), "groups": summary(env_id, groups, tracking, constant)})
            print(f"{run}: " + ", ".join(f"{k} {v.get('held_fraction', v.get('score'))}" for k, v in rows[-1]["groups"].items()),
                  flush=True)
        figures["envs"][env_id] = rows
    write_result(args.results, "benchmarks/population.py", figures, argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
