"""Budget files: the limits one deployment of a spiking actor must stay within (format version 1).

A budget is a YAML mapping. ``neurehab optimize --budget`` uses it to choose a cut-off; the report command
(``neurehab report --budget``) reads the same file to gate a flash. Every key is optional except ``version``;
unknown keys, bad numbers and unknown statistics are refused with one :class:`BudgetError` line naming them::

    # budget.yaml
    version: 1                       # required: this document describes version 1
    profile: loihi                   # chip profile (built-in name or YAML path) that prices latency and energy
    spikes_per_rl_step: 3000         # a number bounds the metric's default statistic (here: the mean) ...
    latency_us: {mean: 60, max: 120} # ... a mapping bounds the statistics it names
    energy_uj: 2.5
    deadline_misses: 0               # read by the report only (firmware telemetry)
    bus_load: {max: 0.6}             # read by the report only

Metrics (a limit is an upper bound, inclusive: value ≤ limit passes):

================== ==================================================== ========== ==================
key                what                                                 default    statistics allowed
================== ==================================================== ========== ==================
spikes_per_rl_step spikes of one RL step, all layers and time steps     mean       mean, max
latency_us         modelled latency of one inference on the chip, µs    mean       mean, max
energy_uj          modelled energy of one inference on the chip, µJ     mean       mean, max
deadline_misses    control-loop deadlines missed in a run (a count)     total      total
bus_load           CAN bus load, fraction of the bit rate (0..1)        max        mean, max
================== ==================================================== ========== ==================

"mean" and "max" run over every RL step (inference) of every evaluated episode, the first RL step of an episode
(which runs all T time steps) included. Latency and energy are the chip profile's model
(:mod:`neuromorphic_coproc.profiles`) of the counted spikes and updates. ``neurehab optimize`` measures the first
three metrics; it reports the others as not checked. ``neurehab report`` (:mod:`dock.report.budget_check`) checks
every input against every limit it measures: a wheelchair session summary measures all five (over its RL steps;
``bus_load`` is the session's load, so its mean and max are one figure), telemetry without a summary the first
three, a sweep the first three of its chosen row.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from envs.config import ConfigError, read_yaml

BUDGET_VERSION = 1


class BudgetError(ValueError):
    """A budget file is malformed: the message names the key, the value and what is allowed."""


class Statistic(enum.Enum):
    """Which statistic of a metric a limit bounds."""

    MEAN = "mean"
    MAX = "max"
    TOTAL = "total"


class Metric(enum.Enum):
    """A budgeted quantity (see the module docstring's table)."""

    SPIKES_PER_RL_STEP = "spikes_per_rl_step"
    LATENCY_US = "latency_us"
    ENERGY_UJ = "energy_uj"
    DEADLINE_MISSES = "deadline_misses"
    BUS_LOAD = "bus_load"

    @property
    def default_statistic(self) -> Statistic:
        return {Metric.DEADLINE_MISSES: Statistic.TOTAL, Metric.BUS_LOAD: Statistic.MAX}.get(self, Statistic.MEAN)

    @property
    def statistics(self) -> tuple[Statistic, ...]:
        if self is Metric.DEADLINE_MISSES:
            return (Statistic.TOTAL,)
        return (Statistic.MEAN, Statistic.MAX)

    @property
    def unit(self) -> str:
        return {Metric.SPIKES_PER_RL_STEP: "spikes", Metric.LATENCY_US: "µs", Metric.ENERGY_UJ: "µJ",
                Metric.DEADLINE_MISSES: "misses", Metric.BUS_LOAD: "of the bit rate"}[self]


#: what ``neurehab optimize`` measures (the other metrics come from firmware telemetry, for the report)
OPTIMIZER_METRICS = (Metric.SPIKES_PER_RL_STEP, Metric.LATENCY_US, Metric.ENERGY_UJ)

Limit = tuple[Metric, Statistic]


@dataclass(frozen=True)
class Violation:
    """One limit a measurement exceeds."""

    metric: Metric
    statistic: Statistic
    limit: float
    value: float

    def __str__(self) -> str:
        return (f"{self.metric.value} {self.statistic.value} {self.value:.4g} {self.metric.unit} "
                f"> budget {self.limit:.4g}")


@dataclass(frozen=True)
class Budget:
    """A parsed budget file: the limits (metric, statistic) → upper bound, and the profile to price with."""

    limits: dict[Limit, float] = field(default_factory=dict)
    profile: str | None = None
    source: str = "<budget>"
    #: the file it was read from, as given (``source`` is its quoted form, for messages); "" when not from a file
    path: str = ""

    def violations(self, measured: Mapping[Limit, float]) -> list[Violation]:
        """The limits that ``measured`` exceeds (limits without a measurement are not violations; see
        :meth:`unchecked`). NaN measurements count as violations: a figure that could not be computed does not
        meet a budget."""
        out = []
        for key, bound in self.limits.items():
            if key in measured:
                value = float(measured[key])
                if math.isnan(value) or value > bound:
                    out.append(Violation(key[0], key[1], bound, value))
        return out

    def unchecked(self, measured: Mapping[Limit, float]) -> list[Limit]:
        """The limits that ``measured`` has no figure for."""
        return [key for key in self.limits if key not in measured]

    def as_dict(self) -> dict[str, Any]:
        """The budget in its file form (version, profile, metric → {statistic: limit})."""
        doc: dict[str, Any] = {"version": BUDGET_VERSION}
        if self.profile is not None:
            doc["profile"] = self.profile
        for (metric, stat), bound in self.limits.items():
            doc.setdefault(metric.value, {})[stat.value] = bound
        return doc


def _limit_value(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise BudgetError(f"{where} must be a finite number ≥ 0, got {value!r}")
    return float(value)


def budget_from_dict(doc: Any, source: str = "<budget>") -> Budget:
    """Validate a parsed budget document (see the module docstring); :class:`BudgetError` on the first fault."""
    if not isinstance(doc, Mapping):
        what = "is empty" if doc is None else f"holds a {type(doc).__name__}, not a mapping"
        raise BudgetError(f"budget {source} {what}; see 'neurehab optimize --help' for the format")
    if "version" not in doc:
        raise BudgetError(f"budget {source} lacks 'version: {BUDGET_VERSION}'")
    if doc["version"] != BUDGET_VERSION or isinstance(doc["version"], bool):
        raise BudgetError(f"budget {source}: version {doc['version']!r} is not supported; this is version {BUDGET_VERSION}")
    metrics = {m.value: m for m in Metric}
    allowed = ["version", "profile", *metrics]
    limits: dict[Limit, float] = {}
    profile = None
    for key, value in doc.items():
        if key == "version":
            continue
        if key == "profile":
            if not isinstance(value, str) or not value:
                raise BudgetError(f"budget {source}: profile must be a profile name or YAML path, got {value!r}")
            profile = value
            continue
        metric = metrics.get(key)
        if metric is None:
            raise BudgetError(f"budget {source}: unknown key {key!r}; allowed keys: {', '.join(allowed)}")
        if isinstance(value, Mapping):
            if not value:
                raise BudgetError(f"budget {source}: {key} names no statistic; give a number or "
                                  f"{{{', '.join(s.value for s in metric.statistics)}: LIMIT}}")
            for stat_name, bound in value.items():
                stats = {s.value: s for s in metric.statistics}
                if stat_name not in stats:
                    raise BudgetError(f"budget {source}: {key}.{stat_name} is not a statistic of {key}; "
                                      f"allowed: {', '.join(stats)}")
                limits[(metric, stats[stat_name])] = _limit_value(f"budget {source}: {key}.{stat_name}", bound)
        else:
            limits[(metric, metric.default_statistic)] = _limit_value(f"budget {source}: {key}", value)
    if not limits:
        raise BudgetError(f"budget {source} sets no limit; give at least one of {', '.join(metrics)}")
    return Budget(limits=limits, profile=profile, source=source)


def load_budget(path: str | Path) -> Budget:
    """Read and validate a budget file."""
    path = Path(path)
    if not path.is_file():
        raise BudgetError(f"budget file {str(path)!r} does not exist")
    try:
        doc = read_yaml(path)
    except ConfigError as exc:
        raise BudgetError(str(exc).replace("config file", "budget file")) from None
    return replace(budget_from_dict(doc, repr(str(path))), path=str(path))
