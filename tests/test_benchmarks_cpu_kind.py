"""The wheelchair and coprocessor benchmarks record the CPU's kind and vector extensions, and RESULTS.md keeps
one table per kind (``benchmarks.results.per_cpu_kind``). Tiny budgets; no figure is judged."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.record import cpu_kind  # noqa: E402
from benchmarks.results import TABLES, cpu_line, render_table  # noqa: E402

AMD = """processor\t: 0
vendor_id\t: AuthenticAMD
model name\t: AMD EPYC 9R14
flags\t\t: fpu sse2 avx avx2 avx512f avx512bw avx512_bf16 avx512_vnni
processor\t: 1
vendor_id\t: AuthenticAMD
model name\t: AMD EPYC 9R14
flags\t\t: fpu sse2 avx avx2 avx512f avx512bw avx512_bf16 avx512_vnni
"""
INTEL = "vendor_id : GenuineIntel\nmodel name : Intel(R) Xeon(R) Platinum 8488C\nflags : avx2 avx512f avx512_bf16 amx_bf16 amx_tile amx_int8\n"
PLAIN = "vendor_id : GenuineIntel\nmodel name : Intel(R) Core(TM) i5\nflags : sse2 avx avx2 fma\n"


def test_the_kind_names_vendor_family_and_the_widest_extension() -> None:
    amd = cpu_kind(AMD)
    assert amd == {"model": "AMD EPYC 9R14", "vendor": "AuthenticAMD",
                   "vector_extensions": ["avx2", "avx512f", "avx512_bf16"], "kind": "amd-epyc-avx512bf16"}
    intel = cpu_kind(INTEL)
    assert intel["kind"] == "intel-xeon-amx"
    assert intel["vector_extensions"] == ["avx2", "avx512f", "avx512_bf16", "amx_tile", "amx_bf16", "amx_int8"]
    assert cpu_kind(PLAIN)["kind"] == "intel-core-avx2"
    assert cpu_kind("")["vector_extensions"] == []  # not Linux: flags unknown, still a kind


def test_the_tables_say_which_cpu() -> None:
    line = cpu_line({"cpu": cpu_kind(AMD)})[0]
    assert "AMD EPYC 9R14" in line and "amd-epyc-avx512bf16" in line and "avx512_bf16" in line
    assert cpu_line({}) == []  # figures from before the kind was recorded
    for path in (ROOT / "benchmarks" / "results").glob("wheelchair-*.json"):
        assert f"wheelchair-{path.stem.removeprefix('wheelchair-')}" in TABLES  # one table per CPU kind file


def test_wheelchair_benchmark_records_the_cpu_at_a_tiny_budget(tmp_path: Path) -> None:
    out = tmp_path / "w.json"
    proc = subprocess.run([sys.executable, "benchmarks/wheelchair.py", "--skip-paper", "--repetitions", "1",
                           "--wall-seconds", "0", "--fidelity-seeds", "0", "--skip-profile", "--frame-costs", "50",
                           "--floor-events", "1000", "--results", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(out.read_text())
    fig = doc["figures"]
    assert fig["cpu"] == cpu_kind()
    assert doc["provenance"]["machine"]["cpu_kind"] == cpu_kind()
    (row,) = fig["actors"]
    assert row["session"]["rl_steps"] > 0 and row["bare"]["rl_steps"] > 0
    # flexion's events were counted: every RL step has its sensor frames, their timer events and dispatches
    s = row["session"]
    assert s["frames_per_rl_step"] > 1 and s["timer_events_per_rl_step"] > s["frames_per_rl_step"]
    assert s["dispatches_per_rl_step"] > 1
    assert set(fig["event_floor"]) == {"timer_event_us", "dispatch_us"} and all(v > 0 for v in fig["event_floor"].values())
    assert 0 < row["floor_us_per_rl_step"] < s["flexion_cpu_us_per_rl_step"]  # a floor lies below what is paid
    costs = fig["frame_costs"]
    assert set(costs) == {"frame_path_us", "kernel_events_us", "encode_in_process_us", "encode_cantools_us",
                          "stuff_bits_us", "decode_us", "monitor_us"}
    assert all(v == v and v != float("inf") for v in costs.values())  # measured: finite numbers
    assert any("One force frame" in line for line in render_table("wheelchair", [doc]))


def test_coproc_speed_is_written_per_cpu_kind_at_a_tiny_budget(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "benchmarks/coproc.py", "--steps", "2", "--repeats", "1", "--skip-parity",
                           "--skip-returns", "--results", str(tmp_path)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    kind = cpu_kind()
    doc = json.loads((tmp_path / f"coproc_speed-{kind['kind']}.json").read_text())
    assert doc["figures"]["cpu"] == kind
    assert {r["what"] for r in doc["figures"]["rows"]} >= {"emulator int8 (auto)", "emulator float32 (auto)"}
