"""Same seed -> the same trajectories, bit for bit; another seed -> other trajectories."""

from __future__ import annotations

import numpy as np
import torch

from sgf_cli.envs import get_task, make, parallel_env
from sgf_cli.envs.rollout import random_policy, rollout, scripted_policy


def vec_trajectory(name: str, seed: int, steps: int = 60, policy_seed: int = 0) -> list[torch.Tensor]:
    """Observations, rewards and dones of a batch under the random policy, across auto-resets
    (max_steps is short so that resets, which draw from the env's generator, happen)."""
    env = make(name, num_envs=8, seed=seed, n_agents=5, max_steps=25)
    gen = torch.Generator().manual_seed(policy_seed)
    out = [env.reset()]
    for _ in range(steps):
        step = env.step(env.task.random_action(env.state, gen) if name != "vicsek"
                        else env.task.scripted_action(env.state, gen))
        out += [step.obs, step.reward, step.terminated, step.truncated, step.final_global]
    return out


def same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return len(a) == len(b) and all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


def test_vecenv_same_seed_same_trajectory(task_name):
    assert same(vec_trajectory(task_name, 3), vec_trajectory(task_name, 3))


def test_vecenv_other_seed_other_trajectory(task_name):
    a, b = vec_trajectory(task_name, 3), vec_trajectory(task_name, 4)
    assert not torch.equal(a[0], b[0])  # the first observations already differ
    assert not same(a, b)


def test_vecenv_resets_draw_from_the_env_seed(task_name):
    """With the same actions, the worlds after an auto-reset are the env seed's business."""
    a = vec_trajectory(task_name, 3, steps=30)
    b = vec_trajectory(task_name, 3, steps=30, policy_seed=1)
    c = vec_trajectory(task_name, 5, steps=30)
    # Step 25 ends every episode; the observations right after it are fresh worlds.
    after = 1 + 5 * 24
    if not get_task(task_name).termination:  # pursuit can capture earlier under other actions
        assert torch.equal(a[after], b[after])
    assert not torch.equal(a[after], c[after])


def test_vecenv_state_round_trip():
    """A saved env steps on exactly as the one it was saved from: worlds, running returns, resets."""
    env = make("pursuit", num_envs=4, seed=9)
    env.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(30):
        env.step(env.task.random_action(env.state, gen))
    saved = env.state_dict()
    other = make("pursuit", num_envs=4, seed=123)
    other.reset()
    other.load_state_dict(saved)
    for _ in range(500):  # past the horizon: every world resets from the generator at least once
        a = env.task.random_action(env.state, gen)
        x, y = env.step(a), other.step(a)
        assert torch.equal(x.obs, y.obs) and torch.equal(x.episode_return, y.episode_return)
    assert torch.equal(env.global_state(), other.global_state())


def pz_trajectory(name: str, seed: int, steps: int = 40) -> list[np.ndarray]:
    env = parallel_env(name, n_agents=5)
    obs, _ = env.reset(seed=seed)
    out = [np.stack(list(obs.values()))]
    for _ in range(steps):
        if not env.agents:
            break
        obs, rew, term, trunc, _ = env.step({a: env.action_space(a).sample() for a in env.agents})
        out += [np.stack(list(obs.values())), np.array(list(rew.values()))]
    return out


def test_parallel_env_same_seed_same_trajectory(task_name):
    a, b = pz_trajectory(task_name, 11), pz_trajectory(task_name, 11)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    c = pz_trajectory(task_name, 12)
    assert not np.array_equal(a[0], c[0])


def test_rollout_is_reproducible(task_name):
    def run(seed, policy_seed):
        from sgf_cli.envs import get_task

        task = get_task(task_name, n_agents=4, max_steps=30)
        gen = torch.Generator().manual_seed(policy_seed)
        pol = scripted_policy(task, gen) if task_name == "vicsek" else random_policy(task, gen)
        return rollout(task, pol, episodes=6, seed=seed, num_envs=4)

    a, b, c = run(0, 1), run(0, 1), run(1, 1)
    assert torch.equal(a.returns, b.returns) and torch.equal(a.lengths, b.lengths)
    assert not torch.equal(a.returns, c.returns)


def test_same_seed_same_artefact_bytes(tmp_path):
    """The policy.pt of two identical runs is byte-identical (its sha256 is what later stages record), though
    each was written under a random temporary name (torch names the zip's root after the file)."""
    import hashlib

    from sgf_cli.config import TaskConfig, TrainExpertConfig
    from stages import train_expert

    task = TaskConfig(name="rendezvous", n_agents=3, params={"max_steps": 12})
    cfg = TrainExpertConfig(iterations=2, num_envs=4, rollout_steps=8, epochs=1, minibatches=1, hidden=16,
                            critic_hidden=16, eval_episodes=2, critic_warmup=1, warm_start="none")
    digests = []
    for run in ("one", "two"):
        train_expert.run(task, cfg, tmp_path / run)
        digests.append(hashlib.sha256((tmp_path / run / "policy.pt").read_bytes()).hexdigest())
    assert digests[0] == digests[1]
