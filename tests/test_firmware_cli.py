"""``neurehab wheelchair`` as a user types it: short sessions, the summary file, refusals, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from firmware_sim.cli import main
from firmware_sim.wheelchair import DEFAULT_IMAGE
from neurehab.cli import main as neurehab_main
from neuromorphic_coproc import NeuronKind, Quantisation, SigningKey, SpikingActorSpec, build_image
from neuromorphic_coproc.keys import public_key_pem

QUICK = ["--exercise", "shoulder-flexion-quick"]


def test_a_short_session_prints_status_and_writes_summary_log_and_state(tmp_path: Path, capsys) -> None:
    summary, log, state = tmp_path / "s.json", tmp_path / "bus.log", tmp_path / "flash"
    rc = main([*QUICK, "--seconds", "2.5", "--summary", str(summary), "--can-log", str(log), "--state-dir", str(state),
               "--seed", "2", "--patient", "sinusoidal"])
    out = capsys.readouterr().out
    assert rc == 0  # the 2.5 s asked for ran, without a stop or a fault; the first repetition is still running
    assert "outcome: time limit (exit 0): the time limit ended the session first: 0 of 1 repetitions" in out
    assert "flexion" in out and "angle" in out and "spikes/step" in out  # the live status line
    assert "protective stops: none" in out and "predicted" in out and "ForceTop" in out
    data = json.loads(summary.read_text())
    assert data["seed"] == 2 and data["patient"] == "sinusoidal" and data["image"]["runs"]
    assert {t["name"] for t in data["tasks"]} == {"safety", "can_rx", "control", "exercise", "heartbeat", "telemetry"}
    assert all(t["predicted_wcrt_us"] is not None for t in data["tasks"]) and data["analysis"]["schedulable"]
    assert data["coprocessor"]["spikes_per_rl_step"]["mean"] > 0 and data["bus"]["load"] > 0
    assert log.stat().st_size > 0 and (state / "slot-active.img").read_bytes() == DEFAULT_IMAGE.read_bytes()
    assert data["telemetry"]["persistent"] and data["telemetry"]["unsent"] > 0
    (rep,) = data["session"]["repetitions"]  # the unfinished repetition says how far it got
    assert rep["outcome"] == "unfinished" and rep["rl_steps"] == data["coprocessor"]["inferences"] > 0
    assert rep["position"] > 0 and f"unfinished after {rep['rl_steps']} RL steps at step {rep['position']}" in out


def test_a_refused_image_exits_1_and_stays_idle(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.img"
    data = bytearray(DEFAULT_IMAGE.read_bytes())
    data[-1] ^= 0xFF  # the signature
    bad.write_bytes(bytes(data))
    summary = tmp_path / "s.json"
    rc = main([*QUICK, "--image", str(bad), "--seconds", "0.5", "--quiet", "--summary", str(summary)])
    captured = capsys.readouterr()
    assert rc == 1
    assert "image refused: signature check failed" in captured.err and "stays idle and safe" in captured.err
    s = json.loads(summary.read_text())
    assert s["session"]["phase"] == "idle" and s["session"]["repetitions_done"] == 0 and not s["image"]["runs"]


def test_an_image_runs_only_with_its_signers_key(tmp_path: Path, capsys) -> None:
    key = SigningKey.generate()
    spec = SpikingActorSpec.random(5, 1, (16, 16), seed=0, neuron=NeuronKind.SLEAKY, T=8, tau=3,
                                   action_scale=24.0, action_bias=26.0).replace(metadata={"env": "NeuRehab/Kinematic-v0"})
    img = tmp_path / "other.img"
    img.write_bytes(build_image(spec, Quantisation.INT8, key, calibration=np.zeros((4, 5), np.float32)))
    pub = tmp_path / "other.pub"
    pub.write_bytes(public_key_pem(key.public_key))
    assert main([*QUICK, "--image", str(img), "--seconds", "0.3", "--quiet"]) == 1
    assert "trusted key check failed" in capsys.readouterr().err
    assert main([*QUICK, "--image", str(img), "--trusted-key", str(pub), "--seconds", "0.3", "--quiet"]) == 0


@pytest.mark.parametrize("argv, message", [
    (["--seconds", "nan"], "--seconds"),
    (["--repetitions", "0"], "--repetitions"),
    (["--sensor-noise", "-1"], "--sensor-noise"),
    (["--clock", "sundial"], "--clock"),
    (["--seed", "-1"], "seed -1 is outside"),
])
def test_bad_option_values_are_usage_errors(argv, message, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["--patient", "nosuch"], "unknown patient profile 'nosuch'"),
    (["--exercise", "nosuch"], "unknown exercise 'nosuch'"),
    (["--can-interface", "bogus"], "--can-interface 'bogus' is not a python-can interface"),
    (["--can-log", "/tmp/x.xyz"], "unknown log format"),
    (["--image", "/nonexistent/a.img"], "--image '/nonexistent/a.img' does not exist"),
    (["--trusted-key", "/nonexistent/k.pub"], "--trusted-key '/nonexistent/k.pub' does not exist"),
    (["--image", "/tmp"], "is a directory"),
    (["--repetitions", "1000000000"], "out of range [1, 10000]"),
])
def test_bad_inputs_get_one_line_and_exit_2(argv, message, capsys) -> None:
    assert main([*argv, "--seconds", "0.1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_dispatched_by_neurehab(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        neurehab_main(["wheelchair", "--help"])
    assert exc.value.code == 0 and "--can-interface" in capsys.readouterr().out
