"""The closed loop from the command line: ``dock serve`` + ``wheelchair --dock`` flash an actor, run a session
and upload it; ``dock finetune`` fits the patient, trains, optimises, signs and queues; the next docking
installs the fine-tuned image. Tiny budgets: this checks the plumbing, not what the training achieves."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from envs.patients import load_patient
from dock.train.run_folder import read_choice
from neurehab.cli import main
from neuromorphic_coproc import ImageVersion, Quantisation, SigningKey, build_image, load_image

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "firmware_sim" / "images" / "kenv-hsac-s1-sleaky-tau6.img"
SHIPPED_PUB = ROOT / "firmware_sim" / "images" / "shipped.pub"
SHIPPED_ACTOR = ROOT / "dock" / "artifacts" / "kenv-hsac-s1"  # the run the shipped image was exported from


def run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def test_serve_session_upload_finetune_and_flash_from_the_command_line(tmp_path: Path, capsys) -> None:
    db, chair, key = str(tmp_path / "dock.db"), tmp_path / "chair", tmp_path / "dock.key"
    assert main(["keygen", "--out", str(key)]) == 0
    image = build_image(load_image(SHIPPED.read_bytes(), None).network, Quantisation.INT8, SigningKey.from_file(key),
                        version=ImageVersion(0, 1, 0))
    (tmp_path / "first.img").write_bytes(image)
    assert main(["dock", "add-device", "--db", db, "--id", "chair-01", "--state-dir", str(chair),
                 "--label", "ward 3, patient resistance", "--trusted-key", f"{key}.pub"]) == 0
    assert main(["dock", "flash", str(tmp_path / "first.img"), "--device", "chair-01", "--db", db,
                 "--actor", str(SHIPPED_ACTOR)]) == 0
    capsys.readouterr()
    serve = subprocess.Popen([sys.executable, "-m", "neurehab", "dock", "serve", "--db", db, "--listen", "127.0.0.1:0",
                              "--exit-after", "3", "--quiet"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = serve.stdout.readline()
        assert "listening on 127.0.0.1:" in line, serve.stderr.read() if serve.poll() is not None else line
        port = line.split("listening on 127.0.0.1:")[1].split()[0]
        session = run("neurehab", "wheelchair", "--exercise", "shoulder-flexion-quick", "--patient", "resistance",
                      "--quiet", "--state-dir", str(chair), "--trusted-key", str(SHIPPED_PUB), "--trusted-key", f"{key}.pub", "--dock", f"127.0.0.1:{port}")
        assert "installed (version 0.1.0+0)" in session.stdout
        tuned = run("neurehab", "dock", "finetune", "--device", "chair-01", "--db", db, "--key", str(key),
                    "--steps", "40", "--optimize-episodes", "1", "--optimize-max-steps", "10", "--gate-episodes", "1",
                    "--force", "--out", str(tmp_path / "ft"))  # the true patient: from the label; past the gate
        result = json.loads(tuned.stdout.strip().splitlines()[-1])
        docked = run("firmware_sim.link", "--dock", f"127.0.0.1:{port}", "--state-dir", str(chair),
                     "--trusted-key", str(SHIPPED_PUB), "--trusted-key", f"{key}.pub", "--json")
        out, err = serve.communicate(timeout=60)
    finally:
        if serve.poll() is None:
            serve.kill()
            serve.wait()
    assert serve.returncode == 0, err
    # the fit saw one repetition of the resistance patient, and says how far it is from the truth
    assert result["fit"]["repetitions"] == 1 and result["rows_used"] == result["fit"]["points"] >= 700
    assert result["fit_error"]["rmse_nm"] >= 0 and result["transitions_seeded"] == result["rows_used"]
    assert result["version"] == "0.1.0+1" and result["train"]["global_step"] == 40
    assert result["gate"]["accepted"] and result["gate"]["forced"] and result["gate"]["episodes"] == 1
    assert (Path(result["run_dir"]) / "patient.yaml").is_file() and Path(result["image"]).is_file()
    # the fine-tune's optimiser folder is a run folder's like any other: neurehab report reads it
    spttq = Path(result["run_dir"]) / "spttq"
    assert {p.name for p in spttq.iterdir()} >= {"sweep.csv", "behaviour.json", "choice.json"}
    choice = read_choice(Path(result["run_dir"]))
    assert (choice["neuron"], choice["tau"]) == (result["neuron"], result["tau"])
    capsys.readouterr()
    assert main(["report", "--from", result["run_dir"], "--out", str(tmp_path / "report"), "--quiet"]) == 0
    assert "sweep" in (tmp_path / "report" / "report.md").read_text()
    assert json.loads((tmp_path / "ft" / "finetune.json").read_text())["to_sha256"] == result["to_sha256"]
    assert "fitted a" in result["summary"] and load_patient(Path(result["run_dir"]) / "patient.yaml").kind.value == result["fit"]["profile"]["kind"]
    report = json.loads(docked.stdout)
    assert report["image_outcome"] == "installed" and report["image_sha256"] == result["to_sha256"]
    capsys.readouterr()
    assert main(["dock", "devices", "--db", db, "--json"]) == 0
    (dev,) = json.loads(capsys.readouterr().out)
    assert dev["last_job"]["version"] == "0.1.0+1" and dev["last_job"]["state"] == "installed"
    # nothing new since: --all has nothing to do
    assert main(["dock", "finetune", "--all", "--db", db, "--key", str(key)]) == 0
    assert "no device has telemetry stored since" in capsys.readouterr().err


@pytest.mark.parametrize(("args", "words"), [
    (["--device", "chair-09"], "unknown device 'chair-09'"),
    (["--device", "chair-01"], "has not docked yet"),
    (["--device", "chair-01", "--true-patient", "nobody"], "unknown patient profile 'nobody'"),
    (["--device", "chair-01", "--steps", "0"], "must be at least 1"),
    (["--device", "chair-01", "--all"], "not allowed with"),
])
def test_finetune_bad_input_gets_one_line(tmp_path: Path, capsys, args: list[str], words: str) -> None:
    db, key = str(tmp_path / "dock.db"), tmp_path / "dock.key"
    assert main(["keygen", "--out", str(key)]) == 0
    assert main(["dock", "add-device", "--db", db, "--id", "chair-01", "--identity-out", str(tmp_path / "id.json")]) == 0
    capsys.readouterr()
    try:
        code = main(["dock", "finetune", "--db", db, "--key", str(key), *args])
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    errors = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(errors) == 1 and words in errors[0] and "Traceback" not in err, err


def test_a_candidate_worse_on_the_fitted_patient_is_recorded_and_not_queued(tmp_path: Path, capsys) -> None:
    """The refused path: a fine-tune wrecked on purpose (actor learning rate 0.1, no behaviour cloning, no frozen
    steps) loses to the current actor on the fitted patient; nothing is queued, the fine-tune is recorded (its
    telemetry counts as used) and the summary says which actor stays."""
    import hashlib

    from dock.finetune.device import finetune_device, summary_line
    from dock.finetune.training import FinetuneConfig
    from dock.station.store import Store
    from tests.test_finetune import telemetry

    key = tmp_path / "dock.key"
    assert main(["keygen", "--out", str(key)]) == 0
    rows, _, _ = telemetry("resistance", reps=1)
    wreck = FinetuneConfig(critic_pretrain_updates=0, critic_warmup_fraction=0.0, policy_lr=0.1, bc_weight=0.0, gate_episodes=1)
    with Store(tmp_path / "dock.db") as store:
        store.add_device("chair", b"k" * 32)
        store.store_telemetry("chair", store.begin_docking("chair", "test"), rows)
        sha = hashlib.sha256(SHIPPED.read_bytes()).hexdigest()
        store.update_status("chair", sha, "0.0.0+0", None, "none")
        r = finetune_device(store, "chair", steps=30, seed=1, out_dir=tmp_path / "ft", key=key, actor_dir=SHIPPED_ACTOR,
                            config=wreck)
        assert not r.accepted and r.job_id is None and r.to_sha256 == sha and store.jobs("chair") == []
        assert r.gate["candidate_return"] < r.gate["current_return"]
        (rec,) = store.finetunes("chair")
        assert rec.job_id is None and rec.to_sha256 == sha and store.devices_with_new_telemetry() == []
    line = summary_line(r)
    assert f"kept the current actor: fine-tuned return {r.gate['candidate_return']:.1f} < current " in line
    assert (Path(r.run_dir) / "actor.safetensors").is_file()  # the candidate stays inspectable
