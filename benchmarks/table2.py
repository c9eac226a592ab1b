"""The paper's Table II for KENV and DENV: ANN ASAC against the HSAC actor at T = 16, at the SPTTQ cut-off τ
(Leaky and SLeaky), at a fixed τ tuned on separate seeds, and with the adaptive early exit.

    python benchmarks/table2.py [--env kenv denv] [--pairs paper shipped] [--episodes 10] [--tau 6|choice]
                                [--tune-episodes 5] [--tune-seed 30000] [--seed S]
                                [--results benchmarks/results/table2.json]

Tables ``ENV-PAIR``; pairs (ANN run, HSAC run): ``paper`` = ``runs/ENV-asac-paper-s1`` /
``dock/artifacts/ENV-hsac-paper-s1`` (512-512-384, T = 16; the paper-size ASAC actors exist only locally
under runs/), ``shipped`` = ``dock/artifacts/ENV-asac-s1`` / ``dock/artifacts/ENV-hsac-s1`` (128-128, trained on
the ``constant`` patient), ``clinic`` = ``dock/artifacts/ENV-asac-clinic-s1`` / ``dock/artifacts/ENV-hsac-clinic-s1``
(128-128, trained on the ``clinic`` population, and evaluated on it: every episode's reset draws its patient from
the seed, the run's own patients, :func:`dock.train.run_folder.make_run_env`). A pair
whose runs are absent is left out with a note. A run of some of the tables keeps the others already in the
results file (each table carries its own ``provenance``): ``--env denv`` redoes only the DENV tables. Rows:

* ``ANN ASAC``: :func:`dock.train.evaluation.evaluate` of the ReLU actor (no spikes, no time steps);
* ``HSAC T=16 Leaky`` (the baseline), ``HSAC T=16 SLeaky``, ``HSAC τ Leaky``, ``HSAC τ SLeaky``: one batched
  sweep of :func:`dock.spttq.sweep.run_sweep` at cut-offs {T, τ}, both neurons (the first RL step of an episode
  runs T time steps, later ones k, so an episode of L steps costs T + (L − 1)·k time steps);
* ``tuned τ``: the fixed cut-off (either neuron) and ``early exit Leaky`` / ``early exit SLeaky``: the
  adaptive early exit (:mod:`dock.spttq.early_exit`; RL steps after the first stop once the decoded action has
  changed by < ε for m consecutive time steps, bounded by T) with the (ε, m) of the grid — each chosen on
  ``--tune-episodes`` episodes from ``--tune-seed`` (not the evaluation seeds), by the goal below: the fewest
  time steps per episode among the tuning rows within 2 % raw return and 5 % normalised score of that sweep's
  Leaky T = 16 row (none within: the best return, noted);
* ``SSAC`` only when ``--ssac RUN`` names a trained SSAC run (none exists at paper size; the JSON says so).
  Our SSAC has direct-encoded Leaky critics, not the paper's Junqi et al. variant: the row is labelled so.

Every row runs episodes from the same seeds ``seed, seed + 1, …``. Columns:

* spikes per RL step (all layers and time steps, mean over every RL step of every episode);
* power decrement % = 100·(1 − spikes / spikes of HSAC T=16 Leaky), from spike counts as the paper does, and
  beside it the chip profile's modelled energy per inference (µJ, :mod:`dock.spttq.pricing`) and its
  decrement against the baseline;
* total time steps per episode (mean) and their decrement (what the paper's "latency decrement" is: 62.41 % =
  1 − 4510 / 12000); latency decrement % = 100·(1 − modelled latency per episode / baseline's) on the chip
  profile, latency per episode = mean latency per inference × mean episode length (the model also charges spikes);
* reward raw (mean ± std of the episode return) and normalised, s = (R − R_const) / (R_track − R_const), with the
  constant-action (0) and tracking (1) controllers' means of ``benchmarks/results/reference_returns.json``
  (KENV's per-step progress term adds ~3 750 to every return; the raw figure hides behaviour changes);
* beats untrained: mean return above that of a freshly initialised :class:`dock.train.networks.SpikingActor` of the
  same size and T (torch seed ``seed``), evaluated at T, Leaky, on the same seeds;
* goal (issue 10's for the early exit): ≥ 70 % of spikes and of time steps saved against HSAC T=16 Leaky at
  ≤ 2 % raw return loss, (R_b − R)/|R_b|, and ≤ 5 % normalised-score loss, 1 − s/s_b.

The paper's figures (KENV only) sit beside ours (``paper`` of each row). ``--tau choice`` takes τ from the HSAC
run's ``spttq/choice.json`` (``neurehab optimize``); the default is the paper's τ = 6.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.record import RESULTS_DIR, ROOT, add_results_argument, write_result  # noqa: E402
from dock.train.layout import RUN_CONFIG  # noqa: E402

PAPER_TAU = 6
DEFAULT_EPISODES = 10
DEFAULT_TUNE_EPISODES = 5
#: the tuning episodes' first seed: apart from the evaluation seeds (EVAL_SEED + i) and calibration's 50 000
DEFAULT_TUNE_SEED = 30_000
#: the early-exit grid the tables tune (ε a fraction of the action half-range)
TABLE_EPS_GRID = (0.01, 0.03, 0.1, 0.3)
TABLE_M_GRID = (1, 2, 3)
#: the goal of issue 10: % saved (spikes and time steps) at most this raw-return and normalised-score loss (%)
GOAL_SAVED_PCT, GOAL_RAW_LOSS_PCT, GOAL_SCORE_LOSS_PCT = 70.0, 2.0, 5.0
REFERENCE_FILE = RESULTS_DIR / "reference_returns.json"

#: Table II of the paper (KENV, 512-512-384 actor, T = 16), by our row key. Decrements are % saved.
PAPER: dict[str, dict[str, Any]] = {
    "ann": {"reward": 3711, "trained": True},
    "ssac": {"time_steps": 16, "spikes_per_rl_step": 1745, "time_steps_per_episode": 12000, "reward": 2614,
             "trained": False},
    "T_leaky": {"time_steps": 16, "spikes_per_rl_step": 7055, "power_decrement_pct": 0.0,
                "time_steps_per_episode": 12000, "latency_decrement_pct": 0.0, "reward": 3749, "trained": True},
    "T_sleaky": {"time_steps": 16, "spikes_per_rl_step": 6633, "power_decrement_pct": 5.98,
                 "time_steps_per_episode": 12000, "latency_decrement_pct": 0.0, "reward": 3685, "trained": True},
    "tau_leaky": {"time_steps": 6, "spikes_per_rl_step": 3007, "power_decrement_pct": 57.37,
                  "time_steps_per_episode": 4510, "latency_decrement_pct": 62.41, "reward": 2635, "trained": False},
    "tau_sleaky": {"time_steps": 6, "spikes_per_rl_step": 2584, "power_decrement_pct": 63.37,
                   "time_steps_per_episode": 4510, "latency_decrement_pct": 62.41, "reward": 3659, "trained": True},
}
#: The row keys of a table, in the paper's order (``ssac`` only when an SSAC run is given), then ours.
ROW_KEYS = ("ann", "ssac", "T_leaky", "T_sleaky", "tau_leaky", "tau_sleaky", "tau_tuned", "exit_leaky", "exit_sleaky")


@dataclass(frozen=True)
class Pair:
    name: str
    asac: Path
    hsac: Path


ENVS = ("kenv", "denv")
PAIR_NAMES = ("paper", "shipped", "clinic")


def pair(env: str, name: str) -> Pair:
    """The (ASAC, HSAC) runs of table ``ENV-NAME`` (module docstring)."""
    art = ROOT / "dock" / "artifacts"
    if name == "paper":
        return Pair(f"{env}-paper", ROOT / "runs" / f"{env}-asac-paper-s1", art / f"{env}-hsac-paper-s1")
    if name == "clinic":
        return Pair(f"{env}-clinic", art / f"{env}-asac-clinic-s1", art / f"{env}-hsac-clinic-s1")
    return Pair(f"{env}-shipped", art / f"{env}-asac-s1", art / f"{env}-hsac-s1")


class TableError(ValueError):
    """The table cannot be made as asked (a τ outside [1, T], a missing choice, a run of the wrong kind)."""


def reference_means(env: str, path: Path = REFERENCE_FILE) -> tuple[float, float] | None:
    """(constant, tracking) mean returns of ``env`` (``kenv``/``denv``) from the reference JSON; None if absent."""
    try:
        refs = json.loads(Path(path).read_text())["figures"]["returns"]
        return float(refs[env]["constant"]["mean"]), float(refs[env]["tracking"]["mean"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def normalised(ret: float, ref: tuple[float, float] | None) -> float | None:
    """(R − R_const) / (R_track − R_const): 0 is the constant-action controller, 1 the tracking controller."""
    from envs.controllers import ReferenceReturns  # the one normalised score (envs loads only when scoring)

    return None if ref is None else ReferenceReturns(ref[0], ref[1], 0).score(ret)


def _run_references(meta: dict[str, Any], episodes: int, seed: int) -> tuple[float, float]:
    """(constant, tracking) mean returns on the run's own env and patients, seeds ``seed …``."""
    from dock.train.run_folder import make_run_env
    from envs.controllers import controller_means

    env = make_run_env(meta)
    means = controller_means(env, episodes, seed)
    env.close()
    return means


def decrement(value: float | None, base: float | None) -> float | None:
    """100·(1 − value / base): the % saved against the baseline (None when either is missing or base is 0)."""
    if value is None or base is None or base == 0:
        return None
    return 100.0 * (1.0 - value / base)


def _untrained(hsac_dir: Path, episodes: int, seed: int) -> dict[str, Any]:
    """A freshly initialised spiking actor of the run's size and T, evaluated at T, Leaky, on the table's seeds."""
    import torch

    from dock.train.config import Algo
    from dock.train.evaluation import evaluate
    from dock.train.run_folder import make_actor, make_run_env, read_run_config, run_train_config

    meta = read_run_config(hsac_dir)
    cfg = run_train_config(meta)
    env = make_run_env(meta)
    torch.manual_seed(seed)
    actor = make_actor(Algo.HSAC, cfg, env.observation_space, env.action_space).eval()
    res = evaluate(actor, env, episodes, seed=seed)
    env.close()
    return {"mean_return": res["mean_return"], "std_return": res["std_return"], "mean_length": res["mean_length"],
            "torch_seed": seed, "hidden": list(cfg.hidden), "T": cfg.time_steps}


def _ann_row(asac_dir: Path, episodes: int, seed: int) -> dict[str, Any]:
    from dock.train.evaluation import evaluate
    from dock.train.run_folder import load_actor

    actor, meta, env = load_actor(asac_dir)
    if getattr(actor, "spiking", False):
        raise TableError(f"run {str(asac_dir)!r} has a spiking actor ({meta['algo']}); the ANN row needs an asac run")
    res = evaluate(actor, env, episodes, seed=seed)
    env.close()
    none = dict.fromkeys(("spikes_per_rl_step", "energy_uj", "latency_us", "latency_per_episode_us",
                          "time_steps_per_episode"))  # a ReLU actor has no spikes, time steps or chip model
    return {"key": "ann", "label": "ANN ASAC", "run": _rel(asac_dir), "time_steps": None, "neuron": "ReLU", **none,
            "mean_return": res["mean_return"], "std_return": res["std_return"], "mean_length": res["mean_length"],
            "returns": res["returns"]}


def _sweep_row(key: str, label: str, run: Path, r) -> dict[str, Any]:
    """A table row from a :class:`~dock.spttq.rules.SweepRow` (an early-exit row: ``time_steps`` is the mean
    per RL step it ran, ``early_exit`` its ε and m)."""
    exit_ = None if r.exit_m is None else {"eps": r.exit_eps, "m": r.exit_m, "bound": r.cutoff}
    return {
        "key": key, "label": label, "run": _rel(run), "neuron": r.neuron.value, "early_exit": exit_,
        "time_steps": r.cutoff if exit_ is None else round(r.time_steps_per_rl_step, 2),
        "spikes_per_rl_step": r.spikes_per_rl_step, "energy_uj": r.energy_uj, "latency_us": r.latency_us,
        "latency_per_episode_us": r.latency_us * r.mean_length, "time_steps_per_episode": r.time_steps_per_episode,
        "mean_return": r.mean_return, "std_return": r.std_return, "mean_length": r.mean_length,
        "returns": list(r.returns),
    }


def _rel(path: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def resolve_tau(hsac_dir: Path, tau: str | int) -> tuple[int, str]:
    """(τ, where it came from): an integer as given, or ``choice`` = the run's ``spttq/choice.json``."""
    if str(tau) != "choice":
        return int(tau), "given"
    from dock.train.run_folder import read_choice

    choice = read_choice(hsac_dir)
    if choice is None:
        raise TableError(f"--tau choice: {str(hsac_dir)!r} has no spttq/choice.json; run 'neurehab optimize "
                         f"{_rel(hsac_dir)}' first or give --tau N")
    return int(choice["tau"]), f"{choice['path']} (rule {choice['rule']}, neuron {choice['neuron']})"


def losses(ret: float, base: float, ref: tuple[float, float] | None) -> tuple[float, float | None]:
    """(raw return loss %, normalised-score loss %) against the baseline return: 100·(R_b − R)/|R_b| and
    100·(1 − s/s_b) (None without references or at s_b ≤ 0)."""
    raw = 100.0 * (base - ret) / abs(base) if base else math.inf
    s, sb = normalised(ret, ref), normalised(base, ref)
    return raw, (None if s is None or sb is None or sb <= 0 else 100.0 * (1.0 - s / sb))


def within_loss(ret: float, base: float, ref: tuple[float, float] | None) -> bool:
    """Whether a return is within the goal's losses (≤ 2 % raw, ≤ 5 % score; the score check only with references)."""
    raw, score = losses(ret, base, ref)
    return raw <= GOAL_RAW_LOSS_PCT and (score is None or score <= GOAL_SCORE_LOSS_PCT)


def tune(hsac_dir: Path, ref: tuple[float, float] | None, *, episodes: int, seed: int, max_steps: int | None = None,
         progress: bool = False, eps_grid: Sequence[float] = TABLE_EPS_GRID,
         m_grid: Sequence[int] = TABLE_M_GRID) -> dict[str, Any]:
    """Choose the tuned fixed τ (either neuron) and each neuron's (ε, m) on the tuning seeds (module docstring)."""
    from dock.spttq.sweep import run_sweep
    from dock.spttq.early_exit import exit_grid
    from dock.spttq.rules import baseline_row
    from dock.train.snn import NeuronKind

    grid = exit_grid(eps_grid, m_grid)
    sweep = run_sweep(hsac_dir, episodes=episodes, seed=seed, exits=grid, max_steps=max_steps, progress=progress)
    base = baseline_row(sweep.rows)

    def pick(rows: list) -> tuple[Any, bool]:
        ok = [r for r in rows if within_loss(r.mean_return, base.mean_return, ref)]
        if ok:
            return min(ok, key=lambda r: (r.time_steps_per_episode, r.spikes_per_rl_step)), True
        return max(rows, key=lambda r: r.mean_return), False

    fixed = [r for r in sweep.rows if r.exit_m is None and r.cutoff < r.T]
    tau_row, tau_ok = pick(fixed)
    out: dict[str, Any] = {"episodes": episodes, "seed": seed, "baseline_return": base.mean_return, "sweep": sweep,
                           "grid": {"eps": list(eps_grid), "m": list(m_grid)},
                           "tau": {"k": tau_row.cutoff, "neuron": tau_row.neuron.value, "within": tau_ok,
                                   "return": tau_row.mean_return, "time_steps_per_episode": tau_row.time_steps_per_episode},
                           "exit": {}, "rows": [r.as_dict() for r in sweep.rows]}
    for neuron in NeuronKind:
        row, ok = pick([r for r in sweep.rows if r.exit_m is not None and r.neuron is neuron])
        out["exit"][neuron.value] = {"eps": row.exit_eps, "m": row.exit_m, "within": ok, "return": row.mean_return,
                                     "time_steps_per_episode": row.time_steps_per_episode}
    return out


def _figures(out: Path, sweep, asac_dir: Path | None, episodes: int, seed: int, tau: int, title: str) -> list[str]:
    """The optimiser's figures (:mod:`dock.spttq.plots`) of the tuning sweep — every cut-off, both neurons,
    the early-exit grid, stable points — with the ANN actor's return and length on the same tuning episodes as
    a flat line, and avgSpikes at T and the table's τ. Returns the files written (relative to the repository)."""
    from dock.spttq.plots import PlotsUnavailable, write_plots

    ann_fig = None
    if asac_dir is not None:
        ann = _ann_row(asac_dir, episodes, seed)
        ann_fig = {"mean_return": ann["mean_return"], "std_return": ann["std_return"], "mean_length": ann["mean_length"],
                   "std_length": 0.0}  # the evaluation reports no per-episode lengths: the band shows the return's std
    out.mkdir(parents=True, exist_ok=True)
    behaviour = dict(sweep.behaviour, T=sweep.T)
    try:
        paths = write_plots(out, sweep.rows, None, behaviour, title=title, ann=ann_fig, avg_tau=tau)
    except PlotsUnavailable as exc:
        print(f"table2: {exc}", file=sys.stderr)
        return []
    return [_rel(p_) for p_ in paths]


def make_table(asac_dir: Path, hsac_dir: Path, *, episodes: int = DEFAULT_EPISODES, seed: int | None = None,
               tau: int | str = PAPER_TAU, ssac_dir: Path | None = None, max_steps: int | None = None,
               progress: bool = False, reference: Path = REFERENCE_FILE, tune_episodes: int = DEFAULT_TUNE_EPISODES,
               tune_seed: int = DEFAULT_TUNE_SEED, eps_grid: Sequence[float] = TABLE_EPS_GRID,
               m_grid: Sequence[int] = TABLE_M_GRID, figures_dir: Path | None = None, ann: bool = True) -> dict[str, Any]:
    """The rows of one table (module docstring) as a JSON-able dict: ``rows`` (in :data:`ROW_KEYS` order),
    ``untrained``, ``tau``, ``T``, ``episodes``, ``seed``, ``reference``, ``tuning``, ``goal`` and ``notes``."""
    from dock.train.config import EVAL_SEED
    from dock.spttq.sweep import run_sweep
    from dock.train.run_folder import read_run_config, run_train_config
    from dock.train.snn import NeuronKind
    from neuromorphic_coproc.network import EarlyExit

    seed = EVAL_SEED if seed is None else seed
    meta = read_run_config(hsac_dir)
    T = run_train_config(meta).time_steps
    k, tau_from = resolve_tau(hsac_dir, tau)
    if not 1 <= k <= T:
        raise TableError(f"tau {k} is outside [1, T = {T}] of {_rel(hsac_dir)}; give --tau between 1 and {T}")
    if tune_seed <= seed + episodes - 1 and seed <= tune_seed + tune_episodes - 1:
        raise TableError(f"the tuning seeds {tune_seed}..{tune_seed + tune_episodes - 1} overlap the evaluation seeds "
                         f"{seed}..{seed + episodes - 1}; give another --tune-seed")
    env_name = str(meta["env"]).lower()
    ref = reference_means(env_name, reference)
    notes: list[str] = []
    if (meta.get("train") or {}).get("patient"):  # a population's run: its own episodes' references, not constant's
        ref = _run_references(meta, episodes, seed)
        notes.append(f"normalised against the constant and tracking controllers on the same {episodes} episodes of "
                     f"the run's patients ({meta['train']['patient']}), not the constant patient's references")

    rows = [_ann_row(asac_dir, episodes, seed)] if ann else []
    if not ann:
        notes.append(f"no ANN row: the ASAC run {_rel(asac_dir)} is not here (its actor is not shipped)")
    if ssac_dir is not None:
        s = run_sweep(ssac_dir, episodes=episodes, seed=seed, cutoffs=[T], neurons=(NeuronKind.LEAKY,),
                      max_steps=max_steps, progress=progress)
        rows.append(_sweep_row("ssac", f"SSAC T={T} Leaky (ours: direct-encoded Leaky critics, not Junqi et al.)",
                               ssac_dir, s.rows[0]))
    else:
        notes.append("no SSAC row: no trained SSAC run of this size was given (--ssac); the paper's SSAC is "
                     "Junqi et al.'s variant, ours has direct-encoded Leaky critics")
    tuning = tune(hsac_dir, ref, episodes=tune_episodes, seed=tune_seed, max_steps=max_steps, progress=progress,
                  eps_grid=eps_grid, m_grid=m_grid)
    figures: list[str] = []
    if figures_dir is not None:
        figures = _figures(Path(figures_dir), tuning.pop("sweep"), asac_dir if ann else None, tune_episodes,
                           tune_seed, k, Path(hsac_dir).name)
    tuning.pop("sweep", None)
    k_tuned, n_tuned = tuning["tau"]["k"], NeuronKind(tuning["tau"]["neuron"])
    rules = {NeuronKind(n): EarlyExit(eps=e["eps"], m=e["m"]) for n, e in tuning["exit"].items()}
    sweep = run_sweep(hsac_dir, episodes=episodes, seed=seed, cutoffs=sorted({k, k_tuned}), max_steps=max_steps,
                      progress=progress, exits=sorted(set(rules.values()), key=lambda r: (r.eps, r.m)))
    by = {(r.neuron, r.cutoff): r for r in sweep.rows if r.exit_m is None}
    by_exit = {(r.neuron, r.exit_eps, r.exit_m): r for r in sweep.rows if r.exit_m is not None}
    for key, neuron, kk, label in (("T_leaky", NeuronKind.LEAKY, T, f"HSAC T={T} Leaky"),
                                   ("T_sleaky", NeuronKind.SLEAKY, T, f"HSAC T={T} SLeaky"),
                                   ("tau_leaky", NeuronKind.LEAKY, k, f"HSAC τ={k} Leaky"),
                                   ("tau_sleaky", NeuronKind.SLEAKY, k, f"HSAC τ={k} SLeaky"),
                                   ("tau_tuned", n_tuned, k_tuned,
                                    f"HSAC τ={k_tuned} {'SLeaky' if n_tuned is NeuronKind.SLEAKY else 'Leaky'} (tuned τ)")):
        rows.append(_sweep_row(key, label, hsac_dir, by[(neuron, kk)]))
    for neuron, key in ((NeuronKind.LEAKY, "exit_leaky"), (NeuronKind.SLEAKY, "exit_sleaky")):
        rule = rules[neuron]
        name = "SLeaky" if neuron is NeuronKind.SLEAKY else "Leaky"
        rows.append(_sweep_row(key, f"HSAC early exit ε={rule.eps:g} m={rule.m} {name} (tuned)", hsac_dir,
                               by_exit[(neuron, rule.eps, rule.m)]))
    for what, t in [("tuned τ", tuning["tau"])] + [(f"early exit {n}", e) for n, e in tuning["exit"].items()]:
        if not t["within"]:
            notes.append(f"{what}: no tuning row was within {GOAL_RAW_LOSS_PCT:g} % raw / {GOAL_SCORE_LOSS_PCT:g} % score "
                         "of the tuning baseline; the row is the best tuning return")
    if max_steps is not None:  # the ANN and untrained rows run full episodes
        notes.append(f"spiking rows capped at {max_steps} RL steps per episode (max_steps), the ANN and untrained "
                     "rows were not")

    untrained = _untrained(hsac_dir, episodes, seed)
    base = next(r for r in rows if r["key"] == "T_leaky")
    for r in rows:
        r["power_decrement_pct"] = decrement(r.get("spikes_per_rl_step"), base["spikes_per_rl_step"])
        r["energy_decrement_pct"] = decrement(r.get("energy_uj"), base["energy_uj"])
        r["latency_decrement_pct"] = decrement(r.get("latency_per_episode_us"), base["latency_per_episode_us"])
        r["time_step_decrement_pct"] = decrement(r.get("time_steps_per_episode"), base["time_steps_per_episode"])
        r["score"] = normalised(r["mean_return"], ref)
        r["beats_untrained"] = r["mean_return"] > untrained["mean_return"]
        r["raw_loss_pct"], r["score_loss_pct"] = losses(r["mean_return"], base["mean_return"], ref)
        saved = [r["power_decrement_pct"], r["time_step_decrement_pct"]]
        r["meets_goal"] = None if None in saved else bool(
            min(saved) >= GOAL_SAVED_PCT and within_loss(r["mean_return"], base["mean_return"], ref))
        r["paper"] = PAPER.get(r["key"], {}) if env_name == "kenv" else {}
    untrained["score"] = normalised(untrained["mean_return"], ref)
    if k != PAPER_TAU:
        notes.append(f"τ = {k}: the paper's τ rows are at τ = {PAPER_TAU}")
    return {
        "env": env_name, "asac": _rel(asac_dir) if ann else None, "hsac": _rel(hsac_dir), "T": T, "tau": k, "tau_from": tau_from,
        "episodes": episodes, "seed": seed, "profile": sweep.profile, "max_steps": max_steps,
        "reference": {"constant": ref[0], "tracking": ref[1]} if ref else None,
        "tuning": {k_: v for k_, v in tuning.items() if k_ != "rows"}, "tuning_rows": tuning["rows"], "figures": figures,
        "goal": {"saved_pct": GOAL_SAVED_PCT, "raw_loss_pct": GOAL_RAW_LOSS_PCT, "score_loss_pct": GOAL_SCORE_LOSS_PCT,
                 "met_by": [r["key"] for r in rows if r["meets_goal"]]},
        "untrained": untrained, "rows": rows, "notes": notes,
    }


def main(argv: Sequence[str] | None = None) -> int:
    from benchmarks.record import provenance

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", nargs="+", choices=ENVS, default=list(ENVS), help="which environments (default both)")
    ap.add_argument("--pairs", nargs="+", choices=PAIR_NAMES, default=list(PAIR_NAMES),
                    help="which (ASAC, HSAC) pairs to tabulate (default both)")
    ap.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help="episodes per row (default 10)")
    ap.add_argument("--seed", type=int, default=None, help="first evaluation seed (default dock.train.config.EVAL_SEED)")
    ap.add_argument("--tau", default=str(PAPER_TAU), help="the cut-off τ, or 'choice' for each HSAC run's "
                    "spttq/choice.json (default 6, the paper's)")
    ap.add_argument("--tune-episodes", type=int, default=DEFAULT_TUNE_EPISODES,
                    help=f"episodes of the tuning sweep (default {DEFAULT_TUNE_EPISODES})")
    ap.add_argument("--tune-seed", type=int, default=DEFAULT_TUNE_SEED,
                    help=f"first seed of the tuning episodes (default {DEFAULT_TUNE_SEED}; must not overlap the evaluation seeds)")
    ap.add_argument("--ssac", type=Path, default=None, help="a trained SSAC run for the SSAC row of the KENV paper pair")
    ap.add_argument("--figures", default=str(ROOT / "benchmarks" / "figures"),
                    help="folder for each table's figures, in table2-NAME/ ('none': no figures; default benchmarks/figures)")
    ap.add_argument("--no-progress", action="store_true")
    add_results_argument(ap, "table2.json")
    args = ap.parse_args(argv)
    for name in ("episodes", "tune_episodes"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} {getattr(args, name)}: give at least 1")
    if args.tau != "choice" and not (args.tau.isdigit() and int(args.tau) >= 1):
        ap.error(f"--tau {args.tau!r}: give a whole number ≥ 1 or 'choice'")
    argv_list = list(sys.argv[1:] if argv is None else argv)
    import torch

    torch.set_num_threads(1)  # small batched products: one thread is fastest and leaves a core to training
    tables, skipped = _kept_tables(args.results)
    t0 = time.perf_counter()
    for env in args.env:
        for name in args.pairs:
            pr = pair(env, name)
            tables.pop(pr.name, None)
            skipped.pop(pr.name, None)
            missing = [str(_rel(p)) for p in (pr.hsac,) if not (p / RUN_CONFIG).is_file()]
            asac = pr.asac if (pr.asac / RUN_CONFIG).is_file() else None  # absent: no ANN row, noted
            if missing:
                skipped[pr.name] = f"run(s) {', '.join(missing)} not found"
                print(f"table2: table {pr.name!r} left out: {skipped[pr.name]}", file=sys.stderr)
                continue
            t = time.perf_counter()
            try:
                tab = make_table(asac if asac is not None else pr.asac, pr.hsac, ann=asac is not None,
                                 episodes=args.episodes, seed=args.seed, tau=args.tau,
                                 ssac_dir=args.ssac if pr.name == "kenv-paper" else None, progress=not args.no_progress,
                                 tune_episodes=args.tune_episodes, tune_seed=args.tune_seed,
                                 figures_dir=None if args.figures == "none" else Path(args.figures) / f"table2-{pr.name}")
            except TableError as exc:
                print(f"table2: {exc}", file=sys.stderr)
                return 2
            tab["wall_s"] = time.perf_counter() - t
            tab["provenance"] = provenance("benchmarks/table2.py", argv_list)
            tables[pr.name] = tab
            _print(pr.name, tab)
    order = [f"{e}-{n}" for e in ENVS for n in PAIR_NAMES]
    tables = {k: tables[k] for k in sorted(tables, key=lambda k: order.index(k) if k in order else len(order))}
    figures = {"paper_table": PAPER, "tables": tables, "skipped": skipped, "wall_s": time.perf_counter() - t0}
    write_result(args.results, "benchmarks/table2.py", figures, argv_list)
    return 0


def _kept_tables(results: str | Path) -> tuple[dict[str, Any], dict[str, str]]:
    """The tables (and left-out notes) already in the results file, to keep beside those rerun now."""
    try:
        fig = json.loads(Path(results).read_text())["figures"]
        names = {f"{e}-{n}" for e in ENVS for n in PAIR_NAMES}  # tables of an older layout are dropped
        return ({k: v for k, v in fig.get("tables", {}).items() if k in names},
                {k: v for k, v in fig.get("skipped", {}).items() if k in names})
    except (OSError, ValueError, KeyError, TypeError):
        return {}, {}


def _fmt(x: float | None, digits: int = 1) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def _print(name: str, tab: dict[str, Any]) -> None:
    print(f"\n{name}: {tab['hsac']} vs {tab['asac']}, τ = {tab['tau']}, {tab['episodes']} episodes, "
          f"{tab['wall_s']:.0f} s; untrained {tab['untrained']['mean_return']:.1f}")
    for r in tab["rows"]:
        print(f"  {r['label']:<44} spikes {_fmt(r.get('spikes_per_rl_step'))} ({_fmt(r['power_decrement_pct'])} %) "
              f"ts/ep {_fmt(r.get('time_steps_per_episode'), 0)} ({_fmt(r['time_step_decrement_pct'])} %) "
              f"R {r['mean_return']:.1f} s {_fmt(r['score'], 3)} beats {r['beats_untrained']} goal {r['meets_goal']}")


if __name__ == "__main__":
    sys.exit(main())
