"""Discriminators: the batched ensemble, the SAD transform, AIRL's shaping, and that they learn."""

import pytest
import torch
from conftest import TASK_NAMES

from sgf_cli.envs import get_task
from sgf_cli.irl.batch import TransitionBatch, random_elements, transform_batch
from sgf_cli.irl.discriminator import AirlDiscriminator, DiscriminatorSpec, make_discriminator
from sgf_cli.irl.ensemble import AgentNets, EnsembleMLP


def batch_of(task, n=32, seed=0, policy="random"):
    g = torch.Generator().manual_seed(seed)
    s = task.reset(g, n)
    for _ in range(3):
        s, *_ = task.step(s, task.random_action(s, g))
    a = task.scripted_action(s, g) if policy == "scripted" else task.random_action(s, g)
    s2, _, term, _ = task.step(s, a)
    return TransitionBatch(task.observe(s), a.clamp(-1, 1), task.observe(s2), task.global_state(s),
                           task.global_state(s2), term)


def test_ensemble_equals_separate_networks():
    torch.manual_seed(0)
    ens = EnsembleMLP(5, 7, (16, 16), 1)
    x = torch.randn(5, 11, 7)
    out = ens(x)
    for k in range(5):
        torch.testing.assert_close(out[k], ens.member(k)(x[k]), rtol=1e-6, atol=1e-6)


def test_agent_nets_route_agent_i_to_member_i():
    torch.manual_seed(1)
    nets = AgentNets(4, 6, (8,), shared=False)
    x = torch.randn(9, 4, 6)
    out = nets(x)
    assert out.shape == (9, 4)
    for i in range(4):
        torch.testing.assert_close(out[:, i], nets.net.member(i)(x[:, i]).squeeze(-1), rtol=1e-6, atol=1e-6)
    shared = AgentNets(4, 6, (8,), shared=True)
    torch.testing.assert_close(shared(x)[:, 2], shared.net.member(0)(x[:, 2]).squeeze(-1), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("algo", ["ma-gail", "ma-airl"])
def test_a_seeded_generator_draws_the_init_the_global_seed_drew(algo):
    """The trainer seeds its discriminator with a generator where it once set torch's global seed: the same
    weights (so runs from before keep their results), and the global stream is left alone."""
    task = get_task("pursuit", n_agents=3)
    spec = DiscriminatorSpec(algo=algo, hidden=(8, 8))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(123)
        old = make_discriminator(task, spec).state_dict()
        before = torch.random.get_rng_state()
        new = make_discriminator(task, spec, torch.Generator().manual_seed(123)).state_dict()
        assert torch.equal(torch.random.get_rng_state(), before)
    assert old.keys() == new.keys() and all(torch.equal(old[k], new[k]) for k in old)


@pytest.mark.parametrize("name", TASK_NAMES)
def test_sad_transform_is_rho_g_and_keeps_pairs(name):
    task = get_task(name, n_agents=4)
    b = batch_of(task, 16)
    g = random_elements(16, 8, torch.Generator().manual_seed(3))
    assert bool((g > 0).all())
    t = transform_batch(b, task, g)
    lay, grp = task.layouts, task.group
    for k in range(16):
        gk = int(g[k])
        torch.testing.assert_close(t.obs[k], b.obs[k] @ lay.obs.rep(grp)[gk].T)
        torch.testing.assert_close(t.action[k], b.action[k] @ lay.action.rep(grp)[gk].T)
        torch.testing.assert_close(t.next_state[k], b.next_state[k] @ lay.state.rep(grp)[gk].T)
        # paired: the transformed observation is the observation of the transformed state
        moved = task.transform_state(task.state_from_vector(b.state[k : k + 1]), gk)
        torch.testing.assert_close(t.obs[k], task.observe(moved)[0], rtol=1e-5, atol=1e-5)
    assert torch.equal(t.done, b.done)


def test_sym_loss_is_zero_weighted_without_sad():
    task = get_task("rendezvous", n_agents=3)
    d = make_discriminator(task, DiscriminatorSpec(algo="ma-gail"))
    e, g = batch_of(task, 16, 0, "scripted"), batch_of(task, 16, 1)
    total, stats = d.loss(e, g, None, sad=False)
    assert stats["loss_sym"] == 0.0 and abs(float(total.detach()) - stats["loss"]) < 1e-6
    total_s, stats_s = d.loss(e, g, None, sad=True, generator=torch.Generator().manual_seed(0))
    assert stats_s["loss_sym"] > 0 and abs(float(total_s.detach()) - stats_s["loss"] - stats_s["loss_sym"]) < 1e-5


def test_airl_shaping_respects_done():
    task = get_task("pursuit", n_agents=3)
    d = AirlDiscriminator(task, DiscriminatorSpec(algo="ma-airl"))
    b = batch_of(task, 8)
    done = torch.tensor([True, False] * 4)
    b = TransitionBatch(b.obs, b.action, b.next_obs, b.state, b.next_state, done)
    h0 = d.h(b.obs)
    h1 = d.h(b.next_obs)
    expect = torch.where(done[:, None], -h0, 0.99 * h1 - h0)
    torch.testing.assert_close(d.shaping(b), expect)
    # the logit subtracts log pi
    logp = torch.randn(8, 3)
    torch.testing.assert_close(d.logits(b, logp), d.reward_g(b) + d.shaping(b) - logp)


@pytest.mark.parametrize("algo", ["ma-gail", "ma-airl"])
@pytest.mark.parametrize("sad", [False, True])
def test_loss_falls_on_a_fixed_batch(algo, sad):
    torch.manual_seed(0)
    task = get_task("rendezvous", n_agents=3)
    d = make_discriminator(task, DiscriminatorSpec(algo=algo, hidden=(32, 32)))
    e, g = batch_of(task, 64, 0, "scripted"), batch_of(task, 64, 1)
    opt = torch.optim.Adam(d.parameters(), lr=3e-3)
    gen = torch.Generator().manual_seed(0)
    logp_fn = (lambda o, a: torch.zeros(o.shape[:2])) if algo == "ma-airl" else None
    first = None
    for _ in range(150):
        loss, stats = d.loss(e, g, logp_fn, sad, gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = stats["loss"] if first is None else first
    assert stats["loss"] < 0.5 * first
    assert stats["acc_expert"] > 0.9 and stats["acc_generated"] > 0.9


@pytest.mark.parametrize("rows", [None, 12])
@pytest.mark.parametrize("sad", [False, True])
def test_gathered_logp_gives_the_steps_and_reward_of_a_logp_per_minibatch(sad, rows, monkeypatch):
    """The trainer gathers AIRL's log pi of the expert and generated minibatches from one pass over each set: the
    discriminator's steps and the reward must be those of computing it minibatch by minibatch (rows=12: that
    pass in many blocks of 4 transitions, so a gather crosses blocks)."""
    from sgf_cli.irl.trainer import AdversarialConfig, AdversarialTrainer, rollout_transitions
    from sgf_cli.marl import blocks
    from sgf_cli.marl.mappo import MappoConfig

    if rows is not None:
        monkeypatch.setattr(blocks, "ROWS", rows)

    task = get_task("rendezvous", n_agents=3)
    cfg = AdversarialConfig(DiscriminatorSpec(algo="ma-airl", hidden=(16, 16)), sad=sad, disc_steps=3, disc_batch=40)
    trainers = [AdversarialTrainer(task, batch_of(task, 50, 0, "scripted"), MappoConfig(num_envs=4, rollout_steps=10),
                                   cfg, seed=3) for _ in range(2)]
    rollout = trainers[0].mappo.collect()
    reward, stats = trainers[0].reward(rollout)
    ref = trainers[1]
    generated = rollout_transitions(rollout)
    for _ in range(cfg.disc_steps):  # the loop with the actor's log pi of every minibatch, as logp_fn gives it
        ie = torch.randint(len(ref.expert), (cfg.disc_batch,), generator=ref.generator)
        ig = torch.randint(len(generated), (cfg.disc_batch,), generator=ref.generator)
        loss, _ = ref.disc.loss(ref.expert.index(ie), generated.index(ig), ref.logp, sad, ref.generator)
        ref.opt.zero_grad()
        loss.backward()
        ref.opt.step()
    with torch.no_grad():
        ref_reward = ref.disc.policy_reward(generated, ref.logp(generated.obs, generated.action))
    for (k, a), b in zip(trainers[0].disc.state_dict().items(), ref.disc.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7, msg=k)
    torch.testing.assert_close(reward, ref_reward.reshape(reward.shape), rtol=1e-6, atol=1e-6)
