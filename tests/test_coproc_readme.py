"""The README's coprocessor example runs as written (in a scratch directory: it writes the key pair ``dock``)."""

from __future__ import annotations

import contextlib
import io
import os
import re
import stat
from pathlib import Path

import numpy as np
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_coprocessor_example_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    readme = README.read_text(encoding="utf-8")
    start = readme.index("## neuromorphic_coproc")
    text = readme[start : readme.index("\n## ", start + 1)]  # the README's coprocessor section
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1
    monkeypatch.chdir(tmp_path)
    scope: dict = {"__name__": "readme_example"}
    with contextlib.redirect_stdout(io.StringIO()):
        exec(compile(blocks[0], str(README), "exec"), scope)
    # save_keypair wrote the pair the example signs with, the private half readable by its owner only
    assert stat.S_IMODE(os.stat(tmp_path / "dock").st_mode) == 0o600 and (tmp_path / "dock.pub").is_file()
    # the emulator and the command interface computed the same first inference of the same image
    np.testing.assert_array_equal(scope["action"], scope["result"].action)
    assert scope["result"].counters.time_steps == scope["spec"].T
