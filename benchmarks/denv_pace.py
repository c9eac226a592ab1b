"""DENV: does every seed reach θ*, at the prescribed pace, and how do our SAC runs compare with SB3's SAC?

    python benchmarks/denv_pace.py RUN_DIR... [--sb3-seeds 1 2 3] [--sb3-steps 30000] [--episodes 10]
        [--sb3-dir runs/sb3-denv-STEPSsteps] [--results benchmarks/results/denv_pace.json]

For each run, for DENV's tracking controller (:mod:`envs.controllers`, the yardstick) and for each Stable-Baselines3 SAC seed (trained here with its default hyperparameters and
128-128 networks for ``--sb3-steps`` steps, or loaded from ``--sb3-dir/sN.zip`` when already trained) it runs
``--episodes`` deterministic episodes from the evaluation seeds and records, per episode:

* whether θ* was reached (``info["arrived"]``) — the issue's goal counts a seed as reaching θ* only when every
  evaluation episode does;
* the movement time (time of arrival) against the prescribed duration D (goal: within ±20 %);
* the peak angular velocity against the minimum-jerk peak ω_peak = 1.875·(θ* − θ0)/D (goal: ≤ 1.2×), over
  the whole episode and over the steps where the device could have eased off (τ_s > 1 % of τ_max): the
  device can only push up (τ_s ∈ [0, τ_max]), so a patient lifting the arm faster on their own while the
  device already gives nothing (episode 6 of the evaluation seeds: 1.24× at t = 0.25 s with τ_s ≈ 0, for
  every policy and for the tracking controller) is the patient's speed, not the policy's; the goal is
  checked on the latter;
* the return.

Our runs are evaluated through :func:`dock.train.evaluation.DeterministicPolicy` and the one episode runner; SB3's
policy through ``model.predict(obs, deterministic=True)`` on the same env and seeds.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path
from typing import Any, Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym  # noqa: E402

import envs  # noqa: E402
from benchmarks.record import add_results_argument, write_result  # noqa: E402
from envs.pace import PACE_TOLERANCE, PEAK_LIMIT, paced_episode  # noqa: E402
from dock.train.config import EVAL_SEED  # noqa: E402
from dock.train.config import VALIDATION_EPISODES  # noqa: E402
from dock.train.layout import RUN_CONFIG, SELECTION_FILE  # noqa: E402


def pace_episodes(env: gym.Env, act: Callable[[np.ndarray], Any], episodes: int) -> list[dict[str, float | bool]]:
    """Per-episode return, arrival, movement time / D and peak speed / ω_peak under ``act`` (:mod:`envs.pace`)."""
    out = []
    for ep in range(episodes):
        e = paced_episode(env, act, EVAL_SEED + ep)
        out.append({"return": e.episode_return, "arrived": e.arrived, "length": e.length,
                    "time_over_duration": e.time_over_duration, "peak_over_min_jerk": e.peak_over_min_jerk,
                    "device_peak_over_min_jerk": e.device_peak_over_min_jerk, "torque_jump_max": e.torque_jump_max,
                    "at_pace": e.at_pace})
    return out


def summarise(name: str, kind: str, eps: list[dict]) -> dict[str, Any]:
    arrived = [e for e in eps if e["arrived"]]
    times = [e["time_over_duration"] for e in arrived]
    peaks = [e["peak_over_min_jerk"] for e in eps]
    device_peaks = [e["device_peak_over_min_jerk"] for e in eps]
    return {
        "name": name, "kind": kind, "episodes": len(eps),
        "mean_return": statistics.fmean(e["return"] for e in eps),
        "std_return": statistics.pstdev([e["return"] for e in eps]),
        "arrived": len(arrived), "all_arrived": len(arrived) == len(eps),
        "time_over_duration_mean": statistics.fmean(times) if times else None,
        "time_within_tolerance": all(abs(t - 1.0) <= PACE_TOLERANCE for t in times) if times else False,
        "peak_over_min_jerk_max": max(peaks),
        "device_peak_over_min_jerk_max": max(device_peaks),
        "peak_within_limit": max(device_peaks) <= PEAK_LIMIT,
        "torque_jump_max": max(e["torque_jump_max"] for e in eps),
        # the goal for one seed: every episode at the pace (envs.pace: reached θ*, on time, within the limit)
        "at_pace": all(e["at_pace"] for e in eps),
    }


def ours(run_dir: Path, episodes: int) -> dict[str, Any]:
    from dock.train.evaluation import evaluation_policy
    from dock.train.run_folder import actor_from_file, load_actor
    from dock.train.layout import history_path

    actor, meta, env = load_actor(run_dir)
    if envs.resolve_env_id(meta["env"]) != envs.DYNAMIC_ID:
        raise SystemExit(f"denv_pace: {run_dir} was trained on {meta['env']!r}, not denv")
    row = summarise(str(run_dir), meta["algo"], pace_episodes(env, evaluation_policy(actor), episodes))
    selection = run_dir / SELECTION_FILE  # written by `neurehab select`: which kept actor actor.safetensors is
    row["selected_step"] = row["final"] = None
    if selection.is_file():  # the final actor beside it, to show what the choice changed
        doc = json.loads(selection.read_text())
        row["selected_step"], row["select_every"], row["select_pace"] = doc["selected_step"], doc["every"], doc.get("pace", False)
        row["select_episodes"] = doc["episodes"]
        final = evaluation_policy(actor_from_file(meta, env, history_path(run_dir, doc["final_step"])))
        row["final"] = summarise(str(run_dir), meta["algo"], pace_episodes(env, final, episodes))
    return row


def tracking(episodes: int) -> dict[str, Any]:
    """DENV's tracking controller (gravity compensation + PD on θ_ref) on the same seeds: the yardstick."""
    from envs.controllers import DynamicTrackingController

    env = gym.make(envs.DYNAMIC_ID)
    return summarise("tracking controller", "tracking", pace_episodes(env, DynamicTrackingController(env), episodes))


SB3_KEEP_EVERY = 10_000  # SB3 keeps its model every this many steps too (sN/step_K_steps.zip), for --sb3-select


def sb3(seed: int, steps: int, episodes: int, cache: Path, select: bool = False, keep_every: int = SB3_KEEP_EVERY,
        pace: bool = False, select_episodes: int = VALIDATION_EPISODES) -> dict[str, Any]:
    """SB3 SAC seed ``seed``: trained (or loaded from ``cache``) and evaluated; with ``select`` the model that
    scores best on the validation episodes among those kept every ``keep_every`` steps and the final one, by
    the same :func:`dock.train.selection.best_of` that ``neurehab select`` applies to our runs."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import CheckpointCallback

    from dock.train.selection import best_of

    path = cache / f"s{seed}.zip"
    env = gym.make(envs.DYNAMIC_ID)
    if path.is_file():
        model = SAC.load(path, env=env, device="cpu")
    else:
        model = SAC("MlpPolicy", env, seed=seed, device="cpu", policy_kwargs={"net_arch": [128, 128]}, verbose=0)
        keep = CheckpointCallback(save_freq=keep_every, save_path=str(cache / f"s{seed}"), name_prefix="step")
        model.learn(total_timesteps=steps, callback=keep)
        cache.mkdir(parents=True, exist_ok=True)
        model.save(path)
    selected = final = None
    if select:
        kept = sorted((int(p.stem.split("_")[1]), p) for p in (cache / f"s{seed}").glob("step_*_steps.zip"))
        kept = [(k, p) for k, p in kept if k < steps and k % keep_every == 0] + [(steps, path)]

        def maker(p: Path) -> Callable[[], Callable[[np.ndarray], np.ndarray]]:
            def make() -> Callable[[np.ndarray], np.ndarray]:
                m = SAC.load(p, env=env, device="cpu")
                return lambda obs: m.predict(obs, deterministic=True)[0]

            return make

        best, _ = best_of([(k, maker(p)) for k, p in kept], env, select_episodes, pace=pace)
        selected = kept[best][0]
        final = summarise(f"sb3-sac-s{seed}", "sb3_sac", pace_episodes(env, maker(path)(), episodes))
        model = SAC.load(kept[best][1], env=env, device="cpu")

    def act(obs: np.ndarray) -> np.ndarray:
        return model.predict(obs, deterministic=True)[0]

    row = summarise(f"sb3-sac-s{seed}", "sb3_sac", pace_episodes(env, act, episodes))
    row["selected_step"], row["final"] = selected, final
    if select:
        row["select_episodes"] = select_episodes
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="*", type=Path, help="our DENV run directories")
    ap.add_argument("--sb3-seeds", type=int, nargs="*", default=[], help="SB3 SAC seeds to train (or load) and evaluate")
    ap.add_argument("--sb3-steps", type=int, default=30_000)
    ap.add_argument("--sb3-dir", type=Path, default=None,
                    help="where trained SB3 models are kept (default runs/sb3-denv-STEPSsteps: a cache per budget)")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--sb3-select", action="store_true",
                    help="evaluate each SB3 seed's best kept model on the validation episodes (as `neurehab select` does ours)")
    ap.add_argument("--sb3-select-pace", action="store_true",
                    help="with --sb3-select: prefer the most validation episodes at the pace, as `neurehab select --pace`")
    ap.add_argument("--sb3-keep-every", type=int, default=SB3_KEEP_EVERY, help=f"default {SB3_KEEP_EVERY}")
    ap.add_argument("--sb3-select-episodes", type=int, default=VALIDATION_EPISODES,
                    help=f"with --sb3-select: validation episodes per kept model (default {VALIDATION_EPISODES}, as `neurehab select`)")
    ap.add_argument("--train-only", action="store_true", help="train the SB3 seeds and stop (no results written)")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    add_results_argument(ap, "denv_pace.json")
    args = ap.parse_args()
    if min(args.episodes, args.sb3_steps, args.sb3_select_episodes) < 1:
        ap.error(f"--episodes {args.episodes}, --sb3-steps {args.sb3_steps} and --sb3-select-episodes "
                 f"{args.sb3_select_episodes} must be at least 1")
    for run in args.runs:
        if not (run / RUN_CONFIG).is_file():
            ap.error(f"{run} is not a run directory (no config.yaml); train one with `neurehab train --env denv`")
    if args.sb3_dir is None:
        args.sb3_dir = Path(f"runs/sb3-denv-{args.sb3_steps}steps")
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    if args.train_only:
        for seed in args.sb3_seeds:
            sb3(seed, args.sb3_steps, 1, args.sb3_dir, keep_every=args.sb3_keep_every)
        return
    rows = [tracking(args.episodes)] + [ours(run, args.episodes) for run in args.runs]
    rows += [sb3(seed, args.sb3_steps, args.episodes, args.sb3_dir, args.sb3_select, args.sb3_keep_every,
                 args.sb3_select_pace, args.sb3_select_episodes) for seed in args.sb3_seeds]
    groups: dict[str, dict[str, Any]] = {}
    for r in rows:
        g = groups.setdefault(r["kind"], {"kind": r["kind"], "seeds": 0, "all_arrived": 0, "paced": 0, "returns": []})
        g["seeds"] += 1
        g["all_arrived"] += int(r["all_arrived"])
        g["paced"] += int(r["at_pace"])
        g["returns"].append(r["mean_return"])
        if r.get("final") is not None:  # the seeds' final actors, where an actor was chosen on validation
            g["final_paced"] = g.get("final_paced", 0) + int(r["final"]["at_pace"])
            g.setdefault("final_returns", []).append(r["final"]["mean_return"])
    for g in groups.values():
        g["mean_return"] = statistics.fmean(g["returns"])
        g["std_return"] = statistics.pstdev(g["returns"])
        if "final_returns" in g:
            g["final_mean_return"] = statistics.fmean(g["final_returns"])
    write_result(args.results, "benchmarks/denv_pace.py", {
        "episodes": args.episodes, "sb3_steps": args.sb3_steps, "sb3_select": args.sb3_select, "sb3_select_pace": args.sb3_select_pace, "sb3_keep_every": args.sb3_keep_every, "pace_tolerance": PACE_TOLERANCE, "peak_limit": PEAK_LIMIT,
        "runs": rows, "groups": list(groups.values()),
    })
    for r in rows:
        t = "—" if r["time_over_duration_mean"] is None else f"{r['time_over_duration_mean']:.2f}"
        print(f"{r['name']:40s} {r['kind']:8s} return {r['mean_return']:8.1f} ± {r['std_return']:6.1f}  arrived "
              f"{r['arrived']}/{r['episodes']}  time/D {t}  peak/min-jerk {r['peak_over_min_jerk_max']:.2f} "
              f"(where the device could ease off {r['device_peak_over_min_jerk_max']:.2f})")
        if r.get("final") is not None:
            f = r["final"]
            print(f"{'':40s} chosen: step {r['selected_step']}; the final actor: return {f['mean_return']:8.1f}, arrived "
                  f"{f['arrived']}/{f['episodes']}, at the pace {'yes' if f['at_pace'] else 'no'}")
    for g in groups.values():
        final = f" (final actors: at the pace {g['final_paced']}, mean return {g['final_mean_return']:.1f})" if "final_returns" in g else ""
        print(f"{g['kind']:8s} seeds {g['seeds']}: all episodes reach θ* {g['all_arrived']}/{g['seeds']}, at the pace "
              f"{g['paced']}/{g['seeds']}, mean return {g['mean_return']:.1f} ± {g['std_return']:.1f}{final}")


if __name__ == "__main__":
    main()
