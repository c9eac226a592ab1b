"""The paper's Table II (KENV): ANN ASAC against the HSAC actor at T = 16 and at the SPTTQ cut-off τ, Leaky and SLeaky.

    python benchmarks/table2.py [--pairs paper shipped] [--episodes 10] [--tau 6|choice] [--seed S]
                                [--results benchmarks/results/table2.json]

Pairs (ANN run, HSAC run): ``paper`` = ``runs/kenv-asac-paper-s1`` / ``dock/artifacts/kenv-hsac-paper-s1``
(512-512-384, T = 16; the ASAC actor exists only locally under runs/), ``shipped`` =
``dock/artifacts/kenv-asac-s1`` / ``dock/artifacts/kenv-hsac-s1`` (128-128). A pair whose ASAC run is absent
is left out with a note. Rows per pair:

* ``ANN ASAC``: :func:`dock.evaluation.evaluate` of the ReLU actor (no spikes, no time steps);
* ``HSAC T=16 Leaky`` (the baseline), ``HSAC T=16 SLeaky``, ``HSAC τ Leaky``, ``HSAC τ SLeaky``: one batched
  sweep of :func:`dock.optimize.run_sweep` at cut-offs {T, τ}, both neurons (the first RL step of an episode
  runs T time steps, later ones k, so an episode of L steps costs T + (L − 1)·k time steps);
* ``SSAC`` only when ``--ssac RUN`` names a trained SSAC run (none exists at paper size; the JSON says so).
  Our SSAC has direct-encoded Leaky critics, not the paper's Junqi et al. variant: the row is labelled so.

Every row runs episodes from the same seeds ``seed, seed + 1, …``. Columns:

* spikes per RL step (all layers and time steps, mean over every RL step of every episode);
* power decrement % = 100·(1 − spikes / spikes of HSAC T=16 Leaky), from spike counts as the paper does, and
  beside it the chip profile's modelled energy per inference (µJ, :mod:`dock.optimize_pricing`) and its
  decrement against the baseline;
* total time steps per episode (mean) and their decrement (what the paper's "latency decrement" is: 62.41 % =
  1 − 4510 / 12000); latency decrement % = 100·(1 − modelled latency per episode / baseline's) on the chip
  profile, latency per episode = mean latency per inference × mean episode length (the model also charges spikes);
* reward raw (mean ± std of the episode return) and normalised, s = (R − R_const) / (R_track − R_const), with the
  constant-action (0) and tracking (1) controllers' means of ``benchmarks/results/reference_returns.json``
  (KENV's per-step progress term adds ~3 750 to every return; the raw figure hides behaviour changes);
* beats untrained: mean return above that of a freshly initialised :class:`dock.networks.SpikingActor` of the
  same size and T (torch seed ``seed``), evaluated at T, Leaky, on the same seeds.

The paper's figures sit beside ours (``paper`` of each row). ``--tau choice`` takes τ from the HSAC run's
``spttq/choice.json`` (``neurehab optimize``); the default is the paper's τ = 6.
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

PAPER_TAU = 6
DEFAULT_EPISODES = 10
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
#: The row keys of a table, in the paper's order (``ssac`` only when an SSAC run is given).
ROW_KEYS = ("ann", "ssac", "T_leaky", "T_sleaky", "tau_leaky", "tau_sleaky")


@dataclass(frozen=True)
class Pair:
    name: str
    asac: Path
    hsac: Path


PAIRS = {
    "paper": Pair("paper", ROOT / "runs" / "kenv-asac-paper-s1", ROOT / "dock" / "artifacts" / "kenv-hsac-paper-s1"),
    "shipped": Pair("shipped", ROOT / "dock" / "artifacts" / "kenv-asac-s1", ROOT / "dock" / "artifacts" / "kenv-hsac-s1"),
}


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
    if ref is None or ref[1] == ref[0]:
        return None
    return (ret - ref[0]) / (ref[1] - ref[0])


def decrement(value: float | None, base: float | None) -> float | None:
    """100·(1 − value / base): the % saved against the baseline (None when either is missing or base is 0)."""
    if value is None or base is None or base == 0:
        return None
    return 100.0 * (1.0 - value / base)


def _untrained(hsac_dir: Path, episodes: int, seed: int) -> dict[str, Any]:
    """A freshly initialised spiking actor of the run's size and T, evaluated at T, Leaky, on the table's seeds."""
    import torch

    from dock.config import Algo
    from dock.evaluation import evaluate
    from dock.runs import make_actor, make_run_env, read_run_config, run_train_config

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
    from dock.evaluation import evaluate
    from dock.runs import load_actor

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
    """A table row from a :class:`~dock.optimize_rules.SweepRow`."""
    return {
        "key": key, "label": label, "run": _rel(run), "time_steps": r.cutoff, "neuron": r.neuron.value,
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
    from dock.optimize_cli import read_choice

    choice = read_choice(hsac_dir)
    if choice is None:
        raise TableError(f"--tau choice: {str(hsac_dir)!r} has no spttq/choice.json; run 'neurehab optimize "
                         f"{_rel(hsac_dir)}' first or give --tau N")
    return int(choice["tau"]), f"{choice['path']} (rule {choice['rule']}, neuron {choice['neuron']})"


def make_table(asac_dir: Path, hsac_dir: Path, *, episodes: int = DEFAULT_EPISODES, seed: int | None = None,
               tau: int | str = PAPER_TAU, ssac_dir: Path | None = None, max_steps: int | None = None,
               progress: bool = False, reference: Path = REFERENCE_FILE) -> dict[str, Any]:
    """The rows of one table (module docstring) as a JSON-able dict: ``rows`` (in :data:`ROW_KEYS` order),
    ``untrained``, ``tau``, ``T``, ``episodes``, ``seed``, ``reference`` and ``notes``."""
    from dock.config import EVAL_SEED
    from dock.optimize import run_sweep
    from dock.runs import read_run_config, run_train_config
    from dock.snn import NeuronKind

    seed = EVAL_SEED if seed is None else seed
    meta = read_run_config(hsac_dir)
    T = run_train_config(meta).time_steps
    k, tau_from = resolve_tau(hsac_dir, tau)
    if not 1 <= k <= T:
        raise TableError(f"tau {k} is outside [1, T = {T}] of {_rel(hsac_dir)}; give --tau between 1 and {T}")
    env_name = str(meta["env"]).lower()
    ref = reference_means(env_name, reference)
    notes: list[str] = []

    rows = [_ann_row(asac_dir, episodes, seed)]
    if ssac_dir is not None:
        s = run_sweep(ssac_dir, episodes=episodes, seed=seed, cutoffs=[T], neurons=(NeuronKind.LEAKY,),
                      max_steps=max_steps, progress=progress)
        rows.append(_sweep_row("ssac", f"SSAC T={T} Leaky (ours: direct-encoded Leaky critics, not Junqi et al.)",
                               ssac_dir, s.rows[0]))
    else:
        notes.append("no SSAC row: no trained SSAC run of this size was given (--ssac); the paper's SSAC is "
                     "Junqi et al.'s variant, ours has direct-encoded Leaky critics")
    sweep = run_sweep(hsac_dir, episodes=episodes, seed=seed, cutoffs=[k], max_steps=max_steps, progress=progress)
    by = {(r.neuron, r.cutoff): r for r in sweep.rows}
    for key, neuron, kk, label in (("T_leaky", NeuronKind.LEAKY, T, f"HSAC T={T} Leaky"),
                                   ("T_sleaky", NeuronKind.SLEAKY, T, f"HSAC T={T} SLeaky"),
                                   ("tau_leaky", NeuronKind.LEAKY, k, f"HSAC τ={k} Leaky"),
                                   ("tau_sleaky", NeuronKind.SLEAKY, k, f"HSAC τ={k} SLeaky")):
        rows.append(_sweep_row(key, label, hsac_dir, by[(neuron, kk)]))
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
        r["paper"] = PAPER[r["key"]]
    untrained["score"] = normalised(untrained["mean_return"], ref)
    if k != PAPER_TAU:
        notes.append(f"τ = {k}: the paper's τ rows are at τ = {PAPER_TAU}")
    return {
        "env": env_name, "asac": _rel(asac_dir), "hsac": _rel(hsac_dir), "T": T, "tau": k, "tau_from": tau_from,
        "episodes": episodes, "seed": seed, "profile": sweep.profile, "max_steps": max_steps,
        "reference": {"constant": ref[0], "tracking": ref[1]} if ref else None,
        "untrained": untrained, "rows": rows, "notes": notes,
    }


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", nargs="+", choices=sorted(PAIRS), default=["paper", "shipped"],
                    help="which (ASAC, HSAC) pairs to tabulate (default both)")
    ap.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help="episodes per row (default 10)")
    ap.add_argument("--seed", type=int, default=None, help="first evaluation seed (default dock.config.EVAL_SEED)")
    ap.add_argument("--tau", default=str(PAPER_TAU), help="the cut-off τ, or 'choice' for each HSAC run's "
                    "spttq/choice.json (default 6, the paper's)")
    ap.add_argument("--ssac", type=Path, default=None, help="a trained SSAC run for the SSAC row of the paper pair")
    ap.add_argument("--no-progress", action="store_true")
    add_results_argument(ap, "table2.json")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes {args.episodes}: give at least 1")
    if args.tau != "choice" and not (args.tau.isdigit() and int(args.tau) >= 1):
        ap.error(f"--tau {args.tau!r}: give a whole number ≥ 1 or 'choice'")
    tables, skipped = {}, {}
    t0 = time.perf_counter()
    for name in args.pairs:
        pair = PAIRS[name]
        missing = [str(_rel(p)) for p in (pair.asac, pair.hsac) if not (p / "config.yaml").is_file()]
        if missing:
            skipped[name] = f"run(s) {', '.join(missing)} not found"
            print(f"table2: pair {name!r} left out: {skipped[name]}", file=sys.stderr)
            continue
        t = time.perf_counter()
        try:
            tables[name] = make_table(pair.asac, pair.hsac, episodes=args.episodes, seed=args.seed, tau=args.tau,
                                      ssac_dir=args.ssac if name == "paper" else None, progress=not args.no_progress)
        except TableError as exc:
            print(f"table2: {exc}", file=sys.stderr)
            return 2
        tables[name]["wall_s"] = time.perf_counter() - t
        _print(name, tables[name])
    figures = {"paper_table": PAPER, "tables": tables, "skipped": skipped, "wall_s": time.perf_counter() - t0}
    write_result(args.results, "benchmarks/table2.py", figures, list(sys.argv[1:] if argv is None else argv))
    return 0


def _fmt(x: float | None, digits: int = 1) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def _print(name: str, tab: dict[str, Any]) -> None:
    print(f"\n{name}: {tab['hsac']} vs {tab['asac']}, τ = {tab['tau']}, {tab['episodes']} episodes, "
          f"{tab['wall_s']:.0f} s; untrained {tab['untrained']['mean_return']:.1f}")
    for r in tab["rows"]:
        print(f"  {r['label']:<20} spikes {_fmt(r.get('spikes_per_rl_step'))} ({_fmt(r['power_decrement_pct'])} %) "
              f"ts/ep {_fmt(r.get('time_steps_per_episode'), 0)} ({_fmt(r['latency_decrement_pct'])} %) "
              f"R {r['mean_return']:.1f} s {_fmt(r['score'], 3)} beats {r['beats_untrained']}")


if __name__ == "__main__":
    sys.exit(main())
