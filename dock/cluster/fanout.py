"""``neurehab dock finetune --all --ray-address ADDR``: one fine-tuning task per device, through :func:`run_jobs`.

Each task opens the dock's store itself (a store connection does not travel between processes) and runs
:func:`dock.finetune.device.finetune_device` for its device, exactly as ``--all`` does one after another: the image is
signed and queued in the store by the task. The store must be reachable from every worker — the same SQLite
file on shared storage (its busy timeout serialises the writes) or a PostgreSQL URL — and so must the key,
the run folders under ``out_dir`` and the actors they start from; paths are made absolute before they travel.
``ADDR`` is a Ray cluster's address, or ``local`` for a Ray started on this machine.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from dock.cluster.executor import Need, Task, run_jobs

#: keyword arguments of finetune_device that are paths (made absolute: workers may run elsewhere)
PATH_ARGS = ("out_dir", "key", "actor_dir")


def _absolute_db(db: str) -> str:
    return db if "://" in db else str(Path(db).resolve())


def finetune_one(db: str, device_id: str, kwargs: dict[str, Any]):
    """What a worker runs: open the store and fine-tune one device (``finetune_device``'s result)."""
    from dock.finetune.device import finetune_device
    from dock.station.store import Store

    with Store(db, create=False) as store:
        return finetune_device(store, device_id, **kwargs)


def finetune_fanout(db: str | Path, device_ids: Sequence[str], address: str, *, cpus: int = 1, progress: bool = False,
                    **kwargs: Any) -> list[Any]:
    """Fine-tune ``device_ids`` on the Ray at ``address``; per device a ``FinetuneResult`` or a ``FinetuneError``
    naming the device, in the order given — what :func:`dock.finetune.device.finetune_all` returns.

    Raises :class:`~dock.cluster.ray_backend.RayMissing` (a usage error) when Ray is not installed."""
    from dock.cluster.ray_backend import RayExecutor, require_ray
    from dock.finetune.device import FinetuneError

    require_ray("neurehab dock finetune --ray-address")
    kw = {k: (Path(v).resolve() if k in PATH_ARGS and v is not None else v) for k, v in kwargs.items()}
    if isinstance(kw.get("true_patient"), str) and Path(kw["true_patient"]).suffix:
        kw["true_patient"] = str(Path(kw["true_patient"]).resolve())
    db = _absolute_db(str(db))
    log_dir = Path(kw["out_dir"]) if kw.get("out_dir") is not None else None
    tasks = [Task(key=d, fn=finetune_one, args=(db, d, kw), need=Need(cpus=cpus),
                  log=(log_dir / f"finetune-{d}.log") if log_dir is not None else None) for d in device_ids]
    if not tasks:
        return []
    executor = RayExecutor(None if address == "local" else address, prog="neurehab dock finetune")
    try:
        outcomes = run_jobs(tasks, executor, progress=progress, title="finetune")
    finally:
        executor.close()
    return [o.value if o.ok else FinetuneError(f"{o.key}: {o.error}") for o in outcomes]
