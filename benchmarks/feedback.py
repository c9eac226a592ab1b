"""Does a DENV actor push back? The gain of its torque on the patient's torque and on its lag behind the pace.

    python benchmarks/feedback.py RUN_DIR... [--episodes 3] [--results benchmarks/results/feedback.json]

The tracking controller (:class:`envs.controllers.DynamicTrackingController`) is feedback by construction:
τ_s = m·g·l·sin θ − τ̂_p + K_p·(θ_ref − θ) − K_d·θ̇̂, so its torque rises by 1 N·m for every N·m the patient
pushes against the motion and by K_p = 60 N·m per rad it lags behind the reference. A policy that learned a
feed-forward torque profile (the torque the pace needs for the one patient it met) has gains near 0 and hovers
when a patient resists. This script measures each actor's two gains by central finite differences of its
deterministic action along the states the tracking controller visits on ``--episodes`` episodes of each named
profile (seeds 10000…, noise-free observations of a real trajectory; the actor's own carry reset at each state:
Leaky neurons over all T time steps, as ``neurehab evaluate``):

* **patient gain** −∂τ_s/∂τ_p (N·m per N·m): observation entry 3 (τ_p/τ_ref) moved by ±0.05 (±1.1 N·m);
* **lag gain** −∂τ_s/∂θ (N·m per rad): entries 0–2 (sin θ, cos θ, θ/θ*) moved together as θ ± 0.02 rad, the
  reference (entry 5) held.

The figures are medians over the visited states where the torque is not clipped (0 < τ_s < τ_max). The
tracking controller's row is its law applied to the observation itself (the observed reference θ_ref and speed
in place of the ones it keeps), so that it is measured at the same states in the same way: patient gain 1, lag
gain K_p − m·g·l·cos θ (≈ 38–60 N·m per rad over the arc).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym  # noqa: E402

import envs  # noqa: E402
from benchmarks.population import run_identity  # noqa: E402
from benchmarks.record import add_results_argument, write_result  # noqa: E402
from dock.train.config import EVAL_SEED  # noqa: E402
from envs.controllers import DynamicTrackingController  # noqa: E402
from envs.episode import run_episode  # noqa: E402
from envs.observation import MINIMUM_JERK_PEAK, reference_torque  # noqa: E402
from envs.patients import shipped_profiles  # noqa: E402

D_TAU = 0.05  #: step of observation entry 3 (τ_p / τ_ref)
D_THETA = 0.02  #: step of θ in rad


def visited_states(episodes: int) -> list[np.ndarray]:
    """The observations the tracking controller meets on every named profile (its own trajectories)."""
    states: list[np.ndarray] = []
    for patient in shipped_profiles():
        env = gym.make(envs.DYNAMIC_ID, patient=patient, config={"force_noise_n": 0.0})
        ctl = DynamicTrackingController(env)
        for ep in range(episodes):
            run_episode(env, ctl, EVAL_SEED + ep, on_step=lambda s: states.append(np.asarray(s.obs, np.float32)))
        env.close()
    return states


def _theta_shift(obs: np.ndarray, d: float, target: float) -> np.ndarray:
    out = obs.copy()
    theta = float(obs[2]) * target + d
    out[0], out[1], out[2] = math.sin(theta), math.cos(theta), theta / target
    return out


def gains(act: Any, states: list[np.ndarray], cfg: Any) -> dict[str, float]:
    """Median patient gain and lag gain of ``act`` (obs → torque) over ``states`` (module docstring)."""
    tau_ref = reference_torque(cfg.arm)
    patient, lag = [], []
    for obs in states:
        base = float(act(obs))
        if not 0.0 < base < cfg.torque_max_nm:
            continue
        up, down = obs.copy(), obs.copy()
        up[3] += D_TAU
        down[3] -= D_TAU
        patient.append(-(float(act(up)) - float(act(down))) / (2 * D_TAU * tau_ref))
        ahead, behind = _theta_shift(obs, D_THETA, cfg.target_angle_rad), _theta_shift(obs, -D_THETA, cfg.target_angle_rad)
        lag.append(-(float(act(ahead)) - float(act(behind))) / (2 * D_THETA))
    return {"patient_gain": statistics.median(patient) if patient else math.nan,
            "lag_gain": statistics.median(lag) if lag else math.nan, "states": len(patient)}


def actor_torque(run_dir: Path):
    """The run's deterministic torque at one observation, from a fresh membrane (``neurehab evaluate``'s policy)."""
    from dock.train.evaluation import evaluation_policy
    from dock.train.run_folder import load_actor

    actor, meta, _ = load_actor(run_dir)
    policy = evaluation_policy(actor)

    def act(obs: np.ndarray) -> float:
        policy.reset()
        return float(policy(obs)[0])

    return act, meta


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="DENV run directories")
    ap.add_argument("--episodes", type=int, default=3, help="tracking-controller episodes per named profile (default 3)")
    add_results_argument(ap, "feedback.json")
    ns = ap.parse_args(argv)
    if ns.episodes < 1:
        ap.error("--episodes must be at least 1")
    cfg = envs.DynamicConfig()
    states = visited_states(ns.episodes)
    ctl = DynamicTrackingController(gym.make(envs.DYNAMIC_ID))
    speed_unit = MINIMUM_JERK_PEAK * cfg.target_angle_rad / cfg.exercise_duration_s

    def tracking(obs: np.ndarray) -> float:
        # the tracking controller's law on the observation itself: its reference and speed are the observed ones
        return ctl.law(float(obs[2]) * cfg.target_angle_rad, float(obs[3]) * ctl.tau_ref,
                       float(obs[5]) * cfg.target_angle_rad, float(obs[6]) * speed_unit)

    rows = [{"name": "tracking controller", "algo": "tracking", "patient": "—", **gains(tracking, states, cfg)}]
    for run in ns.runs:
        act, meta = actor_torque(run)
        if envs.resolve_env_id(meta["env"]) != envs.DYNAMIC_ID:
            ap.error(f"{run} was trained on {meta['env']!r}, not denv")
        rows.append({**run_identity(run, meta), **gains(act, states, cfg)})
        print(rows[-1], flush=True)
    write_result(ns.results, "benchmarks/feedback.py", {"episodes": ns.episodes, "d_tau": D_TAU, "d_theta": D_THETA,
                                                         "runs": rows}, argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
