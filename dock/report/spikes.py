"""The Spike budget section: what each RL step cost on the coprocessor, as distributions against the budget.

Per RL step, from the wheelchair's telemetry (the session's ``--state-dir`` or the dock's store): time steps
run, total spikes, modelled latency and energy per inference (the chip profile's model, recorded by the
firmware); spikes per hidden layer and synaptic operations (Σ spikes × fan-out) from
:func:`dock.report.replay.replay` when the image is at hand (checked against the recorded totals); and the
margin left in the stepper's delay for the inference:

    margin = interval_us − response_us

where ``interval_us`` is the delay the command gave the stepper (KENV: the actor's delay d_t; DENV: the
step interval within the control period) and ``response_us`` the time from the observation (KENV) or the
release (DENV) to the command sent, the inference included. A negative margin is a step the stepper started
late (the summary's ``late_pulses`` counts those the plant saw). The sensor settling time before the
observation is not in the telemetry, so it is not subtracted.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dock.spttq.budget import Budget, Metric, Statistic
from dock.report.document import Absent, Paragraph, Section, Table, fmt
from dock.report.figures import distribution, new_figure, save
from dock.report.replay import Replay, replay
from dock.report.sources import Telemetry, finite

#: (telemetry field, axis label, budget metric or None)
FIELDS = (("time_steps", "time steps per RL step", None),
          ("spikes", "spikes per RL step (all layers and time steps)", Metric.SPIKES_PER_RL_STEP),
          ("latency_us", "modelled latency per inference (µs)", Metric.LATENCY_US),
          ("energy_uj", "modelled energy per inference (µJ)", Metric.ENERGY_UJ))


def limits_of(budget: Budget | None, metric: Metric | None) -> dict[str, float]:
    """The budget's limits on ``metric`` by statistic name (``{}`` without a budget or limit)."""
    if budget is None or metric is None:
        return {}
    return {stat.value: v for (m, stat), v in budget.limits.items() if m is metric and stat in (Statistic.MEAN, Statistic.MAX)}


def _row(name: str, v: np.ndarray, lim: dict[str, float]) -> tuple[str, ...]:
    return (name, str(v.size), fmt(float(v.mean())), fmt(float(np.percentile(v, 50))), fmt(float(np.percentile(v, 99))),
            fmt(float(v.max())), fmt(lim.get("mean")), fmt(lim.get("max")))


def _one(tel: Telemetry, budget: Budget | None, out: Path, stem: str, sec: Section) -> None:
    recs = tel.records
    fig, axes = new_figure(2, 2, width=4.6, height=3.2)
    rows = []
    for ax, (key, label, metric) in zip(axes, FIELDS):
        v = np.asarray(finite([r.get(key) for r in recs]))
        if v.size == 0:
            ax.set_axis_off()
            continue
        lim = limits_of(budget, metric)
        distribution(ax, v, label, lim)
        rows.append(_row(label, v, lim))
    sec.add(save(fig, out, f"{stem}-distributions", "Per-RL-step cost distributions",
                 f"{len(recs)} RL steps from {tel.label}. Black: mean; red: the budget's limit on the mean (dashed) "
                 "and on the maximum (dotted), where the budget sets one."))

    rp = tel.replayed
    if rp is None:
        rp = replay(recs, tel.image) if tel.image is not None else Replay(None, None, tel.image_note or (
            "the inputs hold no image file for these records, so they cannot be replayed"))
        tel.replayed = rp
    if rp.spikes_per_layer is not None:
        n = rp.spikes_per_layer.shape[1]
        fig, axes = new_figure(1, 2, width=4.6, height=3.2)
        axes[0].boxplot([rp.spikes_per_layer[:, i] for i in range(n)], tick_labels=[f"layer {i + 1}" for i in range(n)])
        axes[0].set_ylabel("spikes per RL step")
        axes[0].set_title("spikes per hidden layer")
        distribution(axes[1], rp.synops, "synaptic operations per RL step")
        sec.add(save(fig, out, f"{stem}-layers", "Spikes per layer and synaptic operations",
                     "Replayed on the emulator from the recorded observations with the image that ran; every RL "
                     "step's total spikes and time steps equal the recorded ones."))
        for i in range(n):
            rows.append(_row(f"spikes in hidden layer {i + 1}", rp.spikes_per_layer[:, i].astype(float), {}))
        rows.append(_row("synaptic operations per RL step", rp.synops.astype(float), {}))
    else:
        sec.add(Absent(f"Spikes per layer and synaptic operations: not recorded by the wheelchair telemetry, and {rp.reason}."))

    margin = np.asarray([r["command"][1] - r["response_us"] for r in recs
                         if isinstance(r.get("command"), list) and len(r["command"]) == 2
                         and isinstance(r.get("response_us"), (int, float)) and r["command"][0] != 0])
    if margin.size:
        fig, (ax,) = new_figure()
        distribution(ax, margin, "margin left in the stepper's delay (µs) = interval − response", colour="tab:green",
                     refs={"zero margin": 0.0})
        sec.add(save(fig, out, f"{stem}-margin", "Margin in the stepper's delay for the inference",
                     f"Per RL step that moved the stepper ({margin.size}); red: zero margin, below which the step starts late."))
        rows.append(_row("margin in the stepper delay (µs)", margin.astype(float), {}))
        neg = int((margin < 0).sum())
        sec.add(Paragraph(f"Smallest margin {margin.min():.0f} µs; {neg} of {margin.size} RL steps had none left."))
    sec.add(Table(("per RL step", "n", "mean", "median", "p99", "max", "budget mean", "budget max"), tuple(rows),
                  "Distributions over every recorded RL step (the first of a repetition, which runs all T time steps, "
                  "included), against the budget where one is given."))


def sweep_table(rows: list[dict], chosen: dict | None) -> Table:
    """The optimiser's per-cut-off figures: the paper's Table II (return, length, spikes, time steps, synaptic
    operations, latency and energy per inference), the chosen row marked."""
    out = []
    for r in rows:
        mark = "◀ chosen" if chosen and r.get("neuron") == chosen.get("neuron") and r.get("cutoff") == chosen.get("cutoff") else ""
        layers = " / ".join(fmt(r[k], ".0f") for k in sorted(r) if k.startswith("spikes_layer_") and r[k] is not None)
        out.append((str(r.get("neuron")), str(r.get("cutoff")), f"{fmt(r.get('mean_return'), '.1f')} ± {fmt(r.get('std_return'), '.1f')}",
                    fmt(r.get("mean_length"), ".0f"), fmt(r.get("spikes_per_rl_step"), ".1f"), layers,
                    fmt(r.get("time_steps_per_episode"), ".0f"), fmt(r.get("synops_per_rl_step"), ".0f"),
                    fmt(r.get("latency_us"), ".2f"), fmt(r.get("energy_uj"), ".4f"), mark))
    return Table(("neuron", "k", "return", "length", "spikes/RL step", "per layer", "time steps/episode",
                  "synops/RL step", "latency µs", "energy µJ", ""), tuple(out),
                 "Table II: every (neuron, cut-off) of the sweep; the baseline is Leaky at k = T.")


def spike_section(telemetry: list[Telemetry], sweeps: list, budget: Budget | None, out: Path) -> Section:
    """The Spike budget section for every telemetry set, and the sweeps' per-cut-off costs."""
    sec = Section("Spike budget")
    if not telemetry:
        sec.add(Absent("No per-RL-step telemetry among the inputs (a wheelchair --state-dir or the dock's store), "
                       "so no per-step distributions are reported."))
    for i, tel in enumerate(telemetry):
        _one(tel, budget, out, f"spikes{i + 1}", sec.sub(tel.label))
    for s in sweeps:
        sub = sec.sub(f"{s.label}: cost per cut-off")
        sub.add(sweep_table(s.data["rows"], (s.data.get("choice") or {}).get("chosen")))
    return sec
