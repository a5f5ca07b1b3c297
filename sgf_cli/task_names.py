"""The task names, without the tasks: checking params.yaml needs them, and must not import torch (a robot-side
machine runs `sgf deploy` on an export without it). sgf_cli.envs.registry holds the classes of these names."""

from __future__ import annotations

TASK_NAMES = ("rendezvous", "pursuit", "vicsek")
