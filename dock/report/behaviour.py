"""The Behaviour section: how the arm moved and what the reward made of it.

* Over an exercise on the wheelchair (telemetry): the shoulder angle and the two cuff forces per RL step,
  one line per repetition.
* Over an exercise in simulation (:mod:`dock.report.episode`, the same actor in its env): the paper's
  kenvSimComps / denvSimComps (angle θ beside its target or reference, velocity ω, cuff forces, and for DENV
  the strain |Δθ|) and kenvRewComps / denvRewComps (each reward term ``r_*`` of the env's ``info``, and the
  total), and that repetition as an animation drawn by the env's renderer.
* Training curves from each run's ``metrics.csv`` (episode return and the SAC losses over environment steps).
* The optimiser's figures (the PNGs ``neurehab optimize`` wrote, copied, not redrawn) and Table II.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np

import envs
from dock.report.animation import AnimationUnavailable, write_gif
from dock.report.document import Absent, Figure, Paragraph, Section
from dock.report.episode import Trace, simulate_image, simulate_run
from dock.report.figures import new_figure, save
from dock.report.sources import Source, SourceKind, Telemetry, finite
from dock.report.spikes import sweep_table
from dock.train.layout import ACTOR_FILE, METRICS_FILE
from envs.replay import TERMINAL_TERMS
from neuromorphic_coproc import CoprocError, load_image
from neuromorphic_coproc.image import IMAGE_METADATA_ENV

#: what each sweep PNG shows (dock.spttq.plots' docstring)
SWEEP_FIGURES = {
    "infRew": "mean episode return ± std against the cut-off k, Leaky and SLeaky, with r_b and δ·r_b",
    "infStep": "mean episode length against k",
    "avgSpikes": "spikes of the whole network per time step of an RL step, at k = T and the chosen τ",
    "histogram": "stable points of full-T RL steps, Leaky against SLeaky",
    "lines": "decoded output over the time steps of stable and unstable RL steps",
    "derivative": "step-to-step change of the decoded output",
    "cost": "spikes per RL step, latency and energy per inference against k",
}


def _number(v: object) -> float:
    """A record's value as a float to plot; NaN (a gap) for null, absent or non-numbers."""
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


def _telemetry_figure(tel: Telemetry, out: Path, stem: str) -> object:
    # only the records a chair wrote a repetition and a time for can be placed (a field may be null)
    placed = [r for r in tel.records if isinstance(r.get("repetition", 0), int) and math.isfinite(_number(r.get("t_us")))]
    if not placed:
        return Absent(f"No exercise figure ({tel.label}): no RL-step record names its repetition and time.")
    fig, axes = new_figure(3, 1, width=7.0, height=2.2)
    reps = sorted({int(r.get("repetition", 0)) for r in placed})
    for rep in reps:
        rs = [r for r in placed if int(r.get("repetition", 0)) == rep]
        t = np.asarray([_number(r["t_us"]) for r in rs], float)
        t = (t - t[0]) / 1e6
        for ax, key in zip(axes, ("angle_deg", "force_top_n", "force_bottom_n")):
            ax.plot(t, [_number(r.get(key)) for r in rs], lw=1, label=f"repetition {rep}")
    for ax, lab in zip(axes, ("shoulder angle (°)", "top cuff force (N)", "bottom cuff force (N)")):
        ax.set_ylabel(lab)
    axes[-1].set_xlabel("time since the repetition's first RL step (s)")
    axes[0].legend(fontsize=7)
    return save(fig, out, f"{stem}-exercise", "The exercise on the wheelchair",
                f"Measured per RL step ({tel.label}): angle from the step count, forces as the firmware read them.")


def _session_line(src: Source) -> str:
    """The summary's repetitions, returns and protective stops, in one line."""
    s = src.data["summary"]
    ses = s.get("session") or {}
    reps = ", ".join(f"{r.get('index')}: {r.get('outcome')} after {r.get('rl_steps')} RL steps"
                     + (f", return {r['return']:.1f}" if isinstance(r.get("return"), (int, float)) else "")
                     for r in ses.get("repetitions", []))
    stops = ", ".join(f"{k} × {v}" for k, v in (s.get("stop_causes") or {}).items()) or "none"
    return (f"{src.label}: {ses.get('repetitions_done')} of "
            f"{ses.get('repetitions_target')} repetitions reached the target ({reps or 'none started'}); protective "
            f"stops: {stops}.")


def _time_axis(tr: Trace) -> tuple[np.ndarray, str]:
    if "t" in tr.info:
        return tr.info["t"], "exercise time (s)"
    return np.arange(tr.rewards.size), "RL step"


def _sim_figures(tr: Trace, out: Path, sec: Section) -> None:
    t, xlabel = _time_axis(tr)
    i = tr.info
    panels = [("angle (°)", [("θ", np.degrees(i["theta"]))] + ([("θ_ref", np.degrees(i["theta_ref"]))] if "theta_ref" in i else [])),
              ("velocity ω (rad/s)", [("ω", i["omega"])]),
              ("cuff force (N)", [("top", i["force_top"]), ("bottom", i["force_bottom"])])]
    if "strain" in i:
        panels.append(("strain |Δθ| (rad)", [("strain", i["strain"])]))
    if "delay_ms" in i:
        panels.append(("stepper delay (ms)", [("d_t", i["delay_ms"]), ("d*_t (target)", i["target_delay_ms"])]))
    fig, axes = new_figure(len(panels), 1, width=7.0, height=1.9)
    for ax, (lab, lines) in zip(axes, panels):
        for name, y in lines:
            ax.plot(t, y, lw=1, label=name)
        ax.set_ylabel(lab, fontsize=8)
        ax.legend(fontsize=7, loc="best")
    axes[-1].set_xlabel(xlabel)
    sec.add(save(fig, out, f"{tr.kind}SimComps", f"{tr.kind.upper()} state over an exercise (the paper's {tr.kind}SimComps)",
                 f"One simulated episode of {tr.what}, seed {tr.seed}, in {tr.env_id}."))
    sec.add(reward_figure(tr, out))
    try:
        sec.add(write_gif(tr.frames, out / f"{tr.kind}-repetition.gif", f"One {tr.kind.upper()} repetition, animated",
                          f"{len(tr.frames)} frames of the env's own renderer: arm (blue), target (green), bottom and top "
                          "cuff force bars, progress bar."))
    except (AnimationUnavailable, ValueError) as exc:
        sec.add(Absent(f"No animation: {exc}."))


def terminal_terms(info: dict[str, np.ndarray]) -> list[str]:
    """The reward terms ``r_*`` that only an episode's end pays: DENV's declared ones
    (:data:`envs.replay.TERMINAL_TERMS`) and any term that is zero on every step but the last (KENV's final
    bonus). Drawn on the per-step axis, one such payment of hundreds flattens every other term to a line."""
    out = []
    for k, v in info.items():
        if not k.startswith("r_"):
            continue
        v = np.asarray(v, float)
        if k in TERMINAL_TERMS or (v.size > 1 and not np.any(v[:-1]) and bool(v[-1])):
            out.append(k)
    return out


def reward_figure(tr: Trace, out: Path) -> object:
    """kenvRewComps / denvRewComps: the per-step terms on their own axis, the terminal terms (what the
    episode's last step paid) apart on theirs, and the return so far."""
    t, xlabel = _time_axis(tr)
    i = tr.info
    final = terminal_terms(i)
    steady = [k for k in i if k.startswith("r_") and k not in final]
    fig, axes = new_figure(3, 1, width=7.0, height=2.3)
    for k in steady:
        axes[0].plot(t, i[k], lw=1, label=k)
    axes[0].set_ylabel("reward term per step", fontsize=8)
    if steady:
        axes[0].legend(fontsize=6, ncol=4)
    if final:
        names, paid = final, [float(np.asarray(i[k], float)[-1]) for k in final]
        axes[1].bar(names, paid, color="tab:pink")
        for x, y in enumerate(paid):
            axes[1].annotate(f"{y:.4g}", (x, y), ha="center", va="bottom" if y >= 0 else "top", fontsize=7)
        axes[1].axhline(0, color="k", lw=0.5)
    else:
        axes[1].text(0.5, 0.5, "no terminal term", ha="center", va="center", transform=axes[1].transAxes)
    axes[1].set_ylabel("terminal terms\n(last step)", fontsize=8)
    axes[2].plot(t, np.cumsum(tr.rewards), color="k", lw=1)
    axes[2].set_ylabel("cumulative reward", fontsize=8)
    axes[2].set_xlabel(xlabel)
    paid_at_end = sum(float(np.asarray(i[k], float)[-1]) for k in final)
    return save(fig, out, f"{tr.kind}RewComps", f"{tr.kind.upper()} reward terms (the paper's {tr.kind}RewComps)",
                f"Each per-step term of the env's reward (top); the terms only the episode's end pays "
                f"({', '.join(final) or 'none'}: {paid_at_end:.1f} in all), apart on their own axis (middle); the "
                f"return so far ({tr.rewards.sum():.1f} over {tr.rewards.size} steps, bottom).")


def _run_line(r: Source) -> str:
    """What a run folder with no finished episode holds (so the report says what is there, not that it is absent)."""
    meta = r.data["meta"]
    files = sorted(p.name for p in r.path.iterdir() if p.is_file())
    planned = (meta.get("train") or {}).get("total_steps") if isinstance(meta.get("train"), dict) else None
    return (f"{r.label} ({meta.get('algo')} on {meta.get('env')}, seed {meta.get('seed')}"
            + (f", {planned} steps planned" if planned is not None else "") + f"): {METRICS_FILE} has no finished "
            f"episode yet, so there is no training curve to draw; the folder holds {', '.join(files)}")


def _training_figure(runs: list[Source], out: Path) -> object:
    fig, axes = new_figure(1, 2, width=5.0, height=3.4)
    for r in runs:
        m = r.data["metrics"]
        x = [row["global_step"] for row in m]
        axes[0].plot(x, [row["episode_return"] for row in m], lw=1, label=r.path.name)
        q = [(row["global_step"], row.get("qf_loss")) for row in m]
        q = [(a, b) for a, b in q if isinstance(b, (int, float)) and math.isfinite(b)]
        if q:
            axes[1].plot(*zip(*q), lw=1, label=r.path.name)
    axes[0].set_xlabel("environment steps")
    axes[0].set_ylabel("episode return")
    axes[0].legend(fontsize=7)
    axes[1].set_xlabel("environment steps")
    axes[1].set_ylabel("critic loss")
    axes[1].set_yscale("log")
    return save(fig, out, "training", "Training curves", f"Per finished episode, from each run's {METRICS_FILE}.")


def _simulation(sources: list[Source], telemetry: list[Telemetry]) -> tuple[list[Trace], list[str]]:
    """One simulated exercise per env: from an image the wheelchair ran, else from a training run's actor."""
    traces: list[Trace] = []
    notes: list[str] = []
    done: set[str] = set()
    for tel in telemetry:
        if tel.image is None:
            continue
        try:
            env = load_image(tel.image, None).description.get("metadata", {}).get(IMAGE_METADATA_ENV)
            if env is None or env in done:
                continue
            traces.append(simulate_image(tel.image, env))
            done.add(env)
        except (CoprocError, ValueError) as exc:
            notes.append(f"the image of {tel.label} cannot run in simulation: {exc}")
    for r in sources:
        if r.kind is not SourceKind.TRAINING_RUN or not (r.path / ACTOR_FILE).is_file():
            continue
        try:
            env_id = envs.resolve_env_id(str(r.data["meta"]["env"]))
        except (KeyError, ValueError) as exc:
            notes.append(f"{r.label}: {exc}")
            continue
        if env_id in done or env_id not in envs.ALIASES.values():
            continue
        try:
            traces.append(simulate_run(r.path))
            done.add(env_id)
        except Exception as exc:  # noqa: BLE001 - a run that cannot be loaded leaves a note, not a crash
            notes.append(f"the actor of {r.label} cannot run: {type(exc).__name__}: {exc}")
    return traces, notes


def behaviour_section(sources: list[Source], telemetry: list[Telemetry], out: Path) -> Section:
    sec = Section("Behaviour")
    ex = sec.sub("Exercise on the wheelchair")
    if telemetry:
        for i, tel in enumerate(telemetry):
            ex.add(_telemetry_figure(tel, out, f"behaviour{i + 1}"))
    else:
        ex.add(Absent("No wheelchair telemetry among the inputs, so no measured exercise is shown."))
    for src in sources:
        if src.kind is SourceKind.WHEELCHAIR_SUMMARY:
            ex.add(Paragraph(_session_line(src)))
    sim = sec.sub("Exercise in simulation: state, reward terms, animation")
    traces, notes = _simulation(sources, telemetry)
    for tr in traces:
        _sim_figures(tr, out, sim)
    for n in notes:
        sim.add(Absent(n[0].upper() + n[1:] + "."))
    if not traces:
        sim.add(Absent("No actor among the inputs to simulate (an image in a state dir or store, or a training run "
                       "with actor.safetensors), so no reward terms or animation are shown."))
    tr_sec = sec.sub("Training curves")
    runs = [s for s in sources if s.kind is SourceKind.TRAINING_RUN and s.data["metrics"]]
    for r in sources:
        if r.kind is SourceKind.TRAINING_RUN and not r.data["metrics"]:
            tr_sec.add(Absent(_run_line(r) + "."))
    if runs:
        tr_sec.add(_training_figure(runs, out))
        for r in runs:
            ret = finite([m["episode_return"] for m in r.data["metrics"]])
            tail = ret[-10:]
            tr_sec.add(Paragraph(f"{r.label} ({r.data['meta']['algo']} on {r.data['meta']['env']}, seed "
                                 f"{r.data['meta']['seed']}): {len(ret)} episodes, {r.data['metrics'][-1]['global_step']} "
                                 f"steps; mean return of the last {len(tail)} episodes {np.mean(tail):.1f}."))
    elif not any(s.kind is SourceKind.TRAINING_RUN for s in sources):
        tr_sec.add(Absent("No training run among the inputs, so no training curves are shown."))
    opt = sec.sub("Optimiser")
    sweeps = [s for s in sources if s.kind is SourceKind.SWEEP]
    if not sweeps:
        opt.add(Absent("No optimiser sweep among the inputs (RUN_DIR/spttq from neurehab optimize)."))
    for k, s in enumerate(sweeps):
        c = s.data.get("choice")
        opt.add(Paragraph(f"{s.label}: " + (f"chosen {c['neuron']} τ = {c['tau']} by rule {c['rule']} (δ = {c['delta']}, "
                                             f"r_b {c['baseline_return']:.1f} → threshold {c['threshold']:.1f})" if c else
                                             "no choice.json (nothing met the budget)")))
        opt.add(sweep_table(s.data["rows"], (c or {}).get("chosen")))
        if not s.data["pngs"]:
            opt.add(Absent(f"{s.label} has no PNGs (written with --no-plots or without matplotlib)."))
        for png in s.data["pngs"]:
            dst = out / f"sweep{k + 1}-{png.name}"
            shutil.copyfile(png, dst)
            opt.add(Figure(dst, f"{s.label}: {png.stem}", SWEEP_FIGURES.get(png.stem, "")))
    return sec
