"""The one closed-loop episode runner, :func:`envs.episode.run_episode`, on a tiny constructed environment."""

from __future__ import annotations

import numpy as np
import pytest

from envs.episode import EpisodeStep, run_episode


class CountingEnv:
    """obs_k = [k]; reward of step k = action + k/4 (exact in binary); ends after ``length`` steps, as
    ``terminated`` or, with ``truncate``, as ``truncated``. Logs every call."""

    def __init__(self, length: int, truncate: bool = False) -> None:
        self.length, self.truncate = length, truncate
        self.k = 0
        self.log: list[tuple] = []

    def reset(self, *, seed=None, options=None):
        self.log.append(("reset", seed, options))
        self.k = 0
        return np.array([0.0]), {"k": 0}

    def step(self, action):
        self.log.append(("step", float(action)))
        reward = float(action) + self.k / 4
        self.k += 1
        end = self.k >= self.length
        return np.array([float(self.k)]), reward, end and not self.truncate, end and self.truncate, {"k": self.k}


class DoublingPolicy:
    """act(obs) = 2·obs[0]; records its resets and calls."""

    def __init__(self, log: list[tuple]) -> None:
        self.log = log

    def reset(self) -> None:
        self.log.append(("policy.reset",))

    def __call__(self, obs: np.ndarray) -> float:
        self.log.append(("act", float(obs[0])))
        return 2.0 * float(obs[0])


def test_return_is_the_exact_sum_and_the_env_ends_the_episode() -> None:
    env = CountingEnv(5)
    result = run_episode(env, DoublingPolicy(env.log), seed=7)
    # step k: obs k, action 2k, reward 2k + k/4 → Σ_{k<5} 2.25·k = 22.5
    assert result.episode_return == 22.5 and result.length == 5
    assert result.terminated and not result.truncated and result.final_info == {"k": 5}


def test_policy_reset_then_seeded_env_reset_then_act_step_callback_in_order() -> None:
    env = CountingEnv(3, truncate=True)
    steps: list[EpisodeStep] = []

    def on_step(step: EpisodeStep) -> None:
        env.log.append(("on_step", step.index))
        steps.append(step)

    result = run_episode(env, DoublingPolicy(env.log), seed=11, on_step=on_step, options={"new_session": True})
    assert env.log == [
        ("policy.reset",), ("reset", 11, {"new_session": True}),
        ("act", 0.0), ("step", 0.0), ("on_step", 0),
        ("act", 1.0), ("step", 2.0), ("on_step", 1),
        ("act", 2.0), ("step", 4.0), ("on_step", 2),
    ]
    assert [s.index for s in steps] == [0, 1, 2]
    assert [float(s.obs[0]) for s in steps] == [0.0, 1.0, 2.0]
    assert [float(s.next_obs[0]) for s in steps] == [1.0, 2.0, 3.0]
    assert [s.reward for s in steps] == [0.0, 2.25, 4.5]
    assert [(s.terminated, s.truncated) for s in steps] == [(False, False), (False, False), (False, True)]
    assert result.truncated and not result.terminated and result.episode_return == 6.75


def test_max_steps_cuts_the_episode_short_as_truncated() -> None:
    env = CountingEnv(100)
    result = run_episode(env, lambda obs: 1.0, seed=0, max_steps=4)  # a plain callable: nothing to reset
    assert result.length == 4 and result.truncated and not result.terminated
    assert result.episode_return == 4 * 1.0 + (0 + 1 + 2 + 3) / 4
    assert [e[0] for e in env.log] == ["reset"] + ["step"] * 4
    # a cap beyond the env's own end changes nothing
    assert run_episode(CountingEnv(3), lambda obs: 0.0, max_steps=10).terminated


@pytest.mark.parametrize("bad", [0, -5])
def test_a_cap_below_one_is_refused(bad: int) -> None:
    with pytest.raises(ValueError, match="at least 1"):
        run_episode(CountingEnv(3), lambda obs: 0.0, max_steps=bad)
