"""Per-patient fine-tuning, the dock's half of the closed loop: telemetry in, a signed image queued out.

:func:`finetune_device` (``neurehab dock finetune --device ID``) for one wheelchair:

1. **The actor.** The device's active image (the sha256 it reported at its last docking) names the torch actor
   in the store's ``actors`` table: the run's ``config.yaml`` and ``actor.safetensors`` bytes (an image's int8
   weights cannot be trained). The store keeps the weights, not a path to a run directory, so a fine-tune works
   on any dock sharing the database (PostgreSQL) and after the run directory is gone. An image flashed with
   ``neurehab dock flash … --actor RUN_DIR`` has its actor recorded; for any other (the wheelchair's factory
   image) pass ``--actor RUN_DIR`` once. KENV and DENV spiking actors (hsac, ssac) are fine-tuned, each with
   its env's own reconstruction (:func:`env_support`).
2. **The patient.** :mod:`dock.finetune.patient_fit` reconstructs τ_p = r·F_net − τ_pg at every uploaded record and fits
   a profile of :mod:`envs.patients`; with ``true_patient`` (a simulated patient's profile) the fit error
   against it is reported.
3. **Training** (:mod:`dock.finetune.training`, :class:`~dock.finetune.training.FinetuneConfig`) continues SAC from
   the actor in its env (KENV or DENV) with the fitted patient, conservatively: the replay buffer seeded with the
   uploaded transitions (s = record k's observation, a = its action, s′ = record k+1's, r = the env's own reward
   for what the telemetry shows: :func:`uploaded_transitions` on KENV, :func:`dynamic_transitions` on DENV), learning from the first step; the actor's own critics
   continued where the store has them (``actors.critics``: the run's ``critics.safetensors``), else new ones
   learned conservatively (:mod:`dock.finetune.training` says which settings each case trains with and why);
   α fixed at the value the actor's own run ended with. The fine-tuned actor's critics are stored with it, so
   the next fine-tune continues them too.
4. **The gate.** The candidate and the current actor run the same few episodes with the fitted patient (the
   dock does not know the true one); the candidate goes on only if its mean return is at least the current
   actor's (``force``: regardless). Otherwise the fine-tune is recorded with no job (its telemetry counts as
   used) and the device keeps its actor: "kept the current actor: fine-tuned return X < current Y".
5. **SPTTQ** (:func:`dock.spttq.sweep.run_sweep`, ``optimize_episodes`` episodes per cut-off, the smallest rule)
   picks τ and the neuron; the actor is exported int8 and signed with the dock's key, one build above the
   highest version the device has run or been sent (the wheelchair refuses older ones), stored with its actor
   (parent: the image it was tuned from) and queued for the next docking; the ``finetunes`` row records the
   telemetry used (up to which docking), so ``--all`` picks only devices with telemetry stored since.

Files go to ``out_dir/DEVICE-ftN/`` (a training run directory: ``neurehab evaluate`` reads it) with
``patient.yaml`` (the fitted profile, loadable by ``envs.patients.load_patient``), ``finetune.json`` and the
image ``DEVICE-ftN.img``.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
import torch
import yaml

from dock.finetune.patient_fit import (FitError, PatientFit, Repetition, dynamic_repetitions, fit_patient, predicted_torque,
                                       profile_error, repetitions)
from dock.finetune.training import FinetuneConfig, GateResult, gate, train_candidate
from dock.image.export import actor_to_spec, calibration_observations
from dock.spttq.optimise import OptimiseOptions, optimise
from dock.station.flash import queue_image
from dock.station.store import ActorRecord, Device, Store
from dock.train.config import Algo
from dock.train.layout import ACTOR_FILE, CHECKPOINT_FILE, FINETUNE_FILE
from dock.train.run_folder import RunActor, actor_from_run, critics_bytes, read_run_config
from dock.train.strict_json import json_safe
from envs import DYNAMIC_ID as DENV_ID
from envs import KINEMATIC_ID as KENV_ID
from envs import resolve_env_id
from envs.config import to_dict, validate
from envs.dynamic import DynamicConfig
from envs.kinematic import KinematicConfig, KinematicEnv
from envs.replay import DynamicPricer
from neuromorphic_coproc.image import (IMAGE_METADATA_ALGO, IMAGE_METADATA_DEVICE, IMAGE_METADATA_ENV, IMAGE_METADATA_PATIENT,
                                        IMAGE_METADATA_RUN, ImageVersion, build_image)
from neuromorphic_coproc.keys import SigningKey, key_id_hex
from neuromorphic_coproc.network import NeuronKind, SpikingActorSpec
from neuromorphic_coproc.quant import Quantisation
from envs.patients import PatientProfile, load_patient, shipped_profiles

#: Uploaded records read for one fine-tune (the newest; the replay buffer holds the transitions made of them).
MAX_ROWS = 30_000


class FinetuneError(ValueError):
    """A device cannot be fine-tuned (unknown, never docked, no actor for its image, no usable telemetry)."""


@dataclass(frozen=True)
class FinetuneResult:
    """What one fine-tune used and produced (JSON-ready with :meth:`as_dict`)."""

    device_id: str
    finetune_id: int
    from_sha256: str
    to_sha256: str
    version: str
    job_id: int | None
    run_dir: str
    image: str
    rows_used: int
    transitions_seeded: int
    upto_docking_id: int
    steps: int
    seed: int
    fit: dict[str, Any]
    fit_error: dict[str, float] | None
    neuron: str
    tau: int
    train: dict[str, Any]
    gate: dict[str, Any]

    @property
    def accepted(self) -> bool:
        """Whether the image was queued (the gate passed or was forced)."""
        return bool(self.gate["accepted"])

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


# ------------------------------------------------------------------------------------------------ transitions
class _ReplayedPatient:
    """A stand-in for the env's patient that returns the reconstructed torques in order, so KENV's own step
    computes the reward of what the wheelchair did (no second copy of the reward's formulas)."""

    def __init__(self, torques: list[float]) -> None:
        self.torques = torques
        self.i = 0

    def new_session(self, asked: object, seeded: bool) -> bool:
        return True

    def start_repetition(self, rng: Any, new_session: bool, elapsed_s: float) -> None:
        pass

    def describe(self) -> dict[str, object]:
        return {"kind": "replayed"}

    def torque(self, t: float, theta: float, omega: float) -> float:
        value = self.torques[self.i]
        self.i += 1
        return value


def uploaded_transitions(reps: list[Repetition], fit: PatientFit, cfg: KinematicConfig | None = None
                         ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, float, bool]]:
    """``(s, s′, a, r, terminated)`` for every step the telemetry shows (module docstring).

    Step k of a repetition goes from record k to record k+1 with the delay record k commanded; its reward is
    KENV's for the patient torque reconstructed at record k+1. The last step of a repetition that reached the
    target (750 records) has no record after it: it is kept as the terminal transition (s′ = s, unused by the
    target), with the fitted patient's torque at that instant; a repetition that stopped short loses its last step.
    """
    cfg = cfg or KinematicConfig()
    env = KinematicEnv(replace(cfg, force_noise_n=0.0))
    lo, hi = float(env.action_space.low[0]), float(env.action_space.high[0])
    out: list[tuple[np.ndarray, np.ndarray, np.ndarray, float, bool]] = []
    for i, r in enumerate(reps):
        n = r.steps
        complete = n == env.steps
        torques = [float(x) for x in r.tau_p]
        if complete:
            t_end = float(r.delay_s.sum())
            torques.append(predicted_torque(fit, i, t_end, r.session_s, env.steps * env.step_rad,
                                            env.step_rad / float(r.delay_s[-1])))
        env.patient = _ReplayedPatient(torques)
        env.reset(seed=0)
        for k in range(n if complete else n - 1):
            _, reward, terminated, _, _ = env.step(np.array([r.delay_s[k] * 1000.0]))
            last = k == n - 1
            out.append((r.obs[k], r.obs[k] if last else r.obs[k + 1], np.clip(r.action[k], lo, hi).astype(np.float32),
                        float(reward), bool(terminated)))
    return out


def dynamic_transitions(reps: list[Repetition], cfg: DynamicConfig | None = None
                        ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, float, bool]]:
    """``(s, s′, a, r, terminated)`` for every step of uploaded DENV telemetry.

    Step k of a repetition goes from record k to record k+1 under record k's torque; its reward is DENV's own
    for that torque from the state record k shows (:class:`envs.replay.DynamicPricer`, which also says which
    steps may end the episode: only a repetition's last, and that one only where DENV's step from it does).
    """
    pricer = DynamicPricer(cfg)
    out: list[tuple[np.ndarray, np.ndarray, np.ndarray, float, bool]] = []
    for r in reps:
        for step in pricer.price(r.obs, r.action):
            k, last = step.index, step.index == r.steps - 1
            out.append((r.obs[k], r.obs[k] if last else r.obs[k + 1], pricer.clipped(r.action[k]), step.reward,
                        step.terminated))
    return out


#: What a fine-tune needs of each env it supports: its config, the telemetry's repetitions and transitions.
class EnvSupport(NamedTuple):
    env_id: str
    config: Any
    repetitions: Any
    transitions: Any


def env_support(env_id: str) -> EnvSupport | None:
    """The fine-tune's reconstruction for ``env_id`` (KENV or DENV), or ``None`` for an env it cannot fine-tune."""
    if env_id == KENV_ID:
        cfg = KinematicConfig()
        return EnvSupport(KENV_ID, cfg, lambda rows: repetitions(rows, cfg),
                          lambda reps, fit: uploaded_transitions(reps, fit, cfg))
    if env_id == DENV_ID:
        dcfg = DynamicConfig()
        return EnvSupport(DENV_ID, dcfg, lambda rows: dynamic_repetitions(rows, dcfg),
                          lambda reps, fit: dynamic_transitions(reps, dcfg))
    return None


# ------------------------------------------------------------------------------------------------ the actor
def next_version(store: Store, device_id: str, active_version: str | None) -> str:
    """One build above the highest version the device runs or was sent."""
    versions = [ImageVersion.parse(active_version)] if active_version else [ImageVersion()]
    versions += [ImageVersion.parse(j.version) for j in store.jobs(device_id)]
    v = max(versions)
    return str(ImageVersion(v.major, v.minor, v.revision, v.build + 1))


def device_actor(store: Store, device_id: str, actor_dir: Path | None = None) -> tuple[Device, ActorRecord]:
    """The device and the torch actor its active image was exported from: the store's record, else the run
    ``actor_dir`` (recorded for the image on the way). :class:`FinetuneError` naming what is missing."""
    device = store.device(device_id)
    if device is None:
        raise FinetuneError(f"unknown device {device_id!r}; 'neurehab dock devices' lists them")
    if not device.active_sha256:
        raise FinetuneError(f"device {device_id!r} has not docked yet: the dock does not know which actor it runs")
    record = store.actor(device.active_sha256)
    if record is None:
        if actor_dir is None:
            raise FinetuneError(f"the dock has no actor for device {device_id!r}'s active image {device.active_sha256[:12]}; "
                                "pass --actor RUN_DIR (the run it was exported from, e.g. dock/artifacts/kenv-hsac-s1)")
        run = actor_from_run(actor_dir)  # ConfigError naming the folder if it is not a finished run
        store.add_actor(device.active_sha256, run.run_config, run.weights, critics=run.critics, source=str(actor_dir))
        record = store.actor(device.active_sha256)
        assert record is not None
    return device, record


def next_run_dir(store: Store, out_dir: Path, device_id: str) -> Path:
    """``OUT/DEVICE-ftN``: N one above the device's recorded fine-tunes, past any folder an unrecorded attempt left."""
    n = len(store.finetunes(device_id)) + 1
    while (out_dir / f"{device_id}-ft{n}" / CHECKPOINT_FILE).exists():  # an earlier attempt that was not recorded
        n += 1
    return out_dir / f"{device_id}-ft{n}"


def signed_image(actor: Any, spec: SpikingActorSpec, env_id: str, patient: PatientProfile, signing_key: SigningKey,
                 version: str) -> bytes:
    """The int8 image of ``spec``, calibrated on the actor's own episodes of ``env_id`` with ``patient`` (as
    ``neurehab export`` calibrates, :func:`dock.image.export.calibration_observations`), signed, at ``version``."""
    calib_env = gym.make(env_id, patient=patient)
    try:
        calibration = calibration_observations(actor, calib_env, 2)
    finally:
        calib_env.close()
    return build_image(spec, Quantisation.INT8, signing_key, version=ImageVersion.parse(version), calibration=calibration)


# ------------------------------------------------------------------------------------------------ the fine-tune
def finetune_device(store: Store, device_id: str, *, steps: int, seed: int, out_dir: Path, key: Path,
                    actor_dir: Path | None = None, true_patient: str | Path | PatientProfile | None = None,
                    optimize_episodes: int | None = None, optimize_cutoffs: list[int] | None = None,
                    optimize_max_steps: int | None = None, critic_warmup: int | None = None,
                    max_rows: int = MAX_ROWS, progress: bool = False, config: FinetuneConfig | None = None,
                    force: bool = False, on_stage: Callable[[str], None] | None = None) -> FinetuneResult:
    """Fine-tune ``device_id``'s actor for its patient and queue the image if it passes the gate (module docstring).

    ``config``: how to train and gate (default :class:`~dock.finetune.training.FinetuneConfig`); ``steps``,
    ``optimize_episodes`` and ``critic_warmup`` (frozen-actor steps) override its fields; ``seed``: the trainer's
    seed; ``key``: the dock's private key (``neurehab keygen``); ``actor_dir``: the run the device's active image
    was exported from, when the store does not know it yet; ``optimize_cutoffs``/``optimize_max_steps``: the
    SPTTQ sweep's cut-offs (T always added) and a cap on episode length; ``force``: queue the candidate even if
    the gate would keep the current actor; ``on_stage(what)``: told each stage as it starts (the CLI prints one
    line per stage, dock.progress). A refused candidate is recorded (its telemetry counts as used) with
    ``job_id`` None and ``to_sha256`` the current image; nothing is queued. Raises
    :class:`FinetuneError` (one line naming what is missing), :class:`~dock.station.store.StoreError`, and the
    exporter's errors for a bad key.
    """
    if steps < 1:
        raise FinetuneError(f"--steps {steps} must be at least 1")
    key = Path(key)
    if not key.is_file():
        raise FinetuneError(f"dock key {str(key)!r} does not exist; make one with 'neurehab keygen --out {key}'")
    signing_key = SigningKey.from_file(key)
    device, record = device_actor(store, device_id, actor_dir)
    meta = yaml.safe_load(record.run_config)
    algo = Algo(meta["algo"])
    env_id = resolve_env_id(str(meta.get("env_id", meta["env"])))
    support = env_support(env_id)
    if support is None or not algo.spiking_actor:
        raise FinetuneError(f"device {device_id!r} runs a {algo.value} actor for {env_id}; fine-tuning supports "
                            "spiking KENV and DENV actors (hsac, ssac): the chip runs spiking actors only, and the "
                            "telemetry is reconstructed with those two envs' own rewards")

    stage = on_stage or (lambda _what: None)
    # -- the patient, from the newest telemetry
    stage(f"{device_id}: fitting the patient from its newest telemetry")
    upto = store.last_telemetry_docking(device_id)
    rows = list(store.telemetry(device_id))[-max_rows:]
    reps = support.repetitions(rows)
    try:
        fit = fit_patient(reps)
    except FitError as exc:
        raise FinetuneError(f"device {device_id!r}: {exc}") from None
    truth = load_patient(true_patient) if true_patient is not None else None
    fit_err = profile_error(fit.profile, truth, reps) if truth is not None else None
    transitions = support.transitions(reps, fit)

    # -- training (dock.finetune.training): conservative continuation of the actor with the fitted patient
    run_dir = next_run_dir(store, Path(out_dir), device_id)
    cfg = replace(config or FinetuneConfig(), steps=steps,
                  **({} if optimize_episodes is None else {"optimize_episodes": optimize_episodes}))
    if critic_warmup is not None:
        frac = min(1.0, critic_warmup / steps)  # the same frozen steps whichever critics the actor has
        cfg = replace(cfg, critic_warmup_fraction=frac, new_critics_warmup_fraction=frac)
    validate(cfg)
    stage(f"{device_id}: training the candidate for {steps} steps on the fitted patient ({len(transitions)} "
          "recorded transitions seeded)")
    trainer, current, summary = train_candidate(meta, record.weights, fit.profile, transitions, cfg, seed, run_dir, progress,
                                                 critics=record.critics)
    stage(f"{device_id}: gating the candidate against the current actor on the fitted patient")
    verdict = gate(trainer.actor, current, fit.profile, cfg, force=force, env_id=env_id)
    doc = {"fit": fit.as_dict(), "fit_error": fit_err, "train": json_safe(summary), "config": to_dict(cfg),
           "gate": asdict(verdict), "transitions_seeded": len(transitions), "critic_warmup": trainer.actor_frozen_until,
           "run_dir": str(run_dir)}
    if not verdict.accepted:  # recorded (its telemetry is used), nothing queued: the device keeps its actor
        fid = store.record_finetune(device_id, device.active_sha256, device.active_sha256, None, upto, len(rows), steps,
                                    seed, json_safe(doc))
        _write_record(run_dir, device_id, fid, doc)
        return FinetuneResult(device_id, fid, device.active_sha256, device.active_sha256, device.active_version or "", None,
                              str(run_dir), "", len(rows), len(transitions), upto, steps, seed, fit.as_dict(), fit_err,
                              "", 0, json_safe(summary), asdict(verdict))
    train = {**meta["train"], **read_run_config(run_dir)["train"]}

    # -- SPTTQ on the trained actor, then the image
    torch.set_num_threads(1)
    stage(f"{device_id}: SPTTQ sweep of the trained actor ({cfg.optimize_episodes} episode(s) per cut-off)")
    optimised = optimise(run_dir, OptimiseOptions(episodes=cfg.optimize_episodes, seed=10_000 + seed, cutoffs=optimize_cutoffs,
                                                  max_steps=optimize_max_steps, plots=False, progress=progress,
                                                  extra={"source": "neurehab dock finetune"}))
    if optimised.choice is None:
        raise FinetuneError(f"device {device_id!r}: the SPTTQ sweep chose nothing ({optimised.refusal})")
    choice = optimised.choice
    actor = trainer.actor.eval()
    neuron, tau = NeuronKind(choice.neuron.value), int(choice.tau)
    version = next_version(store, device_id, device.active_version)
    spec = actor_to_spec(actor, neuron, tau, {IMAGE_METADATA_ENV: env_id, IMAGE_METADATA_ALGO: algo.value,
                                              IMAGE_METADATA_RUN: run_dir.name, IMAGE_METADATA_DEVICE: device_id,
                                              IMAGE_METADATA_PATIENT: fit.profile.kind.value})
    stage(f"{device_id}: calibrating, building and signing the int8 image ({neuron.value} τ = {tau}, version {version})")
    data = signed_image(actor, spec, env_id, fit.profile, signing_key, version)
    image = run_dir / f"{run_dir.name}.img"
    image.write_bytes(data)

    # -- the store: image, its actor, the flash job (the station's one queueing), the fine-tune's record
    meta_out = dict(meta)
    meta_out.update(train=yaml.safe_load(yaml.safe_dump(dict(train))), final_alpha=trainer.alpha,
                    patient=json.loads(json.dumps(fit.as_dict()["profile"])))
    tuned = RunActor(yaml.safe_dump(meta_out, sort_keys=False), (run_dir / ACTOR_FILE).read_bytes(), critics_bytes(run_dir))
    sha, job = queue_image(store, device_id, data, version=version, key_id=key_id_hex(signing_key.public_key),
                           source=str(image), actor=tuned, actor_source=str(run_dir), parent_sha256=device.active_sha256)
    doc.update(neuron=neuron.value, tau=tau, version=version, image=str(image))
    fid = store.record_finetune(device_id, device.active_sha256, sha, job, upto, len(rows), steps, seed, json_safe(doc))
    _write_record(run_dir, device_id, fid, doc)
    return FinetuneResult(device_id, fid, device.active_sha256, sha, version, job, str(run_dir), str(image), len(rows),
                          len(transitions), upto, steps, seed, fit.as_dict(), fit_err, neuron.value, tau, json_safe(summary),
                          asdict(verdict))


def _write_record(run_dir: Path, device_id: str, finetune_id: int, doc: dict[str, Any]) -> None:
    """The fine-tune's ``finetune.json`` in its run folder (the store's record, with the device and its id)."""
    (run_dir / FINETUNE_FILE).write_text(json.dumps(json_safe({"device_id": device_id, "finetune_id": finetune_id, **doc}),
                                                    indent=2))


def label_patient(store: Store, device_id: str) -> str | None:
    """A shipped patient profile named in the device's label as ``patient NAME`` (a simulated wheelchair's
    patient, recorded at ``add-device --label``), else None."""
    device = store.device(device_id)
    m = re.search(r"\bpatient[ :=]+([A-Za-z0-9_-]+)", device.label if device else "")
    return m.group(1) if m and m.group(1) in shipped_profiles() else None


_CRITICS_WORDS = {"continued": ", the actor's critics continued",
                  "new": ", new critics (the dock has none for this actor: 'neurehab dock fit-critics RUN_DIR')"}


def summary_line(r: FinetuneResult) -> str:
    """One sentence: the fit, its error, the training and the queued image."""
    p = r.fit["profile"]
    err = "" if r.fit_error is None else f", {r.fit_error['rmse_nm']:.2f} N·m RMS from the true profile"
    head = (f"{r.device_id}: fitted a {p['kind']} patient from {r.rows_used} records ({r.fit['rmse_nm']:.2f} N·m RMS "
            f"residual{err}); {r.steps} HSAC steps from {r.transitions_seeded} uploaded transitions"
            f"{_CRITICS_WORDS.get((r.train or {}).get('critics'), '')}; ")
    verdict = GateResult(**r.gate).line()
    if not r.accepted:
        return head + verdict
    return head + f"{verdict}; {r.neuron} τ = {r.tau} image {r.version} queued (job {r.job_id})"
