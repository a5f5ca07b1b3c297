"""Retrain on a frozen ensemble of one run's reward snapshots: a prototype, run from the repository root.

    python docs/results/retrain-snapshot/ensemble.py CELL SEED OUT ROUND [ROUND ...]   (ROUND 0: the final reward)

The reward is the mean of the snapshots' g, each standardised by its mean and std on a fixed reference (the
run's M expert transitions and 10 random-policy episodes, so every snapshot spans poor to expert behaviour on
one scale). It runs `sgf retrain`'s own stage with the ensemble in place of the one discriminator it loads
(OUT/disc.pt is the last snapshot's, for the record), so budget, seed and outputs are `sgf retrain`'s; score OUT
with `sgf evaluate --model OUT`. Not in the product: on the validation seeds it did not beat a single snapshot
(README.md here).
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from torch import nn

import stages.retrain as stage
from sgf_cli.config import Params, TrainConfig
from sgf_cli.data import collect, read_demos
from sgf_cli.envs.rollout import random_policy
from sgf_cli.errors import SgfError
from sgf_cli.irl.batch import TransitionBatch
from sgf_cli.irl.discriminator import Discriminator, disc_payload
from sgf_cli.marl.policy import read_torch_file
from stages.evaluate import read_train_info


class Ensemble(nn.Module):
    """What `learned_reward` reads of a discriminator (n, recovered_reward), over several of them."""

    def __init__(self, discs: list[Discriminator], reference: TransitionBatch):
        super().__init__()
        self.discs, self.n = nn.ModuleList(discs), discs[0].n
        with torch.no_grad():
            gs = [d.recovered_reward(reference) for d in discs]
        self.register_buffer("mu", torch.stack([g.mean() for g in gs]))
        self.register_buffer("sd", torch.stack([g.std() for g in gs]))

    def recovered_reward(self, batch: TransitionBatch, shaped: bool = False) -> torch.Tensor:
        zs = [(d.recovered_reward(batch) - m) / s for d, m, s in zip(self.discs, self.mu, self.sd, strict=True)]
        return sum(zs) / len(zs)


def main(cell: Path, seed: int, out: str, rounds: list[int]) -> None:
    model = cell / "model"
    info = read_train_info(model)
    payloads = [read_torch_file(stage.reward_file(model, r), "reward") for r in rounds]
    load_one = stage.disc_from_payload

    def load_ensemble(payload: dict, task) -> Ensemble:
        team = cell.parents[1] / "teams" / f"{task.name}-n{task.n_agents}"
        demos = read_demos(team / "demos.parquet", task, transitions=int(info["demos"]))
        rnd, _ = collect(task, random_policy(task, torch.Generator().manual_seed(5)), 10, 5, {"expert": "random"})
        reference = TransitionBatch.cat([TransitionBatch.from_demos(d, task) for d in (demos, rnd)])
        return Ensemble([load_one(p, task) for p in payloads], reference)

    stage.disc_from_payload = load_ensemble
    stage.disc_payload = lambda ens: disc_payload(ens.discs[-1])
    sets = [f"train.seed={seed}", f"task.name={info['task']}", f"task.n_agents={info['n_agents']}"]
    stage.run(Params.read("params.yaml", sets).section(TrainConfig), model, out)


if __name__ == "__main__":
    try:
        main(Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3], [int(r) for r in sys.argv[4:]])
    except SgfError as e:
        sys.exit(f"ensemble.py: {e}")
