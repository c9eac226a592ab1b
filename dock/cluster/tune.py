"""``neurehab tune``: a hyperparameter search with Ray Tune and ASHA over training-config fields or the env's
config (its reward weights), each trial a ``neurehab train`` run in its own folder.

A trial trains with the sampled fields and, after each periodic checkpoint (the :meth:`dock.train.sac.Trainer.train`
hook), evaluates the actor so far — deterministic policy, ``evaluate.episodes`` episodes from seed 10000, on
the env with its *default* config — and reports ``eval_return`` to Tune. Every trial is judged by the same
reward, so a search over reward weights asks which training reward gives the best policy by the task's
reward. ASHA (``time_attr`` = reports, ``max_t`` = a full trial's reports) stops the weak trials at its rungs.
The evaluation runs on a copy of the actor inside :func:`torch.random.fork_rng`, so it leaves the run as it
would be without it.

A trial with env fields trains on a Gymnasium id registered in its own worker for that trial
(``NeuRehabTune/<trial>-v0``: the base env's entry point with the sampled config); its run folder's
``env-config.json`` records the base env and the config, since that id exists only inside the trial.

Results: ``OUT/tune.json`` — ``{"name", "spec", "metric": "eval_return", "mode": "max", "samples",
"trials": [{"trial_id", "config", "eval_return", "reports", "global_step", "error", "run_dir"}], "best": the
trial whose last report is highest (Tune's ``get_best_result(scope="last")`` ranking)}``; Tune's own files
under ``OUT/ray/NAME``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch

import envs
from dock.cluster.ray_backend import connect
from dock.cluster.spec import Distribution, SearchField, TuneSpec
from dock.train.config import Algo, load_train_config
from dock.train.evaluation import evaluate
from dock.train.run_folder import make_actor
from dock.train.sac import Trainer

METRIC = "eval_return"
RESULTS_FILE = "tune.json"
ENV_CONFIG_FILE = "env-config.json"


def sampler(field: SearchField):
    """Ray Tune's sampling function for a searched field."""
    from ray import tune  # lazy: Ray is an optional extra (pip install 'neurehab[cluster]')

    v = field.values
    return {
        Distribution.UNIFORM: lambda: tune.uniform(v[0], v[1]),
        Distribution.LOGUNIFORM: lambda: tune.loguniform(v[0], v[1]),
        Distribution.CHOICE: lambda: tune.choice(list(v)),
        Distribution.RANDINT: lambda: tune.randint(v[0], v[1]),
    }[field.distribution]()


def split_config(config: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """A trial's sampled ``{"train.x": .., "env.a.b": ..}`` as (TrainConfig overrides, nested env config)."""
    train: dict[str, Any] = {}
    env: dict[str, Any] = {}
    for key, value in config.items():
        target, _, rest = key.partition(".")
        if target == "train":
            train[rest] = value
        else:
            node = env
            *parents, leaf = rest.split(".")
            for p in parents:
                node = node.setdefault(p, {})
            node[leaf] = value
    return train, env


def register_env_variant(base: str, env_config: dict[str, Any], tag: str) -> str:
    """Register ``NeuRehabTune/TAG-v0``: ``base``'s env built with ``env_config``; returns the id."""

    spec = gym.spec(envs.resolve_env_id(base))
    env_id = f"NeuRehabTune/{tag}-v0"
    if env_id not in gym.registry:
        gym.register(id=env_id, entry_point=spec.entry_point, max_episode_steps=spec.max_episode_steps,
                     kwargs={**spec.kwargs, "config": env_config})
    return env_id


def evaluate_snapshot(trainer, env, episodes: int) -> dict[str, Any]:
    """:func:`dock.train.evaluation.evaluate` of a copy of the trainer's actor as it is now, on ``env``.

    The copy is built inside :func:`torch.random.fork_rng` (a new module's initialisation draws from torch's
    RNG), and the trainer's own actor, env and RNGs are not touched: training goes on as without it.
    """

    with torch.random.fork_rng(devices=[]):
        actor = make_actor(trainer.algo, trainer.cfg, env.observation_space, env.action_space)
        actor.load_state_dict(trainer.actor.state_dict())
        actor.eval()
        return evaluate(actor, env, episodes)


def _trial(config: dict[str, Any], spec: TuneSpec) -> None:
    """One Tune trial (module docstring)."""
    from ray import tune  # lazy: Ray is an optional extra (pip install 'neurehab[cluster]')


    trial_id = tune.get_context().get_trial_id()
    run_dir = spec.out / "trials" / trial_id
    train_over, env_over = split_config(config)
    cfg = load_train_config(spec.config, **{**spec.train, **train_over})
    torch.set_num_threads(cfg.torch_threads or spec.resources.cpus)
    env_name = register_env_variant(spec.env, env_over, trial_id) if env_over else spec.env
    trainer = Trainer.create(run_dir, env_name, Algo(spec.algo), cfg, spec.seed, "cpu")
    if env_over:
        (run_dir / ENV_CONFIG_FILE).write_text(json.dumps({"env": spec.env, "config": env_over}, indent=2) + "\n")
    eval_env = gym.make(envs.resolve_env_id(spec.env))

    def report(tr: Trainer) -> None:
        result = evaluate_snapshot(tr, eval_env, spec.evaluate.episodes)
        tune.report({METRIC: result["mean_return"], "global_step": tr.global_step})

    trainer.train(progress=False, on_checkpoint=report)
    if trainer.global_step % cfg.checkpoint_every:
        report(trainer)


def run_tune(spec: TuneSpec, *, address: str | None = None, num_cpus: int | None = None, progress: bool = True) -> dict[str, Any]:
    """Run the search on Ray (joined or started as :func:`dock.cluster.ray_backend.connect` does); write and
    return the results document (module docstring)."""
    from ray import tune  # lazy: Ray is an optional extra (pip install 'neurehab[cluster]')
    from ray.tune.schedulers import ASHAScheduler
    from ray.tune.search.basic_variant import BasicVariantGenerator


    ray, owned = connect(address, num_cpus, "neurehab tune")
    try:
        cpus = float(ray.cluster_resources().get("CPU", 0.0))
        if spec.resources.cpus > cpus:
            raise ValueError(f"each trial asks for {spec.resources.cpus} CPUs but the Ray cluster has {cpus:g}; "
                             "lower resources.cpus")
        scheduler = ASHAScheduler(time_attr="training_iteration", max_t=spec.reports,
                                  grace_period=min(spec.scheduler.grace_period, spec.reports),
                                  reduction_factor=spec.scheduler.reduction_factor)
        trainable = tune.with_resources(tune.with_parameters(_trial, spec=spec), {"cpu": spec.resources.cpus})
        tuner = tune.Tuner(
            trainable,
            param_space={f.key: sampler(f) for f in spec.search},
            tune_config=tune.TuneConfig(metric=METRIC, mode="max", num_samples=spec.samples, scheduler=scheduler,
                                        search_alg=BasicVariantGenerator(random_state=spec.seed)),
            run_config=tune.RunConfig(name=spec.name, storage_path=str(spec.out / "ray"), verbose=1 if progress else 0),
        )
        grid = tuner.fit()
        trials = []
        for result in grid:
            m = result.metrics or {}
            trial_id = m.get("trial_id") or Path(result.path).name
            trials.append({"trial_id": trial_id, "config": dict(result.config or {}), "eval_return": m.get(METRIC),
                           "reports": m.get("training_iteration"), "global_step": m.get("global_step"),
                           "error": str(result.error).strip().splitlines()[0] if result.error else None,
                           "run_dir": str(spec.out / "trials" / trial_id)})
        scored = [t for t in trials if t["eval_return"] is not None]
        best = max(scored, key=lambda t: t["eval_return"]) if scored else None
    finally:
        if owned:
            ray.shutdown()
    doc = {"name": spec.name, "spec": str(spec.path), "metric": METRIC, "mode": "max", "samples": spec.samples,
           "max_reports": spec.reports, "trials": trials, "best": best}
    spec.out.mkdir(parents=True, exist_ok=True)
    (spec.out / RESULTS_FILE).write_text(json.dumps(doc, indent=2, default=str) + "\n", encoding="utf-8")
    return doc


def trials_table(doc: dict[str, Any]) -> str:
    """A markdown table of the trials, best first, then the best trial's config on one line."""
    keys = sorted({k for t in doc["trials"] for k in t["config"]})
    lines = ["| trial | " + " | ".join(keys) + " | reports | eval return |", "|---|" + "---:|" * (len(keys) + 2)]
    order = sorted(doc["trials"], key=lambda t: (t["eval_return"] is None, -(t["eval_return"] or 0.0)))
    for t in order:
        cells = [f"{t['config'].get(k):.4g}" if isinstance(t["config"].get(k), float) else str(t["config"].get(k)) for k in keys]
        ret = f"{t['eval_return']:.1f}" if t["eval_return"] is not None else f"error: {t['error']}"
        lines.append(f"| {t['trial_id']} | " + " | ".join(cells) + f" | {t['reports']} | {ret} |")
    return "\n".join(lines)
