"""MAPPO: the expert trainer, and the generator inside adversarial IRL.

    from sgf_cli.marl import Mappo, MappoConfig, Rollout, GaussianActor, save_policy, load_policy_file
"""

from sgf_cli.marl.critic import CentralCritic
from sgf_cli.marl.gae import gae
from sgf_cli.marl.mappo import CHECKPOINT_FORMAT, Mappo, MappoConfig, RewardFn, Rollout, actor_policy, true_reward
from sgf_cli.marl.normalize import RunningNorm
from sgf_cli.marl.policy import POLICY_FORMAT, GaussianActor, load_policy_file, policy_payload, save_policy

__all__ = ["CHECKPOINT_FORMAT", "POLICY_FORMAT", "CentralCritic", "GaussianActor", "Mappo", "MappoConfig", "RewardFn",
           "Rollout", "RunningNorm", "actor_policy", "gae", "load_policy_file", "policy_payload", "save_policy",
           "true_reward"]
