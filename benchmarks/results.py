"""Regenerate every table of benchmarks/RESULTS.md from the JSON files under benchmarks/results/.

    python benchmarks/results.py            # rewrite the generated blocks of RESULTS.md in place
    python benchmarks/results.py --check    # exit 1 if RESULTS.md is not what the JSON files give
    python benchmarks/results.py --list     # registered tables, their JSON sources, whether RESULTS.md shows them

Nothing is rerun: the benchmark scripts write their figures as JSON (``benchmarks/record.py``: the figures
plus the command line, date, commit, machine and whether background training was paused), and this file only
formats them. RESULTS.md is prose written by hand around generated blocks; a block is

    <!-- table:NAME -->
    (generated: the table, then one "Figures:" line per JSON source saying how they were made)
    <!-- /table:NAME -->

and everything between the two markers is replaced. Every NAME in RESULTS.md must be registered below and
its JSON files must exist; a registered table may be left out of RESULTS.md (``--list`` shows it).

Adding a table, e.g. for a new ``benchmarks/wheelchair.py``. The script gets the shared option and writes its
figures (``benchmarks/record.py``)::

    add_results_argument(parser, "wheelchair.json")       # --results, default benchmarks/results/wheelchair.json
    ...
    write_result(args.results, "benchmarks/wheelchair.py", {"cases": [{"name": "flexion", "ms": 1.9}]})

and this file gets a renderer::

    @table("wheelchair", "wheelchair.json")
    def _wheelchair(fig: dict) -> Table:
        return Table(["case", "latency (ms)"], [[c["name"], f"{c['ms']:.1f}"] for c in fig["cases"]], "lr")

then put ``<!-- table:wheelchair -->`` and ``<!-- /table:wheelchair -->`` on their own lines in RESULTS.md
and run ``python benchmarks/results.py``. The renderer receives the ``"figures"`` object of each source, in
the order given to ``@table``; it returns a :class:`Table`, or a list of markdown lines (a table and a
sentence derived from the same figures). The "Figures:" lines are added for it. Exit codes: 0 up to date or
rewritten, 1 out of date (``--check``) or a missing / malformed source or unknown marker, 2 usage.
Standard library only, so the check runs anywhere in a fraction of a second.
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
RESULTS_MD = HERE / "RESULTS.md"
RESULTS_DIR = HERE / "results"
MARKER = re.compile(r"^<!-- (/?)table:([A-Za-z0-9_.-]+) -->[ \t]*$", re.MULTILINE)


class ResultsError(Exception):
    """A broken source or marker: one line naming what and where."""


@dataclass(frozen=True)
class Table:
    """A markdown table: ``header`` cells, ``rows`` of cells (strings), ``align`` one of ``l``/``r`` per column
    (default: the first column left, the others right)."""

    header: Sequence[str]
    rows: Sequence[Sequence[str]]
    align: str = ""

    def lines(self) -> list[str]:
        align = self.align or "l" + "r" * (len(self.header) - 1)
        if len(align) != len(self.header) or any(len(r) != len(self.header) for r in self.rows):
            raise ResultsError(f"table {self.header!r}: every row and the alignment need {len(self.header)} cells")
        rule = "|" + "|".join("---:" if a == "r" else "---" for a in align) + "|"
        return [_row(self.header), rule, *(_row([str(c) for c in r]) for r in self.rows)]


def _row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"


Renderer = Callable[..., "Table | list[str]"]


@dataclass(frozen=True)
class TableSpec:
    name: str
    sources: tuple[str, ...]  # JSON file names under the results folder
    render: Renderer = field(repr=False)


#: The registry: table name → its JSON sources and renderer. Fill it with :func:`table`.
TABLES: dict[str, TableSpec] = {}


def table(name: str, *sources: str) -> Callable[[Renderer], Renderer]:
    """Register ``fn(figures_of_source_1, ...) -> Table | list[str]`` as the renderer of table ``name``."""

    def register(fn: Renderer) -> Renderer:
        if name in TABLES:
            raise ValueError(f"table {name!r} is registered twice")
        TABLES[name] = TableSpec(name, tuple(sources), fn)
        return fn

    return register


# ------------------------------------------------------------------------------------------ formatting
def f(x: float | None, digits: int = 1, grouped: bool = False) -> str:
    """A number with ``digits`` decimals (``grouped``: thousands separated by a space); ``—`` for None."""
    if x is None:
        return "—"
    return f"{x:,.{digits}f}".replace(",", " ") if grouped else f"{x:.{digits}f}"


def pm(mean: float, std: float, digits: int = 1) -> str:
    return f"{f(mean, digits)} ± {f(std, digits)}"


def provenance_line(source: str, prov: dict[str, Any], where: str = "benchmarks/results") -> str:
    """One sentence: command, date, machine, commit and background training of a JSON source."""
    m = prov.get("machine", {})
    libs = ", ".join(f"{k} {m[k]}" for k in ("python", "numpy", "torch") if k in m)
    git = prov.get("git") or {}
    commit = (git.get("commit") or "unknown")[:7] + (" + uncommitted changes" if git.get("uncommitted_changes") else "")
    bg = prov.get("background_training")
    if bg is None:
        training = "background training unknown"
    elif bg["running"]:
        training = f"{bg['running']} background training run(s) running alongside"
    elif bg["paused"]:
        training = f"{bg['paused']} background training run(s) paused"
    else:
        training = "no background training"
    load = (prov.get("load_average_1min") or {}).get("end")
    load_s = f", load {load:.1f}" if load is not None else ""
    return (f"Figures: `{prov.get('command', '?')}` → `{where}/{source}`; {prov.get('date', '?')}, "
            f"{m.get('cpu', '?')} ({m.get('cores', '?')} cores), {libs}, commit {commit}; {training}{load_s}.")


# ------------------------------------------------------------------------------------------ environments
@table("reference_returns", "reference_returns.json")
def _reference_returns(fig: dict) -> Table:
    rows = [[env, ctrl, f(v["mean"]), f(v["std"]), f(v["min"]), f(v["max"]), f(v["mean_length"])]
            for env, ctrls in fig["returns"].items() for ctrl, v in ctrls.items()]
    return Table(["env", "controller", "mean return", "std", "min", "max", "mean length"], rows, "llrrrrr")


@table("env_step", "env_step.json")
def _env_step(fig: dict) -> list[str]:
    rows = [[env, f(v["steps_per_s"], 0, True), f"{v['ratio_to_pendulum']:.2f}",
             ", ".join(f(x, 0, True) for x in fig["rounds_steps_per_s"][env])] for env, v in fig["best"].items()]
    t = Table(["env", "steps/s (best)", f"× {fig['reference']}", "every round (steps/s)"], rows, "lrrl")
    return [f"{fig['steps']} steps per round, best of {fig['repeats']} interleaved rounds.", "", *t.lines()]


# ------------------------------------------------------------------------------------------ coprocessor
def cpu_line(fig: dict) -> list[str]:
    """"CPU: …" (model, kind and vector extensions, ``benchmarks.record.cpu_kind``) for figures that record it."""
    cpu = fig.get("cpu")
    if not cpu:
        return []
    ext = ", ".join(cpu.get("vector_extensions") or []) or "none of avx2 / avx512f / avx512_bf16 / amx"
    line = f"CPU: {cpu.get('model', '?')} (`{cpu.get('kind', '?')}`; vector extensions: {ext})."
    emu = cpu.get("emulated")  # a run under --isa (benchmarks/isa.py): this chip with its vector ISA capped
    if emu:
        own = ", ".join(emu.get("native_vector_extensions") or []) or "none"
        line += (f" **Emulated**: an {emu['isa'].upper()}-only CPU emulated on the `{emu['native_kind']}` chip ({own}), "
                 f"numpy, OpenBLAS, torch and the C kernels capped at {emu['isa']} "
                 f"({', '.join(f'{k}={v}' for k, v in emu['capped'].items() if k != 'NPY_DISABLE_CPU_FEATURES')}, "
                 "numpy's AVX-512 groups disabled); the microarchitecture (caches, memory, clock, scalar core) is "
                 "still this chip's, so these are not the AVX2-only machine's figures.")
    return [line, ""]


def per_cpu_kind(name: str, prefix: str, renderer: Callable[..., Any]) -> None:
    """Register ``renderer`` once more for every ``{prefix}-{kind}.json`` under benchmarks/results, as table
    ``{name}-{kind}``: one table per CPU kind measured (the benchmark writes that file by default)."""
    for path in sorted(RESULTS_DIR.glob(f"{prefix}-*.json")):
        table(f"{name}-{path.stem[len(prefix) + 1:]}", path.name)(renderer)


@table("coproc_speed", "coproc_speed.json")
def _coproc_speed(fig: dict) -> list[str]:
    rows = [[r["what"], r["config"], f(r["us_per_step"], 0), f(r["median_us"], 0), f(r["spikes_per_step"], 0)
             if r["spikes_per_step"] is not None else ""] for r in fig["rows"]]
    t = Table(["implementation", "neuron, T, τ", "µs per RL step (best)", "median", "spikes per RL step"], rows, "llrrr")
    lines = [*cpu_line(fig), f"{fig['steps']} RL steps per timing run, best and median of {fig['repeats']} repeats, "
             f"{fig['threads']} BLAS / torch thread(s).", "", *t.lines()]
    by = {(r["what"], r["config"]): r["us_per_step"] for r in fig["rows"]}
    i8 = by.get(("emulator int8 (auto)", "sleaky T=16 τ=6"))
    if i8 is not None:
        parts = [f"int8 {i8:.0f} µs {'≤' if i8 <= 500 else '>'} 500 µs"]
        for name in ("torch dock SpikingActor.act", "torch hand-written LIF loop", "torch snnTorch Leaky"):
            ref = by.get((name, "sleaky T=16 τ=6"))
            if ref is not None:
                parts.append(f"{ref / i8:.1f}× faster than {name.removeprefix('torch ')} ({ref:.0f} µs; target ≥ 3×)")
        lines += ["", "Targets (int8 at τ = 6): " + "; ".join(parts) + "."]
    return lines


@table("coproc_parity", "coproc_parity.json")
def _coproc_parity(fig: dict) -> Table:
    rows = [[p["actor"], p["env"], p["config"], p["observations"], str(p["rl_steps"]),
             f"{p['max_abs_action_diff']:.2e} ({p['action_range']:.0f})", str(p["steps_with_spike_count_diff"]),
             str(p["of_which_near_threshold"]), str(p["near_threshold_membranes"])] for p in fig["rows"]]
    return Table(["actor", "env", "neuron, τ", "observations", "RL steps", "max abs action diff (action range)",
                  "steps with spike-count diff", "of which near threshold", "membranes within 1e-5 of V_th"],
                 rows, "llllrrrrr")


@table("coproc_returns", "coproc_returns.json")
def _coproc_returns(fig: dict) -> list[str]:
    rows = []
    for r in fig["rows"]:
        rel = f"{r['return_rel_diff'] * 100:.2f} %" if "return_rel_diff" in r else "—"
        err = (f"{r['action_err_mean']:.3f} / {r['action_err_max']:.3f} ({r['action_range']:.0f})"
               if "action_err_mean" in r else "—")
        rows.append([r["env"], r["actor"], r["config"], r["image"], pm(r["mean_return"], r["std_return"], 2), rel, err,
                     f(r["spikes_per_step"], 0), f(r["latency_us"], 0), f(r["energy_uj"], 2)])
    t = Table(["env", "actor", "neuron, T, τ", "image", "mean return ± std", "rel. diff to float32",
               "action err mean / max (range)", "spikes / RL step", "latency µs", "energy µJ"], rows, "llllrrrrrr")
    n = fig["episodes"]
    return [f"{n} episodes per image, seeds 0..{n - 1}.", "", *t.lines()]


# ------------------------------------------------------------------------------------------ rtos
@table("rtos", "rtos.json")
def _rtos(fig: dict) -> Table:
    fw = fig["firmware"]
    run0 = fw["runs"][0]

    def runs(xs: list[float]) -> str:
        return ", ".join(f(x, 0, True) for x in xs)

    return Table(["figure", "measured (median)", "every run", "target"], [
        [f"rtos task switches/s, virtual clock ({fig['tasks']} tasks, `yield YIELD`)",
         f(fig["rtos_switches_per_s"], 0, True), runs(fig["rtos_runs"]), ""],
        [f"asyncio switches/s, same run ({fig['tasks']} tasks, `await asyncio.sleep(0)`)",
         f(fig["asyncio_switches_per_s"], 0, True), runs(fig["asyncio_runs"]), ""],
        ["ratio rtos / asyncio", f"**{fig['ratio']:.2f}×**", "", "≥ 0.5×"],
        [f"real-time factor, {fw.get('task_set', 'firmware-like set')} ({f(run0['jobs'], 0, True)} jobs, "
         f"{f(run0['timer_events'], 0, True)} timer events in {fig['seconds']:g} s simulated, {run0['misses']} misses)",
         f"**{fw['median_rtf']:.1f}×**", runs([r["rtf"] for r in fw["runs"]]),
         "≥ 5×" if "rtf >= 5" in fig.get("targets", {}) else "≥ 50×"],
    ], "lrll")


# ------------------------------------------------------------------------------------------ training
def _lrs(r: dict) -> str:
    return f"{r['policy_lr']:g} / {r['q_lr']:g}"


@table("training", "train_shipped.json")
def _training(fig: dict) -> Table:
    rows = [[r["path"], r["env"], r["algo"], _lrs(r), str(r.get("total_steps", r["steps_trained"])), pm(r["eval_mean_return"], r["eval_std_return"]),
             f(r["last10_train_return"]), f(r["spikes_per_step"], 0), f(r["wall_s"] / 60)] for r in fig["runs"]]
    return Table(["run", "env", "algo", "actor lr / critic lr", "steps", "final eval return (mean ± std)",
                  "last-10 training return", "spikes / RL step", "wall (min)"], rows, "llllrrrrr")


def rel(x: float, y: float) -> str:
    """(x − y)/|y| as a signed percentage."""
    return f"{100 * (x - y) / abs(y):+.1f} %"


@table("hsac_vs_asac", "train_shipped.json")
def _hsac_vs_asac(fig: dict) -> Table:
    """Per env with both: HSAC against ASAC (same lrs and steps), final eval and last-10 training returns."""
    # paired by the step budget (total_steps), not the last logged episode's step, which varies with episode ends
    by = {(r["env"], r["algo"], r["policy_lr"], r["q_lr"], r.get("total_steps", r["steps_trained"])): r for r in fig["runs"]}
    rows = []
    for (env, algo, plr, qlr, steps), h in by.items():
        a = by.get((env, "asac", plr, qlr, steps))
        if algo != "hsac" or a is None:
            continue
        rows.append([env, f"{a['path']} / {h['path']}", f"{f(a['eval_mean_return'])} / {f(h['eval_mean_return'])}",
                     rel(h["eval_mean_return"], a["eval_mean_return"]),
                     f"{f(a['last10_train_return'])} / {f(h['last10_train_return'])}",
                     rel(h["last10_train_return"], a["last10_train_return"])])
    return Table(["env", "runs (ASAC / HSAC)", "final eval return, ASAC / HSAC", "HSAC vs ASAC",
                  "last-10 training return, ASAC / HSAC", "HSAC vs ASAC"], rows, "llrrrr")


@table("seeds_runs", "seeds.json")
def _seeds_runs(fig: dict) -> Table:
    return _training({"runs": fig["runs"]})


@table("seeds", "seeds.json")
def _seeds(fig: dict) -> Table:
    rows = [[g["env"], g["algo"], g.get("ann_matmul", "—"), _lrs(g), ", ".join(map(str, g["seeds"])),
             ", ".join(f(x) for x in g["final_returns"]), pm(g["mean"], g["std"]), f(g["median"]), f(g["last10_train_mean"])]
            for g in fig["groups"]]
    return Table(["env", "algo", "ANN products", "actor lr / critic lr", "seeds", "final eval return per seed",
                  "mean ± std over seeds", "median", "last-10 training return, mean"], rows, "lllllrrrr")


@table("train_throughput", "train_throughput.json")
def _train_throughput(fig: dict) -> list[str]:
    def ratio(key: str, what: str) -> str:
        return "—" if fig.get(key) is None else f"{fig[key]:.2f}× {what}"

    t = Table(["trainer", "env-steps/s (median)", "ratio"], [
        ["Stable-Baselines3 `SAC` (same sizes and hyperparameters)", f(fig["sb3_sac"]), "—"],
        ["ours `asac`, float32", f(fig["ours_asac_fp32"]), ratio("asac_fp32_over_sb3", "SB3")],
        ["ours `asac`, bf16 hidden products (`ann_matmul_bf16`)", f(fig["ours_asac_bf16"]) if fig.get("ours_asac_bf16") else "—",
         ratio("asac_bf16_over_sb3", "SB3 (target ≥ 2×)")],
        ["ours `hsac`, T = 16, both bf16 levers", f(fig["ours_hsac_bf16"]) if fig.get("ours_hsac_bf16") else "—",
         "—" if fig.get("hsac_bf16_over_asac_bf16") is None else f"{fig['hsac_bf16_over_asac_bf16']:.3f}× ours bf16 `asac` (target ≥ 0.35×)"],
        ["ours `hsac`, T = 16, float32 throughout", f(fig["ours_hsac_fp32"]), ratio("hsac_fp32_over_asac_fp32", "ours float32 `asac`")],
    ], "lrl")
    sizes = "-".join(map(str, fig["hidden"]))
    return [*cpu_line(fig), f"{fig['env']}, {sizes}, {fig['warmup']} warm-up steps, {fig['steps']} timed learning steps "
            f"({fig['snn_steps']} for hsac), torch {fig['torch_threads']} thread(s), median of {fig['repeats']} "
            "interleaved runs.", "", *t.lines(), "",
            f"FLOP floor: an HSAC update at T = 16 costs {fig['hsac_macs'] / fig['asac_macs']:.1f}× an ASAC update "
            f"(multiply-accumulates), so HSAC/ASAC ≤ {fig['hsac_over_asac_speed_floor']:.3f}× when both are "
            "compute-bound at the same FLOP/s."]


# train_throughput-{kind}.json: one table per CPU kind (train_throughput.json: the run from before the kind was
# recorded, on the Intel Xeon with AMX-BF16 its "Figures:" line names)
per_cpu_kind("train_throughput", "train_throughput", _train_throughput)


@table("wheelchair", "wheelchair.json")
def _wheelchair(fig: dict) -> list[str]:
    rows = []
    for a in fig["actors"]:
        s, b = a["session"], a["bare"]
        rows.append([a["actor"], f"{s['kernel_s']:.1f}", f"{s['rtf_wall']:.1f}×", f"{s['rtf_cpu']:.1f}×",
                     f"{s['flexion_cpu_us_per_rl_step']:.0f}", f"{b['cpu_us_per_rl_step']:.0f}",
                     f"{a['flexion_over_bare']:.1f}×", f"{a['session_over_bare']:.1f}×", f"{100 * s['bus_load']:.1f} %"])
    lines = [*cpu_line(fig), *Table(["actor", "session s (virtual)", "RTF wall", "RTF CPU", "flexion µs CPU / RL step",
                   "bare run µs / RL step", "flexion / bare", "session / bare", "bus load"], rows, "lrrrrrrrr").lines()]
    floor = fig.get("event_floor")
    if floor:  # figures from before the events were counted have no floor
        lines += [""] + [
            f"Per RL step of flexion, {a['actor']}: {a['session']['timer_events_per_rl_step']:.1f} timer events, "
            f"{a['session']['dispatches_per_rl_step']:.1f} task dispatches, {a['session']['frames_per_rl_step']:.1f} "
            f"frames; at the least CPython pays for each ({floor['timer_event_us']:.3f} µs a timer event: a heap "
            f"entry and an empty call; {floor['dispatch_us']:.3f} µs a dispatch: a deque and one generator send) the "
            f"kernel's floor is {a['floor_us_per_rl_step']:.1f} µs of the {a['session']['flexion_cpu_us_per_rl_step']:.0f}."
            for a in fig["actors"]]
    prof = fig.get("profile")
    if prof:
        lines += ["", "Where the time goes (one repetition, cProfile own time): " + ", ".join(
            f"{k} {100 * v:.0f} %" for k, v in prof["share"].items()) + "."]
    if prof and floor:  # only runs that counted their events: older ones profiled other code
        share = prof["share"]
        free = share.get("kernel", 0.0) + share.get("CAN (encode/decode, timing, bus, log)", 0.0)
        shipped = fig["actors"][-1]  # the shipped actor's row, the one the profile ran
        rest = shipped["session"]["flexion_cpu_us_per_rl_step"] * (1 - free)
        lines[-1] += (f" Were the kernel and the CAN path free ({100 * free:.0f} %), the rest would still be ≈ {rest:.0f} µs "
                      f"per RL step, {rest / shipped['bare']['cpu_us_per_rl_step']:.1f}× the bare run (shipped actor; "
                      "the shares are indicative: profiling inflates small calls most, and the built-ins every part calls count as "
                      "\"other\").")
    fc = fig.get("frame_costs")
    if fc:
        rest = fc["frame_path_us"] - fc["kernel_events_us"] - fc["encode_in_process_us"] - fc["stuff_bits_us"] \
            - fc["decode_us"] - fc["monitor_us"]
        lines += ["", f"One force frame, measured alone (CPU µs, best of 3): the whole path {fc['frame_path_us']:.1f} "
                  f"(ADC timer, arbitration, end of frame, monitor, RX queue, RX task); of it the kernel's events "
                  f"{fc['kernel_events_us']:.1f}, encoding {fc['encode_in_process_us']:.2f} in process (cantools: "
                  f"{fc['encode_cantools_us']:.2f}, paid where bytes leave the process), exact stuff bits "
                  f"{fc['stuff_bits_us']:.2f}, decoding {fc['decode_us']:.2f}, the bus monitor {fc['monitor_us']:.2f}, "
                  f"the rest ({rest:.1f}) the bus's own book-keeping (queueing, arbitration, end of frame, routing, "
                  "counters) and the ADC callback that builds the signals."]
    fid = fig.get("fidelity")
    if fid:
        f = fid["summary"]
        lines += ["", f"Fidelity over {fid['seeds']} seeds (one repetition each): env {f['env_noise']['mean']:.2f} ± "
                  f"{f['env_noise']['std']:.2f}, wheelchair {f['wheelchair_noise']['mean']:.2f} ± "
                  f"{f['wheelchair_noise']['std']:.2f} with 0.2 N sensor noise; noise off: env {f['env_quiet']['mean']:.2f}, "
                  f"wheelchair {f['wheelchair_quiet']['mean']:.2f}, env with the wheelchair's quantisation "
                  f"{f['env_quiet_quantised']['mean']:.2f} (equal on every seed: {'yes' if fid['quiet_exact'] else 'NO'})."]
    wall = fig.get("wall")
    if wall and wall.get("lateness"):
        lat = wall["lateness"]
        lines += ["", f"Wall clock ({wall['kernel_s']:.1f} s): lateness mean {lat['mean_us']:.0f} µs, p99 {lat['p99_us']} µs, "
                  f"max {lat['max_us']} µs over {lat['count']} waits; {wall['rl_steps']} RL steps, {wall['late_steps']} late; "
                  f"{len(wall['protective_stops'])} protective stops."]
    return lines


# One table per CPU kind measured: benchmarks/wheelchair.py and benchmarks/coproc.py write
# wheelchair-{kind}.json and coproc_speed-{kind}.json (wheelchair.json, coproc_speed.json: the runs from before
# the kind was recorded, on the machine their "Figures:" line names).
per_cpu_kind("wheelchair", "wheelchair", _wheelchair)


def _wheelchair_compiled(fig: dict) -> list[str]:
    p, c = fig["pure"], fig["compiled"]
    same = ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in fig["reference_equal"].items())
    t = Table(["tree", "flexion µs CPU / RL step", "bare run µs / RL step", "flexion / bare", "RTF CPU"],
              [["this checkout (CPython)", f"{p['flexion_us']:.0f}", f"{p['bare_us']:.0f}", f"{fig['pure_over_bare']:.1f}×",
                f"{p['rtf_cpu']:.1f}×"],
               [f"{len(fig['modules'])} modules compiled by Cython", f"{c['flexion_us']:.0f}", f"{c['bare_us']:.0f}",
                f"{fig['compiled_over_bare']:.1f}×", f"{c['rtf_cpu']:.1f}×"]], "lrrrr")
    return [*cpu_line(fig), *t.lines(), "",
            f"Compiled / pure: {fig['speedup']:.2f}× faster per RL step of flexion (best of {fig['repeats']} alternating "
            f"runs of {fig['repetitions']} repetitions each). The compiled copy's fixed-seed reference sessions "
            f"byte-identical: {same}; same returns in the timed sessions: {'yes' if fig['same_returns'] else 'NO'}. "
            f"Modules: {', '.join(fig['modules'])}."]


per_cpu_kind("wheelchair_compiled", "wheelchair_compiled", _wheelchair_compiled)
per_cpu_kind("coproc_speed", "coproc_speed", _coproc_speed)


@table("safety_reaction", "safety_reaction.json")
def _safety_reaction(fig: dict) -> list[str]:
    rows = []
    for r in fig["triggers"]:
        frame = "—" if r["frame_after_onset_us"] is None else str(r["frame_after_onset_us"])
        goal = f"≤ {r['window_us'] // 1000} ms window + period" if r["flood"] else f"≤ {r['goal_us']}"
        rows.append([r["trigger"], r["hazard"], r["cause"], str(r["reaction_us"]), frame, str(r["pulses_after_trip"]),
                     goal, "yes" if r["meets_goal"] else "NO"])
    t = Table(["trigger", "hazard", "stop cause", "onset → trip (motion off), µs", "onset → stop frame, µs",
               "pulses after trip", "goal, µs", "met"], rows, "lllrrrlr")
    worst = max((r["reaction_us"] for r in fig["triggers"] if not r["flood"]), default=0)
    return [*t.lines(), "", f"Worst reaction of the per-frame triggers {worst} µs (the flood and bus-error triggers "
            f"are judged per 10 ms window); pulses after any trip: {sum(r['pulses_after_trip'] for r in fig['triggers'])} "
            "in all. The trip drops the drive's enable line, so motion ends at the trip; the stop frame follows — "
            "after the whole flood when the flood's identifier is below 0x010, as on real CAN, and never (—) from "
            "a controller that is bus-off."]


@table("denv_pace", "denv_pace.json")
def _denv_pace(fig: dict) -> list[str]:
    def opt(x: float | None, fmt: str = "{:.2f}") -> str:
        return "—" if x is None else fmt.format(x)

    def paced(r: dict) -> str:  # benchmarks/denv_pace.py's verdict (every episode at the pace, envs.pace)
        return "yes" if r["at_pace"] else "no"

    chosen = any(r.get("final") is not None for r in fig["runs"])  # actors chosen on validation episodes
    validation = sorted({r["select_episodes"] for r in fig["runs"] if r.get("final") is not None})  # as each run was chosen
    rows = [[f"`{r['name']}`", r["kind"], pm(r["mean_return"], r["std_return"]), f"{r['arrived']}/{r['episodes']}",
             opt(r["time_over_duration_mean"]), opt(r["peak_over_min_jerk_max"]), opt(r.get("device_peak_over_min_jerk_max")),
             paced(r), opt(r.get("torque_jump_max"))] + ([opt(r.get("selected_step"), "{:d}"),
                           "—" if r.get("final") is None else f"{r['final']['mean_return']:.1f}, {r['final']['arrived']}/"
                           f"{r['final']['episodes']}, {paced(r['final'])}"] if chosen else []) for r in fig["runs"]]
    head = ["run", "algo", "return (mean ± std over episodes)", "episodes reaching θ*", "movement time / D (mean)",
            "peak speed / min-jerk peak (max)", "… where the device could ease off (max)", "at the prescribed pace",
            "largest one-step torque change / τ_max"]
    lines = Table(head + (["step chosen", "final actor: return, reaching θ*, at the pace"] if chosen else []), rows,
                  "llrrrrrlr" + ("rl" if chosen else "")).lines()
    groups = [[g["kind"], str(g["seeds"]), str(g["all_arrived"]), str(g["paced"]), pm(g["mean_return"], g["std_return"])]
              + ([str(g.get("final_paced", "—")), opt(g.get("final_mean_return"), "{:.1f}")] if chosen else []) for g in fig["groups"]]
    lines += ["", *Table(["algo", "seeds", "seeds with every episode reaching θ*", "seeds also at the pace", "mean return over seeds"]
                         + (["final actors: seeds at the pace", "final actors: mean return"] if chosen else []), groups,
                         "lrrrr" + ("rr" if chosen else "")).lines()]
    lines += ["", f"{fig['episodes']} deterministic episodes per run; pace: movement time within ±{100 * fig['pace_tolerance']:.0f} % "
              f"of D and peak speed ≤ {fig['peak_limit']}× the minimum-jerk peak over the steps where the device could ease off "
              "(τ_s > 1 % of τ_max: it cannot brake a patient who lifts the arm faster on their own)"
              + (f"; SB3 SAC: default hyperparameters, 128-128, {fig['sb3_steps']} steps."
                 if any(r["kind"] == "sb3_sac" for r in fig["runs"]) else ".")
              + (f" Each seed's actor (SB3: model) is the best of those kept every "
                 f"{'/'.join(sorted({str(r.get('select_every') or fig.get('sb3_keep_every')) for r in fig['runs'] if r.get('final')}))} "
                 f"steps and the final one on {'/'.join(map(str, validation))} validation episodes (seeds 20000…; "
                 "`neurehab select`, SB3: "
                 "`--sb3-select`); the evaluation episodes above are seeds 10000–10009." if chosen else "")]
    return lines


# the same table for DENV pace experiments beside the procedure's (other budgets, other reward weights)
table("denv_pace_tries", "denv_pace_tries.json")(_denv_pace)
table("denv_pace_paper", "denv_pace_paper.json")(_denv_pace)


@table("mujoco", "mujoco.json")
def _mujoco(fig: dict) -> list[str]:
    """Our runs per (env, algo), then the published SAC figures beside them, then the HalfCheetah budget."""
    def variant(r: dict) -> str:  # mujoco_tasks.variant, as it stored it (rows from before it: the algo)
        return r.get("variant", r["algo"])

    by_group = {(r["env"], variant(r), r["total_steps"]): [] for r in fig["runs"]}
    for r in fig["runs"]:
        by_group[(r["env"], variant(r), r["total_steps"])].append(r)
    rows = []
    for g in fig["groups"]:
        label = g.get("variant", g["algo"])
        runs = [r for steps in g["total_steps"] for r in by_group[(g["env"], label, steps)]]
        loads = [r["load_1min"]["mean"] for r in runs if r.get("load_1min")]
        goal = "—" if g["goal"] is None else f"≥ {g['goal']:g}: {'met' if g['goal_met'] else '**not met**'}"
        rows.append([g["env"], label, ", ".join(map(str, g["total_steps"])), ", ".join(map(str, g["seeds"])),
                     ", ".join(f(x) for x in g["final_returns"]), pm(g["mean"], g["std"]), goal,
                     ", ".join(f(r["spikes_per_step"], 0) for r in runs), ", ".join(f(r["wall_s"] / 60) for r in runs),
                     f(g["steps_per_s"], 0), ", ".join(f(x) for x in loads) if loads else "—"])
    lines = Table(["env", "algo", "steps", "seeds", "final eval return per seed", "mean ± std over seeds", "goal",
                   "spikes / RL step", "training wall (min)", "steps/s", "load (1-min mean)"], rows, "llrlrrlrrrr").lines()
    lines += ["", f"{fig['episodes']} deterministic evaluation episodes per run (seeds 10000…). Published SAC figures "
              "beside them:", ""]
    lines += Table(["task", "source", "env", "steps", "return", "protocol", "at our step count"],
                   [[p["task"], f"[{p['source']}]({p['url']})", p["env_version"], f(p["steps"], 0, True),
                     pm(p["mean"], p["std"], 2), p["protocol"], "no"] for p in fig["published"]], "lllrrll").lines()
    hc = fig["halfcheetah"]
    lines += ["", fig["published_not_found"]]
    if hc["trained"]:
        for goal in fig.get("relative_goals", []):
            lines += ["", f"{goal['env']}: {goal['algo']} / {goal['reference']} mean return = "
                      f"{'—' if goal['ratio'] is None else f(goal['ratio'], 3)} at {', '.join(map(str, goal['steps']))} steps "
                      f"(goal ≥ {1 - goal['shortfall_allowed']:g}, same steps: {'yes' if goal['same_steps'] else 'no'}): "
                      f"{'met' if goal['met'] else '**not met**'}."]
        return lines
    budget = "; ".join(f"{algo} ≈ {f(v['steps_in_budget'], 0, True)} steps (at {f(v['steps_per_s_measured'], 0)} steps/s)"
                       for algo, v in hc["per_algo"].items())
    lines += ["", f"{hc['env']}: not trained ({hc['reason']}). A "
              f"{hc['minutes_per_run']:g}-minute run at the InvertedPendulum runs' measured rates (the loads above) "
              f"would be {budget}."]
    return lines



@table("link_reliability", "link_reliability.json")
def _link_reliability(fig: dict) -> list[str]:
    rows = [[k, str(fig[key])] for k, key in (
        ("cuts (random byte offsets)", "cuts"), ("image uploads resumed after a cut", "resumed_uploads"),
        ("telemetry records", "telemetry_records"), ("rows lost", "rows_lost"), ("rows duplicated", "rows_duplicated"),
        ("rows differing from what was sent", "rows_mismatched"), ("unverified image active", "unverified_active"),
        ("wheelchair left without a runnable actor", "stops_not_by_design"),
        ("previous actor replaced by a cut", "previous_actor_replaced"), ("wrong state after the final docking", "final_state_wrong"))]
    phases = ", ".join(f"{n} {p}" for p, n in sorted(fig["cuts_by_phase"].items(), key=lambda kv: -kv[1]))
    return Table(["dock link under cuts", "count"], rows).lines() + [
        "", f"{fig['trials']} wheelchairs, {fig['cut_attempts']} cut dockings then one clean one each; cuts by phase: {phases}."]


@table("link_fleet", "link_fleet.json")
def _link_fleet(fig: dict) -> Table:
    d = fig["docking_s"]
    return Table(["wheelchairs at once", "records each", "completed", "rows stored once", "images installed",
                  "docking p50 (s)", "docking p99 (s)", "server peak RSS (MiB)"],
                 [[str(fig["wheelchairs"]), str(fig["records_each"]), f"{fig['dockings_completed']}/{fig['wheelchairs']}",
                   f"{fig['rows_distinct']}/{fig['rows_expected']}", str(fig["images_installed"]), f"{d['p50']:.2f}",
                   f"{d['p99']:.2f}", f"{fig['server_peak_rss_mib']:.1f}" if fig.get("server_peak_rss_mib") else "—"]])


@table("clinic_week", "clinic_week.json")
def _clinic_week(fig: dict) -> list[str]:
    """A clinic's week: per patient the first and the last session from their progress report, whether the report
    follows the patient's declared course, then the checks, the gates and what each step cost."""
    def span(p: dict, key: str, digits: int) -> str:
        return f"{f(p.get(key + '_first'), digits)} → {f(p.get(key + '_last'), digits)}"

    per = fig["per_patient"]
    rows = [[f"`{pid}`", p.get("course", p["profile"]), p["chair"], str(p["sessions"]), span(p, "rom_deg", 1),
             f"{p['repetitions_first']} → {p['repetitions_last']} of {p['repetitions_asked']}",
             span(p, "rep_time_s", 2) + f" ({f(p['pace_s'], 1)})", span(p, "effort_nm", 2), span(p, "resistance_nm", 2),
             span(p, "strain_peak_n", 1), str(p["stops"]), ", ".join(f"`{a}`" for a in p["actors"])]
            for pid, p in per.items()]
    lines = Table(["patient", "course", "chair", "sessions", "ROM (°) first → last", "reps done", "s / rep (pace D)",
                   "effort (N·m)", "resistance (N·m)", "peak strain (N)", "stops", "actors"], rows,
                  "llllrrrrrrrl").lines()
    agree = {pid: p["agreement"] for pid, p in per.items() if p.get("agreement")}
    if agree:
        def series(v: list) -> str:
            return ", ".join(f(x, 2) for x in v)

        lines += ["", *Table(["patient", "declared parameter, per session", "report's figure, per session",
                              "signs of first → last agree", "Spearman ρ over sessions"],
                             [[f"`{pid}`", f"`{a['parameter']}` {series(a['truth'])}", f"`{a['figure']}` {series(a['reported'])}",
                               {True: "yes", False: "**no**", None: "—"}[a["sign_agrees"]], f(a["spearman"], 2)]
                              for pid, a in agree.items()], "lllrr").lines()]
    queued = sum(c["queued"] for c in fig["per_chair"].values())
    every = [g for c in fig["per_chair"].values() for g in c.get("gates", [])]
    gates = [g["difference_pct"] for g in every if g.get("difference_pct") is not None]
    paired = sum(g.get("episodes", 0) for g in every)
    gate_line = (f" The gate's fine-tuned − current mean return on the fitted patient: {f(min(gates), 2)} % to "
                 f"{f(max(gates), 2)} % of the current (median {f(statistics.median(gates), 2)} %)" if gates else "")
    if gate_line and paired:
        gate_line += (f"; the fine-tuned actor did better in {sum(g.get('episodes_candidate_better', 0) for g in every)} "
                      f"of {paired} paired gate episodes (the same seed for both)")
    gate_line += "." if gate_line else ""
    t = {k: fig[k] for k in ("session_s", "finetune_s", "report_s")}
    return lines + [
        "", f"{fig['chairs']} chairs, {fig['patients']} patients, {fig['sessions_each']} sessions each of "
        f"{fig['repetitions_each']} repetition(s), a fine-tune of every chair between days ({fig['finetune_steps']} HSAC "
        f"steps, {fig['episodes']} episode(s) per SPTTQ cut-off and gate): {fig['sessions_with_identity']}/"
        f"{fig['sessions_expected']} sessions at the dock with their identity, {fig['rows_stored']}/{fig['rl_steps_run']} "
        f"RL-step records stored once, {fig['rows_left_unsent']} left unsent; {fig['finetunes']} fine-tunes, {queued} "
        f"queued by the gate.{gate_line} Wall time {f(fig['wall_s'], 0)} s: a session with its two dockings "
        f"{f(t['session_s']['mean'], 1)} s, a fine-tune {f(t['finetune_s']['mean'], 1)} s, a progress report "
        f"{f(t['report_s']['mean'], 1)} s (means).", *_clinic_view_line(fig.get("view"))]


def _clinic_view_line(view: dict | None) -> list[str]:
    """The week's dock in headless chromium (``--view``), where the run had one."""
    if not view:
        return []
    pages = ", ".join(f"{name} {p['status']} ({p['images'] - p['images_broken']}/{p['images']} images)"
                      for name, p in view["pages"].items())
    return ["", f"In the dock's web view (chromium): {pages}; {view['chairs_named']}/{view['chairs']} chairs named on "
            f"the fleet page, {view['session_rows_dated']}/{view['sessions']} dated session rows on `{view['patient']}`'s "
            f"page, {len(view['problems'])} console errors or failed requests."]


@table("power_cut", "power_cut.json")
def _power_cut(fig: dict) -> list[str]:
    rows = [[k, str(fig[key])] for k, key in (
        ("power cuts (one random flash operation each)", "cuts"), ("chairs without a verified runnable actor", "bricked"),
        ("anti-rollback floor lowered", "rollbacks"), ("records lost", "rows_lost"),
        ("records stored twice", "rows_duplicated"), ("records stored with other content", "rows_mismatched"),
        ("records refused by the dock", "rows_refused"), ("wrong state after the resumed scenario", "final_state_wrong"))]
    return Table(["chair flash under power cuts", "count"], rows).lines() + [
        "", f"{fig['ops_per_scenario']} flash operations per scenario (transfer, test boot, confirm, two uploads of "
        f"{fig['records_per_session']} records), {fig['wall_s']:.0f} s."]


def _finetune_table(fig: dict) -> list[str]:
    """Per patient: generic vs fine-tuned actor (mean ± std over seeds of each seed's mean), then the gate and the fit."""
    seeds = fig["seeds"]

    def stat(patient: str, who: str, key: str) -> tuple[float, float]:
        xs = [s["eval"][patient][who][key] for s in seeds]
        m = sum(xs) / len(xs)
        return m, (sum((x - m) ** 2 for x in xs) / len(xs)) ** 0.5

    rows = []
    for p in fig["patients"]:
        (gr, grs), (tr, trs) = stat(p, "generic", "return"), stat(p, "finetuned", "return")
        (dr, drs) = stat(p, "deployed", "return")
        (gs, gss), (ts, tss) = stat(p, "generic", "strain"), stat(p, "finetuned", "strain")
        stops = [sum(s["eval"][p][w]["stops"] for s in seeds) for w in ("generic", "finetuned")]
        runs = sum(s["eval"][p]["generic"]["episodes"] for s in seeds)
        rows.append([p + (" (tuned for)" if p == fig["patient"] else ""), pm(gr, grs), pm(tr, trs), rel(tr, gr),
                     pm(dr, drs), pm(gs, gss, 2), pm(ts, tss, 2), f"{stops[0]}/{runs}", f"{stops[1]}/{runs}"])
    errs = [s["fit_error"]["rmse_nm"] for s in seeds]
    rels = [s["fit_error"]["relative"] for s in seeds]
    kinds = [s["fit"]["profile"]["kind"] for s in seeds]
    critics = sorted({s["train"].get("critics", "new") for s in seeds})
    accepted = sum(bool(s["gate"]["accepted"]) for s in seeds)
    return Table(["patient", "generic return", "fine-tuned return", "Δ", "deployed (after the gate)", "generic strain",
                  "fine-tuned strain", "generic stops", "fine-tuned stops"], rows, "lrrrrrrrr").lines() + [
        "", f"{len(seeds)} seeds; per seed one {fig['repetitions']}-repetition wheelchair session with the "
        f"{fig['patient']} patient uploaded, {fig['steps']} fine-tuning steps from {fig['generic_actor']} with "
        f"{' / '.join(critics)} critics, {fig['episodes']} evaluation episodes per patient and actor. The gate queued "
        f"{accepted} of {len(seeds)} candidates. Fitted shape: {', '.join(kinds)}; fit error against the true profile "
        f"{f(sum(errs) / len(errs), 3)} N·m RMS ({f(100 * sum(rels) / len(rels), 1)} % of its RMS torque)."]


table("finetune", "finetune.json")(_finetune_table)
table("finetune_new_critics", "finetune_new_critics.json")(_finetune_table)


def _population(fig: dict) -> list[str]:
    """Per env: each actor's goal figure per named profile and on the held-out population draws, then by kind."""
    groups = [*fig["profiles"], "population"]
    lines: list[str] = []
    for env_id, rows in fig["envs"].items():
        dynamic = env_id.endswith("Dynamic-v0")

        def cell(g: dict) -> str:
            if dynamic:
                frac = g["held_fraction"]
                return f"{g['held_where_tracking_holds']}/{g['tracking_at_pace']}" + ("" if frac is None else f" ({frac:.2f})")
            return f"{g['score']:.3f}" + (f" ({g['beats_tracking']} ahead)" if g["beats_tracking"] else "")

        def returns(g: dict) -> str:
            return pm(g["mean_return"], g["std_return"])

        head = ["actor", "algo", "trained on", *[f"{g} ({fig['draws'] if g == 'population' else fig['episodes']})" for g in groups]]
        what = ("at the pace where the tracking controller is (fraction)" if dynamic
                else "normalised score, 0 constant action, 1 tracking (episodes ahead of tracking)")
        lines += [f"**{'DENV' if dynamic else 'KENV'}** — {what}:", ""]
        lines += Table(head, [[f"`{r['name']}`", r["algo"], r["patient"], *[cell(r["groups"][g]) for g in groups]] for r in rows],
                       "lll" + "r" * len(groups)).lines()
        lines += ["", "Mean return ± std over the same episodes:", ""]
        lines += Table(head, [[f"`{r['name']}`", r["algo"], r["patient"], *[returns(r["groups"][g]) for g in groups]] for r in rows],
                       "lll" + "r" * len(groups)).lines()
        kinds = sorted({k for r in rows for k in r["groups"]["population"]["by_kind"]})
        by_kind = []
        for r in rows:
            bk = r["groups"]["population"]["by_kind"]
            by_kind.append([f"`{r['name']}`", *[("—" if k not in bk else
                            (f"{bk[k]['held']}/{bk[k]['tracking_at_pace']}" if dynamic else f"{bk[k]['score']:.3f}")) for k in kinds]])
        counts = {k: next(r["groups"]["population"]["by_kind"][k]["episodes"] for r in rows if k in r["groups"]["population"]["by_kind"])
                  for k in kinds}
        lines += ["", "Population draws by the patient's kind:", ""]
        lines += Table(["actor", *[f"{k} ({counts[k]})" for k in kinds]], by_kind, "l" + "r" * len(kinds)).lines()
        if dynamic:
            t = rows[0]["groups"]
            lines += ["", "The tracking controller reaches θ* at the pace in "
                      + ", ".join(f"{t[g]['tracking_at_pace']}/{t[g]['episodes']} {g}" for g in groups) + " episodes."]
        lines.append("")
    lines.append(f"Named profiles: {fig['episodes']} deterministic episodes each (seeds 10000…); population: {fig['draws']} "
                 f"held-out draws of `{fig['population']}` (seeds 30000…), the same patients for every actor.")
    return lines


table("population_shipped", "population_shipped.json")(_population)
table("population", "population.json")(_population)


def _feedback(fig: dict) -> Table:
    """Per DENV actor: the median patient gain and lag gain (benchmarks/feedback.py)."""
    return Table(["actor", "algo", "trained on", "patient gain −∂τ_s/∂τ_p (N·m per N·m)", "lag gain −∂τ_s/∂θ (N·m per rad)",
                  "states"], [[f"`{r['name']}`", r["algo"], r["patient"], f(r["patient_gain"], 2), f(r["lag_gain"], 1),
                               str(r["states"])] for r in fig["runs"]], "lllrrr")


table("feedback_shipped", "feedback_shipped.json")(_feedback)
table("feedback", "feedback.json")(_feedback)


@table("personalise", "personalise.json")
def _personalise(fig: dict) -> list[str]:
    """Per patient: the three arms' mean returns over seeds and (c) − (b) with its spread."""
    dynamic = any("generic_at_pace" in p for p in fig["patients"])
    rows = []
    for p in fig["patients"]:
        paced = (lambda arm: f" ({p[f'{arm}_at_pace']}/{p['episodes']})") if dynamic else (lambda arm: "")
        rows.append([p["patient"], f(p["generic"]) + paced("generic"), f(p["continued"]) + paced("continued"),
                     f(p["finetuned"]) + paced("finetuned"), pm(p["gain_mean"], p["gain_std"]),
                     "yes" if p["personalised"] else "no", f(p["finetuned"] - p["generic"]),
                     f"{p['gate_accepted']}/{p['seeds']}"])
    head = ["patient", "(a) generic", "(b) continued on the population", "(c) fine-tuned on the fitted patient",
            "(c) − (b), mean ± std over seeds", "gain beyond the spread", "(c) − (a)", "gate passed"]
    claimed = sum(p["personalised"] for p in fig["patients"])
    return Table(head, rows, "lrrrrlrr").lines() + [
        "", f"Generic actor `{fig['generic_actor']}` ({fig['env']}, trained on `{fig['population']}`); seeds "
        f"{', '.join(map(str, fig['seeds']))}; arms (b) and (c) train {fig['steps']} steps each; each arm "
        f"{fig['episodes']} evaluation episodes on the patient's true profile" + (" (in brackets: episodes at the pace)" if dynamic else "")
        + f"; the uploaded session has {fig['repetitions']} repetitions. Personalisation beyond the spread on {claimed} of "
        f"{len(fig['patients'])} patients."]


@table("demo_run", "demo_run.json")
def _demo_run(fig: dict) -> list[str]:
    """``neurehab demo`` timed with its stages, then the worst-case inference of the flashable images."""
    d = fig["demo"]
    starts = [st["start_s"] for st in d["stages"]] + [round(d["wall_s"])]
    stages = Table(["stage", "began at (s)", "took (s)"],
                   [[f"{st['n']}. {st['title']}", str(st["start_s"]), str(starts[i + 1] - st["start_s"])]
                    for i, st in enumerate(d["stages"])], "lrr").lines()
    lines = [f"`neurehab demo`: exit code {d['rc']}, **{d['wall_s']:.0f} s** end to end (install not included).", "",
             *stages]
    if d["rc"] == 0:
        a, g = d["analysis"], d["gate"]
        lines += ["", f"First session's timing analysis: control's bound {a['control_bound_us']} µs against its "
                  f"{a['control_deadline_us']} µs deadline (inference suspension allowed: {a['inference_bound_us']} µs), "
                  f"{'schedulable' if a['schedulable'] else 'NOT schedulable'}. Acceptance gate: "
                  f"{'queued' if g['accepted'] else 'refused'} (fine-tuned {g['candidate_return']:.1f} against the current "
                  f"actor's {g['current_return']:.1f} on the fitted patient, {g['episodes']} episodes). Telemetry rows "
                  f"stored at the dock: {d['rows_stored']}."]
    rows = [[f"`{b['actor']}`", "-".join(map(str, b["hidden"])), f(b["worst_case_latency_us"], 0, True),
             str(b["coproc_deadline_us"]), str(b["control_deadline_us"]),
             "yes" if b["worst_case_latency_us"] <= min(b["coproc_deadline_us"], b["control_deadline_us"]) else "**no**"]
            for b in fig["worst_case"]]
    lines += ["", *Table(["int8 image (Leaky, T = 16)", "hidden", "worst-case inference µs", "inference timeout µs",
                          "RL-step deadline µs", "fits both"], rows, "llrrrl").lines()]
    return lines


@table("cluster", "cluster.json")
def _cluster(fig: dict) -> list[str]:
    """Local Ray's start-up, and the smoke sweep sequential vs on a 2-CPU local Ray (medians)."""
    st, seq, ray = fig["startup"]["median"], fig["sequential"], fig["ray_2cpu"]
    t = Table(["measured (median)", "seconds"], [
        ["local Ray: `import ray`", f(st["import_s"], 2)],
        ["local Ray: `ray.init(num_cpus=2)`", f(st["init_s"], 2)],
        ["local Ray: first task (starts a worker)", f(st["first_task_s"], 2)],
        ["local Ray: `ray.shutdown()`", f(st["shutdown_s"], 2)],
        [f"{fig['runs']}-run smoke sweep, `--local` (sequential): whole command", f(seq["command_s"])],
        [f"{fig['runs']}-run smoke sweep, `--local`: the runs alone", f(seq["sweep_s"])],
        [f"{fig['runs']}-run smoke sweep, local Ray with 2 CPUs: whole command", f(ray["command_s"])],
        [f"{fig['runs']}-run smoke sweep, local Ray: the runs alone", f(ray["sweep_s"])],
    ], "lr")
    return [f"`{fig['spec']}`, median of {fig['repeats']} alternating repeats, each a fresh process and output folder.",
            "", *t.lines(), "",
            f"Ray with 2 CPUs against sequential: {fig['speedup_command']:.2f}× for the whole command, "
            f"{fig['speedup_sweep']:.2f}× for the runs alone; the actors of the two executors were "
            + ("byte-identical in every repeat." if fig["identical"] else "NOT identical (a bug).")]


# ------------------------------------------------------------------------------------------ SPTTQ (Table II)
@table("table2", "table2.json")
def _table2(fig: dict) -> list[str]:
    def beside(ours: str, paper: Any, digits: int = 0) -> str:
        return ours if paper is None else f"{ours} ({f(float(paper), digits, True)})"

    lines: list[str] = []
    for name, tab in fig["tables"].items():
        rows = []
        for r in tab["rows"]:
            p = r.get("paper") or {}
            energy = "—" if r.get("energy_uj") is None else f"{f(r['energy_uj'], 2)} ({f(r['energy_decrement_pct'])} %)"
            trained = {True: "yes", False: "no", None: "—"}
            rows.append([
                r["label"], beside(str(r["time_steps"]) if r["time_steps"] is not None else "—", p.get("time_steps")),
                r["neuron"], beside(f(r.get("spikes_per_rl_step"), 0, True), p.get("spikes_per_rl_step")),
                beside(f(r["power_decrement_pct"], 2), p.get("power_decrement_pct"), 2), energy,
                beside(f(r.get("time_steps_per_episode"), 0, True), p.get("time_steps_per_episode")),
                beside(f(r.get("time_step_decrement_pct"), 2), p.get("latency_decrement_pct"), 2),
                f(r["latency_decrement_pct"], 2),
                beside(pm(r["mean_return"], r["std_return"], 0), p.get("reward")), f(r["score"], 3),
                f"{trained[r['beats_untrained']]} ({trained[p.get('trained')]})",
                "—" if r.get("meets_goal") is None else
                f"{trained[r['meets_goal']]} ({f(r.get('raw_loss_pct'), 1)} % / {f(r.get('score_loss_pct'), 1)} %)"])
        t = Table(["row", "time steps", "neuron", "spikes / RL step", "power decr. % (spikes)",
                   "energy µJ / inference (decr. %)", "time steps / episode", "time-step decr. %",
                   "latency decr. % (chip)", "reward", "score", "beats untrained",
                   "goal (raw / score loss)"], rows, "llllrrrrrrrll")
        u = tab["untrained"]
        ref = tab.get("reference") or {}
        paper = " Paper's figures (its KENV Table II) in brackets." if tab.get("env", "kenv") == "kenv" else ""
        asac = f" and `{tab['asac']}`" if tab.get("asac") else " (no ASAC run here)"
        lines += [f"**{name}** — `{tab['hsac']}` (T = {tab['T']}, τ = {tab['tau']}){asac}, "
                  f"{tab['episodes']} episodes from seed {tab['seed']}, chip profile {tab['profile']}, "
                  f"{f(tab.get('wall_s'), 0)} s.{paper} Score: 0 = constant action "
                  f"({f(ref.get('constant'))}), 1 = tracking controller ({f(ref.get('tracking'))}). Untrained actor of the "
                  f"same size: {pm(u['mean_return'], u['std_return'], 0)} (score {f(u.get('score'), 3)}).", "", *t.lines()]
        tu = tab.get("tuning")
        if tu:
            ex = "; ".join(f"{n} ε = {e['eps']:g}, m = {e['m']}" for n, e in tu["exit"].items())
            lines += ["", f"Tuned τ and (ε, m) on {tu['episodes']} other episodes (seeds from {tu['seed']}; grid ε "
                      f"{', '.join(f'{e:g}' for e in tu['grid']['eps'])} × m {', '.join(map(str, tu['grid']['m']))}): "
                      f"τ = {tu['tau']['k']} {tu['tau']['neuron']}; early exit {ex}. Goal (≥ {f(tab['goal']['saved_pct'], 0)} % "
                      f"of spikes and time steps saved, ≤ {f(tab['goal']['raw_loss_pct'], 0)} % raw and ≤ "
                      f"{f(tab['goal']['score_loss_pct'], 0)} % score loss) met by: "
                      f"{', '.join(tab['goal']['met_by']) or 'no row'}."]
        prov = tab.get("provenance")
        if prov:
            lines += ["", f"Table made {prov['date']} by `{prov['command']}`"
                      f" (commit {str((prov.get('git') or {}).get('commit'))[:7]})."]
        lines += [*([""] + [f"- {n}" for n in tab["notes"]] if tab["notes"] else []), ""]
    for name, why in fig.get("skipped", {}).items():
        lines.append(f"Pair {name} left out: {why}.")
    return lines[:-1] if lines and lines[-1] == "" else lines


# ------------------------------------------------------------------------------------------ NIR cross-checks
@table("nir", "nir.json")
def _nir(fig: dict) -> list[str]:
    def per_layer(xs: Sequence[int]) -> str:
        return " / ".join(f(float(x), 0, True) for x in xs)

    rows = []
    for r in fig["rows"]:
        exit_rule = r.get("early_exit")
        neuron = f"{r['neuron']}, τ = {r['tau']}" + (f", exit ε = {exit_rule['eps']:g}, m = {exit_rule['m']}" if exit_rule else "")
        rows.append([r["check"], r["network"], "-".join(map(str, r["hidden"])), r["readout"], neuron, str(r["rl_steps"]),
                     f"{r['max_action_diff']:.1e}", f"{r['max_mean_diff']:.1e}", per_layer(r["spike_mismatches"]),
                     per_layer(r["reference_spikes"]),
                     f"{r['rl_steps_with_spike_mismatch']} ({r['of_which_near_threshold']}; "
                     f"{r['first_mismatches_near_threshold']}/{r['episodes_with_mismatch']})",
                     f"{r['max_action_diff_where_spikes_agree']:.1e}"])
    t = Table(["check", "network", "hidden", "readout", "neuron", "RL steps", "max abs Δaction", "max abs Δmean",
               "spike mismatches per layer", "spikes per layer",
               "RL steps with a mismatch (near V_th; episodes whose first is near V_th)", "max abs Δaction where spikes agree"],
              rows, "lllllrrrrrrr")
    v = fig.get("versions", {})
    lines = [*t.lines(), "", "Versions: " + ", ".join(f"{k} {v[k] or 'not installed'}" for k in sorted(v)) + "."]
    for s in fig.get("skipped", []):
        lines.append(f"Check {s['check']} skipped: {s['reason']}.")
    return lines


# ------------------------------------------------------------------------------------------ the generator
def load_source(results_dir: Path, source: str) -> dict[str, Any]:
    path = results_dir / source
    if not path.is_file():
        raise ResultsError(f"{path} is missing: run the benchmark named beside its table in RESULTS.md")
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ResultsError(f"{path} is not readable JSON ({exc}): rerun the benchmark that writes it") from None
    if not isinstance(doc, dict) or "figures" not in doc or "provenance" not in doc:
        raise ResultsError(f"{path} has no 'figures' and 'provenance': write it with benchmarks/record.py's write_result")
    return doc


def render_table(name: str, docs: Sequence[dict[str, Any]], where: str = "benchmarks/results") -> list[str]:
    """The generated lines of table ``name`` from its sources' JSON documents (``{"provenance", "figures"}``);
    ``where``: the folder the "Figures:" lines name."""
    spec = TABLES[name]
    try:
        out = spec.render(*(d["figures"] for d in docs))
    except (KeyError, TypeError, ValueError, ZeroDivisionError) as exc:
        raise ResultsError(f"table {name}: its JSON ({', '.join(spec.sources)}) lacks what the renderer reads "
                           f"({type(exc).__name__}: {exc}); rerun the benchmark") from None
    lines = out.lines() if isinstance(out, Table) else list(out)
    return [*lines, "", *(provenance_line(s, d["provenance"], where) for s, d in zip(spec.sources, docs))]


def regenerate(text: str, results_dir: Path) -> tuple[str, list[str]]:
    """``text`` with every generated block refilled, and the names of the blocks whose content changed."""
    out: list[str] = []
    changed: list[str] = []
    pos = 0
    open_name: str | None = None
    open_end = 0
    for m in MARKER.finditer(text):
        closing, name = m.group(1) == "/", m.group(2)
        line = text.count("\n", 0, m.start()) + 1
        if not closing:
            if open_name is not None:
                raise ResultsError(f"RESULTS.md line {line}: table:{name} opens inside table:{open_name}; close that first")
            if name not in TABLES:
                raise ResultsError(f"RESULTS.md line {line}: table:{name} is not registered in benchmarks/results.py "
                                   f"(registered: {', '.join(sorted(TABLES))})")
            out.append(text[pos : m.end()])
            open_name, open_end = name, m.end()
        else:
            if open_name != name:
                raise ResultsError(f"RESULTS.md line {line}: /table:{name} closes "
                                   + (f"table:{open_name}" if open_name else "nothing") + "; fix the markers")
            spec = TABLES[name]
            body = "\n" + "\n".join(render_table(name, [load_source(results_dir, s) for s in spec.sources])) + "\n"
            if text[open_end : m.start()] != body:
                changed.append(name)
            out.append(body)
            pos = m.start()
            open_name = None
    if open_name is not None:
        raise ResultsError(f"RESULTS.md: table:{open_name} is never closed; add <!-- /table:{open_name} -->")
    out.append(text[pos:])
    return "".join(out), changed


def shown_tables(text: str) -> set[str]:
    return {m.group(2) for m in MARKER.finditer(text) if not m.group(1)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true", help="exit 1 if RESULTS.md is not up to date; change nothing")
    mode.add_argument("--list", action="store_true", help="list the registered tables")
    ap.add_argument("--file", type=Path, default=RESULTS_MD, help="the markdown file (default benchmarks/RESULTS.md)")
    ap.add_argument("--results-dir", type=Path, default=RESULTS_DIR, help="the JSON folder (default benchmarks/results)")
    ns = ap.parse_args(argv)
    try:
        text = ns.file.read_text()
    except OSError as exc:
        print(f"results: cannot read {ns.file} ({exc.strerror}); give --file PATH", file=sys.stderr)
        return 1
    if ns.list:
        shown = shown_tables(text)
        for spec in TABLES.values():
            where = "shown" if spec.name in shown else "not in " + ns.file.name
            print(f"{spec.name:<20} {', '.join(spec.sources):<28} {where}")
        return 0
    try:
        new, changed = regenerate(text, ns.results_dir)
    except ResultsError as exc:
        print(f"results: {exc}", file=sys.stderr)
        return 1
    if ns.check:
        if changed:
            print(f"results: {ns.file} is out of date in table(s) {', '.join(changed)}: run python benchmarks/results.py",
                  file=sys.stderr)
            return 1
        print(f"{ns.file}: {len(shown_tables(text))} generated tables up to date")
        return 0
    if new != text:
        ns.file.write_text(new)
    print(f"{ns.file}: " + (f"regenerated {', '.join(changed)}" if changed else "already up to date"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
