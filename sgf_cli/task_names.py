"""The tasks as a machine without torch knows them: checking params.yaml needs their names, and a robot-side
machine runs `sgf deploy` on an export without torch. sgf_cli.envs.registry holds the classes of these names."""

from __future__ import annotations

TASK_NAMES = ("rendezvous", "pursuit", "vicsek", "formation")

# The torch-free twin of a task's observation (sgf_cli/deploy/observe.py's TWINS) that a fleet runs it with; a
# task not named here cannot be deployed (Vicsek lives on a torus). The tests check each twin against its tasks.
FLEET_TWINS = {"rendezvous": "point_masses", "pursuit": "pursuit", "formation": "point_masses"}
