"""The adaptive early exit: torch actor and coprocessor emulator agree on what ran, the no-exit limits, the
SLeaky carry and reset under an exit, and format-2 images (old format-1 images still load)."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from dock.image.export import actor_to_spec
from dock.train.networks import SpikingActor
from dock.spttq.early_exit import EarlyExitPolicy, choose_early_exit
from dock.train.snn import NeuronKind as TorchNeuron
from tests.dyadic import dyadic_actor, dyadic_obs
from dock.train.snn import SLeaky
from neuromorphic_coproc.emulator import Emulator
from neuromorphic_coproc.errors import MalformedPayload, SpecError
from neuromorphic_coproc.image import TRAILER_SIZE, _arrays_of, build_image, describe, load_image, pack_image
from neuromorphic_coproc.keys import SigningKey, generate_keypair
from neuromorphic_coproc.network import EarlyExit, NeuronKind, Readout, ReferenceActor, exit_time_step
from neuromorphic_coproc.quant import Quantisation

T = 8
OBS, ACT = 5, 2


def _key() -> SigningKey:
    import tempfile
    from pathlib import Path

    from neuromorphic_coproc.keys import save_keypair

    pem, _ = generate_keypair()
    with tempfile.TemporaryDirectory() as tmp:
        path, _pub = save_keypair(Path(tmp) / "k.key", pem)
        return SigningKey.from_file(path)


def _actor(neuron: TorchNeuron, seed: int = 0, readout: Readout = Readout.LAST) -> SpikingActor:
    return dyadic_actor(neuron, OBS, ACT, T, seed, readout)


def _obs(rng: np.random.Generator, n: int) -> np.ndarray:
    return dyadic_obs(rng, n, OBS)


RULE = EarlyExit(eps=0.05, m=2)


@pytest.mark.parametrize("readout", list(Readout))
@pytest.mark.parametrize("neuron", [TorchNeuron.LEAKY, TorchNeuron.SLEAKY])
def test_torch_and_emulator_agree_on_time_steps_spikes_and_actions(neuron, readout):
    """u[t] decodes what the readout reads (RATE: the running rate) on both sides: the same exit steps, spikes
    and actions, row by row."""
    actor = _actor(neuron, readout=readout)
    spec = actor_to_spec(actor, NeuronKind(neuron.value), early_exit=RULE)
    rows, steps = 4, 12
    rng = np.random.default_rng(1)
    obs = _obs(rng, rows * steps).reshape(steps, rows, OBS)
    emus = [Emulator(spec) for _ in range(rows)]
    ref = ReferenceActor(spec, np.float32)
    policy = EarlyExitPolicy(actor, RULE)
    policy.reset()
    seen = []
    for t in range(steps):
        action, rec = policy.act(torch.from_numpy(obs[t]))
        for b, emu in enumerate(emus):
            res = emu.step(obs[t, b])
            c = res.counters
            assert int(rec.steps[b]) == c.time_steps  # what ran: time steps …
            assert rec.spikes[b].tolist() == list(c.spikes_per_layer)  # … and spikes per layer
            # LAST: exact dyadic sums; RATE divides by the exit step (c/t not dyadic for t = 3, 5, …)
            np.testing.assert_allclose(action[b].numpy(), res.action, atol=1e-6 if readout is Readout.LAST else 1e-5)
            if b == 0:
                assert len(ref.step(obs[t, 0]).spikes) == c.time_steps  # the written-out reference stops there too
            seen.append(c.time_steps)
        assert float(rec.per_time.sum()) == float(rec.spikes.sum())
    assert seen[:rows] == [T] * rows  # an episode's first RL step runs all T
    later = seen[rows:]
    assert min(later) < T and len(set(later)) > 1  # rows of one batch stopped at different time steps


def test_exit_time_step_is_the_stated_rule():
    u = np.array([[0.0], [0.5], [0.52], [0.53], [0.9], [0.91], [0.915], [0.92]], np.float32)
    assert exit_time_step(u, EarlyExit(0.05, 1), 8) == 3  # first calm change: into t = 3
    assert exit_time_step(u, EarlyExit(0.05, 2), 8) == 4
    assert exit_time_step(u, EarlyExit(0.05, 3), 8) == 8  # the run is broken at t = 5; t = 6, 7, 8 make 3
    assert exit_time_step(u, EarlyExit(0.05, 3), 7) == 7  # bounded
    assert exit_time_step(u, EarlyExit(0.0, 1), 8) == 8 and exit_time_step(u, None, 5) == 5
    for bad in (dict(eps=-0.1, m=1), dict(eps=math.nan, m=1), dict(eps=2.5, m=1), dict(eps=0.1, m=0), dict(eps=0.1, m=1.5)):
        with pytest.raises(SpecError, match="early-exit"):
            EarlyExit(**bad)


@pytest.mark.parametrize("rule", [EarlyExit(0.0, 1), EarlyExit(2.0, T)])
@pytest.mark.parametrize("neuron", [TorchNeuron.LEAKY, TorchNeuron.SLEAKY])
def test_eps_zero_or_m_at_least_T_is_no_early_exit(rule, neuron):
    actor = _actor(neuron, seed=2)
    x = torch.from_numpy(_obs(np.random.default_rng(3), 6))
    with torch.no_grad():
        plain = actor.snn(x, T)
        plain_mems = [m.clone() for m in actor.snn._last_mems]
        rec = actor.snn.forward_early_exit(x, T, actor.dec_mean, rule)
    assert rec.steps.tolist() == [T] * 6
    assert torch.equal(rec.last_spikes, plain[-1])
    if neuron is TorchNeuron.SLEAKY:
        assert all(torch.equal(a, b) for a, b in zip(actor.snn._last_mems, plain_mems))
    spec = actor_to_spec(actor, NeuronKind(neuron.value))
    a, b = Emulator(spec), Emulator(spec.replace(early_exit=rule))
    for o in _obs(np.random.default_rng(4), 10):
        ra, rb = a.step(o), b.step(o)
        assert ra.counters.spikes == rb.counters.spikes and ra.counters.time_steps == rb.counters.time_steps
        np.testing.assert_array_equal(ra.action, rb.action)
        assert all(np.array_equal(m1, m2) for m1, m2 in zip(a.membranes(), b.membranes()))


def test_sleaky_carry_is_the_membrane_at_each_rows_exit_step_and_reset_restarts_at_T():
    actor = _actor(TorchNeuron.SLEAKY, seed=5)
    spec = actor_to_spec(actor, NeuronKind.SLEAKY, early_exit=RULE)
    rng = np.random.default_rng(6)
    policy = EarlyExitPolicy(actor, RULE)
    emus = [Emulator(spec) for _ in range(3)]
    for episode in range(2):
        policy.reset()
        for e in emus:
            e.reset()
        for t in range(6):
            obs = _obs(rng, 3)
            before = [lif._carried.clone() if lif.carrying else None for lif in actor.snn.lifs]
            _, rec = policy.act(torch.from_numpy(obs))
            if t == 0:
                assert rec.steps.tolist() == [T] * 3  # after a reset: the first RL step runs all T
                assert all(b is None for b in before)
            for b, emu in enumerate(emus):
                emu.step(obs[b])
                carried = [lif._carried[b].numpy() for lif in actor.snn.lifs]
                for mine, chip in zip(carried, emu.membranes()):
                    np.testing.assert_array_equal(mine, chip)
            if t > 0:  # the carry equals a fixed-cut-off pass of exactly e time steps from the same state
                for b in range(3):
                    e = int(rec.steps[b])
                    probe = _actor(TorchNeuron.SLEAKY, seed=5)
                    for lif, mem in zip(probe.snn.lifs, before):
                        assert isinstance(lif, SLeaky)
                        lif.continue_(mem[b : b + 1])
                    with torch.no_grad():
                        probe.snn(probe.normalise(torch.from_numpy(obs[b : b + 1])), e)
                    probe.snn.continue_()
                    for lif, mine in zip(probe.snn.lifs, actor.snn.lifs):
                        assert torch.equal(lif._carried[0], mine._carried[b])


@pytest.mark.parametrize("quant", list(Quantisation))
def test_image_round_trip_carries_the_early_exit_as_format_2(quant):
    key = _key()
    actor = _actor(TorchNeuron.SLEAKY, seed=7)
    spec = actor_to_spec(actor, NeuronKind.SLEAKY, tau=6, early_exit=EarlyExit(0.1, 1))
    img = load_image(build_image(spec, quant, key), [key.public_key])
    assert img.header.format_version == 2
    assert img.network.early_exit == EarlyExit(0.1, 1) and img.network.tau == 6
    assert img.description["early_exit"] == {"eps": 0.1, "m": 1}
    plain = load_image(build_image(spec.replace(early_exit=None), quant, key), [key.public_key])
    assert plain.header.format_version == 1 and "early_exit" not in plain.description
    assert plain.network.early_exit is None
    # the emulator of the loaded image stops early: its counters say so
    emu = Emulator(img.network)
    ks = [emu.step(o).counters.time_steps for o in _obs(np.random.default_rng(8), 20)]
    assert ks[0] == 8 and all(1 <= k <= 6 for k in ks[1:]) and min(ks[1:]) < 6


def test_old_format_1_image_loads_and_bad_early_exit_entries_are_refused():
    key = _key()
    spec = actor_to_spec(_actor(TorchNeuron.LEAKY, seed=9), NeuronKind.LEAKY)
    desc = describe(spec)
    assert "early_exit" not in desc  # what every image before format 2 held
    old = pack_image(desc, _arrays_of(spec), key, flags=0, format_version=1)
    img = load_image(old, [key.public_key])
    assert img.header.format_version == 1 and img.network.early_exit is None
    # build_image still writes such an image without an early exit: the same header and payload, byte for byte
    assert build_image(spec, Quantisation.FLOAT32, key)[:-TRAILER_SIZE] == old[:-TRAILER_SIZE]
    cases = [
        (dict(desc, early_exit={"eps": 0.1, "m": 2}), 1, "unknown key"),  # format 1 has no early exit
        (desc, 2, "lacks key"),
        (dict(desc, early_exit={"eps": 3.0, "m": 2}), 2, "early_exit.eps"),
        (dict(desc, early_exit={"eps": 0.1, "m": 0}), 2, "early_exit.m"),
        (dict(desc, early_exit={"eps": 0.1}), 2, "early_exit lacks"),
    ]
    for d, fmt, words in cases:
        data = pack_image(d, _arrays_of(spec), key, flags=0, format_version=fmt)
        with pytest.raises(MalformedPayload, match=words):
            load_image(data, [key.public_key])
    v2_null = pack_image(dict(desc, early_exit=None), _arrays_of(spec), key, flags=0, format_version=2)
    assert load_image(v2_null, [key.public_key]).network.early_exit is None


def test_choose_early_exit_takes_the_fewest_time_steps_within_delta():
    from dock.spttq.rules import SweepRow

    def row(neuron, k, ret, ts, eps=None, m=None):
        return SweepRow(neuron=neuron, cutoff=k, T=16, source="torch", episodes=5, mean_return=ret, std_return=1.0,
                        mean_length=750, std_length=0, spikes_per_rl_step=ts, spikes_per_rl_step_max=ts,
                        spikes_per_layer=(ts,), spikes_per_time_step=1.0, time_steps_per_rl_step=ts / 750,
                        time_steps_per_episode=ts, synops_per_rl_step=0, latency_us=1, latency_max_us=1, energy_uj=1,
                        energy_max_uj=1, energy_per_episode_uj=1, exit_eps=eps, exit_m=m)

    L, S = TorchNeuron.LEAKY, TorchNeuron.SLEAKY
    rows = [row(L, 16, 100.0, 12000), row(S, 6, 99.0, 4510),
            row(L, 16, 99.5, 3000, 0.1, 1), row(S, 16, 97.0, 1000, 0.3, 1), row(S, 16, 98.5, 2000, 0.1, 2)]
    c = choose_early_exit(rows, 0.98, rows[1])
    assert (c.row.exit_eps, c.row.exit_m, c.row.neuron) == (0.1, 2, S) and c.fewer_time_steps_than_tau
    assert c.threshold == pytest.approx(98.0) and c.rule == EarlyExit(0.1, 2)
    assert choose_early_exit(rows, 1.0, rows[1]) is None  # nothing reaches r_b itself
    assert choose_early_exit(rows[:2], 0.98) is None  # no early-exit rows


def test_export_and_optimize_cli_with_an_early_exit(tmp_path, capsys):
    from dock.cli import export_main, keygen_main, train_main
    from dock.spttq.cli import main as optimize_main
    from dock.train.run_folder import ChoiceFileError, read_choice

    run = tmp_path / "hsac"
    assert train_main(["--env", "kenv", "--algo", "hsac", "--config", "smoke", "--steps", "60", "--out", str(run),
                       "--no-progress"]) == 0
    assert keygen_main(["--out", str(tmp_path / "dock.key")]) == 0
    capsys.readouterr()
    out = tmp_path / "a.img"
    assert export_main([str(run), "--out", str(out), "--key", str(tmp_path / "dock.key"), "--quant", "float32",
                        "--neuron", "sleaky", "--early-exit", "0.05", "2"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["early_exit"] == {"eps": 0.05, "m": 2} and summary["format_version"] == 2
    assert load_image(out.read_bytes(), None).network.early_exit == EarlyExit(0.05, 2)
    with pytest.raises(SystemExit) as exc:
        export_main([str(run), "--out", str(out), "--key", str(tmp_path / "dock.key"), "--early-exit", "x", "2"])
    assert exc.value.code == 2 and "--early-exit x 2" in capsys.readouterr().err

    # optimize with a one-point grid writes the grid and the exit choice; export adopts an exit that saves time steps
    assert optimize_main([str(run), "--episodes", "1", "--max-steps", "20", "--cutoffs", "2", "--exit-eps", "0.2",
                          "--exit-m", "1", "--no-plots", "--no-progress", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["early_exit_grid"] == [{"eps": 0.2, "m": 1}]
    assert sum(1 for r in doc["rows"] if r["exit_m"] == 1) == 2  # one early-exit row per neuron
    path = run / "spttq" / "choice.json"
    doc["early_exit"] = {"eps": 0.2, "m": 1, "neuron": "leaky", "tau": 4, "fewer_time_steps_than_tau": True}
    path.write_text(json.dumps(doc))
    assert read_choice(run)["early_exit"] == {"eps": 0.2, "m": 1, "neuron": "leaky", "tau": 4}
    assert export_main([str(run), "--out", str(out), "--key", str(tmp_path / "dock.key"), "--quant", "float32"]) == 0
    io = capsys.readouterr()
    assert "early exit ε = 0.2, m = 1" in io.err and json.loads(io.out)["early_exit"] == {"eps": 0.2, "m": 1}
    assert export_main([str(run), "--out", str(out), "--key", str(tmp_path / "dock.key"), "--quant", "float32",
                        "--no-early-exit"]) == 0
    assert json.loads(capsys.readouterr().out)["early_exit"] is None
    doc["early_exit"]["fewer_time_steps_than_tau"] = False
    path.write_text(json.dumps(doc))
    assert read_choice(run)["early_exit"] is None
    doc["early_exit"].update(fewer_time_steps_than_tau=True, eps=-1)
    path.write_text(json.dumps(doc))
    with pytest.raises(ChoiceFileError, match="early_exit"):
        read_choice(run)


def test_sweep_exit_row_with_eps_zero_equals_the_fixed_T_row_on_both_backends(tmp_path):
    from dock.cli import train_main
    from dock.spttq.sweep import Backend, run_sweep

    run = tmp_path / "hsac"
    assert train_main(["--env", "kenv", "--algo", "hsac", "--config", "smoke", "--steps", "60", "--out", str(run),
                       "--no-progress"]) == 0
    for backend in Backend:
        sw = run_sweep(run, backend=backend, episodes=2, cutoffs=[4], max_steps=15, progress=False,
                       exits=[EarlyExit(0.0, 1), EarlyExit(0.3, 1)])
        for neuron in TorchNeuron:
            fixed = next(r for r in sw.rows if r.neuron is neuron and r.exit_m is None and r.cutoff == 4)
            never = next(r for r in sw.rows if r.neuron is neuron and r.exit_eps == 0.0)
            assert never.returns == fixed.returns and never.time_steps_per_episode == fixed.time_steps_per_episode
            assert never.spikes_per_layer == pytest.approx(fixed.spikes_per_layer)
            eager = next(r for r in sw.rows if r.neuron is neuron and r.exit_eps == 0.3)
            assert 4 + 14 * 2 <= eager.time_steps_per_episode <= 4 + 14 * 4  # first RL step 4, later ones 2..4


def test_torch_fallback_without_the_c_kernel_gives_the_same_exit(monkeypatch):
    from dock.train import lif_kernel
    actor = _actor(TorchNeuron.SLEAKY, seed=11)
    x = torch.from_numpy(_obs(np.random.default_rng(12), 5))
    with torch.no_grad():
        native = actor.snn.forward_early_exit(x, T, actor.dec_mean, RULE)
        mems = [m.clone() for m in actor.snn._last_mems]
        monkeypatch.setattr(lif_kernel, "applies", lambda *a, **k: False)
        fallback = actor.snn.forward_early_exit(x, T, actor.dec_mean, RULE)
    assert torch.equal(native.steps, fallback.steps) and torch.equal(native.spikes, fallback.spikes)
    assert all(torch.equal(a, b) for a, b in zip(mems, actor.snn._last_mems))
