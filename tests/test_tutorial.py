"""docs/tutorial.md, run: every ```console block's commands in order, in one scratch folder, each checked
against the excerpt printed under it, so the tutorial cannot drift from the code.

The format (the tutorial's own): a line ``$ COMMAND`` is a command (a trailing ``\\`` continues it); the lines
under it, up to the next ``$``, are an excerpt of what it prints. Each excerpt line must match one line of
the command's output (stdout and stderr together), in order, after runs of whitespace are collapsed on both
sides; ``…`` in an excerpt line stands for anything. A foreground command must exit 0 within
:data:`COMMAND_TIMEOUT_S`. A command ending in ``&`` runs in the background: the run waits (at most
:data:`READY_TIMEOUT_S`) for its first excerpt line before going on, and its whole excerpt must have appeared
by the end, when it is stopped (SIGTERM). A background command that printed ``dock view: URL`` has its view
fetched at the end (the fleet page and the sessions page, 200, listing ``chair-01``), as the reader would
open it.

The scratch folder is ``TMP/hour`` with the checkout's ``dock``, ``firmware_sim`` and ``tests`` beside it
(symlinks), as in the tutorial's ``mkdir -p hour && cd hour``; ``neurehab`` and ``python`` on ``PATH`` run this
checkout with this interpreter. The tutorial's fixed ports are replaced by free ones.

"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
TUTORIAL = ROOT / "docs" / "tutorial.md"
COMMAND_TIMEOUT_S = 180
READY_TIMEOUT_S = 60
#: the tutorial's ports, each replaced by a free one
PORTS = ("7420", "7421", "54701")

_BLOCK = re.compile(r"(?:<!-- tutorial-step: (?P<name>[\w-]+) -->\s*\n)?```console\n(?P<body>.*?)```", re.S)


@dataclass
class Command:
    text: str
    excerpt: list[str] = field(default_factory=list)

    @property
    def background(self) -> bool:
        return self.text.endswith("&")


@dataclass
class Block:
    name: str | None
    commands: list[Command]


def parse(markdown: str) -> list[Block]:
    """The ```console blocks of ``markdown`` (module docstring)."""
    blocks = []
    for m in _BLOCK.finditer(markdown):
        commands: list[Command] = []
        pending = ""
        for line in m.group("body").splitlines():
            if pending:
                pending += " " + line.strip()
            elif line.startswith("$ "):
                pending = line[2:].strip()
            else:
                if line.strip():
                    assert commands, f"output before any command in a console block: {line!r}"
                    commands[-1].excerpt.append(line)
                continue
            if pending.endswith("\\"):
                pending = pending[:-1].rstrip()
            else:
                commands.append(Command(pending))
                pending = ""
        blocks.append(Block(m.group("name"), commands))
    return blocks


def _norm(text: str) -> str:
    return " ".join(text.split())


def _pattern(excerpt: str) -> re.Pattern[str]:
    return re.compile(".*?".join(re.escape(part) for part in _norm(excerpt).split("…")))


def missing(excerpt: list[str], output: str) -> list[str]:
    """The excerpt lines that do not match the output's lines in order (module docstring)."""
    lines = [_norm(x) for x in output.splitlines()]
    at, out = 0, []
    for want in excerpt:
        pat = _pattern(want)
        hit = next((i for i in range(at, len(lines)) if pat.search(lines[i])), None)
        if hit is None:
            out.append(want)
        else:
            at = hit + 1
    return out


def test_the_format_is_read_as_the_docstring_says() -> None:
    blocks = parse("text\n<!-- tutorial-step: two -->\n```console\n$ echo a \\\n  b\na b\n$ sleep 9 &\n```\n"
                   "```console\n$ true\n```\n")
    assert [b.name for b in blocks] == ["two", None]
    assert [(c.text, c.excerpt, c.background) for c in blocks[0].commands] == [
        ("echo a b", ["a b"], False), ("sleep 9 &", [], True)]
    assert missing(["x … z", "last"], "a\nx  y   z\nlast line") == []
    assert missing(["last", "x … z"], "x y z\nlast") == ["x … z"]  # in order
    assert missing(["1 of 1"], "0 of 1") == ["1 of 1"]


def _free_port() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return str(s.getsockname()[1])


def _workspace(tmp: Path) -> tuple[Path, dict[str, str]]:
    for name in ("dock", "firmware_sim", "tests"):
        (tmp / name).symlink_to(ROOT / name)
    hour = tmp / "hour"
    hour.mkdir()
    bin_dir = tmp / "bin"
    bin_dir.mkdir()
    (bin_dir / "neurehab").write_text(f'#!/bin/sh\nexec "{sys.executable}" -m neurehab "$@"\n')
    (bin_dir / "neurehab").chmod(0o755)
    (bin_dir / "python").symlink_to(sys.executable)
    # unbuffered: a background command's lines reach its log as it prints them, and none is lost when it is stopped
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}", "PYTHONPATH": str(ROOT),
           "COLUMNS": "120", "PYTHONUNBUFFERED": "1"}
    env.pop("NEUREHAB_DOCS_SCREENSHOTS", None)
    return hour, env


@dataclass
class _Background:
    command: Command
    proc: subprocess.Popen
    log: Path

    def output(self) -> str:
        return self.log.read_text(encoding="utf-8", errors="replace")


def _start(cmd: Command, text: str, cwd: Path, env: dict[str, str], n: int) -> _Background:
    log = cwd.parent / f"background-{n}.log"
    with log.open("wb") as fh:  # a file, not a pipe: a chatty server never blocks on a full pipe
        proc = subprocess.Popen(["bash", "-c", "exec " + text.rstrip("& ")], cwd=cwd, env=env, stdout=fh,
                                stderr=subprocess.STDOUT, start_new_session=True)
    bg = _Background(cmd, proc, log)
    first = cmd.excerpt[:1]
    deadline = time.monotonic() + READY_TIMEOUT_S
    while first and missing(first, bg.output()):
        assert proc.poll() is None, f"{cmd.text!r} ended (exit {proc.returncode}) before printing {first[0]!r}:\n{bg.output()[-2000:]}"
        assert time.monotonic() < deadline, f"{cmd.text!r} did not print {first[0]!r} in {READY_TIMEOUT_S} s"
        time.sleep(0.1)
    return bg


def _stop(bg: _Background) -> None:
    if bg.proc.poll() is None:
        bg.proc.send_signal(signal.SIGTERM)
        try:
            bg.proc.wait(30)
        except subprocess.TimeoutExpired:
            bg.proc.kill()
            bg.proc.wait(30)


def _check_view(url: str) -> None:
    for page in ("", "sessions"):
        with urllib.request.urlopen(url + page, timeout=60) as resp:
            body = resp.read().decode("utf-8")
        assert resp.status == 200 and "chair-01" in body, url + page


def test_the_tutorial_runs_as_written(tmp_path: Path) -> None:
    blocks = parse(TUTORIAL.read_text(encoding="utf-8"))
    assert len(blocks) >= 8 and sum(len(b.commands) for b in blocks) >= 15  # the four steps are all there
    cwd, env = _workspace(tmp_path)
    ports = {p: _free_port() for p in PORTS}
    background: list[_Background] = []
    try:
        for block in blocks:
            for cmd in block.commands:
                text, excerpt = cmd.text, list(cmd.excerpt)
                for old, new in ports.items():
                    text = text.replace(old, new)
                    excerpt = [e.replace(old, new) for e in excerpt]
                if cmd.background:
                    background.append(_start(Command(cmd.text, excerpt), text, cwd, env, len(background)))
                    continue
                done = subprocess.run(["bash", "-o", "pipefail", "-c", text], cwd=cwd, env=env, stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT, timeout=COMMAND_TIMEOUT_S)
                out = done.stdout.decode("utf-8", errors="replace")
                context = "".join(f"\n--- background {bg.command.text!r}:\n{bg.output()[-1500:]}" for bg in background)
                assert done.returncode == 0, f"{cmd.text!r} exited {done.returncode}:\n{out[-3000:]}{context}"
                assert missing(excerpt, out) == [], f"{cmd.text!r} printed:\n{out[-3000:]}{context}"
        views = [m.group(1) for bg in background for m in [re.search(r"dock view: (http://\S+/)", bg.output())] if m]
        assert views, "no step served the dock's web view"
        for url in views:
            _check_view(url)
    finally:
        for bg in background:
            _stop(bg)
    for bg in background:
        assert missing(bg.command.excerpt, bg.output()) == [], f"{bg.command.text!r} printed:\n{bg.output()[-3000:]}"
