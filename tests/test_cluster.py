"""Sweeps, fan-outs and searches on a local Ray with 2 CPUs (the ``cluster`` extra): a sweep's runs are
bit-identical to ``neurehab train`` by hand, failures come back as outcomes, and a tiny ASHA search reports its
best trial. One Ray instance serves the module (its start-up is most of the time here)."""

from __future__ import annotations

import csv
import json
import math

import pytest

ray = pytest.importorskip("ray")
pytest.importorskip("ray.tune")

from dock.cli import train_main
from dock.cluster.cli import sweep_main, tune_main
from dock.cluster.executor import Need, Task, run_jobs
from dock.cluster.ray_backend import RayExecutor


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def metrics(run):
    with (run / "metrics.csv").open() as fh:
        return [{k: v for k, v in r.items() if k not in ("steps_per_s", "wall_s")} for r in csv.DictReader(fh)]


def test_a_sweep_on_ray_is_bit_identical_to_neurehab_train(tmp_path, capsys, local_ray):
    out = tmp_path / "out"
    spec = tmp_path / "sweep.yaml"
    spec.write_text(f"""version: 1
name: identity
out: {out}
grid: {{env: [denv], algo: [hsac], seed: [1, 2], config: [smoke]}}
evaluate: {{episodes: 1}}
optimize: {{enabled: false}}
resources: {{cpus: 1}}
""")
    assert sweep_main([str(spec), "--no-progress"]) == 0
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["executor"] == "ray" and doc["counts"] == {"done": 2, "skipped": 0, "failed": 0}
    assert "| denv-hsac-smoke-s2 | done |" in capsys.readouterr().out
    # the two runs trained side by side on the two CPUs; seed 2 made by hand is the same, byte for byte
    hand = tmp_path / "hand"
    assert train_main(["--env", "denv", "--algo", "hsac", "--config", "smoke", "--seed", "2",
                       "--out", str(hand), "--no-progress"]) == 0
    run = out / "denv-hsac-smoke-s2"
    assert (run / "actor.safetensors").read_bytes() == (hand / "actor.safetensors").read_bytes()
    assert metrics(run) == metrics(hand) and metrics(run)
    assert (out / "denv-hsac-smoke-s1" / "actor.safetensors").read_bytes() != (hand / "actor.safetensors").read_bytes()
    # Ray left running: the fixture owns it
    assert local_ray.is_initialized()


def test_run_jobs_on_ray_returns_failures_as_outcomes_in_task_order(tmp_path, local_ray):
    log = tmp_path / "b.log"
    tasks = [Task("a", math.sqrt, (4.0,)), Task("b", math.sqrt, (-1.0,), log=log), Task("c", math.sqrt, (9.0,))]
    executor = RayExecutor()
    assert executor.slots(Need(cpus=1)) == 2 and executor.slots(Need(cpus=2)) == 1
    out = run_jobs(tasks, executor, progress=False)
    executor.close()
    assert [(o.key, o.value) for o in out] == [("a", 2.0), ("b", None), ("c", 3.0)]
    assert out[1].error == "ValueError: math domain error" and "math domain error" in log.read_text()


def test_a_run_asking_more_cpus_than_the_cluster_has_is_refused(tmp_path, capsys, local_ray):
    spec = tmp_path / "big.yaml"
    spec.write_text(f"version: 1\nname: big\nout: {tmp_path / 'o'}\ngrid: {{env: [denv], algo: [hsac], seed: [1], "
                    "config: [smoke]}\nresources: {cpus: 3}\n")
    assert sweep_main([str(spec), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "neurehab sweep: error: each run asks for 3 CPUs but the Ray cluster has 2; lower resources.cpus"


def test_a_tiny_asha_search_reports_its_best_trial(tmp_path, capsys, local_ray):
    out = tmp_path / "tune"
    spec = tmp_path / "search.yaml"
    spec.write_text(f"""version: 1
name: tiny
out: {out}
env: denv
algo: hsac
seed: 1
config: smoke
train: {{total_steps: 200, checkpoint_every: 100}}
search:
  train.q_lr: {{choice: [1.0e-4, 3.0e-4]}}
  env.weights.arrival: {{uniform: [50.0, 150.0]}}
samples: 2
evaluate: {{episodes: 1}}
""")
    assert tune_main([str(spec), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    doc = json.loads((out / "tune.json").read_text())
    assert len(doc["trials"]) == 2 and doc["max_reports"] == 2
    assert all(t["error"] is None and 1 <= t["reports"] <= 2 for t in doc["trials"])
    best = doc["best"]
    assert best["eval_return"] == max(t["eval_return"] for t in doc["trials"])
    assert best["config"]["train.q_lr"] in (1e-4, 3e-4) and 50.0 <= best["config"]["env.weights.arrival"] <= 150.0
    assert f"best: trial {best['trial_id']}" in printed
    for t in doc["trials"]:
        run = tmp_path / "tune" / "trials" / t["trial_id"]
        assert (run / "metrics.csv").is_file() and (run / "checkpoint.safetensors").is_file()
        env_cfg = json.loads((run / "env-config.json").read_text())
        assert env_cfg["env"] == "denv" and env_cfg["config"]["weights"]["arrival"] == t["config"]["env.weights.arrival"]


def test_finetune_fans_out_one_task_per_device_and_names_a_failing_one(tmp_path, local_ray):
    from dock.cluster.fanout import finetune_fanout
    from dock.finetune.device import FinetuneError
    from dock.station.store import Store

    db = tmp_path / "dock.sqlite"
    Store(db).close()  # an empty store: neither device is registered, so each task fails in its worker
    results = finetune_fanout(db, ["wc-a", "wc-b"], "local", steps=10, seed=1, out_dir=tmp_path / "ft", key=tmp_path / "k")
    assert [type(r) for r in results] == [FinetuneError, FinetuneError]
    assert str(results[0]).startswith("wc-a: ") and str(results[1]).startswith("wc-b: ")
    assert (tmp_path / "ft" / "finetune-wc-a.log").is_file()


def test_finetune_ray_address_needs_all(tmp_path, capsys):
    from dock.finetune.cli import main as finetune_main

    with pytest.raises(SystemExit) as exc:
        finetune_main(["--device", "wc-a", "--db", str(tmp_path / "d"), "--key", "k", "--ray-address", "local"])
    assert exc.value.code == 2 and "--ray-address fans out --all" in capsys.readouterr().err


def test_the_fleet_fanout_runs_locally_fills_the_labelled_patient_and_names_a_failing_device(tmp_path, monkeypatch):
    """``--all`` without Ray is the same fan-out (``run_jobs`` on a LocalExecutor): each task fills the device's
    simulated patient from its label (the one place that does) and a failing device does not stop the others."""
    from dock.cluster import fanout
    from dock.cluster.executor import LocalExecutor
    from dock.finetune.device import FinetuneError
    from dock.station.store import Store

    db = tmp_path / "dock.sqlite"
    with Store(db) as store:
        store.add_device("wc-a", b"s" * 32, "ward 3, patient resistance", [])
        store.add_device("wc-b", b"t" * 32, "no label", [])
    seen = {}

    def fake_finetune(store, device_id, **kw):
        seen[device_id] = kw["true_patient"]
        if device_id == "wc-b":
            raise FinetuneError(f"device {device_id!r} has not docked yet")
        return device_id.upper()

    monkeypatch.setattr(fanout, "finetune_device", fake_finetune)
    results = fanout.finetune_devices(db, ["wc-a", "wc-b"], LocalExecutor(), steps=1, seed=1, out_dir=tmp_path / "ft",
                                      key=tmp_path / "k", true_patient=None)
    assert results[0] == "WC-A" and isinstance(results[1], FinetuneError) and str(results[1]).startswith("wc-b: ")
    assert seen == {"wc-a": "resistance", "wc-b": None}
    assert (tmp_path / "ft" / "finetune-wc-b.log").is_file()  # the failing task's traceback
    fanout.finetune_devices(db, ["wc-a"], LocalExecutor(), steps=1, seed=1, out_dir=tmp_path / "ft", key=tmp_path / "k",
                            true_patient="fatigue")
    assert seen["wc-a"] == "fatigue"  # given explicitly: not replaced by the label's
