"""The layout of a training run's folder: every file and folder name in it, and the paths built from them.

A run directory (written by :class:`dock.train.sac.Trainer`) holds::

    config.yaml              the resolved run config: env, env_id, algo, seed, device, train (a TrainConfig)
    metrics.csv              one row per finished episode
    checkpoint.safetensors   everything a resume needs
    actor.safetensors        the trained actor alone (written at the end of training; ``neurehab select``
                             may replace it with the best of the kept actors)
    critics.safetensors      the final critics, or the chosen actor's (fine-tuning continues them)
    actors/step-N.safetensors  the actor at each periodic checkpoint and at the end (dock.train.selection)
    critics/step-N.safetensors the critics at the same steps (``neurehab select`` copies the chosen one's)
    selection.json           which kept actor ``neurehab select`` chose, and every candidate's validation
    spttq/                   the optimiser's folder (``neurehab optimize``, :func:`dock.spttq.optimise.optimise`):
        sweep.csv, behaviour.json, choice.json (:func:`dock.train.run_folder.read_choice`, ``write_choice``), *.png
    eval.json, job.log, sweep-job.json   a sweep's job (dock.cluster.jobs)
    patient.yaml, finetune.json          a fine-tune's fitted patient and record (dock.finetune)

Every name above is declared here, once; the modules that write or read a run folder import them from here.
Standard library only, so that a reader that needs no network (the report's source finder, the shipped
artefacts, the benchmarks' tables) names a run's files without loading torch: a test says so.
"""

from __future__ import annotations

from pathlib import Path

RUN_CONFIG = "config.yaml"
ACTOR_FILE = "actor.safetensors"
CHECKPOINT_FILE = "checkpoint.safetensors"
#: the critics (both Q networks, their targets and log α) a finished run ends with; fine-tuning continues from them
CRITICS_FILE = "critics.safetensors"
METRICS_FILE = "metrics.csv"
#: a run's kept actors, one per periodic checkpoint and the final one (dock.train.selection)
HISTORY_DIR = "actors"
#: the critics at the same steps, so a chosen actor keeps its own critics
CRITICS_HISTORY_DIR = "critics"
SELECTION_FILE = "selection.json"
#: the optimiser's folder inside a run and its files
SPTTQ_DIR = "spttq"
CHOICE_FILE = "choice.json"
SWEEP_FILE = "sweep.csv"
BEHAVIOUR_FILE = "behaviour.json"
#: a sweep job's files (dock.cluster.jobs)
EVAL_FILE = "eval.json"
LOG_FILE = "job.log"
JOB_FILE = "sweep-job.json"
#: a fine-tune's files (dock.finetune): the fitted patient (loadable by ``envs.patients.load_patient``; the run
#: config's ``train.patient`` names it) and the fine-tune's record
PATIENT_FILE = "patient.yaml"
FINETUNE_FILE = "finetune.json"
#: keys every run config has (written by ``Trainer.write_run_config``)
REQUIRED_KEYS = ("env", "algo", "seed", "train")


def history_path(run_dir: Path, step: int) -> Path:
    """Where a run keeps its actor of ``step``: ``RUN/actors/step-NNNNNNNN.safetensors``."""
    return Path(run_dir) / HISTORY_DIR / f"step-{step:08d}.safetensors"


def critics_history_path(run_dir: Path, step: int) -> Path:
    """Where a run keeps its critics of ``step``: ``RUN/critics/step-NNNNNNNN.safetensors``."""
    return Path(run_dir) / CRITICS_HISTORY_DIR / f"step-{step:08d}.safetensors"


def spttq_dir(run_dir: Path) -> Path:
    """``RUN/spttq``: where the optimiser writes by default."""
    return Path(run_dir) / SPTTQ_DIR
