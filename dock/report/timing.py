"""The Timing section: what the wheelchair's firmware did against its deadlines.

From a session summary (:mod:`firmware_sim.summary`): per task the observed response times (min, mean, p99,
max) beside the deadline and the schedulability analysis' predicted worst-case response time (WCRT,
:func:`rtos.analysis.analyse`), CPU shares and utilisation (declared against observed), the control loop's
deadline misses and (wall clock) lateness, late stepper pulses, and the CAN bus load by frame. From the
session's telemetry, when paired: the distribution of the control loop's response (observation → command
sent) against its deadline.

A task's deadline is the summary's control deadline for ``control`` and its period for a periodic task
(the kernel's implicit deadline); a sporadic task without one shows ``-``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from dock.report.document import Absent, Paragraph, Section, Table, fmt
from dock.report.figures import distribution, new_figure, save
from dock.report.sessions import Session
from dock.report.sources import Telemetry, finite


def _deadline(task: dict[str, Any], summary: dict[str, Any]) -> int | None:
    if task["name"] == "control":
        return summary.get("control", {}).get("deadline_us")
    return task.get("period_us")


def _wall_clock(summary: dict[str, Any]) -> bool:
    """The session ran paced to real time, so its observed response times include the host's own lateness."""
    t = summary.get("time") or {}
    return t.get("clock") == "wall" or bool(t.get("lateness"))


def _task_table(summary: dict[str, Any]) -> Table:
    wall = _wall_clock(summary)
    rows = []
    over = 0
    for t in summary["tasks"]:
        r = t.get("response") or {}
        pred, mx, dl = t.get("predicted_wcrt_us"), r.get("max_us"), _deadline(t, summary)
        within = "-" if pred is None or mx is None else ("yes" if mx <= pred else "NO")
        if within == "NO" and wall:
            within, over = "NO: host lateness in the max", over + 1
        rows.append((t["name"], str(t["priority"]), fmt(t.get("period_us")), fmt(dl), str(t["jobs"]),
                     f"{100 * t['cpu_share']:.2f}", fmt(r.get("min_us")), fmt(r.get("mean_us"), ".1f"),
                     fmt(r.get("p99_us")), fmt(mx), "inf" if pred is None else str(pred), within,
                     str(t["deadline_misses"])))
    return Table(("task", "prio", "period µs", "deadline µs", "jobs", "CPU %", "min µs", "mean µs", "p99 µs",
                  "max µs", "predicted WCRT µs", "max ≤ WCRT", "misses"), tuple(rows),
                 "Observed response times (release → completion; control: observation → command sent) against each "
                 "task's deadline and the analysis' predicted worst case." + (_WALL_NOTE.format(n=over) if over else ""))


#: why a wall-clock session's observed max exceeds the analysis' WCRT (as the wheelchair's own summary says)
_WALL_NOTE = (" Wall clock: the {n} observed maxima above their predicted WCRT include the host's lateness (the "
              "kernel woke late against the schedule it paced to real time, see the lateness table), which the "
              "analysis does not model; --clock virtual shows the modelled firmware's own response times.")


def _response_figure(summary: dict[str, Any], out: Path, stem: str) -> Any:
    tasks = summary["tasks"]
    fig, (ax,) = new_figure(width=7.5, height=0.45 * len(tasks) + 1.5)
    for i, t in enumerate(tasks):
        r = t.get("response") or {}
        if r:
            ax.plot([r["min_us"], r["max_us"]], [i, i], color="tab:blue", lw=2)
            ax.plot([r["mean_us"]], [i], "o", color="tab:blue", label="observed min–max, mean" if i == 0 else None)
            ax.plot([r["p99_us"]], [i], "|", ms=12, color="tab:blue")
        if t.get("predicted_wcrt_us") is not None:
            ax.plot([t["predicted_wcrt_us"]], [i], "D", mfc="none", color="tab:orange",
                    label="predicted WCRT" if i == 0 else None)
        dl = _deadline(t, summary)
        if dl:
            ax.plot([dl], [i], "x", color="tab:red", ms=9, label="deadline" if i == 0 else None)
    ax.set_yticks(range(len(tasks)), [t["name"] for t in tasks])
    ax.set_xscale("log")
    ax.set_xlabel("µs (log scale)")
    ax.set_title("response time per task against deadline and predicted worst case")
    ax.legend(fontsize=7, loc="lower right")
    return save(fig, out, f"{stem}-response", "Response times per task",
                "Blue: observed min–max (bar), mean (dot), p99 (tick); orange: the analysis' predicted WCRT; red: deadline.")


def _cpu_figure(summary: dict[str, Any], out: Path, stem: str) -> Any:
    tasks = summary["tasks"]
    fig, (ax,) = new_figure(width=6.0)
    ax.bar([t["name"] for t in tasks], [100 * t["cpu_share"] for t in tasks], color="tab:green")
    a = summary["analysis"]
    ax.axhline(100 * a["observed_utilisation"], color="k", lw=1, label=f"observed total {100 * a['observed_utilisation']:.1f} %")
    ax.axhline(100 * a["utilisation"], color="tab:orange", ls="--", lw=1, label=f"declared (analysis) {100 * a['utilisation']:.1f} %")
    ax.set_ylabel("CPU share (%)")
    ax.set_title("CPU utilisation by task")
    ax.legend(fontsize=7)
    return save(fig, out, f"{stem}-cpu", "CPU utilisation", "Each task's share of the emulated core's time; lines: "
                "the total observed and the utilisation the analysis declares (worst-case costs over periods).")


def _bus_figure(summary: dict[str, Any], out: Path, stem: str) -> Any:
    b = summary["bus"]
    frames = b["by_frame"]
    fig, (ax,) = new_figure(width=7.0, height=0.3 * len(frames) + 1.5)
    names = [f["frame"] or hex(f["id"]) for f in frames]
    ax.barh(names, [100 * f["load"] for f in frames], color="tab:purple")
    ax.invert_yaxis()
    ax.set_xlabel("share of the bit rate (%)")
    ax.set_title(f"CAN bus load by frame: {100 * b['load']:.2f} % in all at {b['bitrate'] // 1000} kbit/s")
    return save(fig, out, f"{stem}-bus", "CAN bus load by frame", "Each frame's bits (stuffed length × count) over the "
                "session's bit time, in priority (identifier) order.")


def _control_distribution(tel: Telemetry, deadline: int | None, out: Path, stem: str) -> Any:
    resp = finite([r.get("response_us") for r in tel.records])
    fig, (ax,) = new_figure()
    distribution(ax, resp, "control response per RL step (µs, observation → command sent)",
                 refs={"deadline (µs)": float(deadline)} if deadline else None)
    return save(fig, out, f"{stem}-control", "Control-loop response per RL step",
                f"From {len(resp)} telemetry records ({tel.label}); red: the control deadline (named in the legend "
                "when it lies beyond the measured responses, the axis spanning the data).")


def _image_line(summary: dict[str, Any]) -> str:
    img = summary.get("image") or {}
    if not img.get("sha256"):
        return f"Image: none ran ({img.get('refused') or img.get('reason') or 'no image'})."
    return (f"Image {img['sha256'][:12]}… version {img.get('version')}: {img.get('neuron')} neurons, τ = {img.get('tau')} of "
            f"T = {img.get('T')}, {img.get('quant')}, hidden {img.get('hidden')}, from the {img.get('slot')} slot "
            f"({img.get('boot')}{', confirmed' if img.get('confirmed') else ''}).")


def _telemetry_line(summary: dict[str, Any], ses: Session) -> str:
    t = summary.get("telemetry") or {}
    made = (f"Telemetry: {t.get('recorded')} RL-step records made ({t.get('flushed')} flushed to flash, {t.get('dropped')} "
            f"dropped from RAM)" + (f", session {t['session']}, seq {t.get('first_seq')} … {t.get('last_seq')}"
                                    if t.get("session") else ""))
    if ses.telemetry is None:
        return made + "; none paired (below)."
    return made + f"; {len(ses.telemetry.records)} of them found in {ses.where}."


def timing_section(sessions: list[Session], out: Path) -> Section:
    """The Timing section for every wheelchair session among the inputs."""
    sec = Section("Timing")
    if not sessions:
        sec.add(Absent("No wheelchair summary among the inputs (neurehab wheelchair --summary FILE.json), so no "
                       "task timing, utilisation, analysis or bus load is reported."))
        return sec
    for i, ses in enumerate(sessions):
        src, tel = ses.source, ses.telemetry
        s = src.data["summary"]
        stem = f"timing{i + 1}"
        sub = sec.sub(f"{src.label}, seed {s.get('seed')}")
        a, c, t, p = s["analysis"], s["control"], s["time"], s["plant"]
        sub.add(Paragraph(f"{t['kernel_s']:.3f} s of kernel time on a {t['clock']} clock in {t['wall_s']:.2f} s wall; "
                          f"analysis: {'schedulable' if a['schedulable'] else 'NOT schedulable'}, declared utilisation "
                          f"{100 * a['utilisation']:.1f} %, observed {100 * a['observed_utilisation']:.1f} %. Control loop: "
                          f"{c['rl_steps']} RL steps, deadline {c['deadline_us']} µs, {c['deadline_misses']} deadline "
                          f"misses, {c.get('late_releases', 0)} late releases."))
        sub.add(Paragraph(_image_line(s) + " " + _telemetry_line(s, ses)))
        sub.add(_task_table(s))
        sub.add(_response_figure(s, out, stem))
        sub.add(_cpu_figure(s, out, stem))
        if tel is not None and tel.records:
            sub.add(_control_distribution(tel, c.get("deadline_us"), out, stem))
        else:
            sub.add(Absent(f"No telemetry paired with this summary: {ses.note or 'no records'}; so the control "
                           "response appears as the summary's statistics only."))
        lat = t.get("lateness")
        if lat:
            sub.add(Table(("waits", "mean µs", "p99 µs", "max µs"),
                          ((str(lat["count"]), fmt(lat["mean_us"], ".1f"), fmt(lat["p99_us"]), fmt(lat["max_us"])),),
                          "Wall-clock lateness: how late the kernel woke against the schedule it paced to real time."))
        else:
            sub.add(Absent(f"No control-loop lateness: this run used the {t['clock']} clock, which is never late "
                           "(lateness is measured only with --clock wall)."))
        sub.add(Paragraph(f"Stepper: {p['pulses']} pulses, {p['late_pulses']} started later than their interval "
                          f"(largest lateness {p['max_lateness_us']} µs)."))
        b = s["bus"]
        sub.add(_bus_figure(s, out, stem))
        sub.add(Table(("frame", "id", "count", "load %"),
                      tuple((f["frame"] or "-", hex(f["id"]), str(f["count"]), f"{100 * f['load']:.2f}") for f in b["by_frame"]),
                      f"CAN bus {b['interface']}:{b['channel']} at {b['bitrate'] // 1000} kbit/s: load "
                      f"{100 * b['load']:.2f} %, {b['frames']} frames, {b['malformed']} malformed, "
                      f"{b['out_of_range']} out of range."))
    return sec
