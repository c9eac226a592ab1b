"""The shipped paper-size HSAC actors (512-512-384, T = 16): each loads in ``neurehab evaluate`` and exports
to a signed int8 image that verifies against the key it was signed with (the training issue's "Done when")."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dock.cli import evaluate_main, export_main, keygen_main

ARTIFACTS = Path(__file__).resolve().parents[1] / "dock" / "artifacts"
PAPER_HSAC = sorted(p.name for p in ARTIFACTS.glob("*-hsac-paper*-s*") if (p / "actor.safetensors").is_file())


def test_there_are_paper_size_hsac_actors() -> None:
    assert {"kenv-hsac-paper-s1", "denv-hsac-paper-s1"} <= set(PAPER_HSAC)


@pytest.mark.parametrize("run", PAPER_HSAC)
def test_a_shipped_paper_size_actor_evaluates_and_exports(run: str, tmp_path: Path, capsys) -> None:
    from neuromorphic_coproc.image import Quantisation, load_image, network_shape
    from neuromorphic_coproc.keys import load_public_key

    assert evaluate_main([str(ARTIFACTS / run), "--episodes", "1", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["episodes"] == 1 and result["spikes_per_step"] > 0
    key = tmp_path / "dock.key"
    assert keygen_main(["--out", str(key)]) == 0
    image = tmp_path / f"{run}.img"
    assert export_main([str(ARTIFACTS / run), "--out", str(image), "--key", str(key), "--neuron", "sleaky", "--tau", "6"]) == 0
    loaded = load_image(image.read_bytes(), [load_public_key(Path(f"{key}.pub"))])
    shape = network_shape(loaded.network)
    assert shape.hidden == (512, 512, 384) and shape.T == 16 and shape.quant is Quantisation.INT8
