"""The Ray backend: each task a Ray core task with its resources declared; Ray itself an optional extra.

``ray`` is imported only inside these functions, so the dock imports (and its boundary test walks) without it.
Where Ray runs:

* ``address`` given (``--ray-address``) or ``RAY_ADDRESS`` set: that cluster (``ray.init(address=...)``);
* neither: a local Ray started here with ``num_cpus`` CPUs (this machine's cores by default), no dashboard,
  and shut down again by :meth:`RayExecutor.close`;
* Ray already initialised in this process (a test's fixture, a notebook): that instance, left running.

Every task is submitted as ``ray.remote(num_cpus=need.cpus, memory=need.memory_bytes)``, so Ray never starts
more tasks on a node than it has CPUs for; the task sets torch's threads to the same number
(:mod:`dock.cluster.jobs`), so two tasks never share a core.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator, Sequence
from typing import Any

from dock.cluster.executor import (
    Executor,
    Need,
    Outcome,
    Task,
    append_traceback,
    one_line,
)

#: what a user installs to get Ray (``pip install 'neurehab[cluster]'``)
EXTRA = "cluster"


class RayMissing(ValueError):
    """Ray is not installed: a usage error (exit 2) whose message says which extra to install."""


def require_ray(prog: str, local_hint: str | None = None):
    """The ``ray`` module, or :class:`RayMissing` with the one line a command prints (exit 2)."""
    try:  # lazy: Ray is an optional extra (pip install 'neurehab[cluster]'); --local runs without it
        import ray
    except ImportError:
        hint = f" (or {local_hint})" if local_hint else ""
        raise RayMissing(f"{prog} needs Ray: pip install 'neurehab[{EXTRA}]'{hint}") from None
    return ray


def _call(fn, args, kwargs, log):
    """What a Ray worker runs: the task's own function (top-level, so Ray pickles it by reference); a raised
    exception's traceback goes to the task's log before Ray carries it back."""
    try:
        return fn(*args, **kwargs)
    except Exception:
        append_traceback(log)
        raise


def connect(address: str | None = None, num_cpus: int | None = None, prog: str = "neurehab") -> tuple[Any, bool]:
    """Initialise Ray (module docstring); returns the module and whether this call started it."""
    ray = require_ray(prog)
    if ray.is_initialized():
        return ray, False
    address = address or os.environ.get("RAY_ADDRESS") or None
    # Tasks log to their own files (the run folders); workers' stdout would only interleave with the bar.
    if address:
        ray.init(address=address, log_to_driver=False)
    else:
        ray.init(num_cpus=num_cpus or os.cpu_count() or 1, include_dashboard=False, log_to_driver=False)
    return ray, True


class RayExecutor(Executor):
    """Tasks as Ray core tasks with declared resources, on the cluster :func:`connect` joins or starts."""

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None, prog: str = "neurehab") -> None:
        t0 = time.perf_counter()
        self.ray, self._owned = connect(address, num_cpus, prog)
        self.startup_s = time.perf_counter() - t0
        self._remote = self.ray.remote(_call)

    def cluster_cpus(self) -> float:
        return float(self.ray.cluster_resources().get("CPU", 0.0))

    def slots(self, need: Need) -> int:
        return max(1, int(self.cluster_cpus() // max(1, need.cpus)))

    def check(self, need: Need) -> None:
        """Refuse a task no node could ever run (Ray would queue it forever): more CPUs than the cluster has."""
        cpus = self.cluster_cpus()
        if need.cpus > cpus:
            raise ValueError(f"each run asks for {need.cpus} CPUs but the Ray cluster has {cpus:g}; lower resources.cpus")

    def run(self, tasks: Sequence[Task]) -> Iterator[Outcome]:
        ray = self.ray
        for need in {t.need for t in tasks}:
            self.check(need)
        pending: dict[Any, tuple[Task, float]] = {}
        for task in tasks:
            opts: dict[str, Any] = {"num_cpus": task.need.cpus}
            if task.need.memory_bytes:
                opts["memory"] = task.need.memory_bytes
            ref = self._remote.options(**opts).remote(task.fn, task.args, task.kwargs, task.log)
            pending[ref] = (task, time.perf_counter())
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                task, t0 = pending.pop(ref)
                try:
                    value = ray.get(ref)
                except Exception as exc:  # the task raised, or its worker died (out of memory, killed)
                    cause = getattr(exc, "cause", None)
                    error = one_line(cause) if isinstance(cause, BaseException) else one_line(exc)
                    yield Outcome(task.key, error=error, log=task.log, wall_s=time.perf_counter() - t0)
                else:
                    yield Outcome(task.key, value=value, log=task.log, wall_s=time.perf_counter() - t0)

    def close(self) -> None:
        if self._owned and self.ray.is_initialized():
            self.ray.shutdown()
