"""NIR export and import (issue 27): the discretisation, the round trip, the shipped .nir files, refusals, the CLI.

The cross-checks by snnTorch and Norse are in tests/test_nir_crosscheck.py.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

nir = pytest.importorskip("nir", reason="the optional 'nir' extra is not installed (pip install 'neurehab[nir]')")

from neuromorphic_coproc.emulator import Emulator  # noqa: E402
from neuromorphic_coproc.errors import NirError  # noqa: E402
from neuromorphic_coproc.image import load_image  # noqa: E402
from neuromorphic_coproc.keys import generate_keypair, load_public_key, save_keypair  # noqa: E402
from neuromorphic_coproc.network import EarlyExit, NeuronKind, Readout, SpikingActorSpec  # noqa: E402
from neuromorphic_coproc.nir_cli import import_nir, import_nir_main  # noqa: E402
from neuromorphic_coproc.nir_graph import (  # noqa: E402
    DEFAULT_DT,
    NirKey,
    beta_of_tau,
    graph_to_spec,
    nir_module,
    read_graph,
    spec_to_graph,
    tau_of_beta,
    write_graph,
)
from neuromorphic_coproc.quant import Quantisation  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "dock" / "artifacts"
SHIPPED = ("kenv-hsac-s1", "denv-hsac-rate-s1", "kenv-hsac-clinic-s1", "denv-hsac-clinic-s1")
ARRAYS = ("mean_weight", "mean_bias", "log_std_weight", "log_std_bias", "action_scale", "action_bias", "obs_offset",
          "obs_scale")


@pytest.fixture(scope="module")
def key(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("key") / "dock.key"
    pem, _pub = generate_keypair()
    save_keypair(path, pem)
    return path


def _spec(seed: int = 0, **changes) -> SpikingActorSpec:
    spec = SpikingActorSpec.random(4, 2, (12, 10), seed=seed, beta=0.8, threshold=1.5, action_scale=[2.0, 0.5],
                                   action_bias=[0.1, -1.0])
    spec = spec.replace(obs_offset=np.array([0.5, -1, 0, 2], np.float32), obs_scale=np.array([2, 1, 0.25, 3], np.float32),
                        metadata={"env": "kenv", "run": "x"})
    return spec.replace(**changes) if changes else spec


def _same_spec(a: SpikingActorSpec, b: SpikingActorSpec) -> None:
    assert a.header_fields() == b.header_fields()
    assert a.metadata == b.metadata
    for name in ARRAYS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    for la, lb in zip(a.layers, b.layers):
        assert np.array_equal(la.weight, lb.weight) and np.array_equal(la.bias, lb.bias)
        assert la.beta_clamped == lb.beta and la.threshold == lb.threshold


def _actions(spec: SpikingActorSpec, obs: np.ndarray) -> np.ndarray:
    emu = Emulator(spec)
    return np.stack([emu.step(o).action for o in obs])


# ---------------------------------------------------------------------------------------------- discretisation
@pytest.mark.parametrize("dt", [1e-4, 1e-3, 0.05, 1.0])
def test_beta_and_tau_convert_back_bit_for_bit(dt: float) -> None:
    rng = np.random.default_rng(0)
    betas = np.concatenate([rng.uniform(0, 1, 5000).astype(np.float32), np.float32(2.0 ** -rng.uniform(0, 28, 2000)),
                            np.array([0.0, 2.0 ** -28, 0.5, 0.9, np.nextafter(np.float32(1), np.float32(0))], np.float32)])
    for b in betas.tolist():
        b32 = float(np.float32(b))
        assert beta_of_tau(tau_of_beta(b32, dt), dt) == b32
    tiny = 1e-30  # below 2^-28, 1 − β loses β's low bits in float64: it comes back within 1e-16, not exactly
    assert abs(beta_of_tau(tau_of_beta(tiny, dt), dt) - tiny) < 1e-16


def _euler_reference(graph, x: np.ndarray, steps: int, dt: float) -> tuple[np.ndarray, list[np.ndarray]]:
    """NIR's own equations integrated by forward Euler in float64, written from the node fields (the docstring's
    derivation, independent of the chip's arithmetic): the output at each time step and each layer's spikes."""
    order = list(graph.nodes)
    chain, cur = [], next(n for n, node in graph.nodes.items() if isinstance(node, nir.Input))
    succ = dict(graph.edges)
    while cur in succ:
        cur = succ[cur]
        chain.append(cur)
    v = {n: np.zeros(graph.nodes[n].v_threshold.shape) for n in order if isinstance(graph.nodes[n], (nir.LIF, nir.IF))}
    outs, spikes = [], {n: [] for n in v}
    for _ in range(steps):
        s = x.astype(np.float64)
        for n in chain:
            node = graph.nodes[n]
            if isinstance(node, nir.Affine):
                s = node.weight.astype(np.float64) @ s + node.bias
            elif isinstance(node, nir.LIF):
                v[n] = v[n] + (dt / node.tau) * (node.v_leak - v[n] + node.r * s)
                z = v[n] > node.v_threshold
                spikes[n].append(z)
                v[n] = np.where(z, node.v_reset, v[n])
                s = z.astype(np.float64)
            elif isinstance(node, nir.IF):
                v[n] = v[n] + dt * node.r * s
                z = v[n] > node.v_threshold
                spikes[n].append(z)
                v[n] = np.where(z, node.v_reset, v[n])
                s = z.astype(np.float64)
        outs.append(s)
    return np.stack(outs), [np.stack(spikes[n]) for n in v]


@pytest.mark.parametrize("beta", [0.0, 0.55, 0.93, 1.0])
def test_the_exported_graph_under_nirs_own_equations_fires_as_the_emulator(beta: float) -> None:
    spec = _spec(3).replace(layers=tuple(layer.__class__(layer.weight, layer.bias, beta, layer.threshold)
                                         for layer in _spec(3).layers))
    graph = spec_to_graph(spec)
    rng = np.random.default_rng(1)
    emu = Emulator(spec)
    for _ in range(20):
        obs = rng.normal(size=4).astype(np.float32)
        emu.reset()
        r = emu.step(obs)
        x = (obs - spec.obs_offset) * spec.obs_scale
        outs, spikes = _euler_reference(graph, x, spec.T, DEFAULT_DT)
        for ours, theirs in zip(emu.spike_trains(), spikes):
            assert np.array_equal(ours, theirs)
        assert np.allclose(outs[-1][: spec.act_dim], r.mean, atol=1e-5)


def test_another_stacks_gain_and_leak_fold_into_the_weights() -> None:
    """Norse's convention (R = 1) and a nonzero v_leak: W' = g·W, b' = g·b + (dt/τ)·v_leak, β = 1 − dt/τ."""
    rng = np.random.default_rng(2)
    n, dt, tau = 6, 1e-3, 0.02
    w, b = rng.normal(size=(n, 3)).astype(np.float32) * 20, rng.normal(size=n).astype(np.float32)
    v_leak = rng.uniform(0, 0.3, n)
    dec = rng.normal(size=(1, n)).astype(np.float32)
    graph = nir.NIRGraph(nodes={
        "in": nir.Input(input_type={"input": np.array([3])}), "w": nir.Affine(weight=w, bias=b),
        "n": nir.LIF(tau=np.full(n, tau), r=np.ones(n), v_leak=v_leak, v_threshold=np.full(n, 0.4), v_reset=np.zeros(n)),
        "d": nir.Linear(weight=dec), "out": nir.Output(output_type={"output": np.array([1])})},
        edges=[("in", "w"), ("w", "n"), ("n", "d"), ("d", "out")])
    spec = graph_to_spec(graph, dt=dt, time_steps=8)
    g = dt / tau
    assert spec.layers[0].beta == float(np.float32(1 - g))
    assert np.allclose(spec.layers[0].weight, g * w, rtol=1e-6)
    assert np.allclose(spec.layers[0].bias, g * b + g * v_leak, rtol=1e-6)
    assert np.array_equal(spec.mean_bias, [0.0]) and not spec.log_std_weight.any()
    emu = Emulator(spec)
    x = rng.normal(size=3).astype(np.float32)
    outs, spikes = _euler_reference(graph, x, 8, dt)
    emu.step(x)
    assert np.array_equal(emu.spike_trains()[0], spikes[0])


# ---------------------------------------------------------------------------------------------- round trip
@pytest.mark.parametrize("changes", [
    {},
    {"neuron": NeuronKind.SLEAKY, "tau": 6},
    {"neuron": NeuronKind.SLEAKY, "tau": 5, "early_exit": EarlyExit(eps=0.05, m=2)},
    {"readout": Readout.RATE},
    {"readout": Readout.RATE, "neuron": NeuronKind.SLEAKY, "tau": 4, "early_exit": EarlyExit(eps=0.1, m=1)},
], ids=["leaky", "sleaky", "exit", "rate", "rate-sleaky-exit"])
def test_spec_to_file_to_spec_is_exact(tmp_path: Path, changes: dict) -> None:
    spec = _spec(**changes)
    back = graph_to_spec(read_graph(write_graph(spec_to_graph(spec), tmp_path / "a.nir")))
    _same_spec(spec, back)
    obs = np.random.default_rng(0).normal(size=(30, 4)).astype(np.float32)
    assert np.array_equal(_actions(spec, obs), _actions(back, obs))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(obs=st.integers(1, 6), act=st.integers(1, 3), hidden=st.lists(st.integers(1, 20), min_size=1, max_size=3),
       # β in (0, 2^-28) cannot come back exactly (1 − β rounds to 1: test_beta_and_tau_convert_back_bit_for_bit)
       betas=st.lists(st.floats(-0.5, 1.5, width=32).map(lambda b: 0.0 if 0.0 < b < 2.0 ** -28 else b),
                      min_size=3, max_size=3),
       thresholds=st.lists(st.floats(-1.0, 3.0, width=32), min_size=3, max_size=3),
       neuron=st.sampled_from(list(NeuronKind)), readout=st.sampled_from(list(Readout)), T=st.integers(1, 8),
       cut=st.integers(1, 8), exit_m=st.one_of(st.none(), st.integers(1, 4)), seed=st.integers(0, 2**16))
def test_any_chip_network_comes_back_from_its_graph_exactly(obs, act, hidden, betas, thresholds, neuron, readout, T, cut,
                                                            exit_m, seed) -> None:
    base = SpikingActorSpec.random(obs, act, tuple(hidden), seed=seed, T=T, tau=min(cut, T), neuron=neuron)
    layers = tuple(layer.__class__(layer.weight, layer.bias, b, t) for layer, b, t in zip(base.layers, betas, thresholds))
    spec = base.replace(layers=layers, readout=readout,
                        early_exit=None if exit_m is None else EarlyExit(eps=0.05, m=exit_m))
    back = graph_to_spec(spec_to_graph(spec))
    _same_spec(spec, back)
    x = np.random.default_rng(seed).normal(size=(6, obs)).astype(np.float32)
    assert np.array_equal(_actions(spec, x), _actions(back, x))


@pytest.mark.parametrize("beta", [1.0, 1.7])
def test_a_layer_without_leak_is_an_if_node_and_comes_back_clamped(tmp_path: Path, beta: float) -> None:
    base = _spec()
    layers = (base.layers[0].__class__(base.layers[0].weight, base.layers[0].bias, beta, 1.5),) + base.layers[1:]
    spec = base.replace(layers=layers)
    graph = spec_to_graph(spec)
    assert isinstance(graph.nodes["lif0"], nir.IF) and isinstance(graph.nodes["lif1"], nir.LIF)
    back = graph_to_spec(read_graph(write_graph(graph, tmp_path / "if.nir")))
    assert back.layers[0].beta == 1.0
    obs = np.random.default_rng(1).normal(size=(20, 4)).astype(np.float32)
    assert np.array_equal(_actions(spec, obs), _actions(back, obs))


# ---------------------------------------------------------------------------------------------- shipped actors
@pytest.mark.parametrize("run", SHIPPED)
def test_shipped_nir_files_load_with_nir_read(run: str) -> None:
    graph = nir.read(ARTIFACTS / run / "actor.nir")
    assert {"input", "fc0", "lif0", "decoder", "output"} <= set(graph.nodes)
    assert graph.metadata["neurehab.meta.run"] == run


@pytest.mark.parametrize("run", SHIPPED)
def test_shipped_nir_round_trip_gives_the_images_actions(tmp_path: Path, key: Path, run: str) -> None:
    """export → .nir (shipped) → import-nir → image: the same signed bytes as the run's own export, float32 and
    int8 (given the export's calibration observations), so the emulator gives the same actions."""
    from dock.image.export import calibration_observations, export_run
    from dock.image.nir_crosscheck import record_observations
    from dock.train.run_folder import load_actor

    run_dir = ARTIFACTS / run
    for quant in (Quantisation.FLOAT32, Quantisation.INT8):
        original = tmp_path / f"original-{quant.value}.img"
        export_run(run_dir, original, key, quant)
        calibration = None
        if quant is Quantisation.INT8:
            actor, _meta, env = load_actor(run_dir)
            calibration = calibration_observations(actor, env, 2)
        imported = tmp_path / f"imported-{quant.value}.img"
        import_nir(run_dir / "actor.nir", imported, key, quant, calibration=calibration)
        assert imported.read_bytes() == original.read_bytes(), quant
        a = load_image(original.read_bytes(), None).network
        b = load_image(imported.read_bytes(), None).network
        _spec_, episodes = record_observations(run_dir, 200, 200)
        obs = np.concatenate(episodes)
        ea, eb = Emulator(a), Emulator(b)
        assert all(np.array_equal(ea.step(o).action, eb.step(o).action) for o in obs)


def test_shipped_nir_files_hold_the_shipped_actors() -> None:
    from dock.image.export import actor_to_spec
    from dock.train.run_folder import load_actor

    for run in SHIPPED:
        actor, _meta, _env = load_actor(ARTIFACTS / run)
        spec = actor_to_spec(actor)
        back = graph_to_spec(read_graph(ARTIFACTS / run / "actor.nir"))
        _same_spec(spec.replace(metadata=back.metadata), back)


# ---------------------------------------------------------------------------------------------- refusals
def _graph(nodes: dict, edges: list, metadata: dict | None = None):
    return nir.NIRGraph(nodes=nodes, edges=edges, metadata=metadata or {}, type_check=False)


def _lif(n: int, **kw):
    fields = {"tau": np.full(n, 1e-3), "r": np.full(n, 10.0), "v_leak": np.zeros(n), "v_threshold": np.ones(n),
              "v_reset": np.zeros(n)}
    fields.update(kw)
    return nir.LIF(**fields)


def _chain_graph(neuron, tail=None, **meta):
    rng = np.random.default_rng(0)
    nodes = {"input": nir.Input(input_type={"input": np.array([3])}),
             "fc": nir.Affine(weight=rng.normal(size=(4, 3)).astype(np.float32), bias=np.zeros(4, np.float32)),
             "neuron": neuron, "dec": nir.Affine(weight=np.ones((2, 4), np.float32), bias=np.zeros(2, np.float32))}
    edges = [("input", "fc"), ("fc", "neuron"), ("neuron", "dec")]
    last = "dec"
    if tail is not None:
        nodes["tail"] = tail
        edges.append(("dec", "tail"))
        last = "tail"
    nodes["output"] = nir.Output(output_type={"output": np.array([2])})
    edges.append((last, "output"))
    return _graph(nodes, edges, meta)


REFUSED = {
    "per-neuron tau": (_chain_graph(_lif(4, tau=np.array([1e-3, 2e-3, 1e-3, 1e-3]))), ("'neuron'", "tau")),
    "per-neuron threshold": (_chain_graph(_lif(4, v_threshold=np.arange(4.0))), ("'neuron'", "v_threshold")),
    "reset to a value": (_chain_graph(_lif(4, v_reset=np.full(4, 0.5))), ("'neuron'", "v_reset")),
    "tau below dt": (_chain_graph(_lif(4, tau=np.full(4, 1e-5))), ("'neuron'", "dt")),
    "NaN threshold": (_chain_graph(_lif(4, v_threshold=np.full(4, np.nan))), ("'neuron'", "NaN")),
    "CubaLIF": (_chain_graph(nir.CubaLIF(tau_syn=np.ones(4), tau_mem=np.ones(4), r=np.ones(4), v_leak=np.zeros(4),
                                         v_threshold=np.ones(4))), ("'neuron'", "CubaLIF")),
    "LI with memory": (_chain_graph(_lif(4), nir.LI(tau=np.full(2, 5e-3), r=np.ones(2), v_leak=np.zeros(2))),
                       ("'tail'", "leaky-integrator")),
    "bad neuron metadata": (_chain_graph(_lif(4), **{NirKey.NEURON.value: "bogus"}), ("neurehab.neuron", "bogus")),
    "bad T metadata": (_chain_graph(_lif(4), **{NirKey.T.value: -3}), ("neurehab.T", "-3")),
    "short action scale": (_chain_graph(_lif(4), **{NirKey.ACTION_SCALE.value: np.ones(3)}), ("neurehab.action_scale",)),
    "exit eps alone": (_chain_graph(_lif(4), **{NirKey.EXIT_EPS.value: 0.1}), ("neurehab.early_exit_m",)),
}


@pytest.mark.parametrize("case", sorted(REFUSED))
def test_unsupported_graphs_are_refused_naming_the_node_or_key(case: str) -> None:
    graph, words = REFUSED[case]
    with pytest.raises(NirError) as err:
        graph_to_spec(graph, time_steps=4)
    for word in words:
        assert word in str(err.value), (case, str(err.value))


def test_structure_refusals_name_the_node() -> None:
    rng = np.random.default_rng(0)
    w = lambda o, i: nir.Affine(weight=rng.normal(size=(o, i)).astype(np.float32), bias=np.zeros(o, np.float32))  # noqa: E731
    inp, out = nir.Input(input_type={"input": np.array([3])}), nir.Output(output_type={"output": np.array([2])})
    cases = {
        "recurrent": (_graph({"input": inp, "fc": w(4, 3), "n": _lif(4), "rec": w(4, 4), "dec": w(2, 4), "output": out},
                             [("input", "fc"), ("fc", "n"), ("n", "rec"), ("rec", "n"), ("n", "dec"), ("dec", "output")]),
                      "'n'"),
        "two outputs": (_graph({"input": inp, "fc": w(4, 3), "n": _lif(4), "dec": w(2, 4), "o1": out,
                                "o2": nir.Output(output_type={"output": np.array([2])})},
                               [("input", "fc"), ("fc", "n"), ("n", "dec"), ("dec", "o1"), ("dec", "o2")]), "output"),
        "spiking output": (_graph({"input": inp, "fc": w(4, 3), "n": _lif(4), "output": out},
                                  [("input", "fc"), ("fc", "n"), ("n", "output")]), "'n'"),
        "fan-in mismatch": (_graph({"input": inp, "fc": w(4, 5), "n": _lif(4), "dec": w(2, 4), "output": out},
                                   [("input", "fc"), ("fc", "n"), ("n", "dec"), ("dec", "output")]), "'fc'"),
        "stray node": (_graph({"input": inp, "fc": w(4, 3), "n": _lif(4), "dec": w(2, 4), "output": out, "x": w(2, 2)},
                              [("input", "fc"), ("fc", "n"), ("n", "dec"), ("dec", "output")]), "'x'"),
        "subgraph": (_graph({"input": inp, "sub": _chain_graph(_lif(4)), "output": out},
                            [("input", "sub"), ("sub", "output")]), "'sub'"),
    }
    for case, (graph, name) in cases.items():
        with pytest.raises(NirError) as err:
            graph_to_spec(graph, time_steps=4)
        assert name in str(err.value), (case, str(err.value))


def test_a_graph_without_time_steps_asks_for_them_and_a_passthrough_li_is_accepted() -> None:
    graph = _chain_graph(_lif(4), nir.LI(tau=np.full(2, DEFAULT_DT), r=np.ones(2), v_leak=np.zeros(2)))
    with pytest.raises(NirError, match="--time-steps"):
        graph_to_spec(graph)
    spec = graph_to_spec(graph, time_steps=4)
    assert spec.T == 4 and spec.hidden == (4,) and spec.layers[0].beta == float(np.float32(1 - DEFAULT_DT / 1e-3))


def test_arguments_that_contradict_the_graphs_metadata_are_refused() -> None:
    graph = spec_to_graph(_spec())
    for kwargs, word in (({"dt": 1e-3}, "neurehab.dt"), ({"time_steps": 3}, "neurehab.T")):
        with pytest.raises(NirError, match=word):
            graph_to_spec(graph, **kwargs)
    assert graph_to_spec(graph, dt=DEFAULT_DT, time_steps=_spec().T).T == _spec().T


def test_unreadable_files_are_one_error_naming_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.nir"
    bad.write_bytes(b"\x89HDF\r\n\x1a\nnot really" * 10)
    for path in (bad, tmp_path / "missing.nir"):
        with pytest.raises(NirError) as err:
            read_graph(path)
        assert str(path) in str(err.value)


# ---------------------------------------------------------------------------------------------- commands
def test_export_and_import_commands_as_a_user_runs_them(tmp_path: Path, key: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from dock.cli import export_main

    run = ARTIFACTS / "kenv-hsac-s1"
    graph = tmp_path / "actor.nir"
    assert export_main([str(run), "--format", "nir", "--out", str(graph), "--neuron", "sleaky", "--tau", "6"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["nir"] == str(graph) and summary["tau"] == 6
    image = tmp_path / "actor.img"
    assert import_nir_main([str(graph), "--out", str(image), "--key", str(key), "--quant", "float32"]) == 0
    done = json.loads(capsys.readouterr().out.strip())
    assert done["neuron"] == "sleaky" and done["tau"] == 6 and done["metadata"]["env"] == "NeuRehab/Kinematic-v0"
    loaded = load_image(image.read_bytes(), [load_public_key(Path(str(key) + ".pub"))])
    assert loaded.network.tau == 6 and loaded.network.neuron is NeuronKind.SLEAKY


def test_commands_refuse_bad_input_with_one_line(tmp_path: Path, key: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from dock.cli import export_main

    refused = tmp_path / "refused.nir"
    write_graph(REFUSED["reset to a value"][0], refused)
    cases = [
        ([str(refused), "--out", str(tmp_path / "a.img"), "--key", str(key), "--time-steps", "4"], 1, "v_reset"),
        ([str(tmp_path / "none.nir"), "--out", str(tmp_path / "a.img"), "--key", str(key)], 1, "does not exist"),
        ([str(ARTIFACTS / "kenv-hsac-s1" / "actor.nir"), "--out", str(tmp_path / "a.img"), "--key",
          str(tmp_path / "nokey")], 2, "neurehab keygen"),
    ]
    for argv, code, words in cases:
        assert import_nir_main(argv) == code
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and words in err and "Traceback" not in err, err
        assert not (tmp_path / "a.img").exists()
    with pytest.raises(SystemExit) as exc:
        export_main([str(ARTIFACTS / "kenv-hsac-s1"), "--out", str(tmp_path / "b.img")])
    assert exc.value.code == 2 and "--key" in capsys.readouterr().err
