"""One grid point of a sweep: train → (select) → evaluate → optimise in its own run folder, skipping what is done.

:func:`run_train_job` is what a worker runs. It makes exactly the files ``neurehab train``, ``neurehab
evaluate`` and ``neurehab optimize`` make by hand, with the same code (:class:`dock.train.sac.Trainer`,
:func:`dock.train.evaluation.evaluate`, :func:`dock.spttq.optimise.optimise`), so a run made through a sweep is
bit-identical to ``neurehab train --env E --algo A --config C --seed S [--steps N] --out RUN`` on CPU when both
train with the same torch threads (the shipped ``cpu`` and ``smoke`` configs pin one).

The run folder, besides the run's own files::

    job.log        everything the job printed, and the traceback of a failure
    eval.json      the evaluation (neurehab evaluate --json, plus every episode's return)
    spttq/         neurehab optimize's output (spiking actors, when the spec enables it)
    sweep-job.json the job's record (:data:`JOB_FILE`); present only when all of its steps finished

Re-running a job: a folder with ``sweep-job.json`` is skipped; one with a checkpoint but no
``actor.safetensors`` (an interrupted run) resumes from it exactly (:meth:`dock.train.sac.Trainer.resume`); one with a
finished actor goes straight to evaluation. A folder that holds a different run (another env, algo, seed or
training config) is refused, never overwritten.
"""

from __future__ import annotations

import contextlib
import enum
import json
import time
import traceback
from pathlib import Path
from typing import Any

import torch

from dock.cluster.spec import TrainJob
from dock.spttq.optimise import OptimiseOptions, optimise
from dock.train.checkpoint import CheckpointError
from dock.train.config import EVAL_SEED, Algo, load_train_config
from dock.train.evaluation import evaluate
from dock.train.layout import ACTOR_FILE, CHECKPOINT_FILE, EVAL_FILE, JOB_FILE, LOG_FILE, RUN_CONFIG
from dock.train.run_folder import load_actor, read_run_config
from dock.train.sac import Trainer
from dock.train.selection import select_actor
from envs.config import ConfigError, to_dict


class JobStatus(enum.Enum):
    """How a job ended: all steps ran (``done``), found finished (``skipped``) or stopped at a step (``failed``)."""

    DONE = "done"
    SKIPPED = "skipped"
    FAILED = "failed"


class Stage(enum.Enum):
    """The steps of a job, in order."""

    TRAIN = "train"
    SELECT = "select"
    EVALUATE = "evaluate"
    OPTIMIZE = "optimize"


class JobError(RuntimeError):
    """A step of a job failed; ``stage`` says which."""

    def __init__(self, stage: Stage, msg: str) -> None:
        super().__init__(msg)
        self.stage = stage


def identity(job: TrainJob) -> dict[str, Any]:
    """What makes a run this run: env, algo, seed and the resolved training config (as its config.yaml has them)."""
    return {"env": job.env, "algo": job.algo, "seed": job.seed, "train": to_dict(job.train_config())}


def _check_same_run(job: TrainJob) -> None:
    """Refuse a folder whose config.yaml describes another run than ``job``."""
    if not (job.run_dir / RUN_CONFIG).is_file():
        return
    have, want = read_run_config(job.run_dir), identity(job)
    for key in ("env", "algo", "seed"):
        if have.get(key) != want[key]:
            raise JobError(Stage.TRAIN, f"run folder {str(job.run_dir)!r} holds another run ({key} {have.get(key)!r}, "
                           f"the spec wants {want[key]!r}); move it or change the spec's 'out'")
    # a key the run's config.yaml lacks was added after it was trained, with the behaviour it had as its default
    # (e.g. ``readout: last``): its resolved config says so
    try:
        had = to_dict(load_train_config(dict(have["train"])))
    except ConfigError as exc:
        raise JobError(Stage.TRAIN, f"run folder {str(job.run_dir)!r} has a config.yaml this version cannot read ({exc}); "
                       "move it or change the spec's 'out'") from None
    diff = [k for k in want["train"] if had.get(k) != want["train"][k]]
    if diff:
        k = diff[0]
        raise JobError(Stage.TRAIN, f"run folder {str(job.run_dir)!r} was trained with train.{k} = {had.get(k)!r}, "
                       f"the spec wants {want['train'][k]!r}; move it or change the spec's 'out'")


def _threads(job: TrainJob, cfg) -> int:
    """Torch threads of the job: the config's ``torch_threads``, else the CPUs the job reserved."""
    return cfg.torch_threads or job.cpus


def train_step(job: TrainJob) -> dict[str, Any]:
    """Train (or resume, or find trained) the run; the trainer's result plus ``resumed_from`` (a step, or None)."""

    cfg = job.train_config()
    _check_same_run(job)
    torch.set_num_threads(_threads(job, cfg))
    if (job.run_dir / ACTOR_FILE).is_file():
        return {"trained": "found", "resumed_from": None}
    try:
        if (job.run_dir / CHECKPOINT_FILE).is_file():
            trainer = Trainer.resume(job.run_dir)
            resumed_from = trainer.global_step
            print(f"resuming {job.run_dir} from step {resumed_from}", flush=True)
        else:
            trainer = Trainer.create(job.run_dir, job.env, Algo(job.algo), cfg, job.seed, "cpu")
            resumed_from = None
    except (ConfigError, CheckpointError, RuntimeError, ValueError) as exc:
        raise JobError(Stage.TRAIN, str(exc)) from exc
    result = trainer.train(progress=False)
    print(json.dumps({"run_dir": str(trainer.run_dir), **result}), flush=True)
    return {**result, "trained": "resumed" if resumed_from is not None else "new", "resumed_from": resumed_from}


def select_step(job: TrainJob) -> dict[str, Any] | None:
    """``neurehab select RUN --every N --episodes K`` when the spec asks for it: the chosen step and the final's."""
    if job.select is None:
        return None
    try:
        doc = select_actor(job.run_dir, job.select.every, job.select.episodes, pace=job.select.pace)
    except ValueError as exc:  # SelectionError: nothing kept
        raise JobError(Stage.SELECT, str(exc)) from exc
    return {"selected_step": doc["selected_step"], "final_step": doc["final_step"]}


def evaluate_step(job: TrainJob) -> dict[str, Any]:
    """``neurehab evaluate RUN --episodes N`` (deterministic policy, seeds 10000…); written to ``eval.json``."""
    actor, _, env = load_actor(job.run_dir)
    try:
        result = evaluate(actor, env, job.eval_episodes, EVAL_SEED)
    finally:
        env.close()
    (job.run_dir / EVAL_FILE).write_text(json.dumps({**result, "seed": EVAL_SEED}, indent=2) + "\n", encoding="utf-8")
    return {k: v for k, v in result.items() if k != "returns"}


def optimize_step(job: TrainJob) -> dict[str, Any] | None:
    """``neurehab optimize RUN --no-plots`` with the spec's episodes, cut-offs and episode cap (spiking actors),
    through the optimiser's library entry :func:`dock.spttq.optimise.optimise`; its choice. A sweep that
    nothing meets is a :class:`JobError` (the sweep is written, no choice)."""
    opt = job.optimize
    if opt is None:
        return None
    result = optimise(job.run_dir, OptimiseOptions(episodes=opt.episodes, cutoffs=opt.cutoffs or None,
                                                   max_steps=opt.max_steps or None, plots=False, progress=False))
    if result.choice is None:
        raise JobError(Stage.OPTIMIZE, f"the optimiser chose nothing for {str(job.run_dir)!r}: {result.refusal}")
    doc = result.doc
    return {"neuron": doc["neuron"], "tau": doc["tau"], "rule": doc["rule"], "T": doc["T"]}


def run_train_job(job: TrainJob) -> dict[str, Any]:
    """Run one grid point (module docstring); its record, also written to ``RUN/sweep-job.json`` when done.

    A step that fails gives ``status: failed``, the ``stage``, one ``error`` line and the ``log`` path; nothing
    is raised, so a sweep's other runs go on.
    """
    run_dir = Path(job.run_dir)
    log = run_dir / LOG_FILE
    record: dict[str, Any] = {"key": job.key, "env": job.env, "algo": job.algo, "seed": job.seed, "config": job.config,
                              "overrides": job.overrides, "run_dir": str(run_dir), "log": str(log)}
    done_file = run_dir / JOB_FILE
    if done_file.is_file():
        try:
            previous = json.loads(done_file.read_text(encoding="utf-8"))
        except (ValueError, RecursionError):  # damaged (a cut write): the job is not known done, so it runs again
            previous = None
        if isinstance(previous, dict) and previous.get("identity") == identity(job):
            return {**previous, "status": JobStatus.SKIPPED.value}
    run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    stage = Stage.TRAIN
    with log.open("a", encoding="utf-8") as fh, contextlib.redirect_stdout(fh), contextlib.redirect_stderr(fh):
        print(f"== {time.strftime('%Y-%m-%d %H:%M:%S')} job {job.key}", flush=True)
        try:
            record["identity"] = identity(job)
            record["train"] = train_step(job)
            stage = Stage.SELECT
            record["select"] = select_step(job)
            stage = Stage.EVALUATE
            record["eval"] = evaluate_step(job)
            stage = Stage.OPTIMIZE
            record["optimize"] = optimize_step(job)
        except Exception as exc:  # reported with the log; the sweep's other runs go on
            traceback.print_exc(file=fh)
            failed_at = exc.stage if isinstance(exc, JobError) else stage
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            return {**record, "status": JobStatus.FAILED.value, "stage": failed_at.value, "error": first,
                    "wall_s": time.perf_counter() - t0}
    record.update(status=JobStatus.DONE.value, wall_s=time.perf_counter() - t0)
    done_file.write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    return record
