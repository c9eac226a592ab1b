"""``neurehab dock finetune --all [--ray-address ADDR]``: one fine-tuning task per device, through :func:`run_jobs`.

The one fan-out of fine-tunes, whatever runs it: a :class:`~dock.cluster.executor.LocalExecutor` one device
after another in this process, or a :class:`~dock.cluster.ray_backend.RayExecutor` on a cluster. Each task
(:func:`finetune_one`) opens the dock's store itself (a store connection does not travel between processes),
fills in the device's simulated patient from its label when none is given (:func:`label_patient`, the one
place that does), and runs :func:`dock.finetune.device.finetune_device`: the image is signed and queued in the
store by the task. For Ray the store must be reachable from every worker — the same SQLite file on shared
storage (its busy timeout serialises the writes) or a PostgreSQL URL — and so must the key, the run folders
under ``out_dir`` and the actors they start from; paths are made absolute before they travel.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from dock.cluster.executor import Executor, LocalExecutor, Need, Task, run_jobs
from dock.cluster.ray_backend import RayExecutor, require_ray
from dock.finetune.device import FinetuneError, FinetuneResult, finetune_device, label_patient
from dock.station.store import Store

#: keyword arguments of finetune_device that are paths (made absolute: workers may run elsewhere)
PATH_ARGS = ("out_dir", "key", "actor_dir")


def _absolute_db(db: str) -> str:
    return db if "://" in db else str(Path(db).resolve())


def finetune_one(db: str, device_id: str, kwargs: dict[str, Any]) -> FinetuneResult:
    """What a task runs: open the store and fine-tune one device (``finetune_device``'s result); ``true_patient``
    None is the shipped profile the device's label names, if any."""
    with Store(db, create=False) as store:
        kw = dict(kwargs)
        if kw.get("true_patient") is None:
            kw["true_patient"] = label_patient(store, device_id)
        return finetune_device(store, device_id, **kw)


def _travelling(db: str, kwargs: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """``db`` and ``kwargs`` with their paths absolute, for workers that may run in another directory."""
    kw = {k: (Path(v).resolve() if k in PATH_ARGS and v is not None else v) for k, v in kwargs.items()}
    if isinstance(kw.get("true_patient"), str) and Path(kw["true_patient"]).suffix:
        kw["true_patient"] = str(Path(kw["true_patient"]).resolve())
    return _absolute_db(db), kw


def finetune_devices(db: str | Path, device_ids: Sequence[str], executor: Executor, *, cpus: int = 1,
                     progress: bool = False, **kwargs: Any) -> list[FinetuneResult | FinetuneError]:
    """Fine-tune ``device_ids`` on ``executor``; per device a ``FinetuneResult`` or a ``FinetuneError`` naming
    the device, in the order given (a failing device is reported, the others still run). ``kwargs`` are
    :func:`~dock.finetune.device.finetune_device`'s; each task's log is ``out_dir/finetune-DEVICE.log``."""
    db = str(db)
    if not isinstance(executor, LocalExecutor):  # tasks run in other processes, perhaps on other machines
        db, kwargs = _travelling(db, kwargs)
    log_dir = Path(kwargs["out_dir"]) if kwargs.get("out_dir") is not None else None
    tasks = [Task(key=d, fn=finetune_one, args=(db, d, kwargs), need=Need(cpus=cpus),
                  log=(log_dir / f"finetune-{d}.log") if log_dir is not None else None) for d in device_ids]
    if not tasks:
        return []
    outcomes = run_jobs(tasks, executor, progress=progress, title="finetune")
    return [o.value if o.ok else FinetuneError(f"{o.key}: {o.error}") for o in outcomes]


def finetune_fanout(db: str | Path, device_ids: Sequence[str], address: str, *, cpus: int = 1, progress: bool = False,
                    **kwargs: Any) -> list[FinetuneResult | FinetuneError]:
    """:func:`finetune_devices` on the Ray at ``address`` (``local``: a Ray started on this machine).

    Raises :class:`~dock.cluster.ray_backend.RayMissing` (a usage error) when Ray is not installed."""
    require_ray("neurehab dock finetune --ray-address")
    executor = RayExecutor(None if address == "local" else address, prog="neurehab dock finetune")
    try:
        return finetune_devices(db, device_ids, executor, cpus=cpus, progress=progress, **kwargs)
    finally:
        executor.close()
