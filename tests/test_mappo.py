"""MAPPO: GAE with time-limit bootstrapping, the rollout's true next observations, pluggable rewards,
exact resume, the policy file, and that it learns."""

from __future__ import annotations

import io

import pytest
import torch

from sgf_cli.envs import get_task
from sgf_cli.envs.rollout import random_policy, rollout, scripted_policy
from sgf_cli.marl import GaussianActor, Mappo, MappoConfig, RunningNorm, gae, load_policy_file, save_policy


@pytest.fixture(autouse=True)
def one_thread():
    """Small tensors: one intra-op thread (as the CLI uses); a second one waiting for a busy core
    made these tests several times slower."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


TIMING = {"env_steps_per_s", "agent_steps_per_s", "collect_s", "reward_s", "update_s"}


def tiny(task_name: str = "rendezvous", **kw) -> tuple:
    task = get_task(task_name, n_agents=3, max_steps=kw.pop("max_steps", 7))
    cfg = MappoConfig(num_envs=4, rollout_steps=10, epochs=2, minibatches=2, hidden=(16, 16), critic_hidden=(16, 16),
                      **kw)
    return task, cfg


def test_gae_bootstraps_truncation_and_cuts_termination():
    g, lam = 0.9, 0.5
    rewards = torch.tensor([1.0, 2.0, 3.0, 4.0]).reshape(4, 1, 1)
    values = torch.tensor([0.5, 0.6, 0.7, 0.8]).reshape(4, 1, 1)
    next_values = torch.tensor([0.6, 5.0, 0.8, 9.0]).reshape(4, 1, 1)  # step 1 truncated: 5.0 is V(final)
    terminated = torch.tensor([False, False, False, True]).reshape(4, 1)
    truncated = torch.tensor([False, True, False, False]).reshape(4, 1)
    adv, ret = gae(rewards, values, next_values, terminated, truncated, g, lam)
    d = [1 + g * 0.6 - 0.5, 2 + g * 5.0 - 0.6, 3 + g * 0.8 - 0.7, 4 - 0.8]  # terminated: no bootstrap
    a3 = d[3]
    a2 = d[2] + g * lam * a3
    a1 = d[1]  # the episode ended at step 1: nothing of step 2 flows back
    a0 = d[0] + g * lam * a1
    assert torch.allclose(adv.flatten(), torch.tensor([a0, a1, a2, a3]))
    assert torch.allclose(ret, adv + values)


def test_rollout_next_observations_are_the_true_ones():
    task, cfg = tiny(max_steps=4)
    tr = Mappo(task, cfg, seed=3)
    r = tr.collect()
    T, B, N = r.reward.shape
    assert (T, B, N) == (10, 4, 3) and r.obs.shape == (10, 4, 3, task.obs_dim)
    # next_obs is what observe gives of next_global_state, also at the time limit
    rebuilt = task.observe(task.state_from_vector(r.next_global_state.flatten(0, 1)))
    assert torch.allclose(rebuilt.reshape(r.next_obs.shape), r.next_obs, atol=1e-6)
    done = r.done[:-1]
    assert bool(done.any()) and bool((~done).any())
    same = (r.next_obs[:-1] == r.obs[1:]).flatten(2).all(-1)
    assert bool(same[~done].all())  # inside an episode the next step starts where this one ended
    assert not bool(same[done].any())  # at a boundary the next step is a fresh world, not next_obs
    assert bool(r.truncated.any()) and not bool(r.terminated.any())
    # the bootstrap values are the critic's values of the true next state
    assert torch.allclose(r.next_values[:-1][~done], r.values[1:][~done], atol=1e-5)
    assert torch.equal(r.applied_actions, r.actions.clamp(-1, 1))
    with torch.no_grad():
        assert torch.allclose(tr.actor.log_prob(r.obs, r.actions), r.logp, atol=1e-5)
    assert r.episode_returns.numel() == int(r.done.sum())
    # the first rollout starts at a reset: its finished episodes are every step but the open tails
    assert torch.allclose(r.episode_returns.sum(), r.reward[..., 0][~_open_tail(r.done)].sum(), atol=1e-4)


def _open_tail(done: torch.Tensor) -> torch.Tensor:
    """Steps after the last episode end of each world (and of episodes begun before the rollout)."""
    T, B = done.shape
    mask = torch.zeros(T, B, dtype=torch.bool)
    for b in range(B):
        ends = torch.nonzero(done[:, b]).flatten()
        last = int(ends[-1]) if ends.numel() else -1
        mask[last + 1:, b] = True
    return mask


def test_pursuit_capture_terminates_without_bootstrap():
    task = get_task("pursuit", n_agents=3, capture_radius=30.0, max_steps=50)  # capture is near-certain
    tr = Mappo(task, MappoConfig(num_envs=8, rollout_steps=20, hidden=(8,), critic_hidden=(8,)), seed=0)
    r = tr.collect()
    assert bool(r.terminated.any())
    assert not bool((r.terminated & r.truncated).any())
    assert r.episode_terminated.any()


def test_rewards_are_pluggable_and_checked():
    task, cfg = tiny()
    a, b, c = Mappo(task, cfg, seed=1), Mappo(task, cfg, seed=1), Mappo(task, cfg, seed=1)
    a.train_iteration()
    rb = b.collect()
    b.update(rb, rb.reward.clone())  # the same as the default
    seen = []
    c.train_iteration(lambda r: (seen.append(r) or -r.applied_actions.square().sum(-1), {"effort": 1.0}))
    assert len(seen) == 1 and seen[0].reward.shape == (10, 4, 3) and c.history[-1]["effort"] == 1.0
    pa, pb, pc = (torch.cat([p.flatten() for p in t.actor.parameters()]) for t in (a, b, c))
    assert torch.equal(pa, pb)
    assert not torch.equal(pa, pc)
    with pytest.raises(ValueError, match="rewards"):
        b.update(rb, rb.reward[:, :, :1])


def test_resume_is_exact():
    task, cfg = tiny(max_steps=6)
    straight = Mappo(task, cfg, seed=7)
    for _ in range(4):
        straight.train_iteration()

    first = Mappo(task, cfg, seed=7)
    for _ in range(2):
        first.train_iteration()
    buf = io.BytesIO()
    torch.save(first.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)  # checkpoints load without arbitrary unpickling
    del first
    resumed = Mappo.from_state_dict(task, state)
    assert resumed.iteration == 2
    for _ in range(2):
        resumed.train_iteration()

    for x, y in ((straight.actor, resumed.actor), (straight.critic, resumed.critic)):
        sx, sy = x.state_dict(), y.state_dict()
        assert sx.keys() == sy.keys()
        for k in sx:
            assert torch.equal(sx[k], sy[k]), k
    assert torch.equal(straight.obs, resumed.obs)
    assert torch.equal(straight.generator.get_state(), resumed.generator.get_state())
    strip = lambda h: [{k: v for k, v in s.items() if k not in TIMING} for s in h]  # noqa: E731
    assert strip(straight.history) == strip(resumed.history)
    assert straight.actor_opt.state_dict()["state"][0]["step"] == resumed.actor_opt.state_dict()["state"][0]["step"]


def test_running_norm_merges_like_one_batch():
    x = torch.randn(1000, 3) * torch.tensor([1.0, 5.0, 0.1]) + 2.0
    n = RunningNorm(3)
    assert torch.equal(n(x), x.clamp(-10, 10))  # the identity before any data
    n.update(x[:300])
    n.update(x[300:])
    assert torch.allclose(n.mean, x.mean(0), atol=1e-5)
    assert torch.allclose(n.var, x.var(0, unbiased=False), rtol=1e-4)
    assert float(n.count) == 1000


def test_policy_file_round_trip(tmp_path):
    task = get_task("pursuit", n_agents=4)
    actor = GaussianActor(task.obs_dim, task.act_dim, (32, 16), log_std_init=-1.0)
    obs = task.observe(task.reset(torch.Generator().manual_seed(0), 5)) * 3.0
    actor.obs_norm.update(obs)
    save_policy(tmp_path / "policy.pt", actor, task, {"note": "test"})
    raw = torch.load(tmp_path / "policy.pt", weights_only=True)
    assert raw["format"] == "sgf-policy/1" and raw["hidden"] == [32, 16]
    assert raw["task"]["name"] == "pursuit" and raw["task"]["n_agents"] == 4
    assert raw["obs_dim"] == task.obs_dim and raw["act_dim"] == 2
    loaded, params, meta = load_policy_file(tmp_path / "policy.pt")
    assert params == {"name": "pursuit", **task.params()} and meta == {"note": "test"}
    with torch.no_grad():
        assert torch.equal(loaded(obs), actor(obs))  # raw observations in: the normaliser travels along
        assert torch.equal(loaded.act(obs), actor(obs))
        a = loaded.act(obs, deterministic=False, generator=torch.Generator().manual_seed(1))
        assert not torch.equal(a, actor(obs))
        assert loaded.log_prob(obs, a).shape == (5, 4)
        d = loaded.dist(obs)
        assert torch.allclose(d.log_prob(a).sum(-1), loaded.log_prob(obs, a), atol=1e-5)


def test_mappo_learns_rendezvous():
    """N = 3, 50-step episodes, fixed seed: well past random within a CI budget (a few seconds idle)."""
    task = get_task("rendezvous", n_agents=3, max_steps=50)
    cfg = MappoConfig(num_envs=32, rollout_steps=50)
    tr = Mappo(task, cfg, seed=0)
    for _ in range(25):
        tr.train_iteration()
    learned = rollout(task, tr.policy(), 50, seed=99).summary()["return_mean"]
    rand = rollout(task, random_policy(task, torch.Generator().manual_seed(0)), 50, seed=99).summary()["return_mean"]
    law = rollout(task, scripted_policy(task), 50, seed=99).summary()["return_mean"]
    assert law - rand > 15  # the scale of the margin: random about -42, the PD law about -21
    assert learned > rand + 0.5 * (law - rand), (learned, rand, law)


def test_warm_start_copies_the_teacher():
    from sgf_cli.marl.pretrain import ImitationConfig, imitate

    task = get_task("rendezvous", n_agents=3, max_steps=50)
    actor = GaussianActor(task.obs_dim, task.act_dim, (64, 64), generator=torch.Generator().manual_seed(0))
    icfg = ImitationConfig(rounds=2, num_envs=8, steps=50, epochs=60, batch=512, lr=3e-3)
    rounds = []
    stats = imitate(actor, task, scripted_policy(task), icfg, torch.Generator().manual_seed(0), progress=rounds.append)
    assert len(rounds) == 2 and rounds[-1] == stats["imitation_mse"]
    assert stats["imitation_mse"] < 0.01 and stats["imitation_samples"] == 2 * 8 * 50 * 3
    policy = lambda s, o: actor(o).clamp(-1, 1).detach()  # noqa: E731
    law = rollout(task, scripted_policy(task), 30, seed=5).summary()["return_mean"]
    rand = rollout(task, random_policy(task, torch.Generator().manual_seed(0)), 30, seed=5).summary()["return_mean"]
    student = rollout(task, policy, 30, seed=5).summary()["return_mean"]
    assert student > law - 0.1 * (law - rand), (student, law, rand)
