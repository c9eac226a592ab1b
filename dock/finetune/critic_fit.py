"""Critics for an actor shipped without them: soft policy evaluation of the frozen actor.

``neurehab dock fit-critics RUN_DIR [--steps N] [--seed S]`` (:mod:`dock.finetune.cli`) writes ``RUN_DIR/critics.safetensors`` for a run
whose training critics were not kept (the shipped actors of ``dock/artifacts`` predate the critics file). A
fine-tune continues an actor's critics (:mod:`dock.finetune.training`): from new ones, three thousand steps of
one patient are not enough to learn the values first, and the actor, moved by critics that do not know it,
collapses (benchmarks/RESULTS.md, fine-tuning section).

The fit is SAC with the actor frozen for the whole run (:class:`~dock.train.sac.Trainer`, the run's own config):
α is held at the value the run ended with, and the critics learn the soft values of the actor's policy by the
usual TD target::

    y = r + γ·(1 − d)·(min_i Q̄_i(s′, a′) − α·log π(a′|s′)),   a′ ~ π(·|s′)

in the run's own environment with its default (generic) patient. The data: the actor's own stochastic
actions, and on a fraction ``explore`` of the steps (default 0.3) a uniform random action instead. Why the
random ones: a trained actor's α is tiny (0.0017 for ``kenv-hsac-s1``), so its own actions cover a thin band
around its policy, and critics fitted on that alone are wrong a little way off it, where a fine-tune's first
actor steps go. Fitted on the actor's actions only, the same 6 000-step fine-tune lost 23 % of the generic
actor's return (3 of 3 seeds, refused by the gate); with ``explore`` 0.3 it gained 1.4 % on the patient it
was tuned for (benchmarks/RESULTS.md, "Per-patient fine-tuning"). A training run's own critics learned from a
replay of all its earlier, noisier policies, which is the coverage the random actions stand in for. The run's actor, config and metrics are not
touched; the fit's own metrics go to a scratch directory that is removed afterwards.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Any

from dock.finetune.training import policy_action
from dock.train.checkpoint import load_checkpoint
from dock.train.config import Algo, load_train_config
from dock.train.layout import ACTOR_FILE, CRITICS_FILE
from dock.train.run_folder import last_alpha, read_run_config
from dock.train.sac import Trainer


#: environment steps of policy evaluation by default: 40 KENV episodes of 750 steps, the run's own length
DEFAULT_STEPS = 30_000
#: fraction of steps that take a uniform random action instead of the actor's (coverage off the policy)
DEFAULT_EXPLORE = 0.3


class CriticFitError(ValueError):
    """A run that cannot have critics fitted (not a finished run, or a non-SAC one); the message says why."""


def fit_critics(run_dir: Path, steps: int = DEFAULT_STEPS, seed: int = 1, explore: float = DEFAULT_EXPLORE,
                progress: bool = False) -> dict[str, Any]:
    """Fit critics to the frozen actor of ``run_dir`` (module docstring); write ``critics.safetensors`` there.

    Returns the fit's summary: steps, the last critic loss, α, and the mean return of the episodes it ran."""
    run_dir = Path(run_dir)
    meta = read_run_config(run_dir)  # ConfigError naming the file if it is not a run
    if not (run_dir / ACTOR_FILE).is_file():
        raise CriticFitError(f"{str(run_dir)!r} has no {ACTOR_FILE}: finish its training first")
    train = dict(meta["train"])
    alpha = last_alpha(run_dir)
    # updates start once a batch is there; the buffer holds the whole fit
    train.update(total_steps=steps, buffer_size=max(steps, int(train["batch_size"])), learning_starts=int(train["batch_size"]),
                 checkpoint_every=steps, autotune=False, **({"alpha": alpha} if alpha is not None else {}))
    cfg = load_train_config(train)
    scratch = Path(tempfile.mkdtemp(prefix="neurehab-critic-fit-"))
    try:
        trainer = Trainer.create(scratch / "run", str(meta["env"]), Algo(meta["algo"]), cfg, seed, "cpu")
        tensors, _ = load_checkpoint(run_dir / ACTOR_FILE)
        trainer.load_actor(tensors)
        trainer.actor_frozen_until = steps  # policy evaluation only: the actor never moves
        for p in trainer.actor.parameters():
            p.requires_grad_(False)

        def on_policy(t: Trainer) -> Any:  # the actor's own stochastic actions from the first step, some uniform ones
            if t.rng.random() < explore:
                return t.rng.uniform(t.act_low, t.act_high).astype("float32")
            return policy_action(t)

        trainer.exploration = on_policy
        summary = trainer.train(progress=progress)
        trainer.save_critics(run_dir / CRITICS_FILE)
        return {"run": str(run_dir), "steps": steps, "seed": seed, "explore": explore, "alpha": trainer.alpha,
                "qf_loss": trainer.losses.get("qf_loss"), "episodes": summary["episodes"],
                "recent_return": summary["recent_return"]}
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
