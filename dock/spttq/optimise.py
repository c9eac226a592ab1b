"""The optimiser's library entry: sweep a run's spiking actor, choose τ and the neuron, write the run's
``spttq/`` folder. ``neurehab optimize`` (:mod:`dock.spttq.cli`), a sweep's job (:mod:`dock.cluster.jobs`) and
the fine-tune (:mod:`dock.finetune.device`) all call :func:`optimise`, so every optimiser folder has the same
files and every reader (``neurehab export``, ``neurehab report``) finds them:

    sweep.csv       one row per (neuron, cut-off): the figures of :class:`dock.spttq.rules.SweepRow`
    behaviour.json  stable points, output variance V(k), spikes per time step, per-episode returns
    choice.json     the choice (:func:`dock.spttq.rules.choice_document`) and how it was made; absent when nothing
                    met the threshold or budget (a stale one is removed, so that ``export`` cannot pick it up)
    *.png           the figures of :mod:`dock.spttq.plots` (``plots=True`` and matplotlib installed)

The file names are :mod:`dock.train.layout`'s.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from dock.spttq.budget import Budget
from dock.spttq.early_exit import ExitChoice, choose_early_exit
from dock.spttq.plots import PlotsUnavailable, write_plots
from dock.spttq.rules import (DEFAULT_DELTA, DEFAULT_PLATEAU_Z, DEFAULT_VARIANCE_LIMIT, Choice, ChoiceError, Rule, SweepRow,
                              choice_document, choose)
from dock.spttq.sweep import DEFAULT_EPISODES, DEFAULT_STABLE_EPS, Backend, Sweep, run_sweep
from dock.train.config import EVAL_SEED
from dock.train.layout import BEHAVIOUR_FILE, CHOICE_FILE, SWEEP_FILE, spttq_dir
from dock.train.run_folder import write_choice
from dock.train.strict_json import json_safe
from neuromorphic_coproc.network import EarlyExit
from neuromorphic_coproc.profiles import load_profile

#: the chip profile that prices latency and energy when neither the caller nor the budget names one
DEFAULT_PROFILE = "loihi"


@dataclass(frozen=True)
class OptimiseOptions:
    """How to sweep and choose (the options of ``neurehab optimize``, with its defaults).

    ``profile``: a chip profile name or path (default: the budget's, else :data:`DEFAULT_PROFILE`); ``extra``:
    fields added to ``choice.json`` after the ones :func:`optimise` records (e.g. who ran it)."""

    backend: Backend = Backend.TORCH
    episodes: int = DEFAULT_EPISODES
    seed: int = EVAL_SEED
    cutoffs: Sequence[int] | None = None
    max_steps: int | None = None
    profile: str | None = None
    budget: Budget | None = None
    rule: Rule = Rule.SMALLEST
    delta: float = DEFAULT_DELTA
    plateau_z: float = DEFAULT_PLATEAU_Z
    variance_limit: float = DEFAULT_VARIANCE_LIMIT
    stable_eps: float = DEFAULT_STABLE_EPS
    exits: Sequence[EarlyExit] = ()
    plots: bool = True
    progress: bool = True
    extra: Mapping[str, Any] = field(default_factory=dict)


@dataclass
class OptimiseResult:
    """What :func:`optimise` wrote: the folder, the sweep, the choice (None when nothing met the threshold or
    budget: then ``refusal`` says why), the early exit chosen, the ``choice.json`` document, and the PNGs."""

    out: Path
    sweep: Sweep
    choice: Choice | None
    refusal: ChoiceError | None = None
    exit_choice: ExitChoice | None = None
    doc: dict[str, Any] | None = None
    plots: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def rows(self) -> list[SweepRow]:
        return self.sweep.rows


def write_sweep_csv(path: Path, rows: Sequence[SweepRow]) -> None:
    """``sweep.csv``: one row per sweep row, the columns of :meth:`SweepRow.as_dict`."""
    dicts = [r.as_dict() for r in rows]
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(dicts[0]))
        writer.writeheader()
        writer.writerows(dicts)


def optimise(run_dir: Path, options: OptimiseOptions = OptimiseOptions(), out: Path | None = None) -> OptimiseResult:
    """Sweep ``run_dir``'s actor, choose, and write ``out`` (default ``RUN_DIR/spttq``; module docstring).

    Raises what the sweep raises for a run that cannot be swept (:class:`~dock.spttq.sweep.OptimizeError`,
    :class:`~envs.config.ConfigError`, :class:`~dock.train.checkpoint.CheckpointError`, a profile's
    :class:`~neuromorphic_coproc.errors.CoprocError`), before anything is written. Nothing meeting the
    threshold or budget is not an error: the result's ``choice`` is None and ``refusal`` says why."""
    o = options
    if o.budget is not None and o.rule is not Rule.BUDGET:
        raise ValueError(f"a budget chooses by rule {Rule.BUDGET.value}, not {o.rule.value}")
    # the sweep's products are small: one thread is fastest and leaves the other core to training runs
    torch.set_num_threads(1)
    profile = load_profile(o.profile or (o.budget.profile if o.budget is not None else None) or DEFAULT_PROFILE)
    sweep = run_sweep(run_dir, backend=o.backend, episodes=o.episodes, seed=o.seed, cutoffs=o.cutoffs, profile=profile,
                      stable_eps=o.stable_eps, max_steps=o.max_steps, progress=o.progress, exits=o.exits)
    out = Path(out) if out is not None else spttq_dir(run_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_sweep_csv(out / SWEEP_FILE, sweep.rows)
    (out / BEHAVIOUR_FILE).write_text(json.dumps(json_safe(sweep.behaviour), allow_nan=False) + "\n", encoding="utf-8")
    try:
        choice = choose(sweep.rows, o.rule, o.delta, plateau_z=o.plateau_z, variance_limit=o.variance_limit,
                        budget=o.budget)
    except ChoiceError as exc:
        (out / CHOICE_FILE).unlink(missing_ok=True)
        return OptimiseResult(out, sweep, None, refusal=exc)
    extra: dict[str, Any] = {"run": str(run_dir), "backend": o.backend.value, "episodes": sweep.episodes,
                             "seed": sweep.seed, "profile": sweep.profile,
                             "budget": o.budget.as_dict() if o.budget is not None else None, "max_steps": o.max_steps,
                             "variance_limit": o.variance_limit, "plateau_z": o.plateau_z}
    exit_choice = None
    if o.exits:
        exit_choice = choose_early_exit(sweep.rows, o.delta, choice.row)
        extra["early_exit_grid"] = [e.as_json() for e in o.exits]
        extra["early_exit"] = exit_choice.as_dict() if exit_choice is not None else None
    extra.update(o.extra)
    doc = choice_document(choice, sweep.rows, extra)
    write_choice(out, doc)
    result = OptimiseResult(out, sweep, choice, exit_choice=exit_choice, doc=json_safe(doc))
    if o.plots:
        try:
            result.plots = write_plots(out, sweep.rows, choice, sweep.behaviour, title=str(Path(run_dir).name))
        except PlotsUnavailable as exc:
            result.notes.append(str(exc))
    return result
