"""The report as a check: every measured figure that a budget file (:mod:`dock.spttq.budget`) bounds, per input.

Measured figures (:func:`measurements`), each keyed by (metric, statistic) as the budget is:

* a wheelchair session (its summary): spikes per RL step, latency and energy per inference (mean and max over
  the session's RL steps, as the firmware recorded them), the control loop's deadline misses (total) and the
  bus load (the session's; mean and max over one session are the same figure);
* telemetry no summary claims (a session of a state dir or store device, :mod:`dock.report.sessions`):
  spikes, latency, energy, mean and max over its records;
* a sweep: the chosen row's spikes, latency and energy (mean and max over its evaluation's RL steps).

:func:`check` returns the over-budget figures as :class:`Finding` rows (source, figure, measured, budget) and
the limits no input measured; the report exits 1 when there is any finding.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dock.report.document import fmt
from dock.spttq.budget import Budget, Limit, Metric, Statistic
from dock.report.sources import Source, SourceKind, Telemetry, finite

MEAN, MAX, TOTAL = Statistic.MEAN, Statistic.MAX, Statistic.TOTAL
_SUMMARY = {Metric.SPIKES_PER_RL_STEP: "spikes_per_rl_step", Metric.LATENCY_US: "latency_us",
            Metric.ENERGY_UJ: "energy_uj_per_inference"}
_TELEMETRY = {Metric.SPIKES_PER_RL_STEP: "spikes", Metric.LATENCY_US: "latency_us", Metric.ENERGY_UJ: "energy_uj"}
_SWEEP = {(Metric.SPIKES_PER_RL_STEP, MEAN): "spikes_per_rl_step", (Metric.SPIKES_PER_RL_STEP, MAX): "spikes_per_rl_step_max",
          (Metric.LATENCY_US, MEAN): "latency_us", (Metric.LATENCY_US, MAX): "latency_max_us",
          (Metric.ENERGY_UJ, MEAN): "energy_uj", (Metric.ENERGY_UJ, MAX): "energy_max_uj"}


#: the report's one unit for the bus load: a percentage of the bit rate, as the Timing section and the
#: wheelchair's summary print it (a budget file writes it as a fraction, 0.6 = 60 %; converted only for display)
BUS_LOAD_UNIT = "% of the bit rate"


def shown(metric: Metric, value: float) -> str:
    """A measured or budgeted figure as the report prints it, in :func:`shown_unit`."""
    return f"{100 * value:.2f}" if metric is Metric.BUS_LOAD else fmt(value)


def shown_unit(metric: Metric) -> str:
    return BUS_LOAD_UNIT if metric is Metric.BUS_LOAD else metric.unit


@dataclass(frozen=True)
class Finding:
    """One figure over its budget."""

    source: str
    metric: Metric
    statistic: Statistic
    measured: float
    limit: float

    @property
    def figure(self) -> str:
        return f"{self.metric.value} ({self.statistic.value})"

    def as_dict(self) -> dict[str, Any]:
        return {"source": self.source, "metric": self.metric.value, "statistic": self.statistic.value,
                "measured": self.measured, "budget": self.limit, "unit": self.metric.unit}


def _from_summary(s: dict[str, Any]) -> dict[Limit, float]:
    out: dict[Limit, float] = {}
    cop = s.get("coprocessor", {})
    for metric, key in _SUMMARY.items():
        st = cop.get(key)
        if st:
            out[(metric, MEAN)], out[(metric, MAX)] = float(st["mean"]), float(st["max"])
    out[(Metric.DEADLINE_MISSES, TOTAL)] = float(s["control"]["deadline_misses"])
    load = float(s["bus"]["load"])
    out[(Metric.BUS_LOAD, MEAN)] = out[(Metric.BUS_LOAD, MAX)] = load
    return out


def _from_records(records: list[dict[str, Any]]) -> dict[Limit, float]:
    out: dict[Limit, float] = {}
    for metric, key in _TELEMETRY.items():
        v = finite([r.get(key) for r in records])
        if v:
            out[(metric, MEAN)], out[(metric, MAX)] = float(np.mean(v)), float(np.max(v))
    return out


def _from_sweep(src: Source) -> dict[Limit, float]:
    chosen = (src.data.get("choice") or {}).get("chosen")
    if not chosen:
        return {}
    return {key: float(chosen[col]) for key, col in _SWEEP.items() if isinstance(chosen.get(col), (int, float))}


def measurements(sources: list[Source], loose: list[Telemetry]) -> dict[str, dict[Limit, float]]:
    """Measured figures per input label (see the module docstring)."""
    out: dict[str, dict[Limit, float]] = {}
    for s in sources:
        if s.kind is SourceKind.WHEELCHAIR_SUMMARY:
            out[s.label] = _from_summary(s.data["summary"])
        elif s.kind is SourceKind.SWEEP and _from_sweep(s):
            out[s.label] = _from_sweep(s)
    for tel in loose:
        m = _from_records(tel.records)
        if m:
            out[tel.label] = m
    return out


def check(budget: Budget, measured: dict[str, dict[Limit, float]]) -> tuple[list[Finding], list[Limit]]:
    """Over-budget figures (every input checked against every limit it measures), and the limits no input measured."""
    findings = [Finding(label, v.metric, v.statistic, v.value, v.limit)
                for label, m in measured.items() for v in budget.violations(m)]
    seen = {k for m in measured.values() for k in m}
    return findings, [k for k in budget.limits if k not in seen]
