"""sgf export: ONNX parity with the torch actor for several agent counts and dynamic axes; policy.json
checks that refuse tampered pairs, a sidecar of another model, and the wrong task or robot count."""

from __future__ import annotations

import copy
import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from deploy_support import ENV, SGF, LinearPD

from sgf_cli.deploy.export import export_policy, parity
from sgf_cli.deploy.runner import PolicyMismatch, sha256, verify
from sgf_cli.envs import get_task
from sgf_cli.marl.policy import GaussianActor, save_policy


def _actor(task, seed=0):
    gen = torch.Generator().manual_seed(seed)
    actor = GaussianActor(task.obs_dim, task.act_dim, (32, 32), generator=gen)
    # A normaliser that has seen data, so the statistics inside the graph matter.
    actor.obs_norm.update(torch.randn(500, task.obs_dim, generator=gen) * 3.0 + 1.0)
    with torch.no_grad():
        for p in actor.net.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=gen))
    return actor.eval()


@pytest.mark.parametrize(("name", "n"), [("rendezvous", 2), ("rendezvous", 5), ("rendezvous", 10), ("pursuit", 4)])
def test_onnx_parity_with_torch(name, n):
    task = get_task(name, n_agents=n)
    actor = _actor(task, n)
    onnx, spec = export_policy(actor, task, "x" * 64, pairs=4)
    gen = torch.Generator().manual_seed(1)
    for shape in [(1, n, task.obs_dim), (7, n, task.obs_dim), (3, 1, task.obs_dim), (2, n + 3, task.obs_dim)]:
        obs = torch.randn(*shape, generator=gen) * 2.0  # both leading axes are dynamic
        assert parity(onnx, spec, actor, obs) < 1e-5
    state = task.reset(gen, 16)
    assert parity(onnx, spec, actor, task.observe(state)) < 1e-5
    assert spec["n_agents"] == n and spec["obs_dim"] == task.obs_dim and spec["onnx"]["sha256"] == sha256(onnx)
    assert spec["roles"] == {"agent": n, "evader": 1 if name == "pursuit" else 0}
    assert np.allclose(spec["observation"]["normalisation"]["buffers"]["obs_norm.mean"], actor.obs_norm.mean.numpy())
    runner = verify(onnx, spec)
    assert np.abs(runner(np.full((n, task.obs_dim), 50.0, np.float32))).max() <= 1.0  # clipped to the action box


def test_tampered_pairs_and_mismatched_sidecars_are_refused():
    task = get_task("rendezvous", n_agents=3)
    onnx, spec = export_policy(_actor(task), task, "x" * 64, pairs=4)
    verify(onnx, spec)
    bad = copy.deepcopy(spec)
    bad["pairs"]["action"][2][1][0] += 1e-3
    with pytest.raises(PolicyMismatch, match="recorded input/output pairs do not match"):
        verify(onnx, bad)
    bad = copy.deepcopy(spec)
    bad["pairs"]["obs"][0][0][5] += 0.01
    with pytest.raises(PolicyMismatch, match="observe"):
        verify(onnx, bad)
    other, _ = export_policy(_actor(task, seed=9), task, "x" * 64, pairs=4)
    with pytest.raises(PolicyMismatch, match="does not match policy.onnx"):
        verify(other, spec)  # the sidecar of another model
    forged = copy.deepcopy(spec)
    forged["onnx"]["sha256"] = sha256(other)  # a forged hash still fails on the recorded pairs
    with pytest.raises(PolicyMismatch, match="pairs do not match"):
        verify(other, forged)
    bad = copy.deepcopy(spec)
    bad["pairs"]["state"] = bad["pairs"]["state"][:1]
    with pytest.raises(PolicyMismatch, match="shapes"):
        verify(onnx, bad)


def test_formation_exports_through_its_fleet_twin():
    """A task that joined with no line in deploy/ exports, its recorded observations re-checked by its twin."""
    task = get_task("formation", n_agents=4)
    onnx, spec = export_policy(_actor(task), task, "x" * 64, pairs=4)
    assert spec["task"]["name"] == "formation" and spec["roles"] == {"agent": 4, "evader": 0}
    verify(onnx, spec)


def test_vicsek_cannot_be_exported():
    task = get_task("vicsek", n_agents=3)
    with pytest.raises(PolicyMismatch, match="cannot be deployed"):
        export_policy(_actor(task), task, "x" * 64)


def _sgf(*args, cwd, timeout=120):
    """`sgf ARGS` where no params.yaml applies (the task config is then the defaults: rendezvous, N = 5)."""
    return subprocess.run([*SGF, *args], capture_output=True, text=True, env=ENV, timeout=timeout, cwd=cwd)


def test_export_and_deploy_commands(tmp_path):
    """sgf export of a policy.pt, then sgf deploy of the export on the sim backend -- whose process never
    imports torch -- and the refusals of a wrong task, robot count or a tampered sidecar."""
    task = get_task("rendezvous", n_agents=3)
    actor = _actor(task)
    (tmp_path / "expert").mkdir()
    save_policy(tmp_path / "expert" / "policy.pt", actor, task, {"algo": "ma-airl", "variant": "sad"})
    r = _sgf("export", "--policy", str(tmp_path / "expert"), "--out", str(tmp_path / "export"), "--pairs", "5",
             cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    spec = json.loads((tmp_path / "export" / "policy.json").read_text())
    assert len(spec["pairs"]["state"]) == 5 and spec["source"]["meta"]["algo"] == "ma-airl"
    code = ("import sys; from sgf_cli.cli import main; sys.argv = ['sgf'] + sys.argv[1:]\n"
            "try:\n    main()\nfinally:\n    assert 'torch' not in sys.modules, 'deploy imported torch'")
    run = [sys.executable, "-c", code, "deploy", "--backend", "sim", "--policy", str(tmp_path / "export"),
           "--n-agents", "3", "--duration", "3", "--out", str(tmp_path / "run")]
    # Run where there is no params.yaml (test_deploy_without_torch runs deploy in a project folder with one).
    r = subprocess.run(run, capture_output=True, text=True, env=ENV, timeout=120, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["completed"] and m["n_agents"] == 3 and m["algo"] == "ma-airl" and m["variant"] == "sad"
    r = _sgf("deploy", "--backend", "sim", "--policy", str(tmp_path / "export"), "--duration", "1", "--out",
             str(tmp_path / "run-own"), cwd=tmp_path)  # no flag: the export's own task and N (params.yaml says 5)
    assert r.returncode == 0, r.stderr
    r = _sgf("deploy", "--backend", "sim", "--policy", str(tmp_path / "export"), "--n-agents", "5", "--duration",
             "1", "--out", str(tmp_path / "run5"), cwd=tmp_path)
    assert r.returncode == 2 and "policy.json is for rendezvous with 3 agents" in r.stderr
    r = _sgf("deploy", "--backend", "sim", "--policy", str(tmp_path / "export"), "--n-agents", "3", "--robots", "4",
             "--duration", "1", "--out", str(tmp_path / "run2"), cwd=tmp_path)
    assert r.returncode == 2 and "fleet has 4 agent robots" in r.stderr
    spec["pairs"]["action"][0][0][0] += 0.5
    (tmp_path / "export" / "policy.json").write_text(json.dumps(spec))
    r = _sgf("deploy", "--backend", "sim", "--policy", str(tmp_path / "export"), "--n-agents", "3", "--duration", "1",
             "--out", str(tmp_path / "run2"), cwd=tmp_path)
    assert r.returncode == 2 and "tampered" in r.stderr
    assert not (tmp_path / "run2").exists()


def test_linear_pd_reproduces_the_scripted_law():
    """The helper the end-to-end tests deploy: an exportable policy that is exactly the PD law."""
    task = get_task("rendezvous", n_agents=5)
    gen = torch.Generator().manual_seed(0)
    state = task.reset(gen, 64)
    for _ in range(5):
        state = task.step(state, task.random_action(state, gen))[0]
    with torch.no_grad():
        a = LinearPD(task)(task.observe(state)).clamp(-1, 1)
    assert torch.allclose(a, task.scripted_action(state), atol=1e-5)
    onnx, spec = export_policy(LinearPD(task), task, "x" * 64)
    assert parity(onnx, spec, LinearPD(task), task.observe(state)) < 1e-5
