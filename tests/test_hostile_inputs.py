"""Hostile inputs across the sub-commands: every file argument given the files a clinic's bad day (or an
attacker) hands over, and the documented ranges at their edges. Each must end in one error line and exit 1
or 2 — never a traceback, never a hang (finding 6 of issue 25: 36 of 317 such runs broke).

Runs in-process (``neurehab.cli.main``) with an alarm per case, so a blocking read shows up as a failure
instead of hanging the suite: over 1000 cases, about a second of CPU each hundred. ``NEUREHAB_HOSTILE_FULL=1``
adds a 40 MB YAML (refused by its size, not parsed for a minute).
"""

from __future__ import annotations

import contextlib
import io
import os
import signal
import sys
from pathlib import Path

import pytest

from neurehab.cli import main

ROOT = Path(__file__).resolve().parents[1]
IMG = str(ROOT / "firmware_sim" / "images" / "kenv-hsac-s1-sleaky-tau6.img")
KEY = str(ROOT / "firmware_sim" / "images" / "shipped.pub")
RUN = str(ROOT / "dock" / "artifacts" / "kenv-hsac-s1")
FULL = os.environ.get("NEUREHAB_HOSTILE_FULL") == "1"

#: name → bytes (None: a directory; "fifo": a named pipe nobody writes; "missing": not there at all).
FILES: dict[str, bytes | str | None] = {
    "bad-utf8.yaml": b"steps: \xff\xfe\n",
    "deep-flow.yaml": b"a: " + b"[" * 3000 + b"]" * 3000 + b"\n",
    "deep-block.yaml": b"".join(b"  " * i + f"k{i}:\n".encode() for i in range(100)) + b"  " * 100 + b"v: 1\n",
    "huge-int.yaml": b"steps: " + b"9" * 5000 + b"\n",
    "empty.yaml": b"",
    "null.yaml": b"~\n",
    "list.yaml": b"- 1\n- 2\n",
    "scalar.yaml": b"42\n",
    "aliases.yaml": b"a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1]\n" + b"".join(
        f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n".encode()
        for p, c in zip("abcdefgh", "bcdefghi")),
    "binary.bin": bytes(range(256)) * 4,
    "nul.yaml": b"a: 1\x00\n",
    "big.yaml": b"a: [" + b"1," * 600_000 + b"1]\n",  # 1.2 MB: over the loader's 1 MiB cap
    "unknown-key.yaml": b"no_such_key_anywhere: 1\n",
    "negative.yaml": b"steps: -1\nrepetitions: -1\nmass_kg: -1\nmax_neurons: -1\n",
    "nan.yaml": b"steps: .nan\nmass_kg: .inf\n",
    "wrong-type.yaml": b"steps: [1, 2]\nmass_kg: {a: 1}\n",
    "tabs.yaml": b"a:\n\tb: 1\n",
    "unclosed.yaml": b"a: 'unclosed\n",
    "python-tag.yaml": b"!!python/object/apply:os.system ['echo owned']\n",
    "duplicate.yaml": b"a: 1\na: 2\n",
    "bom.yaml": b"\xef\xbb\xbfa: 1\n",
    "utf16.yaml": "a: 1\n".encode("utf-16"),
    "two-docs.yaml": b"a: 1\n---\nb: 2\n",
    "deep-map.yaml": b"a: " + b"{b: " * 200 + b"1" + b"}" * 200 + b"\n",
    "comment-only.yaml": b"# nothing but a comment\n",
    "crlf.yaml": b"a: 1\r\nb: [1,\r\n",
    "dir": None,
    "fifo": "fifo",
    "missing": "missing",
    "dev-zero": "/dev/zero",          # endless: a read without a bound never ends
    "dev-null": "/dev/null",
    "link-to-fifo": "->fifo",
    "link-loop": "->link-loop",
}
if FULL:
    FILES["huge.yaml"] = b"a: [" + b"1," * 20_000_000 + b"1]\n"  # 40 MB: refused by size, not parsed for a minute


def _make(tmp: Path) -> dict[str, str]:
    tmp.mkdir(parents=True, exist_ok=True)
    out = {}
    for name, content in FILES.items():
        path = tmp / name
        if content is None:
            path.mkdir()
        elif content == "fifo":
            os.mkfifo(path)
        elif isinstance(content, str) and content.startswith("/"):
            path = Path(content)
        elif isinstance(content, str) and content.startswith("->"):
            path.symlink_to(tmp / content[2:])
        elif content != "missing":
            path.write_bytes(content)  # type: ignore[arg-type]
        out[name] = str(path)
    return out


def _file_cases(p: str, tmp: Path) -> list[list[str]]:
    """Every command-line place a user file goes, with ``p`` in it."""
    return [
        ["wheelchair", "--patient", p, "--seconds", "0.01", "--quiet"],
        ["wheelchair", "--exercise", p, "--seconds", "0.01", "--quiet"],
        ["wheelchair", "--image", p, "--seconds", "0.01", "--quiet"],
        ["wheelchair", "--trusted-key", p, "--seconds", "0.01", "--quiet"],
        ["coproc", "info", p],
        ["coproc", "info", IMG, "--trusted-key", p],
        ["coproc", "info", IMG, "--profile", p],
        ["coproc", "run", p, "--env", "kenv", "--max-steps", "2", "--trusted-key", KEY],
        ["coproc", "run", IMG, "--env", "kenv", "--max-steps", "2", "--trusted-key", KEY, "--profile", p],
        ["train", "--env", "kenv", "--algo", "hsac", "--config", p, "--steps", "1", "--out", str(tmp / "run")],
        ["report", "--from", RUN, "--out", str(tmp / "rep"), "--budget", p],
        ["sweep", p, "--dry-run"],
        ["tune", p],
        ["env", "--patient", p, "--episodes", "1"],
        ["export", RUN, "--out", str(tmp / "x.img"), "--key", p],
        ["dock", "flash", p, "--device", "chair-01", "--db", str(tmp / "dock.db")],
        ["dock", "flash", IMG, "--device", "chair-01", "--db", str(tmp / "dock.db"), "--trusted-key", p],
        ["dock", "devices", "--db", p],
        ["dock", "sessions", "--db", p],
        ["dock", "export-telemetry", "--db", p],
        ["optimize", p, "--episodes", "1", "--max-steps", "2", "--out", str(tmp / "opt")],
        ["optimize", RUN, "--budget", p, "--episodes", "1", "--max-steps", "2", "--out", str(tmp / "opt")],
        ["evaluate", p, "--episodes", "1"],
        ["select", p, "--episodes", "1"],
        ["report", "--from", p, "--out", str(tmp / "rep2")],
        ["export", p, "--out", str(tmp / "y.img"), "--key", p],
        ["link", "--dock", "127.0.0.1:9", "--state-dir", str(tmp / "chair"), "--trusted-key", p],
        ["link", "--dock", "127.0.0.1:9", "--state-dir", str(tmp / "chair"), "--profile", p],
    ]


def _state_cases(p: str) -> list[list[str]]:
    """Places where a directory is the right thing: a file (or a FIFO) there must be refused; ``dir`` or a
    missing path may be used (exit 0)."""
    return [
        ["wheelchair", "--state-dir", p, "--seconds", "0.01", "--quiet"],
        ["dock", "add-device", "--db", p, "--id", "chair-09", "--identity-out", p + ".id"],
    ]


RANGE_CASES = [
    *(["wheelchair", "--seed", v, "--seconds", "0.01"] for v in ("-1", "4294967296", "1e3", "x", "9" * 5000)),
    *(["wheelchair", "--repetitions", v, "--seconds", "0.01"] for v in ("0", "10001", "1000000000", "-3", "nan")),
    *(["wheelchair", "--seconds", v] for v in ("nan", "inf", "0", "-1", "1e400")),
    *(["wheelchair", "--sensor-noise", v] for v in ("nan", "-1", "51", "inf")),
    *(["rtos", "demo", "--seconds", v] for v in ("1e12", "3601", "nan", "0", "-1", "inf")),
    *(["rtos", "demo", "--seed", v] for v in ("-1", "4294967296", "x")),
    *(["coproc", "run", IMG, "--env", "kenv", "--trusted-key", KEY, "--max-steps", "2", "--seed", v]
      for v in ("-1", "4294967296", "1.5")),
    *(["env", "--seed", v, "--episodes", "1"] for v in ("-1", "4294967296")),
    *(["train", "--env", "kenv", "--algo", "hsac", "--steps", "1", "--seed", v] for v in ("-1", "4294967296")),
    *(["evaluate", RUN, "--seed", v] for v in ("-1", "4294967296")),
    *(["dock", "serve", "--db", "x.db", "--listen", v] for v in ("nope", "1.2.3.4:99999", ":-1")),
    *(["dock", "serve", "--db", "x.db", opt, v] for opt in ("--max-preauth", "--max-preauth-per-peer", "--max-connections")
      for v in ("0", "-1", "x")),
    *(["dock", "serve", "--db", "x.db", "--preauth-timeout", v] for v in ("0", "nan", "1e9")),
    *(["dock", "serve", "--db", "x.db", "--http", v] for v in ("nope", "0.0.0.0:0", "[::]:0", "1.2.3.4:99999", ":-1",
                                                             "10.0.0.1:8080", "127.0.0.1:" + "9" * 5000)),
    ["dock", "serve", "--db", "x.db", "--http", "127.0.0.1:0", "--http-token", "x" * 15],
    ["keygen", "--out", "/proc/neurehab-key"],
]


class Hang(Exception):
    pass


def _alarm(signum, frame):  # noqa: ARG001
    raise Hang()


def _run(argv: list[str], seconds: int = 60) -> tuple[object, str]:
    """``neurehab ARGV`` (``link …``: ``python -m firmware_sim.link …``) in-process: (exit code or "hang", stderr)."""
    from firmware_sim.link import main as link_main

    entry = (lambda a: link_main(a[1:])) if argv[0] == "link" else main
    err = io.StringIO()
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(seconds)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                rc: object = entry(argv)
            except SystemExit as exc:
                rc = exc.code
    except Hang:
        rc = "hang"
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    return rc, err.getvalue()


def _check(argv: list[str], rc: object, err: str) -> str | None:
    """Why a run is not a clean refusal (None: it is)."""
    if rc == "hang":
        return "hung"
    if rc not in (1, 2):
        return f"exit {rc!r}"
    if "Traceback" in err:
        return "traceback on stderr"
    errors = [line for line in err.splitlines() if "error" in line.lower() or "refused" in line.lower()]
    if rc == 2 and len(errors) != 1:
        return f"{len(errors)} error lines: {errors[:3]}"
    return None


@pytest.mark.skipif(sys.platform == "win32", reason="FIFOs and SIGALRM")
def test_hostile_files_and_ranges_end_in_one_line_never_a_traceback_or_a_hang(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    files = _make(tmp_path / "in")
    cases = [(c, False) for p in files.values() for c in _file_cases(p, tmp_path)]
    cases += [(c, name in ("dir", "missing")) for name, p in files.items() for c in _state_cases(p)]
    cases += [(c, False) for c in RANGE_CASES]
    failures = []
    for argv, may_succeed in cases:
        rc, err = _run(argv)
        why = None if may_succeed and rc == 0 and "Traceback" not in err else _check(argv, rc, err)
        if why:
            failures.append(f"{' '.join(argv)}: {why}")
    assert failures == []
    assert len(cases) >= 1000


def test_an_empty_training_config_is_refused_not_a_paper_size_run(tmp_path: Path) -> None:
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    rc, err = _run(["train", "--env", "kenv", "--algo", "hsac", "--config", str(empty), "--out", str(tmp_path / "r")])
    assert rc == 2 and "is empty" in err and not (tmp_path / "r").exists()


def test_the_loader_refuses_each_kind_by_name(tmp_path: Path) -> None:
    from envs.config import ConfigError, read_yaml

    files = _make(tmp_path)
    words = {"bad-utf8.yaml": "not UTF-8", "deep-flow.yaml": "levels deep", "deep-block.yaml": "levels deep",
             "huge-int.yaml": "cannot load", "big.yaml": "more than the", "dir": "is a directory",
             "fifo": "not a regular file", "missing": "does not exist", "nul.yaml": "YAML"}
    for name, word in words.items():
        with pytest.raises(ConfigError, match=word) as info:
            read_yaml(files[name])
        assert "\n" not in str(info.value)
    assert read_yaml(files["aliases.yaml"])["i"][0][0][0][0][0][0][0][0] == [1] * 9  # shared nodes: checked once
