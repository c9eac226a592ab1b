"""Hostile *contents* of the files NeuRehab reads: valid files with one value, key or byte changed.

``tests/test_hostile_inputs.py`` hands every command-line file argument hostile *shapes* of file (empty, a FIFO,
a directory, non-UTF-8, YAML bombs); this file takes the shipped, valid files — training configs, run folders
(``config.yaml``, ``actor.safetensors``, ``spttq/choice.json``), chip profiles, sweep and search specs, patient,
population and exercise YAMLs, budgets, calibration arrays, key pairs — and mutates them the way Hypothesis
draws: a leaf replaced by NaN, an infinity, a huge or negative number, a wrong type, a key deleted or an
unknown one added, bytes flipped. Each loader's public entry point must then either load a value every later
reader can use, or refuse with its own error in one line; never another exception, and never a NaN, an
impossible size or a silently substituted default. A few real ``python -m neurehab.cli`` runs check the whole
path: exit 1 or 2, no traceback, one error line naming the bad value.

Example counts are small (``max_examples`` 25-40) so the file runs in well under a minute on a busy core.
"""

from __future__ import annotations

import copy
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

ROOT = Path(__file__).resolve().parents[1]
RUN = ROOT / "dock" / "artifacts" / "kenv-hsac-s1"
IMG = ROOT / "firmware_sim" / "images" / "kenv-hsac-s1-sleaky-tau6.img"
PUB = ROOT / "firmware_sim" / "images" / "shipped.pub"
#: ``NEUREHAB_HYPOTHESIS_EXAMPLES=500 python -m pytest tests/test_hostile_files.py`` runs more examples, drawn afresh
#: (as the other hostile sweeps); by default each test runs its few examples, the same ones every run.
MORE = os.environ.get("NEUREHAB_HYPOTHESIS_EXAMPLES")


def _examples(n: int) -> settings:
    return settings(max_examples=int(MORE) if MORE else n, deadline=None, derandomize=not MORE,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


FAST = _examples(30)

#: Values a hostile file puts where a valid one had something else.
HOSTILE = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 10**30, -(10**30), 2.0**60, -1, 0, 1, 0.5, "",
                     "x", "nan", [], {}, None, True, False, [1, 2], [[1]], {"z": 1}, "1e3", [1e308], [math.nan]]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.text(max_size=6),
)


def _paths(doc: Any, path: tuple = ()) -> list[tuple]:
    """Every key / index path in a parsed document (mappings and lists), the document's own path first."""
    out = [path]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, path + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, path + (i,))
    return out


@st.composite
def mutated(draw, doc: Any) -> tuple[str, Any]:
    """``doc`` with one change: a value replaced by a hostile one, a key deleted, or an unknown key added."""
    doc = copy.deepcopy(doc)
    path = draw(st.sampled_from([p for p in _paths(doc) if p]))
    parent = doc
    for p in path[:-1]:
        parent = parent[p]
    op = draw(st.sampled_from(["replace", "replace", "replace", "delete", "unknown"]))
    if op == "delete":
        del parent[path[-1]]
    elif op == "unknown" and isinstance(parent, dict):
        parent["zz_" + draw(st.text("abc", min_size=1, max_size=3))] = draw(HOSTILE)
    else:
        op = "replace"
        parent[path[-1]] = draw(HOSTILE)
    return f"{op} {'.'.join(map(str, path))}", doc


def _one_line(exc: BaseException) -> str:
    text = str(exc)
    assert text and "\n" not in text and "Traceback" not in text, repr(text)
    return text


def _write(path: Path, doc: Any) -> Path:
    path.write_text(yaml.safe_dump(doc, allow_unicode=True))
    return path


def _yaml(path: Path) -> Any:
    return yaml.safe_load(path.read_text())


def _finite_fields(cfg: Any) -> None:
    """Every number of a loaded (nested) config is finite: no NaN or infinity got past its loader."""
    import dataclasses

    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            _finite_fields(v)
        for x in (v if isinstance(v, tuple) else (v,)):
            if isinstance(x, float):
                assert math.isfinite(x), (f.name, v)


# ------------------------------------------------------------------------------------- training configs
@FAST
@given(data=st.data(), name=st.sampled_from(["smoke", "cpu", "denv-rate-clinic"]))
def test_a_mutated_training_config_loads_within_its_ranges_or_is_refused_in_one_line(tmp_path, data, name) -> None:
    from dock.train.config import CONFIG_DIR, MAX_HIDDEN_LAYERS, MAX_HIDDEN_WIDTH, load_train_config
    from envs.config import ConfigError

    label, doc = data.draw(mutated(_yaml(CONFIG_DIR / f"{name}.yaml")), label="mutation")
    path = _write(tmp_path / "train.yaml", doc)
    try:
        cfg = load_train_config(path, total_steps=5)  # an override must not hide a bad value in the file
    except ConfigError as exc:
        assert str(path) in _one_line(exc), label
        return
    _finite_fields(cfg)
    assert len(cfg.hidden) <= MAX_HIDDEN_LAYERS and max(cfg.hidden) <= MAX_HIDDEN_WIDTH, label
    assert isinstance(doc, dict) and all(isinstance(v, bool) or not isinstance(v, float) or math.isfinite(v)
                                         for v in doc.values()), label


def test_a_hidden_width_no_image_can_hold_is_refused_before_torch_allocates_it(tmp_path) -> None:
    # was: TypeError from torch.empty ("Overflow when unpacking long long") for 1e30, and an attempt to allocate
    # gigabytes for a width of 10**6
    from dock.train.config import load_train_config
    from envs.config import ConfigError

    for hidden in ([10**30], [10**6, 32], [32] * 65, [1e20]):
        with pytest.raises(ConfigError, match="hidden") as info:
            load_train_config(_write(tmp_path / "h.yaml", {"hidden": hidden, "total_steps": 10}))
        assert len(_one_line(info.value)) < 300


def test_a_float_beyond_exact_integers_is_not_taken_as_an_integer_key(tmp_path) -> None:
    # was: "config key 'total_steps' = 1000000000000000010979063629440455…" (309 digits) out of range
    from dock.train.config import load_train_config
    from envs.config import ConfigError

    with pytest.raises(ConfigError, match=r"'total_steps' must be an integer, got 1e\+308"):
        load_train_config({"total_steps": 1e308})
    assert load_train_config({"total_steps": 4000.0}).total_steps == 4000


def test_an_override_does_not_hide_a_nan_in_the_config_file(tmp_path) -> None:
    # was: 'neurehab train --config f.yaml --steps 10' ran with 'total_steps: .nan' in f.yaml unremarked
    from dock.train.config import load_train_config
    from envs.config import ConfigError

    path = tmp_path / "f.yaml"
    path.write_text("total_steps: .nan\nhidden: [8]\n")
    with pytest.raises(ConfigError, match=r"f\.yaml.*'total_steps'.*nan"):
        load_train_config(path, total_steps=10)


# ------------------------------------------------------------------------------------------ run folders
def _run_copy(tmp_path: Path, files: tuple[str, ...] = ("config.yaml", "actor.safetensors")) -> Path:
    run = tmp_path / "run"
    if run.exists():
        shutil.rmtree(run)
    run.mkdir()
    for name in files:
        shutil.copy(RUN / name, run / name)
    return run


@_examples(40)
@given(data=st.data())
def test_a_mutated_run_config_is_refused_before_any_reader_meets_it(tmp_path, data) -> None:
    # was: env: 'x' → gymnasium's NameNotFound traceback from 'neurehab export'; train: 0 → TypeError;
    # train: 'x' → AttributeError; seed: 'x' → ValueError from 'train --resume'
    from dock.train.checkpoint import CheckpointError
    from dock.train.run_folder import load_actor, read_run_config
    from envs.config import ConfigError

    run = _run_copy(tmp_path)
    label, doc = data.draw(mutated(_yaml(RUN / "config.yaml")), label="mutation")
    _write(run / "config.yaml", doc)
    try:
        meta = read_run_config(run)
    except ConfigError as exc:
        assert "config.yaml" in _one_line(exc), label
        return
    assert isinstance(meta["train"], dict) and isinstance(meta["seed"], int), label
    try:  # whatever read_run_config let through, every reader after it copes with
        load_actor(run)
    except (ConfigError, CheckpointError) as exc:
        _one_line(exc)


def _tensors() -> tuple[dict, dict]:
    from safetensors import safe_open
    from safetensors.torch import load_file

    with safe_open(str(RUN / "actor.safetensors"), "pt") as fh:
        meta = fh.metadata()
    return load_file(str(RUN / "actor.safetensors")), meta


@FAST
@given(data=st.data())
def test_a_damaged_actor_file_is_refused_or_loads_only_finite_weights(tmp_path, data) -> None:
    # was: a NaN or an infinity in actor.safetensors (safetensors has no checksum) was evaluated as if nothing
    # were wrong ('neurehab evaluate' printed a return) and refused by export only as "log_std_weight has NaN"
    import torch
    from safetensors.torch import save_file

    from dock.train.checkpoint import CheckpointError, load_checkpoint

    tensors, meta = _tensors()
    path = tmp_path / "actor.safetensors"
    if data.draw(st.booleans(), label="flip bytes"):
        raw = bytearray((RUN / "actor.safetensors").read_bytes())
        for pos in data.draw(st.lists(st.integers(0, len(raw) - 1), min_size=1, max_size=4), label="positions"):
            raw[pos] ^= 1 << data.draw(st.integers(0, 7))
        cut = data.draw(st.one_of(st.none(), st.integers(0, len(raw))), label="truncate at")
        path.write_bytes(bytes(raw[:cut]))
    else:
        name = data.draw(st.sampled_from(sorted(tensors)), label="tensor")
        t = tensors[name].clone()
        t.view(-1)[data.draw(st.integers(0, t.numel() - 1))] = data.draw(st.sampled_from([math.nan, math.inf, -math.inf]))
        save_file({**tensors, name: t}, str(path), metadata=meta)
    try:
        loaded, _ = load_checkpoint(path)
    except CheckpointError as exc:
        assert str(path) in _one_line(exc)
        return
    assert all(bool(torch.isfinite(v).all()) for v in loaded.values() if v.is_floating_point())


def test_a_checkpoint_whose_metadata_is_not_json_is_refused_in_one_line(tmp_path) -> None:
    from safetensors.torch import save_file

    from dock.train.checkpoint import META_KEY, CheckpointError, load_checkpoint

    tensors, _ = _tensors()
    for meta in ("{not json", "[1, 2]", "NaN"):
        save_file(tensors, str(tmp_path / "a.safetensors"), metadata={META_KEY: meta})
        with pytest.raises(CheckpointError, match="metadata is not a JSON object"):
            load_checkpoint(tmp_path / "a.safetensors")


@pytest.fixture(scope="module")
def stopped_run(tmp_path_factory) -> Path:
    """A smoke run stopped after its first checkpoint (so 'neurehab train --resume' has one to continue)."""
    from dock.train.config import load_train_config
    from dock.train.sac import Trainer

    run = tmp_path_factory.mktemp("stopped") / "run"
    cfg = load_train_config("smoke", total_steps=60, checkpoint_every=30, learning_starts=20, batch_size=8)
    Trainer.create(run, "kenv", __import__("dock.train.config", fromlist=["Algo"]).Algo.HSAC, cfg, 1, "cpu").train(progress=False)
    return run


@_examples(20)
@given(data=st.data())
def test_a_checkpoint_with_damaged_state_is_refused_by_resume_in_one_line(tmp_path, data, stopped_run) -> None:
    # was: a checkpoint whose metadata lacks 'rb_pos' (or holds a string for 'global_step', a list for 'rng')
    # was a KeyError / TypeError traceback from 'neurehab train --resume'
    from safetensors import safe_open
    from safetensors.torch import load_file, save_file

    from dock.train.checkpoint import META_KEY, CheckpointError
    from dock.train.sac import Trainer

    run = tmp_path / "run"
    if run.exists():
        shutil.rmtree(run)
    shutil.copytree(stopped_run, run)
    ckpt = run / "checkpoint.safetensors"
    with safe_open(str(ckpt), "pt") as fh:
        meta = json.loads(fh.metadata()[META_KEY])
    label, meta = data.draw(mutated(meta), label="mutation")
    save_file(load_file(str(ckpt)), str(ckpt), metadata={META_KEY: json.dumps(meta)})
    try:
        Trainer.resume(run, total_steps=90)
    except CheckpointError as exc:
        assert str(ckpt) in _one_line(exc), label


CHOICE = {"neuron": "sleaky", "tau": 6, "rule": "smallest", "delta": 0.98,
          "early_exit": {"eps": 0.05, "m": 2, "neuron": "sleaky", "tau": 16, "fewer_time_steps_than_tau": True}}


@FAST
@given(data=st.data())
def test_a_mutated_choice_file_is_refused_or_names_a_cut_off_the_run_has(tmp_path, data) -> None:
    # was: tau 10**30 in early_exit → "--tau 10000…0 is outside [1, T = 16]", blaming an option nobody gave
    from dock.train.run_folder import ChoiceFileError, read_choice

    run = _run_copy(tmp_path, ("config.yaml",))
    (run / "spttq").mkdir()
    label, doc = data.draw(mutated(CHOICE), label="mutation")
    (run / "spttq" / "choice.json").write_text(json.dumps(doc))
    try:
        choice = read_choice(run)
    except ChoiceFileError as exc:
        assert "choice.json" in _one_line(exc), label
        return
    for c in (choice, choice["early_exit"] or {"tau": 1, "neuron": "leaky"}):
        assert type(c["tau"]) is int and 1 <= c["tau"] <= 16 and c["neuron"] in ("leaky", "sleaky"), label


# ------------------------------------------------------------------------------------------ chip profiles
@FAST
@given(data=st.data(), name=st.sampled_from(["loihi", "reference-fp32"]))
def test_a_mutated_chip_profile_is_refused_naming_the_file_or_prices_the_largest_network_finitely(tmp_path, data, name) -> None:
    # was: a cost of 1e308 pJ loaded, and 'neurehab coproc run' died in OverflowError (inf latency to an int)
    from neuromorphic_coproc.errors import ProfileError
    from neuromorphic_coproc.profiles import NetworkShape, load_profile
    from neuromorphic_coproc.quant import Quantisation

    src = ROOT / "neuromorphic_coproc" / "profiles" / f"{name}.yaml"
    label, doc = data.draw(mutated(_yaml(src)), label="mutation")
    path = _write(tmp_path / "p.yaml", doc)
    try:
        profile = load_profile(path)
    except ProfileError as exc:
        assert str(path) in _one_line(exc), label
        return
    shape = NetworkShape(obs_dim=1 << 20, act_dim=1 << 20, hidden=(1 << 20,) * 64, T=1 << 16, quant=Quantisation.INT8)
    model = profile.cost_model(shape)
    est = model.estimate([(1 << 20) * (1 << 16)] * 64, [(1 << 20) * (1 << 16)] * 64, 1 << 16, 1 << 20)
    assert math.isfinite(est.latency_us) and math.isfinite(est.energy_uj), label


# ------------------------------------------------------------------------------------ sweep / search specs
@_examples(40)
@given(data=st.data(), name=st.sampled_from(["smoke", "denv-pace", "tune-smoke"]))
def test_a_mutated_spec_is_refused_or_every_run_it_names_can_start(tmp_path, data, name, monkeypatch) -> None:
    # was: 'optimize: false' (and 0, [], '') read as the defaults (optimiser enabled), 'version: true' as 1, seeds
    # -1 and 10**30 accepted, and a search's 'choice: [.nan]' reached Ray's trials
    from dock.cluster.spec import SpecError, load_sweep_spec, load_tune_spec
    from dock.train.config import load_train_config
    from envs.config import MAX_SEED

    monkeypatch.chdir(tmp_path)
    src = ROOT / "dock" / "configs" / "sweeps" / f"{name}.yaml"
    original = _yaml(src)
    label, doc = data.draw(mutated(original), label="mutation")
    path = _write(tmp_path / "spec.yaml", doc)
    tune = name.startswith("tune")
    try:
        spec = (load_tune_spec if tune else load_sweep_spec)(path)
    except SpecError as exc:
        assert str(path) in _one_line(exc), label
        return
    if tune:
        assert 0 <= spec.seed <= MAX_SEED, label
        load_train_config(spec.config, **spec.train)
        for f in spec.search:
            assert all(not isinstance(v, float) or math.isfinite(v) for v in f.values), label
        return
    for job in spec.jobs:
        assert 0 <= job.seed <= MAX_SEED, label
        job.train_config()
    for section in ("optimize", "select", "evaluate", "resources", "report"):
        if section in doc and doc[section] is not None:
            assert isinstance(doc[section], dict), f"{label}: {section} = {doc[section]!r} was taken as its defaults"


@pytest.mark.parametrize("content", ["{cut", "[1, 2]", "null", "\"done\""])
def test_a_damaged_job_record_runs_the_job_again_instead_of_failing_the_sweep(tmp_path, monkeypatch, content) -> None:
    # was: json.loads of a cut sweep-job.json raised out of run_train_job (the one function that must not raise)
    import dock.cluster.jobs as jobs
    from dock.cluster.spec import load_sweep_spec
    from dock.train.layout import JOB_FILE

    monkeypatch.chdir(tmp_path)
    job = load_sweep_spec(ROOT / "dock" / "configs" / "sweeps" / "smoke.yaml").jobs[0]
    job.run_dir.mkdir(parents=True)
    (job.run_dir / JOB_FILE).write_text(content)
    ran = []

    def train_step(j) -> None:  # the job runs again (no training here: the first step stops it)
        ran.append(j)
        raise jobs.JobError(jobs.Stage.TRAIN, "stop here")

    monkeypatch.setattr(jobs, "train_step", train_step)
    record = jobs.run_train_job(job)
    assert ran and record["status"] == "failed" and record["error"] == "stop here"


@pytest.mark.parametrize("value", [False, 0, [], "off"])
def test_a_sweep_step_that_is_not_a_mapping_is_refused_not_read_as_its_defaults(tmp_path, value) -> None:
    from dock.cluster.spec import SpecError, load_sweep_spec

    doc = _yaml(ROOT / "dock" / "configs" / "sweeps" / "smoke.yaml")
    doc["optimize"] = value  # 'optimize: false' meant "enabled" (the default)
    with pytest.raises(SpecError, match="'optimize' must be a mapping"):
        load_sweep_spec(_write(tmp_path / "s.yaml", doc))


# --------------------------------------------------------------------- patients, populations, exercises, budgets
def _loader(kind: str):
    from dock.spttq.budget import BudgetError, load_budget
    from envs.config import ConfigError
    from envs.population import load_patients
    from firmware_sim.config import load_exercise

    import envs
    from envs.config import load_config

    return {"patient": (load_patients, ConfigError), "exercise": (load_exercise, ConfigError),
            "budget": (load_budget, BudgetError), "kenv": (lambda p: load_config(envs.KinematicConfig, p), ConfigError),
            "denv": (lambda p: load_config(envs.DynamicConfig, p), ConfigError)}[kind]


def _env_config(kind: str) -> dict:
    import envs
    from envs.config import to_dict

    return to_dict(envs.KinematicConfig() if kind == "kenv" else envs.DynamicConfig())


@pytest.mark.parametrize("doc, kind", [({"effort_nm": 3, "amplitude_nm": 3, "frequency_hz": 0.25}, "sinusoidal"),
                                       ({"fatigue_time_s": 20}, "fatigue"), ({"resistance_nm": 5}, "resistance")])
def test_a_patient_file_that_sets_another_kinds_fields_without_a_kind_is_refused(tmp_path, doc, kind) -> None:
    # was: loaded as the default 'constant' profile, the sinusoid (fatigue, resisted arc) silently ignored
    from envs.config import ConfigError
    from envs.population import load_patients

    with pytest.raises(ConfigError, match=f"add 'kind: {kind}'") as info:
        load_patients(_write(tmp_path / "p.yaml", doc))
    assert "p.yaml" in _one_line(info.value)
    assert load_patients(_write(tmp_path / "q.yaml", {**doc, "kind": kind})).kind.value == kind


BUDGET = {"version": 1, "profile": "loihi", "spikes_per_rl_step": 3000, "latency_us": {"mean": 60, "max": 120},
          "energy_uj": 2.5, "deadline_misses": 0, "bus_load": {"max": 0.6}}


@FAST
@given(data=st.data(), source=st.sampled_from([
    ("patient", "envs/patients/sinusoidal.yaml"), ("patient", "envs/patients/fatigue.yaml"),
    ("patient", "envs/patients/resistance.yaml"), ("patient", "envs/populations/clinic.yaml"),
    ("exercise", "firmware_sim/configs/shoulder-flexion.yaml"), ("budget", None), ("kenv", None), ("denv", None)]))
def test_mutated_patient_exercise_env_and_budget_files_load_finite_or_are_refused_in_one_line(tmp_path, data, source) -> None:
    kind, rel = source
    load, error = _loader(kind)
    base = BUDGET if kind == "budget" else _env_config(kind) if rel is None else _yaml(ROOT / rel)
    label, doc = data.draw(mutated(base), label="mutation")
    path = _write(tmp_path / f"{kind}.yaml", doc)
    try:
        value = load(path)
    except error as exc:
        _one_line(exc)
        return
    if kind == "budget":
        assert all(math.isfinite(v) and v >= 0 for v in value.limits.values()), label
    else:
        _finite_fields(value)


# ------------------------------------------------------------------------------------ calibration arrays
@FAST
@given(arr=st.one_of(
    hnp.arrays(st.sampled_from([np.float32, np.float64, np.int16, np.bool_, np.complex64, np.uint8]),
               hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=6)),
    hnp.arrays(np.float64, st.tuples(st.integers(0, 4), st.just(5)),
               elements=st.floats(allow_nan=True, allow_infinity=True))))
def test_calibration_observations_are_refused_unless_finite_real_rows_of_the_observation_width(arr) -> None:
    # was: (0, 5) fell back to the default input range, complex values lost their imaginary part with only a
    # numpy warning, and (10, 3) was reshaped into 6 rows of the wrong observations
    from neuromorphic_coproc.errors import QuantisationError
    from neuromorphic_coproc.quant import calibration_array

    try:
        obs = calibration_array(arr, 5)
    except QuantisationError as exc:
        _one_line(exc)
        return
    assert obs.dtype == np.float32 and obs.ndim == 2 and obs.shape[0] >= 1 and obs.shape[1] == 5
    assert arr.dtype.kind in "iuf" and np.all(np.isfinite(obs))


# ------------------------------------------------------------------------------------------------ NIR graphs
@_examples(25)
@given(data=st.data())
def test_a_graph_with_hostile_values_is_refused_or_becomes_an_image_a_device_loads(tmp_path, data) -> None:
    # was: neurehab.T = 1e308 built and signed an image every device refuses ("T must be an integer in
    # [1, 65536]"), and action_scale 0 (a constant actor) or -24 (assistance turned into resistance) was accepted
    nir = pytest.importorskip("nir")
    from neuromorphic_coproc.errors import CoprocError
    from neuromorphic_coproc.image import load_image
    from neuromorphic_coproc.keys import SigningKey
    from neuromorphic_coproc.nir_cli import import_nir
    from neuromorphic_coproc.quant import Quantisation

    graph = nir.read(str(RUN / "actor.nir"))
    if data.draw(st.booleans(), label="metadata"):
        key = data.draw(st.sampled_from([k for k in sorted(graph.metadata) if not k.startswith("neurehab.meta.")]),
                        label="key")
        graph.metadata[key] = data.draw(st.sampled_from([math.nan, -1, 0, 1e308, 10**12, "x", "", -24.0,
                                                         np.array([0.0], np.float32), np.array([-24.0], np.float32)]))
        label = f"{key} = {graph.metadata[key]!r}"
    else:
        name = data.draw(st.sampled_from([n for n, v in graph.nodes.items() if hasattr(v, "weight") or hasattr(v, "tau")]))
        node = graph.nodes[name]
        field = data.draw(st.sampled_from([f for f in ("weight", "bias", "tau", "r", "v_threshold") if hasattr(node, f)]))
        arr = np.array(getattr(node, field), np.float32)
        arr.reshape(-1)[data.draw(st.integers(0, arr.size - 1))] = data.draw(st.sampled_from([math.nan, -1.0, 0.0, 1e30]))
        setattr(node, field, arr)
        label = f"{name}.{field}"
    path = tmp_path / "g.nir"
    nir.write(str(path), graph)
    key_path = tmp_path / "dock.key"
    if not key_path.exists():
        from neuromorphic_coproc.keys import generate_keypair, save_keypair

        save_keypair(key_path, generate_keypair()[0])
    try:
        summary = import_nir(path, tmp_path / "g.img", key_path, Quantisation.INT8, input_range=3.0)
    except CoprocError as exc:
        _one_line(exc)
        return
    image = load_image((tmp_path / "g.img").read_bytes(), [SigningKey.from_file(key_path).public_key])
    assert np.all(image.network.action_scale > 0), label
    assert summary["T"] == image.network.T


@pytest.mark.parametrize("key, value, says", [("neurehab.T", 1e308, "no device would load it"),
                                               ("neurehab.action_scale", np.array([0.0], np.float32), "action_scale must be positive"),
                                               ("neurehab.action_scale", np.array([-24.0], np.float32), "action_scale must be positive")])
def test_import_nir_refuses_a_graph_whose_image_no_device_would_run(tmp_path, key, value, says) -> None:
    nir = pytest.importorskip("nir")
    from neuromorphic_coproc.errors import CoprocError
    from neuromorphic_coproc.keys import generate_keypair, save_keypair
    from neuromorphic_coproc.nir_cli import import_nir
    from neuromorphic_coproc.quant import Quantisation

    graph = nir.read(str(RUN / "actor.nir"))
    graph.metadata[key] = value
    nir.write(str(tmp_path / "g.nir"), graph)
    key_path, _ = save_keypair(tmp_path / "dock.key", generate_keypair()[0])
    with pytest.raises(CoprocError, match=says) as info:
        import_nir(tmp_path / "g.nir", tmp_path / "g.img", key_path, Quantisation.INT8, input_range=3.0)
    assert len(_one_line(info.value)) < 400 and not (tmp_path / "g.img").exists()


# ------------------------------------------------------------------------------------------------ keys
def test_a_damaged_private_key_is_refused_not_used_to_sign_with_a_key_nobody_trusts(tmp_path) -> None:
    # was: a flipped base64 character in KEY gave another valid Ed25519 key (any 32 bytes are one), and export
    # signed with it; the wheelchair then refused the image as untrusted
    from neuromorphic_coproc.errors import KeyFormatError
    from neuromorphic_coproc.keys import SigningKey, generate_keypair, save_keypair

    key, pub = save_keypair(tmp_path / "dock.key", generate_keypair()[0])
    assert SigningKey.from_file(key)  # the pair itself loads
    pem = bytearray(key.read_bytes())
    body = pem.index(b"\n") + 40  # a character of the base64 seed (after the 16-byte DER prefix)
    pem[body] = ord("A") if pem[body] != ord("A") else ord("B")
    key.write_bytes(bytes(pem))
    with pytest.raises(KeyFormatError, match="does not match") as info:
        SigningKey.from_file(key)
    assert str(key) in _one_line(info.value) and str(pub) in str(info.value)


# ------------------------------------------------------------------------------------ the report's inputs
@pytest.fixture(scope="module")
def summary_doc(tmp_path_factory) -> dict:
    """A real session summary: half a second of the emulated wheelchair (virtual clock)."""
    import contextlib
    import io

    from neurehab.cli import main

    path = tmp_path_factory.mktemp("summary") / "summary.json"
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert main(["wheelchair", "--seconds", "0.5", "--quiet", "--summary", str(path)]) == 0
    return json.loads(path.read_text())


def test_the_summary_schema_takes_what_the_wheelchair_writes(summary_doc) -> None:
    from dock.report.schemas import schema_fault

    assert schema_fault(summary_doc) is None


@_examples(25)
@given(data=st.data())
def test_a_mutated_session_summary_is_refused_naming_the_field_or_reported(tmp_path, data, summary_doc) -> None:
    # was: 'neurehab report --from summary.json' with one field damaged died in KeyError ('p99_us', 'load',
    # 'priority'), TypeError ('float' object is not subscriptable, '<=' between int and list) or AttributeError
    pytest.importorskip("matplotlib")
    from dock.report.report import write_report
    from dock.report.sources import SourceError

    label, doc = data.draw(mutated(summary_doc), label="mutation")
    path = tmp_path / "summary.json"
    path.write_text(json.dumps(doc))
    try:
        write_report([path], tmp_path / "report")
    except SourceError as exc:
        assert str(path) in _one_line(exc), label


SWEEP_CSV = """neuron,cutoff,T,source,episodes,mean_return,std_return,mean_length,std_length,spikes_per_rl_step,spikes_per_rl_step_max,time_steps_per_episode,synops_per_rl_step,latency_us,latency_max_us,energy_uj,energy_max_uj,exit_eps,exit_m,spikes_layer_0,spikes_layer_1
leaky,16,16,torch,1,43.96,0.0,10.0,0.0,778.4,894.0,160.0,53652.7,231.87,251.19,1.613,1.743,,,418.9,359.5
leaky,2,16,torch,1,34.42,0.0,10.0,0.0,154.6,894.0,34.0,10738.7,48.71,251.19,0.339,1.743,,,83.7,70.9
sleaky,2,16,torch,1,30.1,0.0,10.0,0.0,150.2,890.0,34.0,10500.1,47.9,250.0,0.331,1.74,,,80.1,70.1
"""
CHOICE_DOC = {"tau": 16, "neuron": "leaky", "delta": 0.98, "rule": "smallest", "T": 16, "baseline_return": 43.96,
              "threshold": 43.08, "chosen": {"neuron": "leaky", "cutoff": 16, "mean_return": 43.96,
                                             "spikes_per_rl_step": 778.4, "spikes_per_rl_step_max": 894.0,
                                             "latency_us": 231.87, "latency_max_us": 251.19, "energy_uj": 1.613,
                                             "energy_max_uj": 1.743}}


@_examples(30)
@given(data=st.data(), target=st.sampled_from(["choice", "csv"]))
def test_a_mutated_optimiser_folder_is_refused_naming_the_file_or_reported(tmp_path, data, target) -> None:
    # was: choice.json's chosen = 'x' → AttributeError, threshold = {} → TypeError (format), a text cell in a number
    # column of sweep.csv → TypeError (abs() of a str) from 'neurehab report --from RUN/spttq'
    import csv
    import io

    pytest.importorskip("matplotlib")
    from dock.report.report import write_report
    from dock.report.sources import SourceError

    folder = tmp_path / "spttq"
    folder.mkdir(exist_ok=True)
    rows = list(csv.reader(io.StringIO(SWEEP_CSV)))
    choice = CHOICE_DOC
    if target == "choice":
        label, choice = data.draw(mutated(CHOICE_DOC), label="mutation")
    else:
        r = data.draw(st.integers(1, len(rows) - 1), label="row")
        c = data.draw(st.integers(0, len(rows[0]) - 1), label="column")
        rows[r][c] = data.draw(st.sampled_from(["x", "nan", "inf", "", "1e400", "9" * 30, "[1]", "True"]), label="cell")
        if data.draw(st.booleans(), label="extra cell"):
            rows[r].append("1")
        label = f"row {r} column {rows[0][c]}"
    buf = io.StringIO()
    csv.writer(buf).writerows(rows)
    (folder / "sweep.csv").write_text(buf.getvalue())
    (folder / "choice.json").write_text(json.dumps(choice))
    try:
        write_report([folder], tmp_path / "report")
    except SourceError as exc:
        text = _one_line(exc)
        assert "sweep.csv" in text or "choice.json" in text, label


def test_a_metrics_row_with_text_or_extra_cells_is_refused_naming_row_and_column(tmp_path) -> None:
    from dock.report.sources import SourceError, load_sources

    run = _run_copy(tmp_path, ("config.yaml", "metrics.csv"))
    lines = (RUN / "metrics.csv").read_text().splitlines()
    for bad, says in ((lines[2].replace(lines[2].split(",")[2], "x", 1), "row 2, column episode_return"),
                      (lines[2] + ",9", "row 2 has more cells than the header"),
                      ("," + lines[2].split(",", 1)[1], "row 2 has no global_step")):
        (run / "metrics.csv").write_text("\n".join([lines[0], lines[1], bad, *lines[3:]]) + "\n")
        with pytest.raises(SourceError, match=says) as info:
            load_sources([run])
        assert "metrics.csv" in _one_line(info.value)


@FAST
@given(rec=st.dictionaries(st.sampled_from(["seq", "session", "t_us", "repetition", "step", "obs", "action", "command",
                                            "angle_deg", "spikes", "time_steps", "latency_us", "response_us", "extra"]),
                           st.one_of(HOSTILE, st.lists(HOSTILE, max_size=3))))
def test_a_telemetry_record_is_cleaned_to_what_each_field_holds(rec) -> None:
    # was: one record with obs [1, {}, 3] or step null in a state dir's telemetry.jsonl → ValueError / TypeError
    # from the report's replay and figures (matplotlib: "Axis limits cannot be NaN or Inf")
    from dock.report.sources import clean_record
    from rehab_link.records import INT_FIELDS, LIST_FIELDS

    out = clean_record(rec)
    assert set(out) == set(rec) and out.get("extra") is rec.get("extra")  # a field of no step record is kept as it is
    for key, v in out.items():
        if v is None or key in ("session", "extra"):
            continue
        if key in LIST_FIELDS:
            assert isinstance(v, list) and all(type(x) in (int, float) and math.isfinite(x) for x in v), (key, v)
        elif key in INT_FIELDS or key == "seq":
            assert type(v) is int, (key, v)
        else:
            assert type(v) in (int, float) and math.isfinite(v), (key, v)


def test_a_state_dir_with_hostile_records_is_reported(tmp_path) -> None:
    pytest.importorskip("matplotlib")
    import contextlib
    import io

    from dock.report.report import write_report
    from neurehab.cli import main

    state = tmp_path / "state"
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert main(["wheelchair", "--seconds", "0.5", "--quiet", "--state-dir", str(state)]) == 0
    lines = (state / "telemetry.jsonl").read_text().splitlines()
    recs = [json.loads(x) for x in lines]
    for rec, (key, value) in zip(recs[1:], [("obs", [1.0, {"z": 1}, 3.0]), ("step", None), ("command", [1, math.nan]),
                                            ("response_us", math.inf), ("step", "x"), ("obs", [])]):
        rec[key] = value
    (state / "telemetry.jsonl").write_text("\n".join(json.dumps(r) for r in recs) + "\n")
    result = write_report([state], tmp_path / "report")
    assert result.html.is_file()


SHA = "ab" * 32
VERDICT = {"images": [SHA], "budget": {"file": "budget.yaml", "passed": False, "over": [
    {"source": "session x", "metric": "latency_us", "statistic": "mean", "measured": 61.0, "budget": 60.0, "unit": "µs"}]}}


@FAST
@given(data=st.data(), passed=st.booleans())
def test_a_mutated_report_verdict_lets_an_image_through_only_when_it_says_passed_for_that_image(tmp_path, data, passed) -> None:
    # was: budget.passed "false" (a string, truthy) let the image through 'dock flash --report', and images given
    # as one string matched any image whose SHA-256 is a substring of it; a malformed budget.over was a KeyError
    from dock.report.gate import GateError, refusal

    label, doc = data.draw(mutated({**VERDICT, "budget": {**VERDICT["budget"], "passed": passed}}), label="mutation")
    (tmp_path / "report.json").write_text(json.dumps(doc))
    try:
        why = refusal(tmp_path, SHA)
    except GateError as exc:
        _one_line(exc)
        return
    if why is None:  # queued: the verdict said passed, for this very image (or for no image in particular)
        assert doc["budget"]["passed"] is True, label
        assert not doc.get("images") or SHA in doc["images"], label
    else:
        assert "\n" not in why


def test_a_report_verdict_that_is_a_fifo_does_not_block_the_flash(tmp_path) -> None:
    from dock.report.gate import GateError, refusal

    os.mkfifo(tmp_path / "report.json")
    with pytest.raises(GateError, match="not a regular file"):
        refusal(tmp_path, SHA)


@FAST
@given(data=st.data())
def test_a_damaged_public_key_file_is_refused_naming_it(data) -> None:
    # was: "public key file is neither PEM, 32 raw bytes, nor 64 hex digits" with no file named, from every
    # command that takes --trusted-key (coproc info/run, wheelchair, dock flash, dock add-device)
    from neuromorphic_coproc.errors import KeyFormatError
    from neuromorphic_coproc.keys import parse_public_key

    raw = bytearray(PUB.read_bytes())
    for pos in data.draw(st.lists(st.integers(0, len(raw) - 1), min_size=1, max_size=3), label="positions"):
        raw[pos] = data.draw(st.integers(0, 255))
    raw = raw[:data.draw(st.integers(0, len(raw)), label="cut")]
    try:
        key = parse_public_key(bytes(raw), "--trusted-key 'k.pub'")
    except KeyFormatError as exc:
        assert "--trusted-key 'k.pub'" in _one_line(exc)
        return
    assert isinstance(key, bytes) and len(key) == 32


# ------------------------------------------------------------------------------------------ the commands
def _cli(args: list[str], cwd: Path, timeout: float = 120) -> tuple[int, str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-m", "neurehab.cli", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    return proc.returncode, proc.stderr


def _refusal(rc: int, err: str, *words: str) -> str:
    assert rc in (1, 2) and "Traceback" not in err, err
    errors = [line for line in err.splitlines() if "error" in line.lower()]
    assert len(errors) == 1, err
    assert all(w in errors[0] for w in words), (words, errors[0])
    return errors[0]


@pytest.fixture(scope="module")
def cli_files(tmp_path_factory) -> dict[str, Path]:
    """The hostile files the command runs below take (each was a traceback, a hang or a silent wrong result)."""
    tmp = tmp_path_factory.mktemp("hostile-cli")
    out: dict[str, Path] = {"tmp": tmp}
    run = tmp / "bad-env-run"
    shutil.copytree(RUN, run)
    meta = _yaml(RUN / "config.yaml")
    _write(run / "config.yaml", {**meta, "env": "NoSuchEnv-v0"})
    out["bad_env_run"] = run
    nan_run = tmp / "nan-run"
    shutil.copytree(RUN, nan_run)
    from safetensors.torch import save_file

    tensors, tmeta = _tensors()
    w = tensors["actor.snn.fcs.0.weight"].clone()
    w.view(-1)[0] = math.nan
    save_file({**tensors, "actor.snn.fcs.0.weight": w}, str(nan_run / "actor.safetensors"), metadata=tmeta)
    out["nan_run"] = nan_run
    prof = _yaml(ROOT / "neuromorphic_coproc" / "profiles" / "loihi.yaml")
    prof["time_ns"]["time_step_sync"] = 1e308
    out["profile"] = _write(tmp / "huge.yaml", prof)
    out["wide"] = _write(tmp / "wide.yaml", {"hidden": [10**30], "total_steps": 10})
    os.mkfifo(tmp / "obs.npy")
    out["fifo"] = tmp / "obs.npy"
    from neuromorphic_coproc.keys import generate_keypair, save_keypair

    out["key"], _ = save_keypair(tmp / "dock.key", generate_keypair()[0])
    return out


@pytest.mark.skipif(sys.platform == "win32", reason="FIFOs")
@pytest.mark.parametrize("case", ["bad_env_run", "nan_run", "profile", "wide", "fifo"])
def test_the_commands_refuse_each_hostile_file_in_one_line(cli_files, case) -> None:
    tmp = cli_files["tmp"]
    if case == "bad_env_run":  # was: gymnasium.error.NameNotFound traceback
        rc, err = _cli(["export", str(cli_files[case]), "--out", str(tmp / "x.img"), "--key", str(cli_files["key"])], tmp)
        _refusal(rc, err, "config.yaml", "NoSuchEnv-v0")
    elif case == "nan_run":  # was: exit 0 and a return printed for an actor with a NaN weight
        rc, err = _cli(["evaluate", str(cli_files[case]), "--episodes", "1"], tmp)
        _refusal(rc, err, "actor.safetensors", "NaN")
    elif case == "profile":  # was: OverflowError traceback (cannot convert float infinity to integer)
        rc, err = _cli(["coproc", "run", str(IMG), "--env", "kenv", "--max-steps", "2", "--trusted-key", str(PUB),
                        "--profile", str(cli_files[case])], tmp)
        _refusal(rc, err, str(cli_files[case]), "time_ns.time_step_sync")
    elif case == "wide":  # was: TypeError traceback from torch.empty
        rc, err = _cli(["train", "--config", str(cli_files[case]), "--out", str(tmp / "r"), "--no-progress"], tmp)
        _refusal(rc, err, "hidden")
        assert not (tmp / "r").exists()
    else:  # was: np.load blocked on the FIFO for ever
        rc, err = _cli(["coproc", "import-nir", str(RUN / "actor.nir"), "--out", str(tmp / "n.img"), "--key",
                        str(cli_files["key"]), "--calibration", str(cli_files[case])], tmp, timeout=60)
        _refusal(rc, err, "--calibration", "not a regular file")
