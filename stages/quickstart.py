"""`make quickstart`: the pipeline's main job on a small embedded default."""

from __future__ import annotations

from sgf_cli.config import TaskConfig
from stages import rollout


def main() -> None:
    for name, n in (("rendezvous", 5), ("pursuit", 5), ("vicsek", 5)):
        for policy in ("scripted", "random"):
            rollout.run(TaskConfig(name=name, n_agents=n), policy=policy, episodes=20, seed=0)


if __name__ == "__main__":
    main()
