"""Other batched multi-agent simulators, timed the way `sgf bench envs` times ours, so the comparison is made
side by side in one process rather than quoted from somewhere else.

VMAS's simple_spread (N agents cover N landmarks) is the nearest peer of rendezvous: point masses in a
box, continuous actions, one observation per agent. It never ends an episode, so its worlds are not reset.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from sgf_cli.bench.envs import mlp_policy, timed

PEERS = ("vmas simple_spread",)


class PeerMissing(RuntimeError):
    """The peer's package is not installed (it is optional: the `peers` extra)."""


@dataclass(frozen=True)
class PeerSpeed:
    """Agent-steps per second of a peer, with fixed actions and with the same 2x64 MLP in the loop."""

    peer: str
    n_agents: int
    batch: int
    fixed: float
    policy: float

    def as_dict(self) -> dict[str, float | int | str]:
        return asdict(self)


def vmas_speed(n_agents: int, batch: int, seconds: float, policy: bool, seed: int = 0, clock: str = "wall") -> float:
    """Agent-steps/s of VMAS simple_spread with `batch` worlds on the CPU."""
    try:
        import vmas
    except ImportError:
        raise PeerMissing("vmas is not installed (pip install '.[peers]')") from None
    env = vmas.make_env("simple_spread", num_envs=batch, device="cpu", continuous_actions=True, clamp_actions=True,
                        n_agents=n_agents, seed=seed)  # clamped, as our tasks clamp
    obs = env.reset()
    mlp = mlp_policy(obs[0].shape[-1], 2, seed)
    fixed = list(torch.rand(n_agents, batch, 2, generator=torch.Generator().manual_seed(seed)) * 2 - 1)
    with torch.inference_mode():
        state = [obs]

        def step() -> None:
            # [N, B, 2] from one network shared by the agents, as our MLP is
            actions = list(mlp(torch.stack(state[0]))) if policy else fixed
            state[0] = env.step(actions)[0]

        return timed(step, seconds, clock=clock) * batch * n_agents


def peer_speed(n_agents: int, batch: int, seconds: float, seed: int = 0, clock: str = "wall") -> PeerSpeed:
    return PeerSpeed(PEERS[0], n_agents, batch,
                     fixed=vmas_speed(n_agents, batch, seconds, policy=False, seed=seed, clock=clock),
                     policy=vmas_speed(n_agents, batch, seconds, policy=True, seed=seed, clock=clock))
