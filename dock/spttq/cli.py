"""``neurehab optimize RUN_DIR``: sweep a trained spiking actor over cut-offs, choose τ and the neuron, write
``RUN_DIR/spttq/`` (:func:`dock.spttq.optimise.optimise` says which files; ``neurehab export`` reads the choice
with :func:`dock.train.run_folder.read_choice`). ``--out`` moves the folder.

Exit codes: 0 a choice was written; 1 nothing meets the budget (the sweep is written, no choice.json; a stale
one is removed so that ``export`` cannot pick it up); 2 a usage error (one line naming the bad value).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import gymnasium as gym

from dock.cli_args import positive_int
from dock.spttq.budget import BudgetError, load_budget
from dock.spttq.early_exit import DEFAULT_EPS_GRID, DEFAULT_M_GRID, exit_grid
from dock.spttq.optimise import OptimiseOptions, optimise
from dock.spttq.rules import DEFAULT_DELTA, DEFAULT_PLATEAU_Z, DEFAULT_VARIANCE_LIMIT, Rule
from dock.spttq.sweep import DEFAULT_EPISODES, DEFAULT_STABLE_EPS, Backend, OptimizeError
from dock.train.checkpoint import CheckpointError
from dock.train.config import EVAL_SEED
from dock.train.layout import BEHAVIOUR_FILE, CHOICE_FILE, SWEEP_FILE
from envs.config import ConfigError, seed_arg
from neuromorphic_coproc.errors import CoprocError

def _unit_interval(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"{value} is outside (0, 1]")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{value} must be a positive finite number")
    return value


def _floats(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers") from None
    if not values or any(not 0.0 < v <= 2.0 for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: give numbers in (0, 2] (a fraction of the action half-range)")
    return values


def _cutoffs(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integers") from None
    if not values:
        raise argparse.ArgumentTypeError("give at least one cut-off")
    return values


def _table(rows, chosen) -> str:
    head = (f"{'neuron':<7} {'k':>2} {'return':>16} {'length':>7} {'spikes/step':>11} {'ts/episode':>10} "
            f"{'latency µs':>10} {'energy µJ':>9}")
    lines = [head]
    for r in rows:
        mark = " <" if chosen is not None and r is chosen else ""
        if r.exit_m is not None:
            mark += f"  early exit ε={r.exit_eps:g} m={r.exit_m} ({r.time_steps_per_rl_step:.2f} steps/RL step)"
        lines.append(f"{r.neuron.value:<7} {r.cutoff:>2} {r.mean_return:>9.1f} ± {r.std_return:<5.1f}"
                     f"{r.mean_length:>7.0f} {r.spikes_per_rl_step:>11.0f} {r.time_steps_per_episode:>10.0f} "
                     f"{r.latency_us:>10.2f} {r.energy_uj:>9.4f}{mark}")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    prog = "neurehab optimize"
    ap = argparse.ArgumentParser(
        prog=prog, description="SPTTQ: evaluate a spiking actor at every cut-off k = T..1 with Leaky and SLeaky "
        "neurons, choose τ and the neuron, and write RUN_DIR/spttq/ (sweep.csv, choice.json, behaviour.json, PNGs). "
        "'neurehab export RUN_DIR' then uses the choice.",
        epilog="Budget file (YAML, version 1; see dock/spttq/budget.py): version: 1, optional profile: NAME|PATH, and "
        "limits spikes_per_rl_step, latency_us, energy_uj (a number bounds the mean; {mean: X, max: Y} either). "
        "Exit codes: 0 ok, 1 nothing meets the budget, 2 usage error.")
    ap.add_argument("run_dir", type=Path, help="a training run directory (hsac or ssac)")
    ap.add_argument("--delta", type=_unit_interval, default=DEFAULT_DELTA,
                    help=f"return threshold δ: keep ≥ δ × the Leaky full-T return (default {DEFAULT_DELTA})")
    ap.add_argument("--episodes", type=positive_int, default=DEFAULT_EPISODES, help=f"episodes per cut-off (default {DEFAULT_EPISODES})")
    ap.add_argument("--rule", choices=[r.value for r in Rule if r is not Rule.BUDGET], default=None,
                    help=f"how τ is chosen (default {Rule.SMALLEST.value}); --budget is the fourth way")
    ap.add_argument("--budget", type=Path, default=None, metavar="FILE.yaml",
                    help="choose the best return within δ that meets this budget (exit 1 if none does)")
    ap.add_argument("--on", choices=[b.value for b in Backend], default=Backend.TORCH.value,
                    help="torch: the actor, batched (default); int8: the exported int8 image on the emulator")
    ap.add_argument("--json", action="store_true", help="print choice.json instead of the table")
    ap.add_argument("--seed", type=seed_arg, default=EVAL_SEED, help=f"seed of episode 0 (episode i: seed + i; default {EVAL_SEED})")
    ap.add_argument("--cutoffs", type=_cutoffs, default=None, metavar="K,K,...",
                    help="evaluate only these cut-offs (T is always added), for quick checks")
    ap.add_argument("--max-steps", type=positive_int, default=None, metavar="N",
                    help="cap each episode at N RL steps, for quick checks (default: the env's own end)")
    ap.add_argument("--profile", default=None, help="chip profile pricing latency and energy (default: the budget's, else loihi)")
    ap.add_argument("--variance-limit", type=_positive_float, default=DEFAULT_VARIANCE_LIMIT,
                    help=f"variance rule: largest V(k), in (action half-range)² (default {DEFAULT_VARIANCE_LIMIT})")
    ap.add_argument("--plateau-z", type=_positive_float, default=DEFAULT_PLATEAU_Z,
                    help=f"plateau rule: a drop counts beyond z standard errors (default {DEFAULT_PLATEAU_Z})")
    ap.add_argument("--stable-eps", type=_positive_float, default=DEFAULT_STABLE_EPS,
                    help=f"stable points: tolerance, a fraction of the action half-range (default {DEFAULT_STABLE_EPS})")
    ap.add_argument("--early-exit", action="store_true",
                    help="also sweep the adaptive early exit over an (ε, m) grid, bounded by T (default grid "
                    f"ε {','.join(f'{e:g}' for e in DEFAULT_EPS_GRID)} × m {','.join(map(str, DEFAULT_M_GRID))}, both neurons)")
    ap.add_argument("--exit-eps", type=_floats, default=None, metavar="E,E,...",
                    help="the early-exit grid's ε values (implies --early-exit)")
    ap.add_argument("--exit-m", type=_cutoffs, default=None, metavar="M,M,...",
                    help="the early-exit grid's m values, each ≥ 1 (implies --early-exit)")
    ap.add_argument("--out", type=Path, default=None, help="output folder (default RUN_DIR/spttq)")
    ap.add_argument("--no-plots", action="store_true", help="write no PNGs")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if args.budget is not None and args.rule is not None:
        ap.error("--rule and --budget are alternatives: a budget chooses the best return within δ that meets it")
    backend = Backend(args.on)
    if args.exit_m is not None and any(m < 1 for m in args.exit_m):
        ap.error(f"--exit-m {','.join(map(str, args.exit_m))}: every m must be at least 1")
    args.exits = []
    if args.early_exit or args.exit_eps is not None or args.exit_m is not None:
        args.exits = exit_grid(args.exit_eps or DEFAULT_EPS_GRID, args.exit_m or DEFAULT_M_GRID)
    rule = Rule.BUDGET if args.budget is not None else Rule(args.rule or Rule.SMALLEST.value)
    if rule is Rule.VARIANCE and backend is Backend.INT8:
        ap.error("--rule variance needs the decoded output at every time step, which the emulator does not "
                 "report; use --on torch")
    return _run(prog, args, backend, rule)


def _run(prog: str, args: argparse.Namespace, backend: Backend, rule: Rule) -> int:
    def fail(msg: object, code: int = 2) -> int:
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return code

    try:
        budget = load_budget(args.budget) if args.budget is not None else None
        options = OptimiseOptions(backend=backend, episodes=args.episodes, seed=args.seed, cutoffs=args.cutoffs,
                                  max_steps=args.max_steps, profile=args.profile, budget=budget, rule=rule, delta=args.delta,
                                  plateau_z=args.plateau_z, variance_limit=args.variance_limit,
                                  stable_eps=args.stable_eps, exits=args.exits, plots=not args.no_plots,
                                  progress=not args.no_progress)
        result = optimise(args.run_dir, options, args.out)
    except (BudgetError, ConfigError, CheckpointError, OptimizeError, CoprocError, gym.error.Error, OSError) as exc:
        return fail(exc)
    out, sweep, choice, exit_choice = result.out, result.sweep, result.choice, result.exit_choice
    if choice is None:
        print(f"{prog}: sweep written to {out / SWEEP_FILE}; no choice.json (a stale one was removed if present)",
              file=sys.stderr)
        return fail(result.refusal, 1 if rule is Rule.BUDGET else 2)
    for note in result.notes:
        print(f"{prog}: note: {note}", file=sys.stderr)
    for note in choice.notes:
        print(f"{prog}: note: {note}", file=sys.stderr)
    if args.json:
        print(json.dumps(result.doc, indent=2, allow_nan=False))
        return 0
    print(_table(sweep.rows, choice.row))
    r = choice.row
    print(f"chosen: {choice.neuron.value} τ = {choice.tau} (rule {choice.rule.value}, δ = {choice.delta}: "
          f"r_b {choice.baseline_return:.1f} → threshold {choice.threshold:.1f}); return {r.mean_return:.1f}, "
          f"{r.spikes_per_rl_step:.0f} spikes per RL step, {r.time_steps_per_episode:.0f} time steps per episode, "
          f"{r.latency_us:.2f} µs and {r.energy_uj:.4f} µJ per inference ({sweep.profile}, {backend.value})")
    if args.exits:
        if exit_choice is None:
            print(f"early exit: no (ε, m) of the grid keeps the return ≥ δ·r_b = {choice.threshold:.1f}")
        else:
            x = exit_choice.row
            verdict = "fewer" if exit_choice.fewer_time_steps_than_tau else "not fewer"
            print(f"early exit: {x.neuron.value} ε = {x.exit_eps:g}, m = {x.exit_m}: return {x.mean_return:.1f}, "
                  f"{x.spikes_per_rl_step:.0f} spikes per RL step, {x.time_steps_per_episode:.0f} time steps per episode "
                  f"({verdict} than τ = {choice.tau}: 'neurehab export' " + ("uses it)" if exit_choice.fewer_time_steps_than_tau
                                                                             else "keeps τ)"))
    plots = result.plots
    print(f"wrote {out / SWEEP_FILE}, {out / CHOICE_FILE}, {out / BEHAVIOUR_FILE}" + (f" and {len(plots)} PNGs" if plots else ""))
    return 0
