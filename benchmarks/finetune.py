"""Per-patient fine-tuning: the fine-tuned actor against the generic one, over several seeds.

Per seed s: the emulated wheelchair runs one session (5 repetitions, ``neurehab wheelchair --patient P --seed s``)
with the shipped KENV HSAC actor (``dock/artifacts/kenv-hsac-s1``, the generic actor: trained on the
``constant`` patient); its telemetry goes into a fresh dock store as an upload would; ``dock.finetune.device.finetune_device``
fits the patient, trains ``--steps`` steps from the generic actor (seed s, the defaults of
``dock.finetune.training.FinetuneConfig`` otherwise), gates the candidate against the generic actor on the FITTED
patient (``gate_episodes`` episodes, seeds 20 000 + i) and, if it passes, runs SPTTQ and queues the image. The
candidate is evaluated whatever the gate said ("finetuned"), and so is what the wheelchair would run next
("deployed": the candidate if the gate passed, else the generic actor). Both torch actors (deterministic, Leaky over all T time steps, as ``neurehab evaluate``) then run
``--episodes`` KENV episodes (seeds 10 000 + i) with the tuned-for patient P's TRUE profile and with each
generic patient. Per episode: the return; the strain Σ_t (E_pb + E_sf) (moving against a resisting patient
plus motor torque beyond τ_safe, KENV's two harm terms); and whether the wheelchair would have stopped it
(a cuff force above the safety supervisor's ``force_limit_n`` or a flexion longer than the exercise's
``repetition_timeout_s``: firmware_sim's defaults). Writes ``benchmarks/results/finetune.json``.

    nice -n 10 python benchmarks/finetune.py --seeds 1 2 3 --steps 1500 --episodes 3 --jobs 3
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import yaml  # noqa: E402

from dock.train.config import EVAL_SEED  # noqa: E402
from dock.finetune.device import finetune_device  # noqa: E402
from dock.finetune.training import FinetuneConfig  # noqa: E402
from envs.config import load_config, to_dict  # noqa: E402
from dock.train.run_folder import load_actor  # noqa: E402
from dock.train.snn import NeuronKind  # noqa: E402
from dock.station.store import Store  # noqa: E402
from envs.kinematic import KinematicEnv  # noqa: E402
from envs.patients import load_patient  # noqa: E402
from firmware_sim.config import ExerciseConfig, SafetyConfig  # noqa: E402
from benchmarks.record import add_results_argument, write_result  # noqa: E402

GENERIC = ROOT / "dock" / "artifacts" / "kenv-hsac-s1"
SHIPPED_IMAGE = ROOT / "firmware_sim" / "images" / "kenv-hsac-s1-sleaky-tau6.img"
PATIENTS = ("constant", "sinusoidal", "fatigue", "resistance")


def evaluate(actor, patient: str, episodes: int) -> dict[str, float]:
    """Mean return, strain and stop rate of ``actor`` on KENV with ``patient`` (module docstring)."""
    limit_n, timeout_s = SafetyConfig().force_limit_n, ExerciseConfig().repetition_timeout_s
    actor.set_neuron(NeuronKind.LEAKY)
    env = KinematicEnv(patient=load_patient(patient))
    returns, strains, stops = [], [], 0
    for ep in range(episodes):
        obs, _ = env.reset(seed=EVAL_SEED + ep)
        total = strain = 0.0
        stopped = False
        done = False
        while not done:
            with torch.no_grad():
                a = actor.deterministic(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))[0].numpy()
            obs, r, done, _, info = env.step(a)
            total += r
            strain += info["E_pb"] + info["E_sf"]
            stopped = stopped or max(info["force_top"], info["force_bottom"]) > limit_n or info["t"] > timeout_s
        returns.append(total)
        strains.append(strain)
        stops += stopped
    return {"return": float(np.mean(returns)), "return_std": float(np.std(returns)), "strain": float(np.mean(strains)),
            "stops": stops, "episodes": episodes}


def one_seed(seed: int, patient: str, steps: int, episodes: int, opt_episodes: int, repetitions: int, work: Path,
             generic: Path = GENERIC, config: FinetuneConfig | None = None) -> dict:
    work.mkdir(parents=True, exist_ok=True)
    chair = work / f"chair-{seed}"
    subprocess.run([sys.executable, "-m", "neurehab", "keygen", "--out", str(work / "dock.key"), "--force"],
                   check=True, capture_output=True, cwd=ROOT)
    image, boot = SHIPPED_IMAGE, []
    if generic.resolve() != GENERIC.resolve():  # the wheelchair runs the generic actor's own image (as the shipped one)
        image = work / "generic.img"
        subprocess.run([sys.executable, "-m", "neurehab", "export", str(generic), "--out", str(image), "--key",
                        str(work / "dock.key"), "--neuron", "sleaky", "--tau", "6"], check=True, capture_output=True, cwd=ROOT)
        boot = ["--image", str(image), "--trusted-key", str(work / "dock.key.pub")]
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "neurehab", "wheelchair", "--patient", patient, "--seed", str(seed),
                    "--repetitions", str(repetitions), "--state-dir", str(chair), "--quiet", *boot],
                   check=True, capture_output=True, cwd=ROOT)
    rows = [json.loads(ln) for ln in (chair / "telemetry.jsonl").read_text().splitlines() if ln.strip()]
    with Store(work / f"dock-{seed}.db", durable=False) as store:
        store.add_device("chair", b"k" * 32)
        store.store_telemetry("chair", store.begin_docking("chair", "benchmark"), rows)
        sha = hashlib.sha256(image.read_bytes()).hexdigest()
        store.update_status("chair", sha, "0.0.0+0", None, "none")
        t1 = time.perf_counter()
        res = finetune_device(store, "chair", steps=steps, seed=seed, out_dir=work / "runs", key=work / "dock.key",
                              actor_dir=generic, true_patient=patient, optimize_episodes=opt_episodes,
                              optimize_cutoffs=[6], config=config)
        t2 = time.perf_counter()
    generic_actor, _, _ = load_actor(generic)
    tuned, _, _ = load_actor(Path(res.run_dir))
    evals = {}
    for p in PATIENTS:
        g, t = evaluate(generic_actor, p, episodes), evaluate(tuned, p, episodes)
        evals[p] = {"generic": g, "finetuned": t, "deployed": t if res.accepted else g}
    return {"seed": seed, "rows": len(rows), "fit": res.fit, "fit_error": res.fit_error, "neuron": res.neuron,
            "tau": res.tau, "transitions_seeded": res.transitions_seeded, "session_s": round(t1 - t0, 1),
            "finetune_s": round(t2 - t1, 1), "gate": res.gate, "train": res.train, "eval": evals}


def _value(text: str) -> object:
    """A --set value: YAML, with '1e-5' read as the number (YAML 1.1 wants '1.0e-5')."""
    value = yaml.safe_load(text)
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def _shown(path: Path) -> str:
    path = path.resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--patient", default="resistance", help="the patient fine-tuned for (default resistance)")
    ap.add_argument("--steps", type=int, default=FinetuneConfig().steps)
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--optimize-episodes", type=int, default=1)
    ap.add_argument("--repetitions", type=int, default=3, help="repetitions of the uploaded session (default 3)")
    ap.add_argument("--jobs", type=int, default=1, help="seeds run at once, one process each (default 1)")
    ap.add_argument("--generic", type=Path, default=GENERIC, help=f"the generic actor's run (default {GENERIC.relative_to(ROOT)})")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="a FinetuneConfig field for this run (YAML value), e.g. --set policy_lr=1e-5")
    add_results_argument(ap, "finetune.json")
    ns = ap.parse_args()
    try:
        config = load_config(FinetuneConfig, {k: _value(v) for k, v in (kv.split("=", 1) for kv in ns.set)})
    except ValueError as exc:  # ConfigError, or a --set without '='
        ap.error(f"--set: {exc}")
    config = replace(config, steps=ns.steps)
    torch.set_num_threads(1)
    work = Path(tempfile.mkdtemp(prefix="neurehab-finetune-"))
    try:
        args = [(s, ns.patient, ns.steps, ns.episodes, ns.optimize_episodes, ns.repetitions, work / f"seed-{s}",
                 ns.generic.resolve(), config) for s in ns.seeds]
        with ProcessPoolExecutor(max(1, ns.jobs), initializer=torch.set_num_threads, initargs=(1,)) as pool:
            seeds = []
            for doc in pool.map(one_seed, *zip(*args)):
                seeds.append(doc)
                print(json.dumps({k: v for k, v in doc.items() if k not in ("fit", "train")}), flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    doc = {"patient": ns.patient, "steps": ns.steps, "episodes": ns.episodes, "optimize_episodes": ns.optimize_episodes,
           "repetitions": ns.repetitions, "jobs": ns.jobs, "generic_actor": _shown(ns.generic), "patients": list(PATIENTS),
           "config": to_dict(config), "seeds": seeds, "torch_threads": 1}
    write_result(ns.results, "benchmarks/finetune.py", doc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
