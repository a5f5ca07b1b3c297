"""Big no-grad passes in blocks give the values of one pass, bit for bit: the loop's speed-up must not move
a single training run (the study's committed cells stay reproducible)."""

import pytest
import torch

from sgf_cli.envs import get_task
from sgf_cli.irl.batch import TransitionBatch
from sgf_cli.irl.discriminator import DiscriminatorSpec, make_discriminator
from sgf_cli.marl.blocks import ROWS, in_blocks
from sgf_cli.marl.critic import CentralCritic


def test_blocks_cover_every_row_once_in_order():
    calls = []

    def fn(x, y):
        calls.append(len(x))
        return x * 2 + y

    x, y = torch.arange(1000.0), torch.ones(1000)
    out = in_blocks(fn, x, y, rows_per_item=ROWS // 64)  # blocks of 64 items
    assert torch.equal(out, x * 2 + 1)
    assert calls == [64] * 15 + [40]


def test_a_small_input_is_one_call():
    calls = []
    in_blocks(lambda x: calls.append(len(x)) or x, torch.zeros(5, 3), rows_per_item=10)
    assert calls == [5]


def test_transition_batch_slices_every_field_alike():
    g = torch.Generator().manual_seed(0)
    b = TransitionBatch(torch.randn(7, 3, 4, generator=g), torch.randn(7, 3, 2, generator=g),
                        torch.randn(7, 3, 4, generator=g), torch.randn(7, 5, generator=g),
                        torch.randn(7, 5, generator=g), torch.rand(7, generator=g) > 0.5)
    s = b[2:5]
    assert len(s) == 3
    for f in ("obs", "action", "next_obs", "state", "next_state", "done"):
        assert torch.equal(getattr(s, f), getattr(b, f)[2:5])


def _rollout_batch(task, t: int, worlds: int, g: torch.Generator) -> TransitionBatch:
    n, b = task.n_agents, t * worlds
    action = torch.rand(b, n, task.act_dim, generator=g) * 2 - 1
    return TransitionBatch(torch.randn(b, n, task.obs_dim, generator=g), action,
                           torch.randn(b, n, task.obs_dim, generator=g), torch.randn(b, task.state_dim, generator=g),
                           torch.randn(b, task.state_dim, generator=g), torch.rand(b, generator=g) > 0.9)


@torch.no_grad()
def test_critic_values_in_blocks_equal_one_pass():
    task, g = get_task("rendezvous", n_agents=10), torch.Generator().manual_seed(1)
    critic = CentralCritic(task.state_dim, task.obs_dim, (128, 128), g)
    state, obs = torch.randn(100, 32, task.state_dim, generator=g), torch.randn(100, 32, 10, task.obs_dim, generator=g)
    assert torch.equal(in_blocks(critic.values, state, obs, rows_per_item=320), critic.values(state, obs))


@pytest.mark.parametrize("algo", ["ma-gail", "ma-airl"])
@pytest.mark.parametrize("inputs", ["state", "obs"])
@torch.no_grad()
def test_discriminator_reward_in_blocks_equals_one_pass(algo, inputs):
    task, g = get_task("rendezvous", n_agents=10), torch.Generator().manual_seed(2)
    disc = make_discriminator(task, DiscriminatorSpec(algo=algo, inputs=inputs), g)
    batch = _rollout_batch(task, 100, 32, g)
    logp = torch.randn(len(batch), 10, generator=g)
    assert torch.equal(in_blocks(disc.policy_reward, batch, logp, rows_per_item=10), disc.policy_reward(batch, logp))
