"""Choosing a run's actor by validation: the best of the actors it kept while training.

SAC's deterministic policy moves from checkpoint to checkpoint even late in a run: DENV ASAC seed 1 at 60k
steps scored −13.5, −5.5, −3.3 and then −50.8 (two of ten episodes never reaching θ*) at 30k, 40k, 50k and
60k steps (benchmarks/RESULTS.md, DENV pace section). The last actor is one draw from that wobble. So a run
keeps its actor at every periodic checkpoint (``actors/step-NNNNNNNN.safetensors``, the final one included),
and ``neurehab select RUN`` evaluates the kept actors on **validation** episodes — seeds ``VALIDATION_SEED +
i``, apart from training's and from the evaluation seeds (:data:`dock.train.config.EVAL_SEED`) that every table
reports — and makes the best mean return the run's ``actor.safetensors`` (on DENV, ``--pace`` first prefers
the actor with the most validation episodes at the prescribed pace, :mod:`envs.pace`: the clinical constraint
before the reward). ``selection.json`` records every
candidate, so the choice can be checked and redone (the kept actors are never overwritten). The run keeps
its critics at the same steps (``critics/step-NNNNNNNN.safetensors``), and the chosen actor's become
``critics.safetensors``, so a fine-tune continues the critics that actor was trained with.

This is model selection on held-out episodes, the practice of Stable-Baselines3's ``EvalCallback`` (best
model); benchmarks/denv_pace.py applies the same :func:`best_of` to SB3's checkpoints, so the comparison
stays even.
"""

from __future__ import annotations

import json
import re
import shutil
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from dock.train.config import VALIDATION_EPISODES, VALIDATION_SEED
from dock.train.evaluation import evaluation_policy
from dock.train.layout import ACTOR_FILE, CRITICS_FILE, HISTORY_DIR, RUN_CONFIG, SELECTION_FILE, critics_history_path
from dock.train.run_folder import actor_from_file, make_run_env, read_run_config
from envs.episode import run_episode
from envs.pace import paced_episode

_NAME = re.compile(r"^step-(\d{8})\.safetensors$")


class SelectionError(ValueError):
    """A run that cannot be selected from: no kept actors, or none at the asked interval."""


def kept_actors(run_dir: Path, every: int = 0) -> list[tuple[int, Path]]:
    """The run's kept actors as ``(step, path)``, oldest first; with ``every`` > 0 only the steps that are its
    multiples, and always the last one (the final actor)."""
    folder = Path(run_dir) / HISTORY_DIR
    found = sorted((int(m.group(1)), p) for p in folder.glob("step-*.safetensors") if (m := _NAME.match(p.name)))
    if every > 0 and found:
        found = [(s, p) for s, p in found[:-1] if s % every == 0] + [found[-1]]
    return found


@dataclass(frozen=True)
class Candidate:
    """One kept actor's validation: its step, the returns of its validation episodes and, when the choice
    weighs DENV's pace, how many of them were at the pace (:mod:`envs.pace`)."""

    step: int
    mean_return: float
    std_return: float
    returns: tuple[float, ...]
    at_pace: int | None = None

    def rank(self) -> tuple[int, float, int]:
        """Sort key, best last: more episodes at the pace (when weighed), then the mean return, then the later step."""
        return (self.at_pace or 0, self.mean_return, self.step)


def validate(env: gym.Env, act: Callable[[np.ndarray], Any], episodes: int, seed: int = VALIDATION_SEED) -> list[float]:
    """Returns of ``episodes`` episodes of ``act`` from seeds ``seed, seed + 1, …`` (the one episode runner)."""
    return [run_episode(env, act, seed + ep).episode_return for ep in range(episodes)]


def best_of(candidates: Sequence[tuple[int, Callable[[], Callable[[np.ndarray], Any]]]], env: gym.Env, episodes: int,
            seed: int = VALIDATION_SEED, pace: bool = False) -> tuple[int, list[Candidate]]:
    """Validate each ``(step, make_policy)`` and return the index of the best (:meth:`Candidate.rank`) with every
    candidate's figures. ``pace`` (DENV only) puts the episodes at the prescribed pace first: the clinical
    constraint before the reward. ``make_policy()`` builds the policy when its turn comes, so only one
    candidate's network is loaded at a time."""
    if not candidates:
        raise SelectionError("no candidates to select from")
    if pace and not hasattr(env.unwrapped, "peak_speed_rad_s"):
        raise SelectionError(f"--pace weighs DENV's prescribed pace; {env.spec.id if env.spec else env} has none")
    results = []
    for step, make_policy in candidates:
        act = make_policy()
        at_pace = None
        if pace:
            eps = [paced_episode(env, act, seed + ep) for ep in range(episodes)]
            returns, at_pace = [e.episode_return for e in eps], sum(e.at_pace for e in eps)
        else:
            returns = validate(env, act, episodes, seed)
        results.append(Candidate(step, float(np.mean(returns)), float(np.std(returns)), tuple(float(r) for r in returns), at_pace))
    best = max(range(len(results)), key=lambda i: results[i].rank())
    return best, results


def select_actor(run_dir: Path, every: int = 0, episodes: int = VALIDATION_EPISODES, seed: int = VALIDATION_SEED,
                 pace: bool = False) -> dict[str, Any]:
    """Validate the run's kept actors (see :func:`kept_actors`; ``pace``: see :func:`best_of`), copy the best to
    ``actor.safetensors`` and write ``selection.json``; returns that document."""

    run_dir = Path(run_dir)
    if not (run_dir / RUN_CONFIG).is_file():
        raise SelectionError(f"{run_dir} is not a run directory (no config.yaml); train one with `neurehab train`")
    kept = kept_actors(run_dir, every)
    if not kept:
        raise SelectionError(f"{run_dir} keeps no actors in {HISTORY_DIR}/ (a run trained before this version, or "
                             "not finished); retrain it, or evaluate its actor.safetensors as it is")
    meta = read_run_config(run_dir)
    env = make_run_env(meta)  # one env and one config read for every candidate

    def maker(path: Path) -> Callable[[], Callable[[np.ndarray], Any]]:
        return lambda: evaluation_policy(actor_from_file(meta, env, path))

    best, results = best_of([(step, maker(path)) for step, path in kept], env, episodes, seed, pace)
    chosen = results[best].step
    shutil.copyfile(kept[best][1], run_dir / ACTOR_FILE)
    # the chosen actor's own critics, so a fine-tune continues the critics it was trained with (runs trained
    # before critics were kept have the final ones only: critics_step says which critics.safetensors holds)
    critics_step = kept[-1][0]
    if (critics := critics_history_path(run_dir, chosen)).is_file():
        shutil.copyfile(critics, run_dir / CRITICS_FILE)
        critics_step = chosen
    doc = {"selected_step": chosen, "final_step": kept[-1][0], "critics_step": critics_step, "every": every,
           "episodes": episodes, "validation_seed": seed, "pace": pace, "candidates": [asdict(c) for c in results]}
    (run_dir / SELECTION_FILE).write_text(json.dumps(doc, indent=1) + "\n")
    return doc
