"""Choosing a run's actor on validation episodes (dock.train.selection, `neurehab select`): the kept actors, the
choice, the record, and bad input."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from safetensors.torch import load_file

import envs
from dock.cli import select_main, train_main
from dock.train.config import EVAL_SEED
from dock.train.layout import SELECTION_FILE, critics_history_path, history_path
from dock.train.selection import (
    VALIDATION_SEED,
    SelectionError,
    best_of,
    kept_actors,
    select_actor,
    validate,
)


def _constant(torque: float):
    return lambda: (lambda obs: np.array([torque], np.float32))


def test_validation_seeds_are_apart_from_the_evaluation_seeds():
    assert VALIDATION_SEED >= EVAL_SEED + 1000  # no table's evaluation episodes (≤ 1000 of them) are validated on


def test_best_of_picks_the_best_mean_return_and_the_later_step_on_a_tie():
    env = gym.make(envs.DYNAMIC_ID)
    torques = [0.0, 14.0, 26.0]
    means = [float(np.mean(validate(env, _constant(t)(), 3))) for t in torques]
    best, results = best_of([(10 * (i + 1), _constant(t)) for i, t in enumerate(torques)], env, 3)
    assert best == int(np.argmax(means)) and [r.mean_return for r in results] == means
    assert [r.step for r in results] == [10, 20, 30] and all(len(r.returns) == 3 for r in results)
    best, _ = best_of([(1, _constant(14.0)), (2, _constant(14.0))], env, 2)
    assert best == 1  # equal returns: the later actor
    with pytest.raises(SelectionError):
        best_of([], env, 1)


def test_a_run_keeps_its_actor_at_each_checkpoint_and_select_makes_the_best_its_actor(tmp_path, capsys):
    run = tmp_path / "r"
    assert train_main(["--config", "smoke", "--env", "denv", "--algo", "asac", "--steps", "600", "--no-progress",
                       "--out", str(run)]) == 0  # smoke checkpoints every 200 steps
    assert [s for s, _ in kept_actors(run)] == [200, 400, 600]
    assert [s for s, _ in kept_actors(run, every=400)] == [400, 600]  # multiples of 400, and the final actor
    final = load_file(str(run / "actor.safetensors"))
    assert final.keys() == load_file(str(history_path(run, 600))).keys()
    capsys.readouterr()
    assert select_main([str(run), "--episodes", "2"]) == 0
    assert "now actor.safetensors" in capsys.readouterr().out
    doc = json.loads((run / SELECTION_FILE).read_text())
    means = {c["step"]: c["mean_return"] for c in doc["candidates"]}
    assert doc["selected_step"] == max(means, key=lambda s: (means[s], s)) and doc["final_step"] == 600
    # the chosen actor's own critics are the run's critics now (a fine-tune continues them)
    assert doc["critics_step"] == doc["selected_step"]
    assert (run / "critics.safetensors").read_bytes() == critics_history_path(run, doc["selected_step"]).read_bytes()
    assert all(critics_history_path(run, s).is_file() for s in (200, 400, 600))
    chosen = load_file(str(history_path(run, doc["selected_step"])))
    now = load_file(str(run / "actor.safetensors"))
    assert all(np.array_equal(chosen[k].numpy(), now[k].numpy()) for k in chosen)
    # the kept actors are never overwritten, so selecting again chooses the same
    assert select_actor(run, episodes=2)["selected_step"] == doc["selected_step"]


def test_select_refuses_a_run_without_kept_actors_in_one_line(tmp_path, capsys):
    assert select_main([str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err
    assert "is not a run directory" in err and len(err.strip().splitlines()) == 1
    run = tmp_path / "old"
    run.mkdir()
    (run / "config.yaml").write_text("env: denv\nalgo: asac\nseed: 1\ntrain: {}\n")
    assert select_main([str(run)]) == 2
    err = capsys.readouterr().err
    assert "keeps no actors" in err and "Traceback" not in err


def test_the_pace_of_an_episode_and_its_verdict():
    from envs.controllers import DynamicTrackingController
    from envs.pace import PEAK_LIMIT, PacedEpisode, paced_episode

    env = gym.make(envs.DYNAMIC_ID)
    e = paced_episode(env, DynamicTrackingController(env), EVAL_SEED)
    assert e.arrived and e.on_time and e.at_pace and e.device_peak_over_min_jerk <= e.peak_over_min_jerk
    stalled = paced_episode(env, _constant(0.0)(), EVAL_SEED)  # no torque: the arm never reaches θ*
    assert not stalled.arrived and stalled.time_over_duration is None and not stalled.at_pace
    fast = PacedEpisode(0.0, True, 100, 1.0, 2.0, PEAK_LIMIT + 0.01)
    late = PacedEpisode(0.0, True, 100, 1.21, 1.0, 1.0)
    assert fast.on_time and not fast.at_pace and not late.on_time and not late.at_pace
    # a constant torque never changes after lift-off; a torque that alternates 0 ↔ 15 N·m jumps by half of τ_max
    assert paced_episode(env, _constant(26.0)(), EVAL_SEED).torque_jump_max == 0.0
    flip = iter([0.0, 15.0] * 400)
    bursty = paced_episode(env, lambda obs: np.array([next(flip)], dtype=np.float32), EVAL_SEED)
    assert bursty.torque_jump_max == pytest.approx(15.0 / env.unwrapped.cfg.torque_max_nm)


def test_with_pace_the_choice_puts_episodes_at_the_pace_before_the_return():
    from envs.controllers import DynamicTrackingController

    env = gym.make(envs.DYNAMIC_ID)
    # a constant 26 N·m rushes the arm up (a better return than no torque at all, never at the pace);
    # the tracking controller is at the pace
    cands = [(1, _constant(26.0)), (2, lambda: DynamicTrackingController(env)), (3, _constant(0.0))]
    best, results = best_of(cands, env, 2, pace=True)
    assert [r.at_pace for r in results] == [0, 2, 0] and best == 1
    plain, _ = best_of(cands, env, 2)
    assert plain == int(np.argmax([r.mean_return for r in results]))
    with pytest.raises(SelectionError, match="pace"):
        best_of([(1, _constant(0.0))], gym.make("Pendulum-v1"), 1, pace=True)


def test_the_rank_weighs_the_pace_first_then_the_return_then_the_later_step():
    from dock.train.selection import Candidate

    fast_but_good = Candidate(1, -1.0, 0.0, (-1.0,), at_pace=0)
    paced = Candidate(2, -50.0, 0.0, (-50.0,), at_pace=10)
    assert max([fast_but_good, paced], key=Candidate.rank) is paced
    a, b = Candidate(3, -5.0, 0.0, (), None), Candidate(4, -5.0, 0.0, (), None)
    assert max([a, b], key=Candidate.rank) is b and max([Candidate(5, -4.0, 0.0, ()), b], key=Candidate.rank).step == 5


@pytest.mark.parametrize("config, algo", [("denv", "asac"), ("denv-rate", "hsac")])
def test_the_denv_procedure_runs_end_to_end_on_a_tiny_budget(tmp_path, capsys, config, algo):
    """The pace table's procedure, smoke-sized: `train --config denv` (HSAC: `denv-rate`), then `select --pace`."""
    run = tmp_path / "d"
    assert train_main(["--config", config, "--env", "denv", "--algo", algo, "--steps", "300", "--no-progress",
                       "--out", str(run)]) == 0
    assert [s for s, _ in kept_actors(run)] == [300]  # no checkpoint inside 300 steps: the final actor alone
    capsys.readouterr()
    assert select_main([str(run), "--every", "10000", "--pace", "--episodes", "1"]) == 0
    out = capsys.readouterr().out
    doc = json.loads((run / SELECTION_FILE).read_text())
    assert doc["pace"] and doc["selected_step"] == 300 and doc["candidates"][0]["at_pace"] in (0, 1)
    assert "episodes at the pace" in out
