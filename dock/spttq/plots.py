"""PNG figures of an SPTTQ sweep (the paper's "Inference Behaviour" and "Post Training Tweaks" figures).

Written into the sweep's output folder (``RUN_DIR/spttq/``) by ``neurehab optimize``:

* ``infRew.png`` — mean episode return ± std against the cut-off k, Leaky and SLeaky, with r_b and δ·r_b
  (the paper's infRew; kenvInfRew / denvInfRew for those environments), the chosen row circled; early-exit
  rows (``--early-exit``) as open triangles at the mean time steps per RL step they ran;
* ``infStep.png`` — mean episode length ± std against k (infStep, kenvInfStep, denvInfStep);
* ``avgSpikes.png`` — mean spikes of the whole network at each time step of an RL step (after the first),
  for Leaky and SLeaky at k = T and at the chosen τ (avgSpikes);
* ``histogram.png`` — stable points of full-T RL steps, Leaky against SLeaky (histogram; torch sweeps);
* ``lines.png`` / ``derivative.png`` — the decoded output (action dimension 0) over the time steps of sample
  stable and unstable RL steps of the Leaky k = T run, stable points circled, and its step-to-step change
  (lines, derivative; torch sweeps);
* ``cost.png`` — spikes per RL step, modelled latency and energy per inference against k.

matplotlib is optional (``pip install 'neurehab[plots]'``): without it :func:`write_plots` raises
:class:`PlotsUnavailable`, whose message says so, and the sweep's CSV and JSON are written regardless.
Figures are drawn with matplotlib's object API on the Agg canvas (no pyplot, no global backend switch).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dock.spttq.rules import Choice, SweepRow
from dock.train.snn import NeuronKind

#: how many stable and unstable sample RL steps ``lines.png`` draws
SAMPLE_LINES = 5
_COLOURS = {NeuronKind.LEAKY: "tab:orange", NeuronKind.SLEAKY: "tab:blue"}


class PlotsUnavailable(RuntimeError):
    """matplotlib is not installed."""


def _figure(ncols: int = 1, width: float = 6.4, height: float = 4.0):
    try:  # lazy: matplotlib is an optional extra ('plots'); without it the sweep writes its CSV and JSON only
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise PlotsUnavailable("matplotlib is not installed, so no PNG figures were drawn "
                               "(pip install 'neurehab[plots]'); the CSV and JSON files are complete") from None
    fig = Figure(figsize=(width * ncols, height), layout="constrained")
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(1, ncols, i + 1) for i in range(ncols)]
    return fig, axes


def _curve(rows: Sequence[SweepRow], neuron: NeuronKind) -> list[SweepRow]:
    return sorted((r for r in rows if r.neuron is neuron and r.exit_m is None), key=lambda r: r.cutoff)


def _exits(rows: Sequence[SweepRow], neuron: NeuronKind) -> list[SweepRow]:
    return [r for r in rows if r.neuron is neuron and r.exit_m is not None]


def _save(fig, path: Path, written: list[Path]) -> None:
    fig.savefig(path, dpi=110)
    written.append(path)


def write_plots(out_dir: Path, rows: Sequence[SweepRow], choice: Choice | None, behaviour: dict[str, Any],
                title: str = "", *, ann: dict[str, float] | None = None, avg_tau: int | None = None) -> list[Path]:
    """Draw the figures of the module docstring into ``out_dir``; returns the files written.

    ``ann``: an ANN actor's ``mean_return``/``std_return``/``mean_length``/``std_length`` on the same episodes,
    drawn as a flat line (band ± std) on infRew/infStep; ``avg_tau``: the cut-off avgSpikes shows beside T
    (default the choice's τ)."""
    out_dir = Path(out_dir)
    written: list[Path] = []
    neurons = [n for n in NeuronKind if any(r.neuron is n for r in rows)]

    for name, attr, std, label in (("infRew", "mean_return", "std_return", "episode return"),
                                   ("infStep", "mean_length", "std_length", "episode length (RL steps)")):
        fig, (ax,) = _figure()
        for n in neurons:
            c = _curve(rows, n)
            ax.errorbar([r.cutoff for r in c], [getattr(r, attr) for r in c], yerr=[getattr(r, std) for r in c],
                        marker="o", ms=3, capsize=2, color=_COLOURS[n], label=n.value)
            x = _exits(rows, n)
            if x:  # an early-exit row sits at the mean time steps per RL step it ran
                ax.plot([r.time_steps_per_rl_step for r in x], [getattr(r, attr) for r in x], "^", ms=5,
                        color=_COLOURS[n], mfc="none", label=f"{n.value} early exit (ε, m grid)")
        if ann is not None:
            mean_a, std_a = ann["mean_return" if attr == "mean_return" else "mean_length"], \
                ann["std_return" if attr == "mean_return" else "std_length"]
            ax.axhline(mean_a, color="tab:green", lw=1.2, label="ANN (ASAC), no time steps")
            ax.axhspan(mean_a - std_a, mean_a + std_a, color="tab:green", alpha=0.12, lw=0)
        if choice is not None:
            ax.plot([choice.tau], [getattr(choice.row, attr)], "o", ms=12, mfc="none", mec="k",
                    label=f"chosen: {choice.neuron.value} τ={choice.tau}")
            if attr == "mean_return":
                ax.axhline(choice.baseline_return, color="grey", ls="--", lw=1, label="r_b (Leaky, k = T)")
                ax.axhline(choice.threshold, color="grey", ls=":", lw=1, label=f"δ·r_b (δ = {choice.delta})")
        ax.set_xlabel("SPTTQ cut-off k (time steps per RL step)")
        ax.set_ylabel(label)
        ax.set_title(f"{title} {label} against cut-off".strip())
        ax.legend(fontsize=8)
        _save(fig, out_dir / f"{name}.png", written)

    profiles = behaviour.get("spikes_per_time_step", {})
    T = int(behaviour.get("T", max(r.T for r in rows)))
    tau = avg_tau if avg_tau is not None else (choice.tau if choice is not None else T)
    fig, (ax,) = _figure()
    for n in neurons:
        for k, ls in ((T, "-"), (tau, "--")) if tau != T else ((T, "-"),):
            prof = profiles.get(n.value, {}).get(str(k), {})
            later = prof.get("later") or prof.get("first") or []
            if later:
                ax.plot(np.arange(1, len(later) + 1), later, ls, marker=".", color=_COLOURS[n], label=f"{n.value} k={k}")
    ax.set_xlabel("time step within an RL step")
    ax.set_ylabel("spikes (all layers), mean over RL steps")
    ax.set_title(f"{title} spikes per time step".strip())
    ax.legend(fontsize=8)
    _save(fig, out_dir / "avgSpikes.png", written)

    stable = behaviour.get("stable_points", {})
    if stable:
        fig, (ax,) = _figure()
        width = 0.4
        for i, n in enumerate(neurons):
            s = stable.get(n.value)
            if not s:
                continue
            hist = np.asarray(s["histogram"], float)
            x = np.arange(1, hist.size + 1) + (i - 0.5) * width
            ax.bar(x, hist / max(hist.sum(), 1), width=width, color=_COLOURS[n],
                   label=f"{n.value} (mean {s['mean']:.1f})")
        ax.set_xlabel(f"stable point (first time step within ε = {behaviour.get('stable_eps')} of the final output)")
        ax.set_ylabel("fraction of RL steps")
        ax.set_title(f"{title} stable points at k = T".strip())
        ax.legend(fontsize=8)
        _save(fig, out_dir / "histogram.png", written)

        sample = stable.get(NeuronKind.LEAKY.value) or next(iter(stable.values()))
        lines = np.asarray(sample.get("samples", []), float)
        points = np.asarray(sample.get("sample_stable_points", []), int)
        if lines.size:
            t = np.arange(1, lines.shape[1] + 1)
            picks = [(np.flatnonzero(points < lines.shape[1])[:SAMPLE_LINES], "stable", "-"),
                     (np.flatnonzero(points >= lines.shape[1])[:SAMPLE_LINES], "unstable", "--")]
            fig, (ax,) = _figure()
            fig_d, (ax_d,) = _figure()
            for idx, kind, ls in picks:
                colour = "tab:green" if kind == "stable" else "tab:red"
                for j, row in enumerate(idx):
                    lab = kind if j == 0 else None
                    ax.plot(t, lines[row], ls, lw=1, color=colour, label=lab)
                    ax_d.plot(t[1:], np.diff(lines[row]), ls, lw=1, color=colour, label=lab)
                    if kind == "stable":
                        p = points[row]
                        ax.plot([p], [lines[row][p - 1]], "o", mfc="none", mec="k")
            ax.set_xlabel("time step")
            ax.set_ylabel("decoded action (env units)")
            ax.set_title(f"{title} stable and unstable RL steps".strip())
            ax.legend(fontsize=8)
            ax_d.set_xlabel("time step")
            ax_d.set_ylabel("change of the decoded action per time step")
            ax_d.set_title(f"{title} derivative of the decoded output".strip())
            ax_d.legend(fontsize=8)
            _save(fig, out_dir / "lines.png", written)
            _save(fig_d, out_dir / "derivative.png", written)

    fig, axes = _figure(ncols=3, width=4.2)
    for ax, attr, label in zip(axes, ("spikes_per_rl_step", "latency_us", "energy_uj"),
                               ("spikes per RL step", "latency per inference (µs)", "energy per inference (µJ)")):
        for n in neurons:
            c = _curve(rows, n)
            ax.plot([r.cutoff for r in c], [getattr(r, attr) for r in c], marker="o", ms=3, color=_COLOURS[n], label=n.value)
        ax.set_xlabel("cut-off k")
        ax.set_ylabel(label)
        ax.legend(fontsize=8)
    _save(fig, out_dir / "cost.png", written)
    return written
