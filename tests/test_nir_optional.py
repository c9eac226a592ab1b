"""The NIR path without the optional ``nir`` package: the chip package imports, and says how to install it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from neuromorphic_coproc.errors import NirError
from neuromorphic_coproc.nir_graph import nir_module

ROOT = Path(__file__).resolve().parents[1]


def test_without_the_nir_package_the_error_says_how_to_install_it(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "nir", None)
    with pytest.raises(NirError, match=r"neurehab\[nir\]"):
        nir_module()


def test_the_chip_package_imports_neither_nir_nor_torch_until_a_graph_is_read() -> None:
    code = ("import sys, neuromorphic_coproc.nir_graph, neuromorphic_coproc.nir_cli; "
            "print(sorted({'nir', 'torch', 'h5py'} & set(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_both_commands_without_nir_say_how_to_install_it_in_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    from dock.cli import export_main
    from neuromorphic_coproc.keys import generate_keypair, save_keypair
    from neuromorphic_coproc.nir_cli import import_nir_main

    pem, _pub = generate_keypair()
    save_keypair(tmp_path / "dock.key", pem)
    graph = tmp_path / "actor.nir"
    graph.write_bytes(b"not read")
    monkeypatch.setitem(sys.modules, "nir", None)
    assert import_nir_main([str(graph), "--out", str(tmp_path / "a.img"), "--key", str(tmp_path / "dock.key")]) == 1
    assert export_main([str(ROOT / "dock" / "artifacts" / "kenv-hsac-s1"), "--format", "nir", "--out",
                        str(tmp_path / "b.nir")]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if "choice.json" not in line]
    assert len(err) == 2 and all("neurehab[nir]" in line for line in err), err
    assert not (tmp_path / "a.img").exists() and not (tmp_path / "b.nir").exists()
