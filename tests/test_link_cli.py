"""``neurehab dock …`` and ``neurehab wheelchair --dock``: the closed loop from the command line, and one clear
line (exit 2, or 1 for a refused image) for each bad input."""

from __future__ import annotations

import csv
import io
import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from neurehab.cli import DOCK_SUBCOMMANDS, main
from neuromorphic_coproc import ImageVersion, Quantisation, SigningKey, build_image, load_image

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "firmware_sim" / "images" / "kenv-hsac-s1-sleaky-tau6.img"
SHIPPED_PUB = ROOT / "firmware_sim" / "images" / "shipped.pub"


def neurehab(*args: str, check: bool = True, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run([sys.executable, "-m", "neurehab", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def test_dock_help_lists_its_commands(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["dock", "--help"])
    out = capsys.readouterr().out
    assert all(name in out for name in DOCK_SUBCOMMANDS)


def test_add_device_flash_and_listing(tmp_path: Path, capsys) -> None:
    db, chair = str(tmp_path / "dock.db"), tmp_path / "chair"
    assert main(["dock", "add-device", "--db", db, "--id", "chair-01", "--state-dir", str(chair), "--label", "ward 3"]) == 0
    ident = chair / "link-identity.json"
    assert json.loads(capsys.readouterr().out)["identity"] == str(ident)
    assert stat.S_IMODE(os.stat(ident).st_mode) == 0o600 and len(json.loads(ident.read_text())["secret"]) == 64
    assert main(["dock", "flash", str(SHIPPED), "--device", "chair-01", "--db", db, "--trusted-key", str(SHIPPED_PUB)]) == 0
    queued = json.loads(capsys.readouterr().out)
    assert queued["state"] == "queued" and queued["bytes"] == SHIPPED.stat().st_size and queued["version"] == "0.0.0+0"
    assert main(["dock", "devices", "--db", db, "--json"]) == 0
    (dev,) = json.loads(capsys.readouterr().out)
    assert dev["device_id"] == "chair-01" and dev["label"] == "ward 3" and dev["last_job"]["state"] == "queued"
    assert main(["dock", "devices", "--db", db]) == 0
    assert "chair-01" in capsys.readouterr().out
    assert main(["dock", "sessions", "--db", db]) == 0
    assert "no sessions" in capsys.readouterr().out
    assert main(["dock", "export-telemetry", "--db", db]) == 0
    assert capsys.readouterr().out.splitlines()[0].startswith("device_id,session,seq,docking_id,t_us")


@pytest.mark.parametrize(("args", "code", "words"), [
    (["devices", "--db", "{tmp}/missing.db"], 2, "no dock database"),
    (["sessions", "--db", "{db}", "--device", "chair-09"], 2, "unknown device 'chair-09'"),
    (["add-device", "--db", "{db}", "--id", "chair-01", "--identity-out", "{tmp}/other.json"], 2, "already exists"),
    (["add-device", "--db", "{db}", "--id", "chair-02", "--state-dir", "{tmp}/chair"], 2, "already holds an identity"),
    (["add-device", "--db", "{db}", "--id", "bad id", "--state-dir", "{tmp}/x"], 2, "not a device id"),
    (["flash", "{tmp}/corrupt.img", "--device", "chair-01", "--db", "{db}", "--trusted-key", str(SHIPPED_PUB)], 1,
     "refused"),
    (["flash", str(SHIPPED), "--device", "chair-01", "--db", "{db}"], 2, "no trusted key for 'chair-01'"),
    (["add-device", "--db", "{db}", "--id", "chair-03", "--identity-out", "{tmp}/c3.json", "--trusted-key",
      "{tmp}/dock.key.pub"], 2, "give --state-dir"),
    (["add-device", "--db", "{db}", "--id", "chair-03", "--state-dir", "{tmp}/c3", "--trusted-key", "{tmp}"], 2,
     "is a directory"),
    (["flash", str(SHIPPED), "--device", "chair-09", "--db", "{db}"], 2, "unknown device 'chair-09'"),
    (["flash", "{tmp}/nothing.img", "--device", "chair-01", "--db", "{db}"], 2, "does not exist"),
    (["flash", str(SHIPPED), "--device", "chair-01", "--db", "{db}", "--trusted-key", "{tmp}/dock.key.pub"], 1, "trusted"),
    (["export-telemetry", "--db", "{db}", "--format", "parquet", "--out", "{tmp}/t.parquet"], 2, "pyarrow"),
    (["serve", "--db", "{db}", "--listen", "127.0.0.1:http"], 2, "not an integer"),
    (["serve", "--db", "{db}", "--listen", "localhost"], 2, "HOST:PORT"),
])
def test_bad_input_gets_one_line(tmp_path: Path, capsys, args: list[str], code: int, words: str) -> None:
    db = tmp_path / "dock.db"
    assert main(["dock", "add-device", "--db", str(db), "--id", "chair-01", "--state-dir", str(tmp_path / "chair")]) == 0
    assert main(["keygen", "--out", str(tmp_path / "dock.key")]) == 0
    bad = bytearray(SHIPPED.read_bytes())
    bad[100] ^= 1
    (tmp_path / "corrupt.img").write_bytes(bytes(bad))
    capsys.readouterr()
    if "pyarrow" in words:  # pyarrow's absence is what this case checks
        try:
            import pyarrow  # noqa: F401
            pytest.skip("pyarrow is installed: parquet export works")
        except ImportError:
            pass
    argv = [a.format(tmp=tmp_path, db=db) for a in args]
    try:
        got = main(["dock", *argv])
    except SystemExit as exc:  # argparse's own refusals: usage, then one error line
        got = exc.code
    assert got == code
    err = capsys.readouterr().err
    errors = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(errors) == 1 and words in errors[0] and "Traceback" not in err, err


def test_wheelchair_dock_option_needs_a_state_dir_and_an_identity(tmp_path: Path, capsys) -> None:
    from firmware_sim.cli import main as wheelchair

    for argv, words in ((["--dock", "127.0.0.1:9"], "--dock needs --state-dir"),
                        (["--dock", "127.0.0.1:9", "--state-dir", str(tmp_path / "c")], "no link-identity.json"),
                        (["--dock", "nowhere", "--state-dir", str(tmp_path / "c")], "HOST:PORT")):
        assert wheelchair([*argv, "--quiet"]) == 2
        err = capsys.readouterr().err
        assert words in err and len(err.strip().splitlines()) == 1, err


def test_a_wheelchair_that_cannot_reach_its_dock_carries_on(tmp_path: Path, capsys) -> None:
    import socket

    from rehab_link import Identity, new_secret
    from firmware_sim.cli import main as wheelchair

    chair = tmp_path / "chair"
    chair.mkdir()
    (chair / "link-identity.json").write_bytes(Identity("chair-01", new_secret()).to_json())
    with socket.socket() as s:  # a port nobody listens on any more
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert wheelchair(["--dock", f"127.0.0.1:{port}", "--state-dir", str(chair), "--seconds", "1", "--quiet"]) == 0
    captured = capsys.readouterr()
    failures = [ln for ln in captured.err.splitlines() if "docking at" in ln]
    assert len(failures) == 2 and all("carries on" in ln for ln in failures)  # before and after the session
    assert "telemetry:" in captured.out and "unsent in the state directory" in captured.out


def test_serve_flash_session_upload_from_the_command_line(tmp_path: Path, capsys) -> None:
    """dock serve; a new actor (the shipped one re-signed by this dock's key as 0.1.0) is queued; the
    wheelchair docks, test-boots it, confirms it after a clean repetition, docks again and uploads the
    session's telemetry; the dock shows the job confirmed and the rows once each."""
    db, chair = str(tmp_path / "dock.db"), tmp_path / "chair"
    assert main(["keygen", "--out", str(tmp_path / "dock.key")]) == 0
    key = SigningKey.from_file(tmp_path / "dock.key")
    image = build_image(load_image(SHIPPED.read_bytes(), None).network, Quantisation.INT8, key, version=ImageVersion(0, 1, 0))
    (tmp_path / "new.img").write_bytes(image)
    # the dock's key is provisioned into the chair: flash checks the image by it, the chair trusts it with no flag
    assert main(["dock", "add-device", "--db", db, "--id", "chair-01", "--state-dir", str(chair),
                 "--trusted-key", str(tmp_path / "dock.key.pub")]) == 0
    assert main(["dock", "flash", str(tmp_path / "new.img"), "--device", "chair-01", "--db", db]) == 0
    serve = subprocess.Popen([sys.executable, "-m", "neurehab", "dock", "serve", "--db", db, "--listen", "127.0.0.1:0",
                              "--exit-after", "2"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = serve.stdout.readline()
        assert "listening on 127.0.0.1:" in line, serve.stderr.read() if serve.poll() is not None else line
        port = line.split("listening on 127.0.0.1:")[1].split()[0]
        wheel = neurehab("wheelchair", "--exercise", "shoulder-flexion-quick", "--quiet", "--state-dir", str(chair),
                         "--patient-id", "P-42", "--started", "2026-12-24T08:15:00Z",
                         "--dock", f"127.0.0.1:{port}", timeout=300)  # no --trusted-key: the provisioned key
        out, err = serve.communicate(timeout=60)
    finally:
        if serve.poll() is None:
            serve.kill()
            serve.wait()
    assert serve.returncode == 0, err
    assert "image" in wheel.stdout and "installed (version 0.1.0+0)" in wheel.stdout
    assert "test boot of the candidate image, confirmed" in wheel.stdout
    uploaded = [ln for ln in wheel.stdout.splitlines() if "records sent" in ln][-1]
    n = int(uploaded.split("telemetry: ")[1].split()[0])
    assert n > 100 and f"{n} new at the dock" in uploaded
    assert "stopped after 2 completed dockings" in out and f"{n} telemetry rows stored" in out
    capsys.readouterr()
    assert main(["dock", "devices", "--db", db, "--json"]) == 0
    devices = json.loads(capsys.readouterr().out)
    assert devices[0]["last_job"]["state"] == "confirmed" and devices[0]["active_version"] == "0.1.0+0"
    assert main(["dock", "sessions", "--db", db, "--device", "chair-01", "--json"]) == 0
    sessions = json.loads(capsys.readouterr().out)
    # the records sent are the session's RL steps and, last, its session record (what the session was)
    assert [(s["boot"], s["rows"]) for s in sessions] == [(1, n - 1)]
    assert sessions[0]["exercise"] == "shoulder-flexion-quick" and sessions[0]["outcome"] == "completed"
    assert sessions[0]["patient"] == "P-42" and sessions[0]["started"] == "2026-12-24T08:15:00Z"
    assert sessions[0]["image_version"] == "0.1.0+0" and sessions[0]["repetitions"] == sessions[0]["repetitions_asked"]
    assert main(["dock", "export-telemetry", "--db", db, "--format", "csv"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert len(rows) == n - 1 and [int(r["seq"]) for r in rows] == list(range(1, n))
    assert len(json.loads(rows[0]["obs"])) == 5 and float(rows[0]["latency_us"]) > 0
