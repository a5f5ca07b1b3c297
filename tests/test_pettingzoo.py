"""The PettingZoo ParallelEnv over one world passes PettingZoo's own API and seed tests."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import TASK_NAMES
from pettingzoo.test import parallel_api_test, parallel_seed_test

from sgf_cli.envs import get_task, parallel_env

CASES = [(name, n) for name in TASK_NAMES for n in (5, 10, 20)]


@pytest.mark.parametrize("name,n", CASES)
def test_parallel_api(name, n):
    parallel_api_test(parallel_env(name, n_agents=n), num_cycles=30)


@pytest.mark.parametrize("name,n", CASES)
def test_parallel_seed(name, n):
    parallel_seed_test(lambda: parallel_env(name, n_agents=n), num_cycles=3)


def test_episode_ends_for_every_agent_at_the_time_limit():
    env = parallel_env("rendezvous", n_agents=3, max_steps=4)
    obs, infos = env.reset(seed=0)
    assert set(obs) == set(env.possible_agents) == {"agent_0", "agent_1", "agent_2"}
    task = get_task("rendezvous", n_agents=3)
    assert env.observation_space("agent_0").shape == (task.obs_dim,)
    for k in range(4):
        obs, rew, term, trunc, info = env.step({a: env.action_space(a).sample() for a in env.agents})
        assert set(rew) == set(env.possible_agents) and len(set(rew.values())) == 1  # shared reward
        assert all(o.dtype == np.float32 and o.shape == (task.obs_dim,) for o in obs.values())
        assert not any(term.values())
        assert all(trunc.values()) == (k == 3)
    assert env.agents == []
    assert env.state().shape == (task.state_dim,)


def test_capture_terminates_the_pursuit_episode():
    """Which starts the cornering law captures from within T depends on float rounding (it differs between
    CPUs), so this counts captures over ten starts, and checks each episode's ending: terminated on capture,
    truncated at T, never both."""
    captures = 0
    for seed in range(10):
        env = parallel_env("pursuit", n_agents=20)
        env.reset(seed=seed)
        for _ in range(500):
            s = env.task.state_from_vector(torch.from_numpy(env.state())[None])
            act = env.task.scripted_action(s)[0].numpy()
            _, _, term, trunc, _ = env.step({a: act[i] for i, a in enumerate(env.possible_agents)})
            if any(term.values()) or any(trunc.values()):
                break
        assert env.agents == []
        if all(term.values()):
            assert not any(trunc.values())
            captures += 1
        else:
            assert not any(term.values()) and all(trunc.values())
    assert captures >= 3  # 7 of 10 on one CPU


def test_reset_seed_reproduces_and_differs():
    env = parallel_env("vicsek", n_agents=5)
    a, _ = env.reset(seed=1)
    b, _ = env.reset(seed=1)
    c, _ = env.reset(seed=2)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not all(np.array_equal(a[k], c[k]) for k in a)
