"""SPTTQ's choice: the figures of one sweep row, and the rules that pick the cut-off τ and the neuron.

A sweep (:mod:`dock.spttq.sweep`) evaluates a trained spiking actor at every cut-off k = T..1 with Leaky and with
SLeaky neurons over the same episodes; each (neuron, k) is a :class:`SweepRow`. The baseline is the Leaky row
at k = T: its mean return r_b. The return threshold is

    r_min = r_b − (1 − δ)·|r_b|          (= δ·r_b for r_b ≥ 0; for a negative r_b, δ·r_b would demand *more*
                                          than the baseline, so the tolerance is taken on |r_b|)

Each rule maps one neuron's curve to a cut-off (or none):

* ``smallest`` (default): the smallest k whose mean return ≥ r_min (Algorithm 3's intent; ARCHITECTURE.md,
  "Known ambiguities": the paper's loop breaks at the first failing k and returns *that* k; we return the
  smallest k that still meets the threshold). If the passing ks are not contiguous from T, the choice says so
  (``contiguous: false``): a pass below a failure is more likely noise.
* ``plateau``: the end of the reward curve's plateau. Walking down from T, k stays on the plateau while its mean
  return is not significantly below the full-T return of the same neuron,
  R(k) ≥ R(T) − z·√(SE(T)² + SE(k)²) with SE = std/√episodes (z = 2 by default); τ is the last k before the
  first significant drop.
* ``variance``: the decoded output's variance across time steps. For each RL step of the full-T run, the
  variance of the decoded action (in units of the action half-range) over time steps k..T, averaged over
  action dimensions and RL steps, is V(k) (V(T) = 0). Walking down from T, τ is the last k with
  V(k) ≤ the limit, i.e. the earliest time step after which the output has (on average) settled.
* ``budget`` (``--budget FILE``): among all rows whose return ≥ r_min, the one with the best mean return that
  meets every limit of the budget (:mod:`dock.spttq.budget`); ties go to fewer time steps, then fewer spikes.

Early-exit rows (``exit_eps``/``exit_m`` set; :mod:`dock.spttq.early_exit`) take no part in these rules or in the
baseline: their (ε, m) is chosen by :func:`dock.spttq.early_exit.choose_early_exit` beside the τ choice.

Neuron: a rule gives a k for each neuron; the chosen row is the one with fewer total time steps per episode
(smaller k), then fewer spikes per RL step, then SLeaky (the deployed neuron of the paper). For the trained
actors of the paper SLeaky wins; where carrying the membrane hurts, the choice falls to Leaky and says so.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from dock.spttq.budget import Budget, Limit, Metric, Statistic
from dock.train.snn import NeuronKind

DEFAULT_DELTA = 0.98
DEFAULT_PLATEAU_Z = 2.0
DEFAULT_VARIANCE_LIMIT = 1e-3


class Rule(enum.Enum):
    """How τ is chosen (module docstring). ``BUDGET`` is selected by giving a budget file."""

    SMALLEST = "smallest"
    PLATEAU = "plateau"
    VARIANCE = "variance"
    BUDGET = "budget"


class ChoiceError(ValueError):
    """No row satisfies the rule (a budget nothing meets, a sweep without its Leaky k = T baseline)."""


@dataclass(frozen=True)
class SweepRow:
    """One (neuron, cut-off) of a sweep, over ``episodes`` episodes. Means run over episodes (returns, lengths,
    per-episode totals) or over every RL step of every episode (per-RL-step and per-inference figures; the
    first RL step of an episode runs all T time steps, later ones k). Latency and energy are the chip
    profile's model per inference. ``output_variance`` is V(k) (module docstring), NaN where the run gave no
    per-time-step outputs (int8 sweeps)."""

    neuron: NeuronKind
    cutoff: int
    T: int
    source: str
    episodes: int
    mean_return: float
    std_return: float
    mean_length: float
    std_length: float
    spikes_per_rl_step: float
    spikes_per_rl_step_max: float
    spikes_per_layer: tuple[float, ...]
    spikes_per_time_step: float
    time_steps_per_rl_step: float
    time_steps_per_episode: float
    synops_per_rl_step: float
    latency_us: float
    latency_max_us: float
    energy_uj: float
    energy_max_uj: float
    energy_per_episode_uj: float
    output_variance: float = math.nan
    returns: tuple[float, ...] = field(default=(), repr=False)
    #: an early-exit row (:mod:`dock.spttq.early_exit`): its ε and m, ``cutoff`` the bound τ; None for a fixed cut-off
    exit_eps: float | None = None
    exit_m: int | None = None

    @property
    def stderr_return(self) -> float:
        return self.std_return / math.sqrt(self.episodes) if self.episodes > 0 else math.nan

    def measured(self) -> dict[Limit, float]:
        """The figures a budget checks (:data:`dock.spttq.budget.OPTIMIZER_METRICS`)."""
        return {
            (Metric.SPIKES_PER_RL_STEP, Statistic.MEAN): self.spikes_per_rl_step,
            (Metric.SPIKES_PER_RL_STEP, Statistic.MAX): self.spikes_per_rl_step_max,
            (Metric.LATENCY_US, Statistic.MEAN): self.latency_us,
            (Metric.LATENCY_US, Statistic.MAX): self.latency_max_us,
            (Metric.ENERGY_UJ, Statistic.MEAN): self.energy_uj,
            (Metric.ENERGY_UJ, Statistic.MAX): self.energy_max_uj,
        }

    def as_dict(self) -> dict[str, Any]:
        """Flat, JSON-able: the neuron as its name, per-layer spikes as ``spikes_layer_i``, no per-episode list."""
        d = asdict(self)
        d.pop("returns")
        d["neuron"] = self.neuron.value
        layers = d.pop("spikes_per_layer")
        for i, s in enumerate(layers):
            d[f"spikes_layer_{i}"] = s
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in d.items()}


@dataclass(frozen=True)
class Choice:
    """What a rule picked: the row (``neuron``, ``tau`` = its cut-off), and how."""

    rule: Rule
    row: SweepRow
    delta: float
    baseline_return: float
    threshold: float
    per_neuron: dict[NeuronKind, int | None]
    meets_delta: bool
    contiguous: bool
    notes: tuple[str, ...] = ()

    @property
    def neuron(self) -> NeuronKind:
        return self.row.neuron

    @property
    def tau(self) -> int:
        return self.row.cutoff


def return_threshold(baseline: float, delta: float) -> float:
    """r_min = r_b − (1 − δ)·|r_b| (module docstring)."""
    return baseline - (1.0 - delta) * abs(baseline)


def fixed_rows(rows: Sequence[SweepRow]) -> list[SweepRow]:
    """The fixed-cut-off rows (the τ rules' curves): early-exit rows left out."""
    return [r for r in rows if r.exit_m is None]


def baseline_row(rows: Sequence[SweepRow]) -> SweepRow:
    """The Leaky row at k = T: the trained network as trained."""
    for row in fixed_rows(rows):
        if row.neuron is NeuronKind.LEAKY and row.cutoff == row.T:
            return row
    raise ChoiceError("the sweep has no Leaky row at k = T: the baseline return r_b cannot be measured")


def _curve(rows: Sequence[SweepRow], neuron: NeuronKind) -> list[SweepRow]:
    """One neuron's fixed-cut-off rows, k descending."""
    return sorted((r for r in fixed_rows(rows) if r.neuron is neuron), key=lambda r: -r.cutoff)


def smallest_cutoff(curve: Sequence[SweepRow], threshold: float) -> int | None:
    """The smallest k whose mean return ≥ ``threshold`` (None when no k does)."""
    passing = [r.cutoff for r in curve if r.mean_return >= threshold]
    return min(passing) if passing else None


def is_contiguous(curve: Sequence[SweepRow], threshold: float, k: int) -> bool:
    """Whether every evaluated cut-off from k up to T meets ``threshold``."""
    return all(r.mean_return >= threshold for r in curve if r.cutoff >= k)


def plateau_cutoff(curve: Sequence[SweepRow], z: float = DEFAULT_PLATEAU_Z) -> int | None:
    """The last k before the reward curve first drops significantly below its k = T value (module docstring)."""
    rows = sorted(curve, key=lambda r: -r.cutoff)
    if not rows or rows[0].cutoff != rows[0].T:
        return None
    ref = rows[0]
    last = ref.cutoff
    for row in rows[1:]:
        band = z * math.sqrt(ref.stderr_return**2 + row.stderr_return**2)
        if row.mean_return < ref.mean_return - band:
            break
        last = row.cutoff
    return last


def variance_cutoff(curve: Sequence[SweepRow], limit: float = DEFAULT_VARIANCE_LIMIT) -> int | None:
    """The last k (walking down from T) whose output variance V(k) ≤ ``limit``; None without V (NaN at T)."""
    rows = sorted(curve, key=lambda r: -r.cutoff)
    if not rows or math.isnan(rows[0].output_variance):
        return None
    last = None
    for row in rows:
        if math.isnan(row.output_variance) or row.output_variance > limit:
            break
        last = row.cutoff
    return last


def _preference(row: SweepRow) -> tuple[float, float, int]:
    """Sort key among candidates of equal merit: fewer time steps, fewer spikes, SLeaky first."""
    return (row.time_steps_per_episode, row.spikes_per_rl_step, 0 if row.neuron is NeuronKind.SLEAKY else 1)


def choose(
    rows: Sequence[SweepRow],
    rule: Rule,
    delta: float = DEFAULT_DELTA,
    *,
    plateau_z: float = DEFAULT_PLATEAU_Z,
    variance_limit: float = DEFAULT_VARIANCE_LIMIT,
    budget: Budget | None = None,
) -> Choice:
    """Apply ``rule`` to a sweep's rows (module docstring). :class:`ChoiceError` when nothing qualifies."""
    if not 0.0 < delta <= 1.0:
        raise ChoiceError(f"delta {delta} is outside (0, 1]")
    base = baseline_row(rows)
    thr = return_threshold(base.mean_return, delta)
    notes: list[str] = []
    if rule is Rule.BUDGET:
        if budget is None:
            raise ChoiceError("the budget rule needs a budget file (--budget FILE.yaml)")
        return _choose_budget(rows, budget, delta, base, thr)
    per_neuron: dict[NeuronKind, int | None] = {}
    pick: Callable[[Sequence[SweepRow]], int | None]
    if rule is Rule.SMALLEST:
        pick = lambda c: smallest_cutoff(c, thr)  # noqa: E731
    elif rule is Rule.PLATEAU:
        pick = lambda c: plateau_cutoff(c, plateau_z)  # noqa: E731
    elif rule is Rule.VARIANCE:
        pick = lambda c: variance_cutoff(c, variance_limit)  # noqa: E731
    else:  # pragma: no cover - exhaustive enum
        raise ChoiceError(f"unknown rule {rule!r}")
    candidates = []
    for neuron in NeuronKind:
        curve = _curve(rows, neuron)
        k = pick(curve) if curve else None
        per_neuron[neuron] = k
        if k is not None:
            candidates.append(next(r for r in curve if r.cutoff == k))
    if not candidates:
        what = "no row has per-time-step outputs (int8 sweeps have none)" if rule is Rule.VARIANCE else "no cut-off qualifies"
        raise ChoiceError(f"rule {rule.value}: {what}")
    row = min(candidates, key=_preference)
    if per_neuron.get(NeuronKind.SLEAKY) is None:
        notes.append(f"SLeaky has no cut-off under rule {rule.value}; the choice is Leaky")
    meets = row.mean_return >= thr
    if not meets:
        notes.append(f"the chosen row's return {row.mean_return:.4g} is below δ·r_b = {thr:.4g}")
    contiguous = is_contiguous(_curve(rows, row.neuron), thr, row.cutoff)
    if rule is Rule.SMALLEST and not contiguous:
        notes.append(f"a larger cut-off than {row.cutoff} fails δ·r_b for {row.neuron.value}: "
                     "the pass may be noise; consider more episodes")
    return Choice(rule, row, delta, base.mean_return, thr, per_neuron, meets, contiguous, tuple(notes))


def _choose_budget(rows: Sequence[SweepRow], budget: Budget, delta: float, base: SweepRow, thr: float) -> Choice:
    within = [r for r in fixed_rows(rows) if r.mean_return >= thr]
    ok = [r for r in within if not budget.violations(r.measured())]
    if not ok:
        closest = min(within, key=lambda r: len(budget.violations(r.measured())), default=None)
        detail = ""
        if closest is not None:
            detail = (f"; closest: {closest.neuron.value} k={closest.cutoff}: "
                      + "; ".join(str(v) for v in budget.violations(closest.measured())))
        raise ChoiceError(f"no cut-off with return ≥ δ·r_b = {thr:.4g} meets the budget {budget.source}{detail}")
    best = max(r.mean_return for r in ok)
    row = min((r for r in ok if r.mean_return == best), key=_preference)
    per_neuron: dict[NeuronKind, int | None] = {}
    for neuron in NeuronKind:
        mine = [r for r in ok if r.neuron is neuron]
        per_neuron[neuron] = max(mine, key=lambda r: (r.mean_return, -r.cutoff)).cutoff if mine else None
    notes = tuple(f"budget limit {m.value} {s.value} not measured by the sweep" for m, s in budget.unchecked(row.measured()))
    contiguous = is_contiguous(_curve(rows, row.neuron), thr, row.cutoff)
    return Choice(Rule.BUDGET, row, delta, base.mean_return, thr, per_neuron, True, contiguous, notes)


def choice_document(choice: Choice, rows: Sequence[SweepRow], extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The ``choice.json`` document: ``tau``, ``neuron``, ``delta``, ``rule``, ``rows`` (every sweep row), the
    chosen row's figures under ``chosen``, and how the choice was made."""
    doc: dict[str, Any] = {
        "tau": choice.tau,
        "neuron": choice.neuron.value,
        "delta": choice.delta,
        "rule": choice.rule.value,
        "T": choice.row.T,
        "baseline_return": choice.baseline_return,
        "threshold": choice.threshold,
        "meets_delta": choice.meets_delta,
        "contiguous": choice.contiguous,
        "per_neuron": {n.value: k for n, k in choice.per_neuron.items()},
        "notes": list(choice.notes),
        "chosen": choice.row.as_dict(),
    }
    doc.update(extra or {})
    doc["rows"] = [r.as_dict() for r in rows]
    return doc
