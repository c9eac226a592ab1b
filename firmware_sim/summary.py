"""The session summary: what ``neurehab wheelchair`` prints at the end and ``--summary`` writes as JSON.

:func:`summarise` returns one JSON-ready dict (the report issue reads it):

* ``image``: the actor that ran (file digest, version, env, neuron, T, τ, slot, test boot, confirmed) or why
  none did (``refused``);
* ``session``: repetitions asked / done (target reached), each repetition's record (outcome, cause, RL
  steps, the env's return — KENV's from the plant's own env steps, DENV's priced from the recorded RL steps by
  :class:`envs.replay.DynamicPricer` with its ``score`` against the patient's constant (0) and tracking (1)
  controllers; a repetition the session ended during is ``unfinished`` with the RL
  steps and step counter it had reached), the final phase; ``image.revert_at_next_boot`` when a test boot
  ended unconfirmed (the bootloader reverts to the active image at the next start);
* ``protective_stops``: every stop with time, cause, source, detail; ``stop_causes``: counts by cause;
* ``faults``: every firmware task / hardware-model exception the kernel recorded (task, exception, message)
  and every fault the supervisor recorded while a stop was already in force (motion while stopped, a stop
  frame that could not be sent, a flood or spoof seen during the stop), each with ``what`` in one line;
* ``outcome``: the exit code, its name and a one-line reason (:func:`firmware_sim.outcome.outcome`, the one
  table of ``neurehab wheelchair``'s exit codes); ``interrupted`` (Ctrl-C);
* ``safety``: the drive's enable line (drops, state now), the bus monitor's counts (frames, unknown
  identifiers, spoofed own identifiers) and force samples lost (sequence counter jumps);
* ``tasks``: per firmware task the kernel's statistics (activations, jobs, CPU share, response min / mean /
  p99 / max, deadline misses) and the analysis' predicted worst-case response time beside the observed
  maximum (``can_rx`` and ``control`` from the firmware's own measurements; ``control``'s prediction is the
  suspension-aware bound of :meth:`~firmware_sim.firmware.Firmware.control_bound`); ``analysis``: utilisation,
  ``schedulable`` — the CPU-only verdict of :func:`rtos.analysis.analyse` AND ``control_bound_us`` ≤
  ``control_deadline_us`` (:meth:`~firmware_sim.firmware.Firmware.analysis`) — with ``cpu_schedulable``,
  ``inference_bound_us`` (the inference suspension the bound allows) and ``reason`` (why not; "" if it is);
* ``control``: RL steps, deadline misses, response and (KENV) sensor-wait statistics;
* ``plant``: pulses, and pulses of a repetition that came later than their interval (the command arrived after
  the step was due, so the driver started it from standstill) with the largest such lateness;
* ``bus``: load in total and per frame, frames dropped as malformed, frames with out-of-range signals or a
  failed end-to-end check, error frames, each controller's fault-confinement state (TEC, REC, bus-offs),
  RX FIFO overruns;
* ``coprocessor``: inferences; per RL step spikes, time steps, modelled latency; energy per inference;
* ``telemetry``: records made, flushed to flash, still unsent, dropped; a torn last line cut off at boot
  (``torn_lines_cut`` 0 or 1, ``torn_bytes_cut``) and unreadable lines skipped; this session's number
  ``session`` and the sequence numbers ``first_seq`` … ``last_seq`` its records were given (None without a
  record; the records' own ``session`` / ``seq`` fields, :mod:`firmware_sim.tasks.telemetry`);
* ``time``: kernel time, wall time, real-time factor, clock and (wall clock) lateness, with the periodic timer
  firings a host stall passed (``timer_firings_skipped``: skipped, not replayed); ``host_late``: a wall
  clock ran late while deadlines were missed (``deadline_misses``) though the analysis says schedulable — the
  misses are then the host's lateness, not the modelled schedule's.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

from firmware_sim.outcome import outcome
from firmware_sim.wheelchair import Wheelchair
from rtos.stats import Histogram


def _stats(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    n = len(values)
    mean = sum(values) / n
    return {"mean": mean, "min": min(values), "max": max(values),
            "std": math.sqrt(sum((v - mean) ** 2 for v in values) / n)}


def _hist(h: Histogram) -> dict[str, Any] | None:
    s = h.summary()
    if s is None:
        return None
    return {"count": s.count, "min_us": s.min_us, "mean_us": s.mean_us, "p99_us": s.p99_us, "max_us": s.max_us}


def _last_step_seq(t: Any) -> int:
    """The seq of this boot's last step record (the session record, once written, comes after it)."""
    return t.seq - (1 if t.closed_seq is not None else 0)


def summarise(w: Wheelchair) -> dict[str, Any]:
    """The session summary of ``w`` (call after :meth:`Wheelchair.run_session`)."""
    fw = w.firmware
    ex = fw.exercise.s
    kstats = w.kernel.stats()
    specs = fw.task_specs(w.bus, w.frame_time_us)
    analysis, bound = fw.analysis(specs)
    predicted = {t.name: t.wcrt_us for t in analysis.tasks}  # control's: the suspension-aware bound
    own = {"can_rx": fw.rx_response, "control": fw.control.stats.response}
    tasks = []
    for t in kstats.tasks:
        resp = _hist(own[t.name]) if t.name in own else (
            None if t.response is None else {"count": t.response.count, "min_us": t.response.min_us,
                                             "mean_us": t.response.mean_us, "p99_us": t.response.p99_us,
                                             "max_us": t.response.max_us})
        misses = fw.control.stats.deadline_misses if t.name == "control" else t.deadline_misses
        tasks.append({"name": t.name, "priority": t.priority, "period_us": t.period_us, "activations": t.activations,
                      "jobs": t.jobs if t.name not in own else (resp or {}).get("count", 0),
                      "cpu_ms": t.run_time_us / 1000, "cpu_share": t.cpu_share, "response": resp,
                      "predicted_wcrt_us": predicted.get(t.name), "deadline_misses": misses, "faults": t.faults})
    steps = fw.telemetry.steps
    load = w.bus.load()
    port_rx = {p.node.value: {"rx": p.counters.rx, "rx_dropped": p.counters.rx_dropped, "tx": p.counters.tx,
                              "tx_dropped": p.counters.tx_dropped} for p in w.bus.ports}
    reps = [r.as_dict() for r in ex.repetitions]
    if reps and reps[-1]["outcome"] == "unfinished":  # the session ended during this flexion
        reps[-1]["rl_steps"], reps[-1]["position"] = fw.open_repetition()
        reps[-1]["cause"] = reps[-1]["cause"] or (
            "the session ended during it" + (f": {w.report.message}" if w.report is not None and w.report.message else ""))
    done = sum(1 for r in ex.repetitions if r.outcome.value == "target_reached")
    stops = [e.as_dict() for e in fw.supervisor.events if e.cause.value != 0 and not e.during_stop]
    faults: list[dict[str, Any]] = [
        {"time_us": f.time_us, "source": f.source, "exception": f.exception, "message": f.message,
         "what": f"{f.source} raised {f.exception}" + (f": {f.message_line}" if f.message_line else "")}
        for f in w.kernel.faults]
    faults += [{**e.as_dict(), "what": f"{e.cause.name.lower()} during the stop: {e.detail}"}
               for e in fw.supervisor.events if e.during_stop]
    if fw.exercise.phase.name == "FAULT" and not faults:  # put there by a stop (the watchdog's): name it
        why = "".join(f": {s['cause']} from {s['source']}: {s['detail']}" for s in stops[-1:])
        faults.append({"time_us": fw.exercise.s.phase_since_us, "what": f"the exercise is in its fault phase{why}"})
    img = w.boot.image
    image: dict[str, Any] = {"slot": w.boot.slot.value, "boot": w.boot.reason, "test_boot": w.boot.testing,
                             "confirmed": w.confirmed, "revert_at_next_boot": w.boot.testing and not w.confirmed,
                             "refused": w.refused, "runs": not w.actor_reason,
                             "refused_at_boot": w.boot.reason if "refused at boot" in w.boot.reason else "",
                             "reason": w.actor_reason}
    if img is not None and not w.refused:
        net = img.network
        image.update(sha256=img.sha256.hex(), version=str(img.header.version), key_id=img.key_id,
                     quant=img.quant.value, neuron=net.neuron.value, T=net.T, tau=net.tau, hidden=list(net.hidden),
                     env=w.kind.value, metadata=img.description.get("metadata", {}))
    rep = w.report
    lat = kstats.lateness
    misses = sum(t["deadline_misses"] for t in tasks)
    mon = fw.monitor
    summary: dict[str, Any] = {
        "image": image,
        "patient": w.cfg.patient,
        "seed": w.seed,
        "exercise": w.cfg.exercise.name,
        "session": {"repetitions_target": w.cfg.exercise.repetitions, "repetitions_done": done,
                    "complete": ex.session_complete, "time_limited": w.time_limited,
                    "phase": fw.exercise.phase.name.lower(),
                    "start_refused": ex.start_refused, "repetitions": reps,
                    "returns": [r["return"] for r in reps if r["return"] is not None],
                    "scores": [r["score"] for r in reps if r.get("score") is not None]},
        "protective_stops": stops,
        "stop_causes": dict(Counter(s["cause"] for s in stops)),
        "faults": faults,
        "interrupted": w.interrupted,
        "restarts_after_reset": w.restarts,
        "safety": {"enable_line_high": fw.enable.high, "enable_line_drops": fw.enable.drops,
                   "bus_monitor": {"frames": mon.frames, "unknown_id": mon.unknown, "spoofed_own_id": mon.spoofed,
                                   "alarms": len(mon.alarms)},
                   "force_samples_lost": fw.readings.samples_lost},
        "tasks": tasks,
        "analysis": {"schedulable": bound.schedulable, "cpu_schedulable": bound.cpu_schedulable,
                     "control_bound_us": bound.bound_us, "control_deadline_us": bound.deadline_us,
                     "inference_bound_us": bound.suspension_us, "reason": bound.reason,
                     "utilisation": analysis.utilisation, "observed_utilisation": kstats.utilisation},
        "control": {"rl_steps": fw.control.stats.rl_steps, "commands": fw.control.stats.commands,
                    "deadline_us": w.cfg.firmware.control_deadline_us,
                    "deadline_misses": fw.control.stats.deadline_misses, "late_releases": fw.control.stats.late_releases,
                    "speed_limited": fw.control.stats.speed_limited,
                    "response": _hist(fw.control.stats.response), "sensor_wait": _hist(fw.control.stats.sensor_wait)},
        "plant": {"model": w.kind.short, "pulses": w.plant.pulses, "late_pulses": w.plant.late_pulses,
                  "max_lateness_us": w.plant.max_lateness_us},
        "bus": {"interface": w.bus.config.interface, "channel": w.bus.config.resolved_channel, "bitrate": load.bitrate,
                "load": load.load, "frames": w.bus.counters.frames,
                "by_frame": [{"frame": f.frame.value if f.frame is not None else None, "id": f.frame_id, "count": f.count,
                              "load": f.load} for f in load.by_frame],
                "malformed": w.bus.counters.malformed, "out_of_range": w.bus.counters.out_of_range,
                "e2e_errors": w.bus.counters.e2e_errors, "error_frames": w.bus.counters.error_frames,
                "controllers": {p.node.value: {"state": p.state.value, "tec": p.errors.tec, "rec": p.errors.rec,
                                               "bus_offs": p.errors.bus_offs} for p in w.bus.ports},
                "ignored_by_controller": fw.readings.ignored, "ports": port_rx},
        "coprocessor": {"inferences": len(steps),
                        "spikes_per_rl_step": _stats([float(s.spikes) for s in steps]),
                        "time_steps_per_rl_step": _stats([float(s.time_steps) for s in steps]),
                        "latency_us": _stats([s.latency_us for s in steps]),
                        "energy_uj_per_inference": _stats([s.energy_uj for s in steps]),
                        "energy_uj_total": sum(s.energy_uj for s in steps)},
        "telemetry": {"recorded": fw.telemetry.recorded, "flushed": fw.telemetry.flushed,
                      "unsent": len(fw.telemetry.unsent()), "dropped": fw.telemetry.dropped,
                      "torn_lines_cut": fw.telemetry.torn, "torn_bytes_cut": fw.telemetry.torn_bytes,
                      "skipped_lines": fw.telemetry.skipped, "persistent": w.flash.persistent,
                      # which records are this session's: the report pairs a summary with them by these
                      "session": fw.telemetry.session or None,
                      "first_seq": _last_step_seq(fw.telemetry) - fw.telemetry.recorded + 1 if fw.telemetry.recorded else None,
                      "last_seq": _last_step_seq(fw.telemetry) if fw.telemetry.recorded else None},
        "time": {"clock": kstats.clock.value, "deadline_allowance_us": w.allowance_us, "kernel_s": w.kernel.now / 1e6, "wall_s": kstats.wall_s,
                 "real_time_factor": kstats.real_time_factor, "stop_reason": None if rep is None else rep.reason.value,
                 "lateness": None if lat is None else {"count": lat.count, "mean_us": lat.mean_us, "p99_us": lat.p99_us,
                                                        "max_us": lat.max_us,
                                                        "timer_firings_skipped": kstats.timer_firings_skipped},
                 "deadline_misses": misses,
                 "host_late": bool(misses and lat is not None and lat.max_us > 0 and bound.schedulable)},
    }
    end, reason = outcome(summary)
    summary["outcome"] = {"exit_code": int(end.exit_code), "name": end.value, "reason": reason}
    return summary


def _fmt(x: float | None, spec: str = ".1f") -> str:
    return "-" if x is None else format(x, spec)


def text(summary: dict[str, Any]) -> str:
    """The summary as the plain text ``neurehab wheelchair`` prints."""
    s = summary
    img, ses = s["image"], s["session"]
    lines = []
    if img.get("runs"):
        lines.append(f"actor: {img['metadata'].get('run', '?')} ({img['env']}), {img['quant']} {img['neuron']} T={img['T']} "
                     f"tau={img['tau']} hidden={img['hidden']} version {img['version']} key {img['key_id']} "
                     f"[{img['boot']}{', confirmed' if img['confirmed'] else ''}]")
        if img.get("revert_at_next_boot"):
            lines.append("  the test boot was not confirmed (no repetition reached its target without a stop): the next "
                         "boot reverts to the active image")
    else:
        lines.append(f"no actor runs: {img['reason']}")
    lines.append(f"session: {ses['repetitions_done']} of {ses['repetitions_target']} repetitions done, final phase "
                 f"{ses['phase']}" + (f"; start refused: {ses['start_refused']}" if ses["start_refused"] else "")
                 + ("; cut short by the time limit" if ses.get("time_limited") else ""))
    if s.get("restarts_after_reset"):
        lines.append(f"  started again {s['restarts_after_reset']} time(s) after a reset (--on-stop wait): each start "
                     "begins the session again from homing, so repetition numbers restart at 1")
    for r in ses["repetitions"]:
        ret = "" if r["return"] is None else f", return {r['return']:.2f}"
        if r.get("score") is not None:
            ret += f" (score {r['score']:.2f}: 0 constant, 1 tracking controller)"
        cause = f" ({r['cause']})" if r["cause"] else ""
        lines.append(f"  repetition {r['index']}: {r['outcome']} after {r['rl_steps']} RL steps at step {r['position']}{ret}{cause}")
    if s["protective_stops"]:
        lines.append(f"protective stops: {len(s['protective_stops'])}")
        for e in s["protective_stops"]:
            lines.append(f"  {e['time_us'] / 1e6:.6f} s {e['cause']} from {e['source']} in {e['phase']}: {e['detail']}")
    else:
        lines.append("protective stops: none")
    if s["faults"]:
        lines.append(f"faults: {len(s['faults'])}")
        for f in s["faults"]:
            lines.append(f"  {f['time_us'] / 1e6:.6f} s {f['what']}")
    lines.append(f"patient {s['patient']}, exercise {s['exercise']}, seed {s['seed']}")
    lines.append("")
    lines.append(f"{'task':<10} {'prio':>4} {'period':>7} {'jobs':>6} {'cpu %':>6} {'resp mean':>9} {'p99':>6} {'max':>6} "
                 f"{'predicted':>9} {'misses':>6}")
    for t in s["tasks"]:
        r = t["response"] or {}
        lines.append(f"{t['name']:<10} {t['priority']:>4} {t['period_us'] or '-':>7} {t['jobs']:>6} "
                     f"{100 * t['cpu_share']:>6.2f} {_fmt(r.get('mean_us')):>9} {r.get('p99_us', '-'):>6} "
                     f"{r.get('max_us', '-'):>6} {t['predicted_wcrt_us'] if t['predicted_wcrt_us'] is not None else 'inf':>9} "
                     f"{t['deadline_misses']:>6}")
    p = s["plant"]
    if p["late_pulses"]:
        lines.append(f"late steps: {p['late_pulses']} (up to {p['max_lateness_us']} µs after they were due)")
    a = s["analysis"]
    lines.append(f"analysis: {'schedulable' if a['schedulable'] else 'NOT schedulable'}, declared utilisation "
                 f"{100 * a['utilisation']:.1f} %, observed {100 * a['observed_utilisation']:.1f} %; control's bound "
                 f"{a['control_bound_us'] if a['control_bound_us'] is not None else 'inf'} µs of its "
                 f"{a['control_deadline_us']} µs deadline (inference ≤ {a['inference_bound_us']} µs)")
    if a["reason"]:
        lines.append(f"  not schedulable: {a['reason']}")
    lines.append("")
    b = s["bus"]
    lines.append(f"bus {b['interface']}:{b['channel']} at {b['bitrate'] // 1000} kbit/s: load {100 * b['load']:.2f} %, "
                 f"{b['frames']} frames, {b['malformed']} malformed, {b['out_of_range']} out of range, "
                 f"{b['e2e_errors']} failing their E2E check, {b['error_frames']} error frames")
    sick = {n: c for n, c in b["controllers"].items() if c["state"] != "error_active" or c["bus_offs"]}
    for n, c in sick.items():
        lines.append(f"  {n}'s CAN controller: {c['state']} (TEC {c['tec']}, REC {c['rec']}), bus-off {c['bus_offs']} times")
    for f in b["by_frame"]:
        lines.append(f"  {f['frame'] or hex(f['id']):<22} {f['count']:>7}  {100 * f['load']:>6.2f} %")
    c = s["coprocessor"]
    if c["inferences"]:
        lines.append(f"coprocessor: {c['inferences']} inferences; per RL step {c['spikes_per_rl_step']['mean']:.1f} spikes, "
                     f"{c['time_steps_per_rl_step']['mean']:.2f} time steps, latency {c['latency_us']['mean']:.1f} µs "
                     f"(max {c['latency_us']['max']:.1f}); energy {c['energy_uj_per_inference']['mean']:.3f} µJ per "
                     f"inference, {c['energy_uj_total']:.1f} µJ in all")
    t = s["time"]
    rtf = t["real_time_factor"]
    lines.append(f"time: {t['kernel_s']:.3f} s on a {t['clock']} clock in {t['wall_s']:.2f} s wall"
                 + (f" ({rtf:.1f}x real time)" if rtf else ""))
    if t["lateness"]:
        lat = t["lateness"]
        lines.append(f"wall-clock lateness over {lat['count']} waits: mean {lat['mean_us']:.1f} µs, p99 {lat['p99_us']} µs, "
                     f"max {lat['max_us']} µs")
        if lat.get("timer_firings_skipped"):  # summaries from before the count have none
            lines.append(f"  {lat['timer_firings_skipped']} periodic timer firings skipped: the host stalled past them "
                         "(a sensor sample, heartbeat or tick is not replayed late)")
    if t.get("host_late"):
        lines.append(f"  the {t['deadline_misses']} deadline misses above come from the host running late (the analysis "
                     "says schedulable): they are the emulation's lateness on this machine, not the modelled firmware's; "
                     "--clock virtual shows the model's own")
    elif t["lateness"] and t.get("deadline_misses") and t["lateness"]["max_us"] > 0:
        lines.append(f"  the {t['deadline_misses']} deadline misses above mix the model's (the analysis says NOT "
                     "schedulable) with the host's lateness on this machine; --clock virtual shows the model's alone")
    tel = s["telemetry"]
    lines.append(f"telemetry: {tel['recorded']} RL-step records, {tel['unsent']} unsent in "
                 f"{'the state directory' if tel['persistent'] else 'RAM (no --state-dir)'}"
                 + (f"; a torn last line ({tel['torn_bytes_cut']} bytes, power lost mid-write) was cut off at boot"
                    if tel["torn_lines_cut"] else "")
                 + (f"; {tel['skipped_lines']} unreadable lines skipped" if tel["skipped_lines"] else ""))
    o = s["outcome"]
    lines.append(f"outcome: {o['name'].replace('_', ' ')} (exit {o['exit_code']}): {o['reason']}")
    return "\n".join(lines)
