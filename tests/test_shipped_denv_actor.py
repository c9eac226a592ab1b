"""The shipped DENV HSAC actor (``dock/artifacts/denv-hsac-rate-s1``, the DENV pace procedure's seed 1: the
``denv-rate`` config, spike-rate readout): it loads in ``neurehab evaluate``, exports to a signed int8 image of
format 3 (the readout travels in it), and on the coprocessor's emulator it keeps the prescribed pace."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym

import envs
from dock.cli import evaluate_main, export_main, keygen_main
from dock.train.config import EVAL_SEED
from envs.pace import paced_episode

RUN = Path(__file__).resolve().parents[1] / "dock" / "artifacts" / "denv-hsac-rate-s1"


def test_the_shipped_denv_actor_exports_as_format_3_and_keeps_the_pace_on_the_emulator(tmp_path: Path, capsys) -> None:
    from neuromorphic_coproc.emulator import Emulator
    from neuromorphic_coproc.image import Quantisation, load_image, network_shape
    from neuromorphic_coproc.keys import load_public_key
    from neuromorphic_coproc.network import Readout

    assert evaluate_main([str(RUN), "--episodes", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 1
    key = tmp_path / "dock.key"
    assert keygen_main(["--out", str(key)]) == 0
    image = tmp_path / "denv.img"
    assert export_main([str(RUN), "--out", str(image), "--key", str(key)]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["format_version"] == 3 and summary["readout"] == "rate"
    loaded = load_image(image.read_bytes(), [load_public_key(Path(f"{key}.pub"))])
    assert loaded.network.readout is Readout.RATE and network_shape(loaded.network).quant is Quantisation.INT8
    emu = Emulator(loaded.network)
    env = gym.make(envs.DYNAMIC_ID)
    for i in range(3):  # the table's first evaluation episodes, now with int8 weights on the chip model
        emu.reset()
        ep = paced_episode(env, lambda obs: emu.step(obs).action, EVAL_SEED + i)
        assert ep.at_pace, (i, ep)
