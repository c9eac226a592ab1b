"""The patient population (envs.population): the draw is the reset seed's, every kind appears, a continued session
keeps its patient, bad files name the key; training records its patient and every reader of the run meets it."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

import envs
from envs.config import ConfigError, to_dict
from envs.patients import PatientKind, PatientProfile
from envs.population import PatientPopulation, load_patients, load_population, shipped_populations


def test_the_shipped_population_loads_by_name_and_by_path() -> None:
    assert "clinic" in shipped_populations()
    by_name = load_patients("clinic")
    assert isinstance(by_name, PatientPopulation)
    assert load_patients(Path(envs.population.POPULATION_DIR / "clinic.yaml")) == by_name
    assert isinstance(load_patients("resistance"), PatientProfile)


@pytest.mark.parametrize("env_id", [envs.KINEMATIC_ID, envs.DYNAMIC_ID])
def test_each_reset_draws_a_patient_fixed_by_its_seed_and_reports_it(env_id: str) -> None:
    env = gym.make(env_id, patient="clinic")
    _, a = env.reset(seed=30_000)
    _, b = env.reset(seed=30_001)
    _, a2 = env.reset(seed=30_000)
    assert a["patient"] == a2["patient"] and a["patient"] != b["patient"]
    # the draw is a profile the env runs: its fields rebuild the env's own profile
    fields = {k: v for k, v in a2["patient"].items() if k not in ("scale", "session_s")}
    assert PatientProfile(**{**fields, "kind": PatientKind(fields["kind"])}) == env.unwrapped.patient.profile


def test_the_draws_cover_every_kind_within_the_declared_ranges() -> None:
    pop = load_population("clinic")
    rng = np.random.default_rng(0)
    draws = [pop.draw(rng) for _ in range(400)]
    kinds = {p.kind for p, _ in draws}
    assert kinds == set(PatientKind)
    for p, offset in draws:
        assert pop.effort_nm[0] <= p.effort_nm <= pop.effort_nm[1]
        assert pop.jitter[0] <= p.jitter <= pop.jitter[1]
        if p.kind is PatientKind.RESISTANCE:
            assert pop.arc_start_rad[0] <= p.resistance_start_rad < p.resistance_end_rad <= pop.arc_end_max_rad
            assert pop.resistance_nm[0] <= p.resistance_nm <= pop.resistance_nm[1]
        if p.kind is PatientKind.FATIGUE:
            assert pop.session_offset_s[0] <= offset <= pop.session_offset_s[1]
        else:
            assert offset == 0.0


def test_a_continued_session_keeps_its_patient_and_its_clock() -> None:
    env = gym.make(envs.DYNAMIC_ID, patient="clinic")
    _, first = env.reset(seed=7)
    steps = 0
    while steps < 20:
        steps += 1
        if any(env.step(np.array([22.0], np.float32))[2:4]):
            break
    _, second = env.reset(options={"new_session": False})
    same = {k: v for k, v in second["patient"].items() if k not in ("scale", "session_s")}
    assert same == {k: v for k, v in first["patient"].items() if k not in ("scale", "session_s")}
    assert second["patient"]["session_s"] == pytest.approx(first["patient"]["session_s"] + steps * 0.05)
    _, third = env.reset()  # an unseeded reset of a population: a new patient
    assert third["patient"] != second["patient"]


def test_a_single_profile_env_draws_exactly_as_before() -> None:
    # the population changes nothing for one profile: the same RNG stream, the same effort scales
    env = gym.make(envs.KINEMATIC_ID, patient="fatigue")
    _, info = env.reset(seed=3)
    rng = np.random.default_rng(3)
    assert info["patient"]["scale"] == pytest.approx(rng.uniform(0.75, 1.25))
    assert info["patient"]["kind"] == "fatigue"


@pytest.mark.parametrize(("change", "words"), [
    ({"effort_nm": [5.0, 1.0]}, "'effort_nm' = [5.0, 1.0] must be a finite range"),
    ({"weights": {"constant": 0, "sinusoidal": 0, "fatigue": 0, "resistance": 0}}, "at least one profile kind"),
    ({"efort_nm": [0, 1]}, "unknown config key 'efort_nm'"),
    ({"arc_start_rad": [0.1, 1.6]}, "no resisted arc is left"),
    ({"fatigue_time_s": [0.0, 5.0]}, "'fatigue_time_s' = 0.0"),
])
def test_a_bad_population_file_names_the_key(tmp_path: Path, change: dict, words: str) -> None:
    doc = {**yaml.safe_load((envs.population.POPULATION_DIR / "clinic.yaml").read_text()), **change}
    path = tmp_path / "pop.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match=words.replace("[", r"\[").replace("]", r"\]")):
        load_patients(path)


def test_training_records_its_patients_and_the_run_env_meets_them(tmp_path: Path) -> None:
    from dock.train.config import Algo, load_train_config
    from dock.train.run_folder import make_run_env, read_run_config
    from dock.train.sac import Trainer

    cfg = load_train_config("smoke", patient="clinic", total_steps=120, learning_starts=60)
    Trainer.create(tmp_path / "run", "denv", Algo.ASAC, cfg, 1, "cpu").train(progress=False)
    meta = read_run_config(tmp_path / "run")
    assert meta["train"]["patient"] == "clinic"
    env = make_run_env(meta)
    assert env.unwrapped.patient.population == load_population("clinic")
    with pytest.raises(ConfigError, match="unknown patient profile 'nobody'"):
        Trainer.create(tmp_path / "bad", "denv", Algo.ASAC, load_train_config("smoke", patient="nobody"), 1, "cpu")
    assert not (tmp_path / "bad").exists()


def test_a_run_from_before_the_key_meets_the_env_default() -> None:
    from dock.train.run_folder import make_run_env, read_run_config

    env = make_run_env(read_run_config(Path(__file__).resolve().parents[1] / "dock" / "artifacts" / "kenv-hsac-s1"))
    assert env.unwrapped.patient.population is None and env.unwrapped.patient.profile.kind is PatientKind.CONSTANT
