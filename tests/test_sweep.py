"""Sweep and search specs, the job model and the fan-out without Ray: one-line errors, ``--local`` sweeps that
skip, resume and report a failing run, the training hook, and Ray missing (exit 2, which extra)."""

from __future__ import annotations

import csv
import json
import math
import sys

import pytest

from dock.cli import train_main
from dock.cluster.cli import sweep_main, tune_main
from dock.cluster.executor import LocalExecutor, Task, run_jobs
from dock.cluster.spec import Distribution, SpecError, load_sweep_spec, load_tune_spec


def write_spec(tmp_path, text: str, name: str = "spec.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def sweep_text(out, seeds="[1]", extra="", steps=400) -> str:
    return f"""version: 1
name: t
out: {out}
grid: {{env: [denv], algo: [hsac], seed: {seeds}, config: [smoke]}}
train: {{total_steps: {steps}}}
evaluate: {{episodes: 1}}
optimize: {{enabled: false}}
{extra}"""


def metrics(run):
    with (run / "metrics.csv").open() as fh:
        return [{k: v for k, v in r.items() if k not in ("steps_per_s", "wall_s")} for r in csv.DictReader(fh)]


# -- specs ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("body, needle", [
    ("version: 1\nname: t\nout: o\ngrids: {}\n", "unknown key 'grids'"),
    ("version: 2\nname: t\nout: o\ngrid: {}\n", "version must be 1"),
    ("version: 1\nname: t\nout: o\ngrid: {env: [denv], algo: [hsac], seed: [1], seeds: [2]}\n", "unknown grid key 'seeds'"),
    ("version: 1\nname: t\nout: o\ngrid: {env: [denv], algo: [bsac], seed: [1]}\n", "algo 'bsac' is not one of"),
    ("version: 1\nname: t\nout: o\ngrid: {env: [nope-v9], algo: [hsac], seed: [1]}\n", "env 'nope-v9'"),
    ("version: 1\nname: t\nout: o\ngrid: {env: [denv], algo: [hsac], seed: [1]}\ntrain: {total_step: 5}\n", "train.total_step"),
    ("version: 1\nname: t\nout: o\ngrid: {env: [denv], algo: [hsac], seed: [1], train.hiden: [[8]]}\n", "grid.train.hiden"),
    ("version: 1\nname: t\nout: o\ngrid: {env: [denv], algo: [hsac], seed: [1]}\ntrain: {gamma: 2.0}\n", "'gamma' = 2.0"),
    ("version: 1\nname: t\nout: o\ngrid: {env: [denv], algo: [hsac], seed: [1]}\nresources: {cpu: 2}\n", "resources.cpu"),
    ("version: 1\nname: t\nout: o\ngrid: {env: [denv], algo: [hsac], seed: [1, 1]}\n", "twice"),
    ("version: 1\nname: t\nout: o\ngrid: [{env: [denv], algo: [hsac], seed: [1]}, {env: [denv], algo: [hsac], seed: [1]}]\n", "twice"),
    ("version: 1\nname: t\nout: o\ngrid: [{env: [denv], algo: [hsac], seed: [1]}, [denv]]\n", "or a list of such mappings"),
])
def test_a_bad_sweep_spec_is_one_line_naming_the_key(tmp_path, capsys, body, needle):
    path = write_spec(tmp_path, body)
    with pytest.raises(SpecError, match="spec"):
        load_sweep_spec(path)
    assert sweep_main([str(path), "--local"]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1 and str(path) in err


@pytest.mark.parametrize("search, needle", [
    ("train.policy_lr: {loguniform: [0.0, 1.0e-3]}", "loguniform needs 0 < low"),
    ("train.batch_size: {uniform: [16, 64]}", "integer field"),
    ("train.polcy_lr: {choice: [1.0e-4]}", "unknown search key 'train.polcy_lr'"),
    ("env.weights.progres: {uniform: [1.0, 2.0]}", "has no field 'progres'"),
    ("env.weights: {uniform: [1.0, 2.0]}", "names a group of fields"),
    ("env.weights.progress: {normal: [1.0, 2.0]}", "'normal' is not one of"),
    ("env.weights.progress: {uniform: [1.0, 2.0e+9]}", "outside the field's range"),
    ("q_lr: {choice: [1.0e-4]}", "must be train.FIELD or env.FIELD"),
])
def test_a_bad_search_spec_is_one_line_naming_the_key(tmp_path, capsys, search, needle):
    path = write_spec(tmp_path, f"version: 1\nname: s\nout: o\nenv: kenv\nconfig: smoke\nsearch:\n  {search}\n")
    assert tune_main([str(path)]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1


def test_a_sweep_grid_expands_in_order_with_training_fields(tmp_path):
    path = write_spec(tmp_path, f"""version: 1
name: g
out: {tmp_path / 'out'}
grid: {{env: [denv, kenv], algo: [hsac, asac], seed: [1, 2], config: [smoke], train.hidden: [[8, 8], [16]]}}
train: {{total_steps: 50}}
optimize: {{episodes: 3}}
resources: {{cpus: 2, memory_gb: 1.5}}
""")
    spec = load_sweep_spec(path)
    assert len(spec.jobs) == 2 * 2 * 2 * 2
    first = spec.jobs[0]
    assert first.key == "denv-hsac-smoke-hidden8x8-s1" and first.run_dir == tmp_path / "out" / first.key
    assert first.overrides == {"total_steps": 50, "hidden": [8, 8]} and first.cpus == 2
    assert first.train_config().hidden == (8, 8) and first.train_config().total_steps == 50
    assert [j.seed for j in spec.jobs[:2]] == [1, 2]
    # ASAC has no spiking actor: the optimiser step is left out for it
    assert first.optimize is not None and first.optimize.episodes == 3
    assert all(j.optimize is None for j in spec.jobs if j.algo == "asac")


def test_a_list_of_grids_is_their_union_so_each_algorithm_can_have_its_own_config(tmp_path):
    path = write_spec(tmp_path, f"""version: 1
name: g
out: {tmp_path / 'out'}
grid:
  - {{env: [denv], algo: [hsac], seed: [1, 2], config: [denv-rate]}}
  - {{env: [denv], algo: [asac], seed: [1], config: [denv]}}
""")
    jobs = load_sweep_spec(path).jobs
    assert [j.key for j in jobs] == ["denv-hsac-denv-rate-s1", "denv-hsac-denv-rate-s2", "denv-asac-denv-s1"]
    assert jobs[0].train_config().readout.value == "rate" and jobs[2].train_config().readout.value == "last"


def test_a_search_spec_parses_its_fields_and_counts_reports(tmp_path):
    path = write_spec(tmp_path, """version: 1
name: s
out: o
env: denv
config: smoke
train: {total_steps: 450, checkpoint_every: 100}
search:
  train.q_lr: {choice: [1.0e-4, 3.0e-4]}
  env.weights.arrival: {uniform: [10.0, 200.0]}
  train.batch_size: {randint: [16, 64]}
""")
    spec = load_tune_spec(path)
    assert [(f.key, f.distribution) for f in spec.search] == [
        ("train.q_lr", Distribution.CHOICE), ("env.weights.arrival", Distribution.UNIFORM),
        ("train.batch_size", Distribution.RANDINT)]
    assert spec.reports == 5  # checkpoints at 100..400 and the report at the end (450)


def test_split_config_nests_env_fields():
    from dock.cluster.tune import split_config

    train, env = split_config({"train.q_lr": 1e-4, "env.weights.progress": 3.0, "env.patient": "constant"})
    assert train == {"q_lr": 1e-4}
    assert env == {"weights": {"progress": 3.0}, "patient": "constant"}


# -- the fan-out ----------------------------------------------------------------------------------------------
def test_run_jobs_reports_a_failing_task_with_its_log_and_runs_the_others(tmp_path, capsys):
    log = tmp_path / "b.log"
    tasks = [Task("a", math.sqrt, (4.0,)), Task("b", math.sqrt, (-1.0,), log=log), Task("c", math.sqrt, (9.0,))]
    out = run_jobs(tasks, LocalExecutor(), progress=False)
    assert [o.key for o in out] == ["a", "b", "c"]
    assert [o.value for o in out] == [2.0, None, 3.0]
    assert out[1].error == "ValueError: math domain error" and "Traceback" in log.read_text()
    err = capsys.readouterr().err
    assert f"[2/3] FAILED b: ValueError: math domain error (log: {log})" in err
    assert "[3/3] done c" in err


# -- sweeps without Ray -----------------------------------------------------------------------------------------
def test_a_local_sweep_matches_neurehab_train_reports_a_failing_run_and_skips_finished_ones(tmp_path, capsys):
    out = tmp_path / "out"
    path = write_spec(tmp_path, sweep_text(out, "[1, 2]"))
    # seed 2's folder already holds another run: that job fails with its log, seed 1 still trains
    assert train_main(["--env", "denv", "--algo", "hsac", "--config", "smoke", "--seed", "7", "--steps", "50",
                       "--out", str(out / "denv-hsac-smoke-s2"), "--no-progress"]) == 0
    capsys.readouterr()
    assert sweep_main([str(path), "--local", "--no-progress"]) == 1
    captured = capsys.readouterr()
    log = out / "denv-hsac-smoke-s2" / "job.log"
    assert "FAILED denv-hsac-smoke-s2: " in captured.err and f"(log: {log})" in captured.err
    assert "holds another run (seed 7" in log.read_text()
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["counts"] == {"done": 1, "skipped": 0, "failed": 1} and doc["executor"] == "local"
    ok, bad = doc["runs"]
    assert ok["status"] == "done" and ok["eval"]["episodes"] == 1 and ok["train"]["trained"] == "new"
    assert bad["status"] == "failed" and bad["stage"] == "train" and bad["log"] == str(log)
    assert "| denv-hsac-smoke-s1 | done |" in captured.out and "failed at train" in captured.out

    # the same run by hand: the same actor, byte for byte, and the same metrics
    hand = tmp_path / "hand"
    assert train_main(["--env", "denv", "--algo", "hsac", "--config", "smoke", "--seed", "1", "--steps", "400",
                       "--out", str(hand), "--no-progress"]) == 0
    run = out / "denv-hsac-smoke-s1"
    assert (run / "actor.safetensors").read_bytes() == (hand / "actor.safetensors").read_bytes()
    assert metrics(run) == metrics(hand) and metrics(run)
    assert json.loads((run / "eval.json").read_text())["episodes"] == 1

    # re-running skips the finished run and fails the conflicting one again; nothing is retrained
    before = (run / "actor.safetensors").stat().st_mtime_ns
    capsys.readouterr()
    assert sweep_main([str(path), "--local", "--no-progress"]) == 1
    doc = json.loads((out / "sweep.json").read_text())
    assert [r["status"] for r in doc["runs"]] == ["skipped", "failed"]
    assert (run / "actor.safetensors").stat().st_mtime_ns == before


def test_a_sweep_resumes_an_interrupted_run_exactly(tmp_path, capsys):
    from dock.train.config import Algo, load_train_config
    from dock.train.sac import Trainer

    out = tmp_path / "out"
    text = sweep_text(out, "[3]", "optimize: {enabled: true, episodes: 1, max_steps: 10, cutoffs: [2]}\n", steps=500)
    path = write_spec(tmp_path, text.replace("optimize: {enabled: false}\n", "").replace(
        "train: {total_steps: 500}", "train: {total_steps: 500, checkpoint_every: 100}"))
    run = out / "denv-hsac-smoke-s3"
    # a run killed after its step-200 checkpoint: the checkpoint is there, the final actor is not
    cfg = load_train_config("smoke", total_steps=500, checkpoint_every=100)
    Trainer.create(run, "denv", Algo.HSAC, cfg, 3, "cpu").train(progress=False, stop_at=200)
    (run / "actor.safetensors").unlink()
    assert sweep_main([str(path), "--local", "--no-progress"]) == 0
    rec = json.loads((out / "sweep.json").read_text())["runs"][0]
    assert rec["train"]["trained"] == "resumed" and rec["train"]["resumed_from"] == 200
    assert rec["optimize"]["tau"] in (2, 4) and (run / "spttq" / "choice.json").is_file()
    hand = tmp_path / "hand"
    # checkpoints do not change a run: the hand-made one checkpoints at smoke's 200 steps
    assert train_main(["--env", "denv", "--algo", "hsac", "--config", "smoke", "--seed", "3", "--steps", "500",
                       "--out", str(hand), "--no-progress"]) == 0
    assert (run / "actor.safetensors").read_bytes() == (hand / "actor.safetensors").read_bytes()
    assert metrics(run) == metrics(hand) and metrics(run)  # the first episode spans the interruption


def test_the_checkpoint_hook_runs_at_each_checkpoint_and_leaves_the_run_unchanged(tmp_path):
    import gymnasium as gym

    import envs
    from dock.cluster.tune import evaluate_snapshot
    from dock.train.config import Algo, load_train_config
    from dock.train.sac import Trainer

    cfg = load_train_config("smoke", total_steps=200, checkpoint_every=100)
    plain = Trainer.create(tmp_path / "plain", "denv", Algo.HSAC, cfg, 5, "cpu")
    plain.train(progress=False)
    hooked = Trainer.create(tmp_path / "hooked", "denv", Algo.HSAC, cfg, 5, "cpu")
    env = gym.make(envs.resolve_env_id("denv"))
    seen = []
    hooked.train(progress=False, on_checkpoint=lambda tr: seen.append((tr.global_step, evaluate_snapshot(tr, env, 1)["mean_return"])))
    assert [s for s, _ in seen] == [100, 200] and all(math.isfinite(r) for _, r in seen)
    a, b = (tmp_path / "plain" / "actor.safetensors"), (tmp_path / "hooked" / "actor.safetensors")
    assert a.read_bytes() == b.read_bytes()


def test_without_ray_the_commands_name_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray → ImportError, as without the extra
    sweep = write_spec(tmp_path, sweep_text(tmp_path / "o"))
    assert sweep_main([str(sweep), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "pip install 'neurehab[cluster]'" in err and "--local" in err
    search = write_spec(tmp_path, "version: 1\nname: s\nout: o\nenv: kenv\nconfig: smoke\n"
                        "search: {train.q_lr: {choice: [1.0e-4]}}\n", "search.yaml")
    assert tune_main([str(search)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "pip install 'neurehab[cluster]'" in err


def test_local_refuses_ray_options(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        sweep_main([str(tmp_path / "x.yaml"), "--local", "--ray-address", "auto"])
    assert exc.value.code == 2 and "--local runs without Ray" in capsys.readouterr().err


def test_the_report_runs_the_pace_table_over_the_grids_denv_runs_only(monkeypatch, tmp_path):
    import subprocess

    from dock.cluster import sweep

    spec = load_sweep_spec(sweep.Path(__file__).resolve().parents[1] / "dock" / "configs" / "sweeps" / "denv-pace.yaml")
    assert spec.report.denv_pace.endswith("denv_pace.json") and spec.report.sb3_seeds == (1, 2, 3, 4, 5)
    from dock.train.config import load_train_config

    # SB3 trains as many steps as the grid's runs: the table sets them side by side
    assert {load_train_config(j.config, **j.overrides).total_steps for j in spec.jobs} == {spec.report.sb3_steps}
    assert len(spec.jobs) == 10 and {j.run_dir.name for j in spec.jobs} >= {"denv-hsac-denv-rate-s1", "denv-asac-denv-s5"}
    # the spiking actors decode spike rates (the readout that keeps their torque steps small); ASAC has none
    assert {j.train_config().readout.value for j in spec.jobs if j.algo == "hsac"} == {"rate"}
    calls: list[list[str]] = []
    monkeypatch.setattr(subprocess, "run", lambda argv, check: calls.append(argv) or subprocess.CompletedProcess(argv, 0))
    runs = [{"run_dir": "runs/denv-hsac-cpu-s1", "env": "denv", "status": "done"},
            {"run_dir": "runs/kenv-hsac-cpu-s1", "env": "kenv", "status": "done"},
            {"run_dir": "runs/denv-asac-cpu-s2", "env": "denv", "status": "failed"}]
    assert sweep.run_report(spec, runs) == 0
    (argv,) = calls
    assert argv[1].endswith("denv_pace.py") and argv[2:3] == ["runs/denv-hsac-cpu-s1"]
    assert "runs/kenv-hsac-cpu-s1" not in argv and "runs/denv-asac-cpu-s2" not in argv
    assert argv[argv.index("--sb3-seeds") + 1:argv.index("--sb3-steps")] == ["1", "2", "3", "4", "5"]
    assert argv[argv.index("--sb3-steps") + 1] == str(spec.report.sb3_steps)
    # our runs' actors are chosen on validation episodes, so SB3's are too
    assert all(j.select is not None and j.select.every == 10_000 and j.select.pace for j in spec.jobs)
    assert {"--sb3-select", "--sb3-select-pace"} <= set(argv) and argv[argv.index("--sb3-keep-every") + 1] == "10000"
    assert argv[argv.index("--sb3-select-episodes") + 1] == str(spec.jobs[0].select.episodes)  # on as many episodes


def test_a_sweep_with_select_makes_the_best_kept_actor_the_runs_actor(tmp_path, capsys):
    from dock.train.layout import SELECTION_FILE, history_path

    out = tmp_path / "out"
    path = write_spec(tmp_path, sweep_text(out, extra="select: {enabled: true, every: 200, episodes: 1}\n"))
    assert sweep_main([str(path), "--local", "--no-progress"]) == 0
    (rec,) = json.loads((out / "sweep.json").read_text())["runs"]
    run = out / "denv-hsac-smoke-s1"
    doc = json.loads((run / SELECTION_FILE).read_text())
    assert rec["select"] == {"selected_step": doc["selected_step"], "final_step": 400}
    assert [c["step"] for c in doc["candidates"]] == [200, 400] and doc["every"] == 200
    assert (run / "actor.safetensors").read_bytes() == history_path(run, doc["selected_step"]).read_bytes()


def test_a_run_trained_before_a_config_key_existed_is_the_same_run_at_that_keys_default(tmp_path):
    """ASAC runs trained before ``readout`` existed lack the key: they count as ``readout: last``, its default."""
    import yaml

    from dock.cluster.jobs import JobError, _check_same_run, identity

    path = write_spec(tmp_path, f"version: 1\nname: g\nout: {tmp_path / 'out'}\n"
                                "grid: {env: [denv], algo: [asac], seed: [1], config: [denv]}\n")
    job = load_sweep_spec(path).jobs[0]
    job.run_dir.mkdir(parents=True)
    old = identity(job)
    del old["train"]["readout"]
    (job.run_dir / "config.yaml").write_text(yaml.safe_dump(old))
    _check_same_run(job)  # the same run: no error
    old["train"]["readout"] = "rate"
    (job.run_dir / "config.yaml").write_text(yaml.safe_dump(old))
    with pytest.raises(JobError, match="train.readout = 'rate', the spec wants 'last'"):
        _check_same_run(job)
