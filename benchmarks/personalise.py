"""Is the fine-tune's gain the patient's? Personalisation against a control arm, per patient, over seeds.

    python benchmarks/personalise.py --generic RUN_DIR [--patients constant sinusoidal fatigue resistance]
        [--draws 10] [--seeds 1 2 3] [--steps 2000] [--episodes 5] [--repetitions 3] [--jobs 2]
        [--results benchmarks/results/personalise.json]

A fine-tune's return on its patient mixes two gains: the patient's (training on who this patient is) and plain
continued training (any more SAC steps would give it). The control arm separates them. For each patient P —
the named profiles and ``--draws`` draws of the generic actor's training population (seeds 30000 + i,
:data:`dock.train.config.POPULATION_SEED`: patients neither training nor validation met) — and each seed s:

* **(a) generic**: the generic actor as it is;
* **(b) continued**: the generic actor continued for ``--steps`` SAC steps on its own population (its critics,
  the fine-tune's settings: :class:`dock.finetune.training.FinetuneConfig`), no uploaded data;
* **(c) fine-tuned**: the emulated wheelchair runs one session with the generic actor's image and patient P
  (``neurehab wheelchair --patient P --seed s --repetitions R``); its telemetry goes into a fresh dock store as
  an upload would; :func:`dock.finetune.device.finetune_device` fits the patient from it and trains the same number
  of steps with the fitted patient, seeded with the uploaded transitions (candidate evaluated whatever its gate
  said; the gate's verdict is recorded).

Each arm then runs ``--episodes`` deterministic episodes (seeds 10000 + i, as ``neurehab evaluate``) with P's
TRUE profile: the mean return and, on DENV, how many episodes reach θ* at the prescribed pace (:mod:`envs.pace`).
The figure that decides is **(c) − (b)** per patient, its mean and spread over seeds: personalisation is
claimed only where it is positive beyond the spread.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402
import yaml  # noqa: E402

import envs  # noqa: E402
from benchmarks.population import episodes_of  # noqa: E402
from benchmarks.record import add_results_argument, write_result  # noqa: E402
from dock.train.config import EVAL_SEED, POPULATION_SEED  # noqa: E402
from dock.train.evaluation import evaluation_policy  # noqa: E402
from dock.finetune.device import finetune_device  # noqa: E402
from dock.finetune.training import FinetuneConfig, train_candidate  # noqa: E402
from dock.train.run_folder import actor_from_run, load_actor, read_run_config  # noqa: E402
from dock.station.store import Store  # noqa: E402
from envs.config import to_dict  # noqa: E402
from envs.population import load_patients  # noqa: E402


def evaluate_arm(actor: Any, env_id: str, patient: str, episodes: int) -> dict[str, Any]:
    """Mean return (and on DENV episodes at the pace) of ``actor`` on ``patient``, seeds EVAL_SEED + i
    (:func:`benchmarks.population.episodes_of`: the one episode loop of the patient benchmarks)."""
    eps = episodes_of(env_id, patient, evaluation_policy(actor), [EVAL_SEED + ep for ep in range(episodes)])
    returns = [e["return"] for e in eps]
    out: dict[str, Any] = {"return": statistics.fmean(returns), "returns": returns}
    if env_id == envs.DYNAMIC_ID:
        out["at_pace"] = sum(e["at_pace"] for e in eps)
    return out


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "neurehab", *args], capture_output=True, text=True, cwd=ROOT)


def one(patient_name: str, patient_file: str, seed: int, generic: Path, steps: int, episodes: int, repetitions: int,
        work: Path) -> dict[str, Any]:
    """The three arms for one patient and seed (module docstring)."""
    torch.set_num_threads(1)
    work.mkdir(parents=True, exist_ok=True)
    meta = read_run_config(generic)
    env_id = envs.resolve_env_id(meta["env"])
    population = str((meta.get("train") or {}).get("patient") or "constant")
    key = work / "dock.key"
    for args in (("keygen", "--out", str(key), "--force"),
                 ("export", str(generic), "--out", str(work / "generic.img"), "--key", str(key), "--neuron", "sleaky",
                  "--tau", "6")):
        done = _cli(*args)
        if done.returncode != 0:
            raise RuntimeError(f"neurehab {args[0]} failed: {done.stderr.strip()}")
    chair = work / "chair"
    session = _cli("wheelchair", "--patient", patient_file, "--seed", str(seed), "--repetitions", str(repetitions),
                   "--state-dir", str(chair), "--quiet", "--image", str(work / "generic.img"), "--trusted-key", f"{key}.pub")
    log = chair / "telemetry.jsonl"
    if not log.is_file():
        raise RuntimeError(f"the wheelchair session wrote no telemetry (exit {session.returncode}): {session.stderr.strip()[-300:]}")
    rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    cfg = replace(FinetuneConfig(), steps=steps)
    run = actor_from_run(generic)
    with Store(work / "dock.db", durable=False) as store:
        store.add_device("chair", b"k" * 32)
        store.store_telemetry("chair", store.begin_docking("chair", "benchmark"), rows)
        sha = hashlib.sha256((work / "generic.img").read_bytes()).hexdigest()
        store.update_status("chair", sha, "0.0.0+0", None, "none")
        tuned = finetune_device(store, "chair", steps=steps, seed=seed, out_dir=work / "runs", key=key, actor_dir=generic,
                                true_patient=patient_file, optimize_episodes=1, optimize_cutoffs=[6],
                                optimize_max_steps=50, config=cfg)
    continued, _, _ = train_candidate(yaml.safe_load(run.run_config), run.weights, population, [], cfg, seed,
                                      work / "continued", critics=run.critics)
    generic_actor, _, _ = load_actor(generic)
    tuned_actor, _, _ = load_actor(Path(tuned.run_dir))
    arms = {"generic": evaluate_arm(generic_actor, env_id, patient_file, episodes),
            "continued": evaluate_arm(continued.actor.eval(), env_id, patient_file, episodes),
            "finetuned": evaluate_arm(tuned_actor, env_id, patient_file, episodes)}
    return {"patient": patient_name, "seed": seed, "rows": len(rows), "session_exit": session.returncode,
            "fit": tuned.fit["profile"], "fit_error": tuned.fit_error, "gate": tuned.gate, "arms": arms,
            "gain": arms["finetuned"]["return"] - arms["continued"]["return"]}


def patient_files(names: list[str], draws: int, population: str, folder: Path) -> list[tuple[str, str]]:
    """(label, YAML path) for each named profile and each held-out population draw (its profile written out)."""
    from envs.patients import PATIENT_DIR

    out = [(n, str(PATIENT_DIR / f"{n}.yaml")) for n in names]
    if draws:
        pop = load_patients(population)
        if not hasattr(pop, "draw"):
            raise SystemExit(f"personalise: the generic actor's patient {population!r} is not a population: use --draws 0")
        import numpy as np

        folder.mkdir(parents=True, exist_ok=True)
        for i in range(draws):
            profile, _ = pop.draw(np.random.default_rng(POPULATION_SEED + i))
            path = folder / f"draw-{i}.yaml"
            path.write_text(yaml.safe_dump(to_dict(profile), sort_keys=False))
            out.append((f"draw-{i} ({profile.kind.value})", str(path)))
    return out


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per patient: each arm's mean return over seeds and (c) − (b) with its spread."""
    out = []
    for name in dict.fromkeys(r["patient"] for r in rows):
        mine = [r for r in rows if r["patient"] == name]
        gains = [r["gain"] for r in mine]
        cell: dict[str, Any] = {"patient": name, "seeds": len(mine),
                                "gain_mean": statistics.fmean(gains), "gain_std": statistics.pstdev(gains)}
        for arm in ("generic", "continued", "finetuned"):
            cell[arm] = statistics.fmean(r["arms"][arm]["return"] for r in mine)
            if "at_pace" in mine[0]["arms"][arm]:
                cell[f"{arm}_at_pace"] = sum(r["arms"][arm]["at_pace"] for r in mine)
        cell["episodes"] = sum(len(r["arms"]["generic"]["returns"]) for r in mine)
        cell["personalised"] = cell["gain_mean"] > cell["gain_std"] and cell["gain_mean"] > 0
        cell["gate_accepted"] = sum(bool(r["gate"]["accepted"]) for r in mine)
        out.append(cell)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generic", type=Path, required=True, help="the generic actor's run directory (KENV or DENV, spiking)")
    ap.add_argument("--patients", nargs="*", default=["constant", "sinusoidal", "fatigue", "resistance"],
                    help="named profiles (default the four shipped)")
    ap.add_argument("--draws", type=int, default=10, help="held-out draws of the generic actor's population (default 10)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--steps", type=int, default=2000, help="SAC steps of arms (b) and (c) (default 2000)")
    ap.add_argument("--episodes", type=int, default=5, help="evaluation episodes per arm (default 5)")
    ap.add_argument("--repetitions", type=int, default=3, help="repetitions of the uploaded session (default 3)")
    ap.add_argument("--jobs", type=int, default=1, help="patients × seeds run at once, one process each (default 1)")
    add_results_argument(ap, "personalise.json")
    ns = ap.parse_args(argv)
    if min(ns.steps, ns.episodes, ns.repetitions, ns.jobs) < 1 or ns.draws < 0:
        ap.error("--steps, --episodes, --repetitions and --jobs must be at least 1, --draws at least 0")
    generic = ns.generic.resolve()
    population = str((read_run_config(generic).get("train") or {}).get("patient") or "constant")
    work = Path(tempfile.mkdtemp(prefix="neurehab-personalise-"))
    rows: list[dict[str, Any]] = []
    try:
        patients = patient_files(ns.patients, ns.draws, population, work / "patients")
        tasks = [(label, path, s, generic, ns.steps, ns.episodes, ns.repetitions, work / f"{i}-s{s}")
                 for i, (label, path) in enumerate(patients) for s in ns.seeds]
        with ProcessPoolExecutor(ns.jobs) as pool:
            for row in pool.map(one, *zip(*tasks)):
                rows.append(row)
                print(json.dumps({k: row[k] for k in ("patient", "seed", "gain")}), flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    shown = str(generic.relative_to(ROOT)) if generic.is_relative_to(ROOT) else str(generic)
    doc = {"generic_actor": shown, "env": read_run_config(generic)["env"], "population": population, "steps": ns.steps,
           "episodes": ns.episodes, "repetitions": ns.repetitions, "seeds": ns.seeds, "draws": ns.draws,
           "patients": summarise(rows), "runs": rows}
    write_result(ns.results, "benchmarks/personalise.py", doc, argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
