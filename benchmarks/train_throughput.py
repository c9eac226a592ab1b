"""Learning-phase throughput (env-steps/s) of our SAC beside Stable-Baselines3's, in one run.

    python benchmarks/train_throughput.py [--env kenv] [--steps 150] [--snn-steps 40] [--repeats 3] [--threads N] [--json]
        [--results benchmarks/results/train_throughput-KIND.json]

Three measurements at the paper's sizes (512-512-384, batch 256, buffer 50k, γ 0.99, τ 0.005, target
update every 3 steps, automatic entropy tuning), each after ``--warmup`` random-action steps so the
buffer holds a batch:

* ``ours_asac_fp32`` / ``ours_asac_bf16`` — ``dock.train.sac.Trainer`` with ANN actor and critics, float32, and
  with the hidden-to-hidden products in bfloat16 (``ann_matmul_bf16``, :mod:`dock.train.mixed_precision`);
* ``sb3_sac`` — ``stable_baselines3.SAC`` with the same network sizes and hyperparameters
  (``train_freq=1, gradient_steps=1``; SB3 updates the actor every step, ours twice every second step —
  the same number of actor updates);
* ``ours_hsac_bf16`` / ``ours_hsac_fp32`` — the spiking actor at T = 16 and ANN critics, with both bf16
  levers (``spike_matmul_bf16``, ``ann_matmul_bf16``) and without.

Rows run ``--repeats`` times, interleaved, and the table shows medians. Targets (issue 9): ours_asac_bf16 ≥
2× sb3_sac; ours_hsac_bf16 ≥ 0.35× ours_asac_bf16. Pause background training while it runs. The FLOP floor printed beside the HSAC
ratio counts multiply-accumulates per update for both modes when compute-bound.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import envs  # noqa: E402
from benchmarks.record import add_results_argument, cpu_kind, write_result  # noqa: E402

HIDDEN = (512, 512, 384)


def ours(env: str, algo: str, warmup: int, steps: int, bf16: bool, threads: int) -> float:
    """Env-steps/s of our Trainer; ``bf16`` turns on both levers (spike × weight and ANN hidden products)."""
    from dock.train.config import Algo, load_train_config
    from dock.train.sac import Trainer

    cfg = load_train_config("paper", total_steps=warmup + steps, learning_starts=warmup, checkpoint_every=10**9,
                            spike_matmul_bf16=bf16, ann_matmul_bf16=bf16, torch_threads=threads)
    tmp = Path(tempfile.mkdtemp())
    try:
        trainer = Trainer.create(tmp / "run", env, Algo(algo), cfg, 0, "cpu")
        if bf16 and not trainer.ann_bf16:
            raise SystemExit("train_throughput: this CPU has no native bfloat16 products; run with --no-bf16")
        trainer.train(progress=False, stop_at=warmup + 1)  # the first update allocates optimiser state
        t0 = time.perf_counter()
        n0 = trainer.global_step
        trainer.train(progress=False, save=False)  # time the loop itself, not the end-of-run checkpoint
        return (trainer.global_step - n0) / (time.perf_counter() - t0)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def sb3(env_name: str, warmup: int, steps: int) -> float:
    import gymnasium as gym
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    class Clock(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.t0 = None

        def _on_step(self) -> bool:
            if self.num_timesteps == warmup + 1:
                self.t0 = time.perf_counter()
            return True

    env = gym.make(envs.resolve_env_id(env_name))
    model = SAC(
        "MlpPolicy", env, learning_rate=3e-4, buffer_size=50_000, learning_starts=warmup, batch_size=256, tau=0.005,
        gamma=0.99, train_freq=1, gradient_steps=1, target_update_interval=3, ent_coef="auto_0.2",
        policy_kwargs={"net_arch": list(HIDDEN)}, device="cpu", seed=0, verbose=0,
    )
    clock = Clock()
    model.learn(total_timesteps=warmup + steps, callback=clock, progress_bar=False)
    return (steps - 1) / (time.perf_counter() - clock.t0)


def flop_floor(obs_dim: int, act_dim: int, t: int) -> dict[str, float]:
    """MACs per sample of one SAC update (critic step + one actor step) for ASAC and HSAC."""
    h = HIDDEN
    ann_actor = obs_dim * h[0] + h[0] * h[1] + h[1] * h[2] + 2 * h[2] * act_dim
    snn_actor = obs_dim * h[0] + t * (h[0] * h[1] + h[1] * h[2] + 2 * h[2] * act_dim)
    critic = 2 * ((obs_dim + act_dim) * h[0] + h[0] * h[1] + h[1] * h[2] + h[2])

    def update(actor: float) -> float:
        target = actor + critic  # a' ~ π(s') and Q'(s', a')
        critic_step = 3 * critic  # forward + backward (inputs and weights)
        actor_step = 3 * actor + 2 * critic  # actor fwd+bwd; critic fwd + input-gradient only
        return target + critic_step + actor_step

    asac, hsac = update(ann_actor), update(snn_actor)
    return {"asac_macs": asac, "hsac_macs": hsac, "hsac_over_asac_speed_floor": asac / hsac}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="kenv")
    ap.add_argument("--warmup", type=int, default=500)
    ap.add_argument("--steps", type=int, default=150, help="learning steps timed for asac and SB3")
    ap.add_argument("--snn-steps", type=int, default=40, help="learning steps timed for hsac")
    ap.add_argument("--repeats", type=int, default=3, help="runs of every row, interleaved; the table shows medians")
    ap.add_argument("--threads", type=int, default=0, help="torch threads for every row, SB3's too (0: torch's default)")
    ap.add_argument("--no-bf16", action="store_true", help="float32 rows only (CPUs without AMX / AVX-512-BF16)")
    ap.add_argument("--json", action="store_true")
    cpu = cpu_kind()
    add_results_argument(ap, f"train_throughput-{cpu['kind']}.json")  # one file and table per CPU kind
    args = ap.parse_args()
    if min(args.warmup, args.steps, args.snn_steps, args.repeats + 1) < 2:
        ap.error(f"--warmup {args.warmup} --steps {args.steps} --snn-steps {args.snn_steps}: give at least 2 of each")
    if args.threads:
        torch.set_num_threads(args.threads)
    rows: dict[str, list[float]] = {k: [] for k in ("ours_asac_fp32", "ours_asac_bf16", "sb3_sac", "ours_hsac_bf16", "ours_hsac_fp32")}
    for _ in range(args.repeats):  # interleaved, so a change in machine load hits every row alike
        rows["ours_asac_fp32"].append(ours(args.env, "asac", args.warmup, args.steps, False, args.threads))
        rows["sb3_sac"].append(sb3(args.env, args.warmup, args.steps))
        if not args.no_bf16:
            rows["ours_asac_bf16"].append(ours(args.env, "asac", args.warmup, args.steps, True, args.threads))
            rows["ours_hsac_bf16"].append(ours(args.env, "hsac", args.warmup, args.snn_steps, True, args.threads))
        rows["ours_hsac_fp32"].append(ours(args.env, "hsac", args.warmup, args.snn_steps, False, args.threads))
    res: dict = {"torch_threads": torch.get_num_threads(), "repeats": args.repeats, "runs": rows}
    for k, v in rows.items():
        res[k] = statistics.median(v) if v else None
    asac = res["ours_asac_bf16"] or res["ours_asac_fp32"]
    res["asac_fp32_over_sb3"] = res["ours_asac_fp32"] / res["sb3_sac"]
    res["asac_bf16_over_sb3"] = res["ours_asac_bf16"] / res["sb3_sac"] if res["ours_asac_bf16"] else None
    res["hsac_bf16_over_asac_bf16"] = res["ours_hsac_bf16"] / asac if res["ours_hsac_bf16"] else None
    res["hsac_fp32_over_asac_fp32"] = res["ours_hsac_fp32"] / res["ours_asac_fp32"]
    import gymnasium as gym

    env = gym.make(envs.resolve_env_id(args.env))
    res.update(flop_floor(env.observation_space.shape[0], env.action_space.shape[0], 16))
    env.close()
    write_result(args.results, "benchmarks/train_throughput.py", {
        "cpu": cpu, "env": args.env, "warmup": args.warmup, "steps": args.steps, "snn_steps": args.snn_steps, "hidden": list(HIDDEN), **res,
    })
    if args.json:
        print(json.dumps(res, indent=2))
        return
    def fmt(x: float | None) -> str:
        return "     n/a" if x is None else f"{x:8.1f}"

    print(f"env {args.env}, 512-512-384, batch 256, torch threads {res['torch_threads']}, median of {args.repeats}")
    print(f"  SB3 SAC             {fmt(res['sb3_sac'])} env-steps/s")
    print(f"  ours asac fp32      {fmt(res['ours_asac_fp32'])} env-steps/s   ours/SB3 = {res['asac_fp32_over_sb3']:.2f}×")
    if res["ours_asac_bf16"]:
        print(f"  ours asac bf16      {fmt(res['ours_asac_bf16'])} env-steps/s   ours/SB3 = {res['asac_bf16_over_sb3']:.2f}×  (target ≥ 2×)")
        print(f"  ours hsac T=16 bf16 {fmt(res['ours_hsac_bf16'])} env-steps/s   hsac/asac = {res['hsac_bf16_over_asac_bf16']:.3f}×  (target ≥ 0.35×)")
    print(f"  ours hsac T=16 fp32 {fmt(res['ours_hsac_fp32'])} env-steps/s   hsac/asac fp32 = {res['hsac_fp32_over_asac_fp32']:.3f}×")
    print(f"  FLOP floor: HSAC/ASAC speed ≤ {res['hsac_over_asac_speed_floor']:.3f}× when both are compute-bound at equal FLOP/s")


if __name__ == "__main__":
    main()
