"""The NIR path cross-checked by implementations we did not write (issue 27; dock/image/nir_crosscheck.py).

1. our exported graph run by snnTorch's ``import_from_nir`` against our float32 emulator, on 1 000 observations
   recorded closed-loop (KENV actor, the paper's readout; DENV actor, the rate readout; SLeaky and the early
   exit);
2. a network trained with snnTorch and written by its ``export_to_nir``, on our emulator, against snnTorch;
3. a hand-built graph run by Norse's ``from_nir``, against our emulator of its import.

Where the semantics match (1, 2: the same float32 β, V_th, weights; the same update order) every spike of every
layer agrees; the decoded mean may differ by float32 rounding only (torch's addmm against numpy's product, and
the rate readout's average of decoded outputs against the chip's decode of averaged spikes): ≤ 1e-5 in mean
units, ≤ 1e-5 × the action scale in actions. Norse (3) computes ``v + dt/τ·(i − v)`` where the chip computes
``β·v + g·i`` with g folded into the weights: a potential within float32 rounding of V_th may fire in one and
not the other, so up to 1 in 10 000 spikes may differ (none did on these inputs); the actions of RL steps whose
spikes agree are held to the same 1e-5. Each check skips, saying why, where its stack is not installed.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("nir", reason="the optional 'nir' extra is not installed (pip install 'neurehab[nir]')")

from neuromorphic_coproc.network import EarlyExit, NeuronKind  # noqa: E402
from neuromorphic_coproc.nir_graph import graph_to_spec, read_graph, spec_to_graph, write_graph  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "dock" / "artifacts"
MEAN_TOL = 1e-5


def _snntorch():
    return pytest.importorskip("snntorch", reason="snnTorch is not installed (pip install 'neurehab[nir-check]')")


def _assert_exact_spikes(fig: dict, action_scale: float) -> None:
    assert fig["spike_mismatches"] == [0] * len(fig["spike_mismatches"]), fig
    assert fig["rl_steps_with_other_K"] == 0, fig
    assert all(n > 0 for n in fig["reference_spikes"]), f"a silent layer checks nothing: {fig}"
    assert fig["max_mean_diff"] <= MEAN_TOL, fig
    assert fig["max_action_diff"] <= MEAN_TOL * action_scale, fig


@pytest.mark.parametrize("run, observations, variant", [
    ("kenv-hsac-s1", 1000, "as trained"),
    ("kenv-hsac-s1", 300, "sleaky-exit"),
    ("denv-hsac-rate-s1", 1000, "as trained"),
    ("denv-hsac-rate-s1", 300, "sleaky"),
])
def test_our_graph_run_by_snntorch_gives_the_emulators_spikes_and_actions(tmp_path: Path, run: str, observations: int,
                                                                          variant: str) -> None:
    _snntorch()
    from dock.image import nir_crosscheck as cc
    spec, episodes = cc.record_observations(ARTIFACTS / run, observations, 750)
    assert sum(len(e) for e in episodes) >= observations
    if variant != "as trained":
        spec = spec.replace(neuron=NeuronKind.SLEAKY, tau=6,
                            early_exit=EarlyExit(eps=0.05, m=2) if variant == "sleaky-exit" else None)
    graph = read_graph(write_graph(spec_to_graph(spec), tmp_path / "actor.nir"))
    fig = cc.compare(cc.emulator_trace(spec, episodes), cc.stack_trace(cc.snntorch_from_nir(graph), spec, episodes))
    assert fig["rl_steps"] == sum(len(e) for e in episodes)
    _assert_exact_spikes(fig, float(np.max(spec.action_scale)))


def test_a_network_trained_and_exported_by_snntorch_runs_on_our_emulator() -> None:
    _snntorch()
    from dock.image import nir_crosscheck as cc
    net, leaky = cc.train_snntorch_actor(5, (32, 24), 2, 16, steps=30, seed=0)
    graph = cc.snntorch_export(net, 5)
    spec = graph_to_spec(graph, time_steps=16)
    assert spec.hidden == (32, 24) and spec.layers[0].beta == float(np.float32(0.85))
    episodes = cc.random_episodes(5, 10, 100, seed=1)
    for s in (spec, spec.replace(neuron=NeuronKind.SLEAKY, tau=6)):
        fig = cc.compare(cc.stack_trace(cc.SnnTorchNet(net, leaky), s, episodes), cc.emulator_trace(s, episodes))
        assert fig["rl_steps"] == 1000
        _assert_exact_spikes(fig, 1.0)


def test_snntorchs_file_through_the_import_command_runs_as_snntorch_does(tmp_path: Path) -> None:
    """The user's path: snnTorch's graph written with nir.write, ``neurehab coproc import-nir`` on the file, the
    signed image on the emulator, against snnTorch running the network."""
    _snntorch()
    import nir

    from dock.image import nir_crosscheck as cc
    from neuromorphic_coproc.image import load_image
    from neuromorphic_coproc.keys import generate_keypair, save_keypair
    from neuromorphic_coproc.nir_cli import import_nir_main

    net, leaky = cc.train_snntorch_actor(4, (16,), 1, 8, steps=5, seed=3)
    graph_file = tmp_path / "snntorch.nir"
    nir.write(graph_file, cc.snntorch_export(net, 4))
    pem, _pub = generate_keypair()
    save_keypair(tmp_path / "dock.key", pem)
    image = tmp_path / "theirs.img"
    assert import_nir_main([str(graph_file), "--out", str(image), "--key", str(tmp_path / "dock.key"),
                            "--quant", "float32", "--time-steps", "8"]) == 0
    spec = load_image(image.read_bytes(), None).network
    episodes = cc.random_episodes(4, 3, 50, seed=4)
    fig = cc.compare(cc.stack_trace(cc.SnnTorchNet(net, leaky), spec, episodes), cc.emulator_trace(spec, episodes))
    _assert_exact_spikes(fig, 1.0)


def test_snntorch_export_with_scalar_parameters_fails_its_own_type_check() -> None:
    """The known snnTorch 1.0 / nir 1.0.8 failure (docs/nir.md): scalar β gives 0-d LIF fields. If this starts
    passing, snnTorch fixed it and docs/nir.md should say so."""
    _snntorch()
    import snntorch as snn
    import torch
    from snntorch.export_nir import export_to_nir

    net = torch.nn.Sequential(torch.nn.Linear(5, 16), snn.Leaky(beta=0.9, reset_mechanism="zero", init_hidden=True),
                              torch.nn.Linear(16, 2))
    with pytest.raises(ValueError, match="type mismatch"):
        export_to_nir(net, torch.zeros(5))


def test_a_hand_built_graph_run_by_norse_gives_our_emulators_spikes() -> None:
    pytest.importorskip("norse", reason="Norse is not installed (pip install 'neurehab[nir-check]')")
    from dock.image import nir_crosscheck as cc
    dt = 1e-3
    graph = cc.norse_graph(5, (32, 24), 2, seed=0, dt=dt)
    spec = graph_to_spec(graph, dt=dt, time_steps=16)
    episodes = cc.random_episodes(5, 10, 100, seed=2)
    for s in (spec, spec.replace(neuron=NeuronKind.SLEAKY, tau=6)):
        fig = cc.compare(cc.stack_trace(cc.NorseNet(graph, dt), s, episodes), cc.emulator_trace(s, episodes))
        assert fig["rl_steps"] == 1000 and all(n > 0 for n in fig["reference_spikes"]), fig
        assert sum(fig["spike_mismatches"]) <= 1e-4 * sum(fig["reference_spikes"]), fig
        assert fig["max_action_diff_where_spikes_agree"] <= MEAN_TOL, fig


def test_crosscheck_benchmark_smoke(tmp_path: Path) -> None:
    """benchmarks/nir_crosscheck.py at a tiny size writes every check's rows (or the reason it skipped)."""
    from benchmarks import nir_crosscheck

    out = tmp_path / "nir.json"
    assert nir_crosscheck.main(["--runs", "kenv-hsac-s1", "--observations", "30", "--max-steps", "30", "--hidden", "8,8",
                                "--train-steps", "2", "--results", str(out)]) == 0
    fig = json.loads(out.read_text())["figures"]
    done = {r["check"] for r in fig["rows"]} | {s["check"] for s in fig["skipped"]}
    assert done == {"ours → snnTorch", "snnTorch → ours", "Norse → ours", "ours → Rockpool"}
    for row in fig["rows"]:
        assert row["rl_steps"] >= 30 and len(row["spike_mismatches"]) == len(row["hidden"])
