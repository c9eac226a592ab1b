"""The wheelchair and coprocessor benchmarks record the CPU's kind and vector extensions, and RESULTS.md keeps
one table per kind (``benchmarks.results.per_cpu_kind``); ``--isa avx2`` (``benchmarks/isa.py``) runs them as an
AVX2-only CPU emulated on this one, recorded under its own ``-avx2-emulated`` kind, after checking the cap took
effect. Tiny budgets; no figure is judged."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks import isa  # noqa: E402
from benchmarks.record import cpu_kind  # noqa: E402
from benchmarks.results import TABLES, cpu_line, render_table  # noqa: E402

#: The ISA variants the benchmarks run at: this CPU's own, and capped at AVX2 where the CPU has AVX2.
ISAS = [pytest.param("native"), pytest.param("avx2", marks=pytest.mark.skipif(
    "avx2" not in cpu_kind()["vector_extensions"], reason="no avx2 on this CPU: nothing to cap to"))]
#: The environment of a benchmark's child: without any cap, as a native-kind run requires.
CLEAN_ENV = {k: v for k, v in os.environ.items() if k not in (*isa.CAP_VARS, isa.MARK)}


def _expected_kind(which: str) -> dict:
    return isa.emulated_kind(cpu_kind(), isa.Isa(which))


def _check_isa(fig: dict, which: str) -> None:
    """The figures record what the process ran with, and under a cap, that it held (no AVX-512 found)."""
    check = fig["isa_check"]
    assert check["isa"] == which and check["problems"] == []
    if which == "avx2":
        assert fig["cpu"]["emulated"]["native_kind"] == cpu_kind()["kind"]
        assert not [f for f in check["numpy_found"] if f not in isa.NUMPY_AVX2_OK]
        if check["native"] is not None:
            assert "-march=x86-64-v3" in check["native"]["flags"] and not check["native"]["zmm_instructions"]
        assert "Emulated" in cpu_line(fig)[0]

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


@pytest.mark.parametrize("which", ISAS)
def test_wheelchair_benchmark_records_the_cpu_at_a_tiny_budget(tmp_path: Path, which: str) -> None:
    out = tmp_path / "w.json"
    proc = subprocess.run([sys.executable, "benchmarks/wheelchair.py", "--skip-paper", "--repetitions", "1",
                           "--wall-seconds", "0", "--fidelity-seeds", "0", "--skip-profile", "--frame-costs", "50",
                           "--floor-events", "1000", "--isa", which, "--results", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600, env=CLEAN_ENV)
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(out.read_text())
    fig = doc["figures"]
    assert fig["cpu"] == _expected_kind(which)
    assert doc["provenance"]["machine"]["cpu_kind"] == _expected_kind(which)
    _check_isa(fig, which)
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


@pytest.mark.parametrize("which", ISAS)
def test_coproc_speed_is_written_per_cpu_kind_at_a_tiny_budget(tmp_path: Path, which: str) -> None:
    proc = subprocess.run([sys.executable, "benchmarks/coproc.py", "--steps", "2", "--repeats", "1", "--skip-parity",
                           "--skip-returns", "--isa", which, "--results", str(tmp_path)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600, env=CLEAN_ENV)
    assert proc.returncode == 0, proc.stderr[-2000:]
    kind = _expected_kind(which)
    assert [p.name for p in tmp_path.iterdir()] == [f"coproc_speed-{kind['kind']}.json"]  # the emulated kind's own
    doc = json.loads((tmp_path / f"coproc_speed-{kind['kind']}.json").read_text())
    assert doc["figures"]["cpu"] == kind
    assert {r["what"] for r in doc["figures"]["rows"]} >= {"emulator int8 (auto)", "emulator float32 (auto)"}
    _check_isa(doc["figures"], which)
    if which == "avx2" and any(r["what"].startswith("torch") for r in doc["figures"]["rows"]):
        assert doc["figures"]["isa_check"]["torch_capability"] == "AVX2"


# ------------------------------------------------------------------------------------------ --isa
def test_the_isa_flag_is_validated() -> None:
    assert isa.parse([]) is isa.Isa.NATIVE
    assert isa.parse(["--steps", "3", "--isa", "avx2"]) is isa.Isa.AVX2
    assert isa.parse(["--isa=native"]) is isa.Isa.NATIVE
    for bad in (["--isa", "avx512"], ["--isa=AVX2;rm -rf /"], ["--isa", ""], ["--isa"]):
        with pytest.raises(isa.IsaError) as err:
            isa.parse(bad)
        assert "\n" not in str(err.value) and "--isa" in str(err.value)
    assert repr(bad_value := "AVX2;rm -rf /") in str(pytest.raises(isa.IsaError, isa.parse, [f"--isa={bad_value}"]).value)


def test_a_cap_sets_every_library_switch_once() -> None:
    env = isa.environment_for(isa.Isa.AVX2, {"PATH": "/bin", "OPENBLAS_CORETYPE": "SkylakeX"})
    assert env is not None and env["PATH"] == "/bin" and env[isa.MARK] == "avx2"
    assert env["ATEN_CPU_CAPABILITY"] == "avx2" and env["ONEDNN_MAX_CPU_ISA"] == "AVX2"
    assert env["OPENBLAS_CORETYPE"] == "Haswell" and env["NEUREHAB_NATIVE_MARCH"] == "x86-64-v3"
    assert {"X86_V4", "AVX512_ICL", "AVX512_SPR"} <= set(env["NPY_DISABLE_CPU_FEATURES"].split())
    assert isa.environment_for(isa.Isa.AVX2, env) is None  # the re-executed process goes on: no second exec
    assert isa.environment_for(isa.Isa.NATIVE, {"OPENBLAS_CORETYPE": "Haswell", "NEUREHAB_NATIVE_MARCH": "native"}) is None
    for var, value in (("ATEN_CPU_CAPABILITY", "avx2"), ("NEUREHAB_NATIVE_MARCH", "x86-64-v3"), (isa.MARK, "avx2")):
        with pytest.raises(isa.IsaError, match=f"{var}={value}"):  # capped figures under the native kind: refused
            isa.environment_for(isa.Isa.NATIVE, {var: value})


def test_bad_isa_input_gets_one_line_and_no_figures(tmp_path: Path) -> None:
    runs = [(["--isa", "avx-2"], CLEAN_ENV, "'avx-2'"),
            ([], {**CLEAN_ENV, "ATEN_CPU_CAPABILITY": "avx2"}, "ATEN_CPU_CAPABILITY=avx2")]
    for script in ("benchmarks/coproc.py", "benchmarks/wheelchair.py"):
        for args, env, named in runs:
            proc = subprocess.run([sys.executable, script, *args, "--results", str(tmp_path / "out")], cwd=ROOT,
                                  capture_output=True, text=True, timeout=120, env=env)
            assert proc.returncode == 2 and named in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
            assert len(proc.stderr.strip().splitlines()) == 1 and not (tmp_path / "out").exists()


def test_a_cpu_without_avx2_cannot_be_capped_to_it(capsys) -> None:
    with pytest.raises(SystemExit) as done:
        isa.apply(["bench.py", "--isa", "avx2"], cpuinfo="vendor_id : GenuineIntel\nflags : sse2 avx\n")
    assert done.value.code == 2 and "no avx2" in capsys.readouterr().err


def test_the_emulated_kind_is_its_own_and_says_what_was_capped() -> None:
    amd = isa.emulated_kind(cpu_kind(AMD), isa.Isa.AVX2)
    assert amd["kind"] == "amd-epyc-avx2-emulated" != cpu_kind(AMD)["kind"]
    assert amd["vector_extensions"] == ["avx2"] and amd["model"] == "AMD EPYC 9R14"
    emu = amd["emulated"]
    assert emu["native_kind"] == "amd-epyc-avx512bf16" and emu["native_vector_extensions"] == ["avx2", "avx512f", "avx512_bf16"]
    assert emu["capped"] == isa.CAPS[isa.Isa.AVX2] and "not emulated" in emu["microarchitecture"]
    assert isa.emulated_kind(cpu_kind(INTEL), isa.Isa.AVX2)["kind"] == "intel-xeon-avx2-emulated"
    assert isa.emulated_kind(cpu_kind(PLAIN), isa.Isa.AVX2)["kind"] == "intel-core-avx2-emulated"
    assert isa.emulated_kind(cpu_kind(AMD), isa.Isa.NATIVE) == cpu_kind(AMD)
    line = cpu_line({"cpu": amd})[0]
    assert "amd-epyc-avx2-emulated" in line and "Emulated" in line and "still this chip's" in line
    assert "Emulated" not in cpu_line({"cpu": cpu_kind(AMD)})[0]


def test_an_uncapped_process_fails_the_check(capsys) -> None:
    import numpy  # noqa: F401  (loaded: its found features are what the check reads)

    check = isa.verify(isa.Isa.AVX2)  # this test process runs uncapped
    wide = [f for f in check["numpy_found"] if f not in isa.NUMPY_AVX2_OK]
    assert bool(wide) == any("numpy still finds" in p for p in check["problems"])
    assert isa.verify(isa.Isa.NATIVE)["problems"] == []
    with pytest.raises(SystemExit) as done:
        isa.refuse({"isa": "avx2", "problems": ["numpy still finds X86_V4"]}, "benchmarks/x.py")
    err = capsys.readouterr().err
    assert done.value.code == 1 and len(err.strip().splitlines()) == 1 and "no figures recorded" in err
    isa.refuse(isa.verify(isa.Isa.NATIVE), "benchmarks/x.py")  # nothing wrong: returns
