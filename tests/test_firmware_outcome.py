"""Honest outcomes: ``neurehab wheelchair``'s exit codes (firmware_sim/outcome.py's one table) and its summary.

Every way a session can end is run for real and its exit code, its summary line and its JSON are checked
against each other: completed, protective stop, fault, refused / wrong-env image, incomplete (0 of N), an
unconfirmed test boot, waiting for a reset after a stop, and Ctrl-C.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np

from firmware_sim.cli import main
from firmware_sim.config import WheelchairConfig, load_exercise
from firmware_sim.frames import Frame, Phase, ResetAction, StopCause, encode
from firmware_sim.nodes import SensorFault
from firmware_sim.outcome import ExitCode, SessionEnd, outcome
from firmware_sim.summary import summarise, text
from firmware_sim.wheelchair import OnStop, Wheelchair
from neuromorphic_coproc import NeuronKind, Quantisation, SigningKey, SpikingActorSpec, build_image
from neuromorphic_coproc.keys import public_key_pem

QUICK = ["--exercise", "shoulder-flexion-quick", "--quiet"]
ROOT = Path(__file__).resolve().parents[1]


def _quick() -> WheelchairConfig:
    return WheelchairConfig(exercise=load_exercise("shoulder-flexion-quick"))


def test_a_completed_session_exits_0_and_says_so(tmp_path: Path, capsys) -> None:
    out_json = tmp_path / "s.json"
    assert main([*QUICK, "--summary", str(out_json)]) == ExitCode.COMPLETED
    out = capsys.readouterr().out
    s = json.loads(out_json.read_text())
    assert s["outcome"] == {"exit_code": 0, "name": "completed", "reason": "1 of 1 repetitions reached the target"}
    assert "outcome: completed (exit 0)" in out and "patient constant, exercise shoulder-flexion-quick" in out


def test_a_protective_stop_exits_3_naming_the_stop() -> None:
    with Wheelchair(_quick()) as w:
        w.kernel.call_at(1_500_000, w.sensors[0].inject, SensorFault.BIAS, 250.0)
        w.run_session()
        s = summarise(w)
    code, reason = outcome(s)
    assert code is SessionEnd.PROTECTIVE_STOP and reason.startswith("force_limit from FORCE_TOP: top cuff force")
    assert s["outcome"]["exit_code"] == 3 and not s["safety"]["enable_line_high"]
    assert "outcome: protective stop (exit 3): force_limit" in text(s)


def test_a_firmware_task_fault_exits_5_and_the_summary_names_it(tmp_path: Path, capsys) -> None:
    state = tmp_path / "flash"
    (state / "telemetry.session").mkdir(parents=True)  # the control task's first record cannot be written
    out_json = tmp_path / "s.json"
    assert main([*QUICK, "--state-dir", str(state), "--summary", str(out_json)]) == ExitCode.FAULT
    cap = capsys.readouterr()
    out = cap.out
    # nor can the session record be: one line says so, the summary is still written
    assert "the session record was not written: flash blob 'telemetry.session'" in cap.err and "Traceback" not in cap.err
    s = json.loads(out_json.read_text())
    (fault,) = s["faults"]
    assert fault["source"] == "control" and fault["exception"] == "FlashError"
    assert "faults: 1" in out and "control raised FlashError" in out
    assert "outcome: fault (exit 5): control raised FlashError" in out
    assert not s["safety"]["enable_line_high"]  # the fault handler dropped the drive's enable
    assert s["protective_stops"][0]["cause"] == "internal_fault"


def _image(tmp_path: Path, obs_dim: int) -> tuple[Path, Path]:
    key = SigningKey.generate()
    spec = SpikingActorSpec.random(obs_dim, 1, (16, 16), seed=0, neuron=NeuronKind.SLEAKY, T=8, tau=3,
                                   action_scale=24.0, action_bias=26.0).replace(metadata={"env": "NeuRehab/Kinematic-v0"})
    img, pub = tmp_path / f"a{obs_dim}.img", tmp_path / f"a{obs_dim}.pub"
    img.write_bytes(build_image(spec, Quantisation.INT8, key, calibration=np.zeros((4, obs_dim), np.float32)))
    pub.write_bytes(public_key_pem(key.public_key))
    return img, pub


def test_an_image_for_another_observation_exits_1(tmp_path: Path, capsys) -> None:
    img, pub = _image(tmp_path, 7)  # KENV's observation has 5 entries
    out_json = tmp_path / "s.json"
    assert main([*QUICK, "--image", str(img), "--trusted-key", str(pub), "--seconds", "0.3",
                 "--summary", str(out_json)]) == ExitCode.REFUSED_IMAGE
    s = json.loads(out_json.read_text())
    assert s["outcome"]["name"] == "refused_image" and "expects observation (7,)" in s["outcome"]["reason"]


def test_an_unconfirmed_test_boot_says_it_will_revert(tmp_path: Path, capsys) -> None:
    img, pub = _image(tmp_path, 5)
    out_json = tmp_path / "s.json"
    assert main([*QUICK, "--image", str(img), "--trusted-key", str(pub), "--seconds", "0.5",
                 "--summary", str(out_json)]) == ExitCode.COMPLETED
    out = capsys.readouterr().out
    s = json.loads(out_json.read_text())
    assert s["image"]["test_boot"] and s["image"]["revert_at_next_boot"]
    assert "the next boot reverts to the active image" in out
    assert "outcome: time limit (exit 0): the time limit ended the session first: 0 of 1 repetitions" in out


def test_0_of_n_repetitions_at_the_end_of_a_session_exits_6(tmp_path: Path, capsys) -> None:
    """Every repetition timed out (a target far beyond what the 0.3 s allowed can reach): 0 of 2, exit 6."""
    ex = tmp_path / "short.yaml"
    ex.write_text("name: too-short\nrepetitions: 2\nrest_s: 0.1\nlower_s: 0.5\nhold_s: 0.1\n"
                  "repetition_timeout_s: 0.3\n")
    out_json = tmp_path / "s.json"
    assert main(["--exercise", str(ex), "--quiet", "--summary", str(out_json)]) == ExitCode.INCOMPLETE
    out = capsys.readouterr().out
    s = json.loads(out_json.read_text())
    assert [r["outcome"] for r in s["session"]["repetitions"]] == ["timeout", "timeout"]
    assert s["session"]["complete"] and not s["session"]["time_limited"]
    assert "outcome: incomplete (exit 6): 0 of 2 repetitions reached the target" in out


def test_wait_on_stop_a_bench_tools_reset_lets_the_session_go_on() -> None:
    """``--on-stop wait``: the chair waits stopped; a ResetCommand from a bench tool is the documented way on."""
    with Wheelchair(_quick()) as w:
        sensor = w.sensors[1]
        w.kernel.call_at(1_500_000, sensor.inject, SensorFault.BIAS, 250.0)
        sent = []

        def bench(wc: Wheelchair) -> None:
            if wc.firmware.supervisor.stopped and not sent and wc.kernel.now > 2_000_000:
                sensor.bias_n = 0.0  # the cause is gone; the chair still waits for the reset
                wc.bus.inject(encode(Frame.RESET_COMMAND, {"ResetAction": int(ResetAction.CLEAR_STOP),
                                                           "ResetCounter": 1}))
                sent.append(wc.kernel.now)

        w.run_session(30.0, on_tick=bench, on_stop=OnStop.WAIT)
        s = summarise(w)
        phases = [t.new for t in w.firmware.exercise.s.transitions]
    assert sent and w.restarts == 1
    assert phases.count(Phase.PROTECTIVE_STOP) == 1 and phases[-1] is Phase.IDLE
    assert s["session"]["complete"] and s["session"]["repetitions_done"] == 1
    (stop,) = s["protective_stops"]
    assert stop["cause"] == StopCause.FORCE_LIMIT.name.lower()
    assert s["outcome"]["exit_code"] == ExitCode.PROTECTIVE_STOP  # the stop is reported, even after a recovery


def test_wall_clock_lateness_is_named_beside_the_deadline_misses() -> None:
    with Wheelchair(_quick()) as w:
        w.run_session(0.5)
        s = summarise(w)
    assert "host running late" not in text(s)
    s["time"].update(host_late=True, deadline_misses=12)  # as a late host's wall-clock run reports it
    assert "the 12 deadline misses above come from the host running late" in text(s)


def test_ctrl_c_stops_safely_writes_the_summary_and_exits_130(tmp_path: Path) -> None:
    out_json = tmp_path / "s.json"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "firmware_sim.cli", "--exercise", "shoulder-flexion-quick",
                             "--clock", "wall", "--seconds", "60", "--summary", str(out_json)],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()  # the first status line: the session is running
        assert line.startswith("t "), line
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == ExitCode.INTERRUPTED, err
    assert "Traceback" not in err and "outcome: interrupted (exit 130)" in out
    s = json.loads(out_json.read_text())
    assert s["interrupted"] and not s["safety"]["enable_line_high"]
    assert any(e["cause"] == "operator" for e in s["protective_stops"])
