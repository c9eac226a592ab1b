"""The rtos package's own command line (``python -m rtos``, :mod:`rtos.cli`) and the README example."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from rtos.cli import main

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def test_demo_virtual_prints_statistics_and_analysis(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo"]) == 0
    out = capsys.readouterr().out
    for word in ("sensor", "control", "telemetry", "logger", "WCRT", "predicted WCRT", "real-time factor"):
        assert word in out


def test_demo_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--json", "--seconds", "0.5"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["clock"] == "virtual" and data["run"]["reason"] == "until"
    assert data["stats"]["elapsed_us"] == 500_000
    names = [t["name"] for t in data["stats"]["tasks"]]
    assert names == ["sensor", "control", "telemetry", "logger"]
    logger = data["stats"]["tasks"][3]
    assert logger["deadline_misses"] > 0
    rows = {r["name"]: r for r in data["analysis"]["rows"]}
    assert rows["logger"]["predicted_wcrt_us"] is None and rows["sensor"]["bound_holds"] is True


def test_demo_wall_clock(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--clock", "wall", "--seconds", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "wall-clock lateness" in out


def test_python_m_rtos_runs_the_kernels_own_sample_set() -> None:
    """``python -m rtos demo`` (standard library only) keeps the sample set; ``neurehab rtos demo`` runs the
    wheelchair firmware's (tests/test_firmware_rtos_demo.py)."""
    proc = subprocess.run([sys.executable, "-m", "rtos", "demo", "--json", "--seconds", "0.05"], cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert [t["name"] for t in json.loads(proc.stdout)["stats"]["tasks"]] == ["sensor", "control", "telemetry", "logger"]
    bad = subprocess.run([sys.executable, "-m", "rtos", "demo", "--seconds", "nan"], cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "python -m rtos demo: error: argument --seconds" in bad.stderr


def test_bad_arguments_exit_with_usage() -> None:
    with pytest.raises(SystemExit) as e:
        main(["demo", "--clock", "sundial"])
    assert e.value.code == 2
    with pytest.raises(SystemExit):
        main([])


@pytest.mark.parametrize("value", ["nan", "NaN", "inf", "-inf", "-1", "0", "-0.0", "1e400", "two", "1e12", "3600.5"])
def test_bad_seconds_exit_2_with_one_error_line(value: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["demo", f"--seconds={value}"])
    assert e.value.code == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    errors = [line for line in captured.err.splitlines() if "error:" in line]
    assert errors == [f"python -m rtos demo: error: argument --seconds: must be a number of seconds in (0, 3600], "
                      f"got {value!r}"]
    assert "Traceback" not in captured.err


def test_small_positive_seconds_still_run(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--json", "--seconds", "1e-3"]) == 0
    assert json.loads(capsys.readouterr().out)["stats"]["elapsed_us"] == 1_000


def test_readme_example_runs() -> None:
    readme = README.read_text(encoding="utf-8")
    start = readme.index("## rtos")
    text = readme[start : readme.index("\n## ", start + 1)]  # the README's rtos section
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(blocks[0], str(README), "exec"), {"__name__": "readme_example"})
    printed = out.getvalue()
    assert printed.startswith("StopReason.UNTIL")
    assert "sensor" in printed and "control" in printed and "VIOLATED" not in printed
