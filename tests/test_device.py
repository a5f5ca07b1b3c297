"""The device option: cpu is the default and gives bit for bit what no device gave; cuda where torch sees
one (these tests skip without it: CI is CPU-only); an unusable device is one line before any work."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch
from conftest import TASK_NAMES
from test_train import TASK, TINY, demos  # noqa: F401

from sgf_cli.config import TrainConfig, TrainExpertConfig, torch_device
from sgf_cli.envs import VecEnv, get_task
from sgf_cli.errors import SgfError
from sgf_cli.marl.mappo import Mappo, MappoConfig
from stages import train, train_expert

CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device (CI is CPU-only)")
SMALL = MappoConfig(num_envs=4, rollout_steps=20, epochs=1, minibatches=2)


def _params(m: Mappo) -> list[torch.Tensor]:
    return [p.detach().cpu() for p in [*m.actor.parameters(), *m.critic.parameters()]]


def test_an_explicit_cpu_is_the_default_bit_for_bit():
    task = get_task("pursuit", n_agents=3)
    a, b = Mappo(task, SMALL, seed=3), Mappo(task, SMALL, seed=3, device="cpu")
    for m in (a, b):
        for _ in range(2):
            m.train_iteration()
    assert all(torch.equal(x, y) for x, y in zip(_params(a), _params(b), strict=True))


def test_bad_devices_are_one_line():
    with pytest.raises(SgfError, match="train.device: expected cpu, cuda or cuda:K, got 'gpu'"):
        torch_device("train.device", "gpu")
    with pytest.raises(SgfError, match="train.device: expected cpu, cuda or cuda:K"):
        torch_device("train.device", "meta")
    assert torch_device("train.device", "cpu") == torch.device("cpu")
    if not torch.cuda.is_available():
        with pytest.raises(SgfError, match="train.device: cuda asked for, but this torch .* sees no CUDA device"):
            torch_device("train.device", "cuda")


def test_train_refuses_a_missing_cuda_before_writing(demos, tmp_path):  # noqa: F811
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    with pytest.raises(SgfError, match="sees no CUDA device"):
        train.run(TASK, replace(TINY, device="cuda"), demos["aug"], tmp_path / "m")
    with pytest.raises(SgfError, match="sees no CUDA device"):
        train_expert.run(TASK, TrainExpertConfig(device="cuda", iterations=1), tmp_path / "e")
    assert not (tmp_path / "m").exists() and not (tmp_path / "e").exists()


@CUDA
@pytest.mark.parametrize("name", TASK_NAMES)
def test_cuda_worlds_match_cpu_worlds(name):
    task = get_task(name, n_agents=4)
    cpu, gpu = VecEnv(task, 8, seed=1), VecEnv(task, 8, seed=1, device="cuda")
    o1, o2 = cpu.reset(), gpu.reset()
    assert o2.device.type == "cuda"
    torch.testing.assert_close(o1, o2.cpu(), rtol=1e-5, atol=1e-5)
    gen = torch.Generator().manual_seed(0)
    for _ in range(30):
        act = torch.rand(8, 4, task.act_dim, generator=gen) * 2 - 1
        s1, s2 = cpu.step(act), gpu.step(act.cuda())
        torch.testing.assert_close(s1.reward, s2.reward.cpu(), rtol=1e-4, atol=1e-4)


@CUDA
def test_an_adversarial_run_on_cuda_writes_cpu_files(demos, tmp_path):  # noqa: F811
    res = train.run(TASK, replace(TINY, device="cuda"), demos["aug"], tmp_path / "m")
    assert res["rounds"] == TINY.iterations
    for name in ("policy.pt", "disc.pt"):
        payload = torch.load(tmp_path / "m" / name, weights_only=True)
        assert all(v.device.type == "cpu" for v in payload["state_dict"].values())
    more = train.run(TASK, replace(TINY, device="cuda", iterations=TINY.iterations + 1), demos["aug"],
                     tmp_path / "m", resume=True)
    assert more["rounds"] == TINY.iterations + 1


@CUDA
def test_expert_training_on_cuda(tmp_path):
    cfg = TrainExpertConfig(device="cuda", iterations=2, num_envs=4, rollout_steps=20, epochs=1, minibatches=1,
                            warm_start="scripted", warm_start_rounds=1, warm_start_samples=400, warm_start_steps=20,
                            warm_start_epochs=1, eval_episodes=2, checkpoint_every=1)
    res = train_expert.run(TASK, cfg, tmp_path / "e")
    assert (tmp_path / "e" / "policy.pt").is_file() and res is not None


def test_train_config_defaults_to_cpu():
    assert TrainConfig().device == "cpu" and TrainExpertConfig().device == "cpu"
