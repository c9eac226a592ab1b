"""Schedulability analysis of a fixed-priority task set, and its comparison with what a run observed.

Two classical results:

- **Liu & Layland (1973)**: under *preemptive* rate-monotonic scheduling with deadlines equal to periods, a
  set of n tasks is schedulable if its utilisation ``U = sum(C/T)`` does not exceed ``n (2^(1/n) - 1)``.
  It is a sufficient test for a different scheduler than this kernel's, reported for reference.
- **Response-time analysis** for the kernel's own policy, non-preemptive fixed priority (George, Rivierre &
  Spuri 1996; Davis, Burns, Bril & Lukkien 2007, who showed that checking only the first job is optimistic).
  For task i with WCET C, period T, deadline D, blocked by at most ``B = max C_k`` of the lower-priority
  tasks (a lower-priority job that has already started runs to completion):

  - the level-i busy period ``L = B + sum_{j in hep(i)} ceil(L / T_j) C_j`` (i included) bounds how many of
    i's jobs, ``Q = ceil(L / T)``, can be delayed by one another;
  - job q (0-based) starts its final non-preemptive section after
    ``w_q = B + q C + (C - F) + sum_{j in hp(i)} (floor(w_q / T_j) + 1) C_j``
    and its response time is ``R_q = w_q + F - q T``; the WCRT is ``max_q R_q``.

  ``F`` is the length of the job's final non-preemptive section. A job that never yields has ``F = C`` and
  the formula is the fully non-preemptive one. A job split into sections of at most ``S`` (``section_us``)
  by yields has ``F = C - S (ceil(C/S) - 1)`` (limited preemption with fixed preemption points, Yao, Buttazzo
  & Bertogna 2009), and it blocks higher-priority tasks for at most ``S`` instead of ``C``.
  ``floor(w/T_j) + 1`` rather than ``ceil`` because a higher-priority job released at the very instant the
  CPU becomes free is chosen first. Tasks of equal priority are counted as higher priority (FIFO order may
  put them first), which is safe. The blocking term uses the textbook ``max C_k``; in integer time a job can
  only have started 1 us before a release, so the bound is pessimistic by at most 1 us per blocking.

  ``preemptive=True`` gives the preemptive analysis (``B = 0``,
  ``w_q = (q + 1) C + sum_{hp} ceil(w_q / T_j) C_j``, ``R_q = w_q - q T``) for comparison.

No deadline assumption is needed (D may exceed T): the busy period handles it. A level whose utilisation
exceeds 1, or equals 1 with blocking, has an unbounded busy period: its tasks are unschedulable and their
WCRT is reported as ``None``. Kernel overheads are not modelled because the kernel's context switches take
no kernel time.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

from rtos.errors import ConfigError
from rtos.stats import KernelStats, _jsonable, format_table

__all__ = [
    "TaskSpec",
    "TaskAnalysis",
    "Analysis",
    "ComparedTask",
    "AnalysisReport",
    "utilisation",
    "liu_layland_bound",
    "analyse",
    "compare",
]

# Fixed-point iterations converge monotonically; this only guards against a bug or an absurd task set.
_MAX_ITERATIONS = 1_000_000


@dataclass(frozen=True)
class TaskSpec:
    """A declared periodic task: WCET ``C``, period ``T``, relative deadline ``D`` (default ``T``), priority
    (larger is more urgent) and the longest stretch ``section_us`` it holds the CPU without yielding
    (default: the whole WCET)."""

    name: str
    wcet_us: int
    period_us: int
    priority: int
    deadline_us: int | None = None
    section_us: int | None = None

    def __post_init__(self) -> None:
        if self.period_us <= 0:
            raise ConfigError(f"{self.name}: period must be > 0")
        if self.wcet_us < 0:
            raise ConfigError(f"{self.name}: WCET must be >= 0")
        if self.deadline_us is not None and self.deadline_us <= 0:
            raise ConfigError(f"{self.name}: deadline must be > 0")
        if self.section_us is not None and self.section_us <= 0 and self.wcet_us > 0:
            raise ConfigError(f"{self.name}: section must be > 0")

    @property
    def deadline(self) -> int:
        """The relative deadline, defaulting to the period."""
        return self.period_us if self.deadline_us is None else self.deadline_us

    @property
    def section(self) -> int:
        """The longest non-preemptive section, at most the WCET."""
        return self.wcet_us if self.section_us is None else min(self.section_us, self.wcet_us)

    @property
    def final_section(self) -> int:
        """Length of the last section when the job is cut into sections of ``section`` (the rest first)."""
        c, s = self.wcet_us, self.section
        if c == 0 or s >= c:
            return c
        return c - s * (math.ceil(c / s) - 1)


@dataclass(frozen=True)
class TaskAnalysis:
    """The analysis of one task. ``wcrt_us`` is ``None`` when the busy period is unbounded."""

    name: str
    priority: int
    wcet_us: int
    period_us: int
    deadline_us: int
    blocking_us: int
    busy_period_us: int | None
    jobs_examined: int
    wcrt_us: int | None
    schedulable: bool


@dataclass(frozen=True)
class Analysis:
    """Results for a task set, tasks in decreasing priority order (spawn order among equals)."""

    preemptive: bool
    tasks: tuple[TaskAnalysis, ...]
    utilisation: float
    liu_layland_bound: float
    liu_layland_holds: bool
    schedulable: bool

    def task(self, name: str) -> TaskAnalysis:
        for t in self.tasks:
            if t.name == name:
                return t
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict."""
        result: dict[str, Any] = _jsonable(dataclasses.asdict(self))
        return result

    def table(self) -> str:
        """The per-task results as a text table and a verdict line."""
        headers = ("task", "prio", "C", "T", "D", "B", "busy", "jobs", "WCRT", "ok")
        rows = [
            (t.name, str(t.priority), str(t.wcet_us), str(t.period_us), str(t.deadline_us), str(t.blocking_us),
             _opt(t.busy_period_us), str(t.jobs_examined), _opt(t.wcrt_us), "yes" if t.schedulable else "NO")
            for t in self.tasks
        ]
        kind = "preemptive" if self.preemptive else "non-preemptive"
        return "\n".join([
            format_table(headers, rows),
            "",
            f"{kind} response-time analysis: {'schedulable' if self.schedulable else 'NOT schedulable'}; "
            f"U = {self.utilisation:.3f}, Liu & Layland bound (preemptive RM, D = T) "
            f"{self.liu_layland_bound:.3f}: {'holds' if self.liu_layland_holds else 'exceeded'}",
        ])


@dataclass(frozen=True)
class ComparedTask:
    """Predicted against observed worst-case response time of one task.

    ``bound_holds`` is ``observed <= predicted`` (``None`` when there is no prediction or no completed job);
    a ``False`` means the declared task set does not describe what ran (for example a job charged more than
    its declared WCET).
    """

    name: str
    predicted_wcrt_us: int | None
    observed_max_us: int | None
    jobs: int
    deadline_misses: int
    bound_holds: bool | None


@dataclass(frozen=True)
class AnalysisReport:
    """An :class:`Analysis` next to the statistics of a run."""

    analysis: Analysis
    rows: tuple[ComparedTask, ...]

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict."""
        result: dict[str, Any] = _jsonable(dataclasses.asdict(self))
        return result

    def table(self) -> str:
        """The analysis table followed by predicted-against-observed rows."""
        headers = ("task", "predicted WCRT", "observed max", "jobs", "misses", "bound")
        rows = [
            (r.name, _opt(r.predicted_wcrt_us), _opt(r.observed_max_us), str(r.jobs), str(r.deadline_misses),
             {True: "holds", False: "VIOLATED", None: "-"}[r.bound_holds])
            for r in self.rows
        ]
        return self.analysis.table() + "\n\n" + format_table(headers, rows)


def _opt(value: int | None) -> str:
    return "inf" if value is None else str(value)


def utilisation(tasks: Iterable[TaskSpec]) -> float:
    """``sum(C / T)`` (summed exactly, as fractions)."""
    total = Fraction(0)
    for t in tasks:
        total += Fraction(t.wcet_us, t.period_us)
    return float(total)


def liu_layland_bound(n: int) -> float:
    """``n (2^(1/n) - 1)``, the Liu & Layland utilisation bound for n tasks (1.0 for n <= 1)."""
    if n <= 1:
        return 1.0
    return float(n * (2.0 ** (1.0 / n) - 1.0))


def _fixed_point(f: Any, start: int, limit: int | None) -> int | None:
    """Iterate ``x = f(x)`` from ``start`` until it stops changing; ``None`` if it passes ``limit``."""
    x = start
    for _ in range(_MAX_ITERATIONS):
        nx = f(x)
        if nx == x:
            return x
        if limit is not None and nx > limit:
            return None
        x = nx
    raise ConfigError("response-time iteration did not converge")  # pragma: no cover


def _analyse_one(spec: TaskSpec, others: Sequence[TaskSpec], preemptive: bool) -> TaskAnalysis:
    c, t, d = spec.wcet_us, spec.period_us, spec.deadline
    hp = [o for o in others if o.priority >= spec.priority]
    lp = [o for o in others if o.priority < spec.priority]
    b = 0 if preemptive else max((o.section for o in lp), default=0)
    level_u = Fraction(c, t) + sum((Fraction(o.wcet_us, o.period_us) for o in hp), Fraction(0))

    def result(busy: int | None, jobs: int, wcrt: int | None) -> TaskAnalysis:
        return TaskAnalysis(name=spec.name, priority=spec.priority, wcet_us=c, period_us=t, deadline_us=d,
                            blocking_us=b, busy_period_us=busy, jobs_examined=jobs, wcrt_us=wcrt,
                            schedulable=wcrt is not None and wcrt <= d)

    if level_u > 1 or (level_u == 1 and b > 0):
        return result(None, 0, None)

    def busy_step(length: int) -> int:
        return b + sum(-(-length // o.period_us) * o.wcet_us for o in hp) + -(-length // t) * c

    busy = _fixed_point(busy_step, max(1, b + c + sum(o.wcet_us for o in hp)), None)
    assert busy is not None
    jobs = max(1, -(-busy // t))
    wcrt = 0
    if preemptive:
        for q in range(jobs):
            w = _fixed_point(lambda x, q=q: (q + 1) * c + sum(-(-x // o.period_us) * o.wcet_us for o in hp),
                             (q + 1) * c + sum(o.wcet_us for o in hp), None)
            assert w is not None
            wcrt = max(wcrt, w - q * t)
    else:
        f = spec.final_section
        for q in range(jobs):
            base = b + q * c + (c - f)
            w = _fixed_point(lambda x, base=base: base + sum((x // o.period_us + 1) * o.wcet_us for o in hp),
                             base + sum(o.wcet_us for o in hp), None)
            assert w is not None
            wcrt = max(wcrt, w + f - q * t)
    return result(busy, jobs, wcrt)


def analyse(tasks: Sequence[TaskSpec], *, preemptive: bool = False) -> Analysis:
    """Analyse ``tasks`` (names must be unique) for the kernel's non-preemptive policy, or preemptive."""
    names = [t.name for t in tasks]
    if len(set(names)) != len(names):
        raise ConfigError("task names must be unique")
    ordered = sorted(tasks, key=lambda s: -s.priority)  # stable: spawn order among equal priorities
    results = tuple(_analyse_one(s, [o for o in tasks if o is not s], preemptive) for s in ordered)
    u = utilisation(tasks)
    bound = liu_layland_bound(len(tasks))
    return Analysis(preemptive=preemptive, tasks=results, utilisation=u, liu_layland_bound=bound,
                    liu_layland_holds=u <= bound, schedulable=all(r.schedulable for r in results))


def compare(analysis: Analysis, stats: KernelStats) -> AnalysisReport:
    """Put each analysed task's predicted WCRT next to the largest response time the run observed."""
    rows = []
    by_name = {t.name: t for t in stats.tasks}
    for a in analysis.tasks:
        s = by_name.get(a.name)
        observed = s.response.max_us if s is not None and s.response is not None else None
        holds = None if a.wcrt_us is None or observed is None else observed <= a.wcrt_us
        rows.append(ComparedTask(name=a.name, predicted_wcrt_us=a.wcrt_us, observed_max_us=observed,
                                 jobs=0 if s is None else s.jobs,
                                 deadline_misses=0 if s is None else s.deadline_misses, bound_holds=holds))
    return AnalysisReport(analysis=analysis, rows=tuple(rows))
