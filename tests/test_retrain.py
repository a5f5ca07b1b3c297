"""`sgf retrain`: a fresh policy on the frozen learned reward, scored like any run; refused where the
reward cannot read the N asked for; a study cell at its confirmatory M carries the retrained score."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch
import yaml
from test_train import TASK, TINY, demos  # noqa: F401  (the module's demo files)

from sgf_cli.config import EvaluateConfig, Params
from sgf_cli.envs import get_task
from sgf_cli.irl.discriminator import disc_from_payload
from sgf_cli.irl.retrain import learned_reward
from sgf_cli.irl.trainer import rollout_transitions
from sgf_cli.marl.mappo import Mappo, MappoConfig
from stages import evaluate, retrain, train


@pytest.fixture(scope="module")
def models(tmp_path_factory, demos) -> dict[str, Path]:  # noqa: F811
    d = tmp_path_factory.mktemp("retrain")
    train.run(TASK, TINY, demos["aug"], d / "state")
    train.run(TASK, replace(TINY, disc_input="obs", shared_disc=True), demos["aug"], d / "obs-shared")
    return {"state": d / "state", "obs-shared": d / "obs-shared"}


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, weights_only=True)["state_dict"]


def test_retrain_writes_a_run_that_evaluate_scores(models, tmp_path):
    out = tmp_path / "retrained"
    res = retrain.run(replace(TINY, iterations=3, seed=5), models["state"], out)
    assert res["rounds"] == 3 and res["n_agents"] == 3 and res["variant"] == "sad" and res["reward"] == "g"
    assert json.loads((out / "scores.json").read_text())["rounds"] == 3  # its numbers for DVC, as every stage
    info = json.loads((out / "train.json").read_text())
    assert info["retrained_from"] == str(models["state"]) and info["seed"] == 5
    for k, v in _weights(models["state"] / "disc.pt").items():  # the reward it trained on, unchanged
        assert torch.equal(v, _weights(out / "disc.pt")[k]), k
    src, new = _weights(models["state"] / "policy.pt"), _weights(out / "policy.pt")
    assert any(not torch.equal(src[k], new[k]) for k in src)  # a fresh policy, not the adversarial one
    m = evaluate.run(None, EvaluateConfig(episodes=4, recovery_episodes=1), out, tmp_path / "eval")
    assert m["policy"] == "retrained" and m["episodes"] == 4 and "normalized_score" in m
    from sgf_cli.evaluation.report import is_grid_run

    assert not is_grid_run(m)  # a report of the grid never counts it as the cell's adversarial policy


def test_restarts_keep_the_start_the_learned_reward_ranks_first(models, tmp_path):
    """Three starts of 2 probe rounds: the one kept has the highest mean learned reward per step, and it is
    the very run `--seed` of it makes alone (so its other starts change nothing but the choice)."""
    res = retrain.run(replace(TINY, iterations=3, seed=7, retrain_restarts=3, retrain_probe=2), models["state"],
                      tmp_path / "best")
    probes = res["restart_learned_reward"]
    assert res["restart_seeds"] == [7, 8, 9] and len(set(probes)) == 3
    chosen = res["restart_seed"]
    assert probes[chosen - 7] == max(probes) and res["rounds"] == 3 and res["rounds_trained"] == 3 + 2 * 2
    assert json.loads((tmp_path / "best" / "train.json").read_text())["restart_seed"] == chosen
    alone = retrain.run(replace(TINY, iterations=3, seed=chosen), models["state"], tmp_path / "alone")
    assert "restart_seed" not in alone
    for k, v in _weights(tmp_path / "alone" / "policy.pt").items():
        assert torch.equal(v, _weights(tmp_path / "best" / "policy.pt")[k]), k


def test_the_reward_it_trains_on_is_the_learned_one(models):
    task = get_task("rendezvous", n_agents=3, max_steps=30)
    disc = disc_from_payload(torch.load(models["state"] / "disc.pt", weights_only=True), task)
    trainer = Mappo(task, MappoConfig(num_envs=4, rollout_steps=30), seed=0)
    rollout = trainer.collect()
    got, stats = learned_reward(disc)(rollout)
    want = disc.recovered_reward(rollout_transitions(rollout)).reshape(rollout.reward.shape)
    assert torch.allclose(got, want) and not torch.allclose(got, rollout.reward) and stats == {}
    batch = rollout_transitions(rollout)  # shaped: AIRL's f = g + gamma h(s') - h(s), what its generator saw
    shaped = learned_reward(disc, "shaped")(rollout)[0].reshape(-1, task.n_agents)
    assert torch.allclose(shaped, disc.reward_g(batch) + disc.shaping(batch), atol=1e-6)
    assert not torch.allclose(shaped, got.reshape(-1, task.n_agents))
    # soft: the generator's reward in the loop, f - log pi(a|o) of the policy being trained
    soft = learned_reward(disc, "soft", trainer.actor)(rollout)[0].reshape(-1, task.n_agents)
    with torch.no_grad():
        logp = trainer.actor.log_prob(batch.obs, batch.action)
    assert torch.allclose(soft, shaped - logp, atol=1e-5) and not torch.allclose(soft, shaped, atol=1e-3)
    with pytest.raises(ValueError, match="soft needs the policy"):
        learned_reward(disc, "soft")
    assert not any(p.requires_grad for p in disc.parameters())  # frozen: nothing can train it


def test_another_n_only_for_a_reward_that_reads_it(models, tmp_path, monkeypatch, capsys):
    from cli_support import run_cli

    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(monkeypatch, capsys, "retrain", "--reward", str(models["state"]), "--out", "r5",
                           "--n-agents", "5", "--iterations", "1")
    assert code != 0 and "global state of N = 3" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r5").exists()
    same_size = get_task("rendezvous", n_agents=5).obs_dim == get_task("rendezvous", n_agents=3).obs_dim
    code, _, err = run_cli(monkeypatch, capsys, "retrain", "--reward", str(models["obs-shared"]), "--out", "r5",
                           "--n-agents", "5", "--iterations", "1", "--set", "train.num_envs=4",
                           "--set", "train.rollout_steps=20")
    if same_size:
        assert code == 0, err
        assert json.loads((tmp_path / "r5" / "metrics.json").read_text())["n_agents"] == 5
    else:
        assert code != 0 and "observation has" in err


def test_a_study_cell_at_the_confirmatory_m_is_retrained(tmp_path, monkeypatch):
    from test_sweep import tiny_params

    from sgf_cli.config import SweepConfig
    from stages import sweep

    monkeypatch.chdir(tmp_path)
    params = tiny_params(tmp_path / "params.yaml", [20], ["sad"])
    p = yaml.safe_load(params.read_text())
    p["study"].update(root="st", tasks=["rendezvous"], agents=[3], demos={"rendezvous": [20, 30]}, algos=["ma-gail"],
                      variants=["sad"], seeds=[0], confirm={"rendezvous": 20}, confirm_seeds=[],
                      retrain={"rendezvous": [0]}, sets={})
    params.write_text(yaml.safe_dump(p, sort_keys=False))
    from stages import study

    cells = study.cells(Params.read(params))
    assert [c.retrain for c in cells] == [True, False]  # only at the confirmatory M
    res = sweep.run(Params.read(params), SweepConfig(jobs=1), cells=cells)
    assert not res.failed, res.failed
    m20 = json.loads(Path("st/cells/rendezvous-n3-m20-ma-gail-sad-s0/metrics.json").read_text())
    m30 = json.loads(Path("st/cells/rendezvous-n3-m30-ma-gail-sad-s0/metrics.json").read_text())
    assert set(m20["retrained"]) >= {"normalized_score", "return_mean", "rounds"} and m20["retrained"]["rounds"] == 2
    assert "retrained" not in m30
    # each run's true return per round is committed with the metrics, so a stopping rule can be chosen later
    assert len(m30["curve"]) == m30["rounds_used"] and len(m20["retrained"]["curve"]) == 2


def test_the_retrain_form_rehashes_only_the_cells_that_retrain(tmp_path):
    """--set train.retrain_reward=shaped (or restarts) redoes the cells that retrain, never the others (their
    training is the same), and an unfinished run may resume under another form."""
    from dataclasses import replace as dc_replace

    from stages.grid import Cell, cell_job
    from stages.train import RESUMABLE

    params = Params({"train": {"iterations": 3}})
    plain = Cell("st", "rendezvous", 3, 20, "ma-airl", "sad", 0)
    retrains = dc_replace(plain, retrain=True)
    shaped = Params(params.file, ("train.retrain_reward=shaped",))
    assert cell_job(plain, shaped).hash == cell_job(plain, params).hash
    assert cell_job(retrains, shaped).hash != cell_job(retrains, params).hash
    assert "retrain_reward" in RESUMABLE
    probe = Params(params.file, ("train.retrain_probe=30",))  # read only with restarts
    assert cell_job(retrains, probe).hash == cell_job(retrains, params).hash
    restarts = Params(params.file, ("train.retrain_restarts=4",))
    assert cell_job(retrains, restarts).hash != cell_job(retrains, params).hash
    assert cell_job(retrains, Params(restarts.file, ("train.retrain_restarts=4", "train.retrain_probe=30"))).hash \
        != cell_job(retrains, restarts).hash
    assert cell_job(plain, restarts).hash == cell_job(plain, params).hash


def test_shaped_is_refused_for_a_gail_reward(demos, tmp_path, monkeypatch, capsys):  # noqa: F811
    """GAIL's logit has no shaping term: 'shaped' would silently be g, so it is refused in one line."""
    from cli_support import run_cli

    train.run(TASK, replace(TINY, algo="ma-gail"), demos["aug"], tmp_path / "gail")
    capsys.readouterr()  # the training's own progress
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(monkeypatch, capsys, "retrain", "--reward", "gail", "--out", "r", "--reward-form", "shaped",
                           "--iterations", "1")
    assert code == 2 and "ma-gail's, which has no shaping term" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists()


def test_a_kept_snapshot_is_the_reward_retrain_freezes(demos, tmp_path, monkeypatch, capsys):  # noqa: F811
    """train.reward_snapshots keeps the reward as it stood after those rounds; --snapshot K retrains on it."""
    from cli_support import run_cli

    run = tmp_path / "run"
    train.run(TASK, replace(TINY, iterations=3, reward_snapshots=[1, 3]), demos["aug"], run)
    kept = {r: _weights(run / "snapshots" / f"r00{r}" / "disc.pt") for r in (1, 3)}
    final = _weights(run / "disc.pt")
    assert sorted(p.name for p in (run / "snapshots").iterdir()) == ["r001", "r003"]
    assert all(torch.equal(kept[3][k], final[k]) for k in final)  # the last round's snapshot is the final reward
    assert any(not torch.equal(kept[1][k], final[k]) for k in final)  # round 1's is an earlier one
    res = retrain.run(replace(TINY, iterations=1, retrain_snapshot=1), run, tmp_path / "r1")
    assert res["reward_snapshot"] == 1
    assert all(torch.equal(kept[1][k], _weights(tmp_path / "r1" / "disc.pt")[k]) for k in final)
    capsys.readouterr()
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(monkeypatch, capsys, "retrain", "--reward", "run", "--out", "r2", "--snapshot", "2",
                           "--iterations", "1")
    assert code == 2 and "kept no reward at round 2 (kept: 1, 3)" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r2").exists()
    code, _, err = run_cli(monkeypatch, capsys, "train", "--demos", str(demos["aug"]), "--out", "t", "--task",
                           "rendezvous", "--n-agents", "3", "--set", "train.iterations=2", "--set",
                           "train.reward_snapshots=[5]")
    assert code == 2 and "train.reward_snapshots: rounds must lie in 1..train.iterations (2), got [5]" in err
    assert not (tmp_path / "t").exists()
