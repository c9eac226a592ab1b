"""Chip profiles: the shipped Loihi figures, strict YAML, mapping and the latency / energy model."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from neuromorphic_coproc import Emulator, NeuronKind, ProfileError, SpikingActorSpec, load_profile, quantise
from neuromorphic_coproc.profiles import NetworkShape, builtin_profiles, profile_from_dict
from neuromorphic_coproc.quant import Quantisation


def test_loihi_profile_has_davies_2018_figures() -> None:
    p = load_profile("loihi")
    assert p.energy_pj.synaptic_op == 23.6
    assert (p.energy_pj.neuron_update_active, p.energy_pj.neuron_update_inactive) == (81.0, 52.0)
    assert p.time_ns.synaptic_op == 3.5
    assert (p.time_ns.neuron_update_active, p.time_ns.neuron_update_inactive) == (8.4, 5.3)
    assert 113.0 <= p.time_ns.time_step_sync <= 465.0
    assert "Davies" in p.source and "IEEE Micro" in p.source
    text = (Path(__import__("neuromorphic_coproc").__file__).parent / "profiles" / "loihi.yaml").read_text()
    assert "doi:10.1109/MM.2018.112130359" in text
    assert p.limits.quantisations == (Quantisation.INT8,) and p.limits.weight_bits == 8
    assert set(builtin_profiles()) >= {"loihi", "reference-fp32"}


def _loihi_dict() -> dict:
    path = Path(__import__("neuromorphic_coproc").__file__).parent / "profiles" / "loihi.yaml"
    return yaml.safe_load(path.read_text())


def test_unknown_and_missing_keys_are_named(tmp_path: Path) -> None:
    d = _loihi_dict()
    d["energy_pj"]["spike_op"] = 1.0
    with pytest.raises(ProfileError, match=r"unknown profile key energy_pj\.spike_op"):
        profile_from_dict(d)
    d = _loihi_dict()
    d["colour"] = "blue"
    with pytest.raises(ProfileError, match="unknown profile key colour"):
        profile_from_dict(d)
    d = _loihi_dict()
    del d["limits"]["cores"]
    with pytest.raises(ProfileError, match=r"missing profile key limits\.cores"):
        profile_from_dict(d)
    d = _loihi_dict()
    d["time_ns"]["synaptic_op"] = -1
    with pytest.raises(ProfileError, match=r"time_ns\.synaptic_op"):
        profile_from_dict(d)
    d = _loihi_dict()
    d["limits"]["quantisations"] = ["int4"]
    with pytest.raises(ProfileError, match="quantisations"):
        profile_from_dict(d)
    f = tmp_path / "mine.yaml"
    f.write_text(yaml.safe_dump(_loihi_dict() | {"name": "mine"}))
    assert load_profile(f).name == "mine"
    with pytest.raises(ProfileError, match="no built-in profile"):
        load_profile("truenorth")


def test_mapping_by_neurons_and_synaptic_memory() -> None:
    p = load_profile("loihi")
    shape = NetworkShape(obs_dim=5, act_dim=1, hidden=(512, 512, 384), T=16, quant=Quantisation.INT8)
    layers, dec = p.mapping(shape)
    assert layers == (1, 2, 2) and dec == 1  # 512·512 B = 256 KiB over 128 KiB cores
    p.check(shape)


def _brute_force(p, shape, spikes, active_total):  # the module docstring's formula, time step by time step
    k, n_layers = spikes.shape
    active = np.asarray(active_total, np.float64)[None, :].repeat(k, 0) / k  # linear in A: spread Σ_t A
    cores, dec = p.mapping(shape)
    tt, te = p.time_ns, p.energy_pj
    n = shape.hidden
    lat = shape.obs_dim * n[0] * tt.input_op / cores[0]
    en = shape.obs_dim * n[0] * te.input_op
    for t in range(k):
        for li in range(n_layers):
            syn = spikes[t, li - 1] * n[li] if li > 0 else 0
            lat += (syn * tt.synaptic_op + active[t, li] * tt.neuron_update_active + (n[li] - active[t, li]) * tt.neuron_update_inactive) / cores[li]
            en += syn * te.synaptic_op + active[t, li] * te.neuron_update_active + (n[li] - active[t, li]) * te.neuron_update_inactive
        lat += tt.time_step_sync
        en += te.time_step_sync
    lat += spikes[-1, -1] * shape.act_dim * tt.synaptic_op / dec
    en += spikes[-1, -1] * shape.act_dim * te.synaptic_op
    en += p.static_power_mw * lat
    return lat * 1e-3, en * 1e-6


@pytest.mark.parametrize("static_mw", [0.0, 12.5])
def test_cost_model_matches_formula(static_mw: float) -> None:
    d = _loihi_dict()
    d["static_power_mw"] = static_mw
    d["energy_pj"]["time_step_sync"] = 3.0
    p = profile_from_dict(d)
    spec = SpikingActorSpec.random(5, 2, (64, 48, 32), seed=1, neuron=NeuronKind.SLEAKY, tau=6)
    em = Emulator(quantise(spec), p)
    obs = np.random.default_rng(0).uniform(-1, 1, (3, 5)).astype(np.float32)
    for o in obs:
        r = em.step(o)
        spikes = np.asarray(r.counters.spikes)
        lat, en = _brute_force(p, em.shape, spikes, r.counters.active_updates)
        assert math.isclose(r.latency_us, lat, rel_tol=1e-9)
        assert math.isclose(r.energy_uj, en, rel_tol=1e-9)
        assert r.latency_us > 0 and r.energy_uj > 0
