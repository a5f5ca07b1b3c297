"""The README's promise for a robot-side machine: `sgf deploy` of an export runs without torch (a '.[deploy]'
install), inside a project folder whose params.yaml is checked whole first. The deploy runs in a subprocess where
importing torch or torch.* fails as it does where torch is not installed; any attempt is reported."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from deploy_support import ENV

from sgf_cli.config import ExportConfig
from sgf_cli.envs import TASKS, get_task
from sgf_cli.marl.policy import GaussianActor, save_policy
from sgf_cli.task_names import TASK_NAMES
from stages import export as export_stage

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"

# What only the `full` extra installs (pyproject.toml), by import name: a '.[deploy]' machine has none of it.
FULL_ONLY = ("torch", "scipy", "pettingzoo", "gymnasium", "matplotlib", "imageio", "imageio_ffmpeg", "dvclive",
             "onnx", "websockets")

# `sgf ARGS` with FULL_ONLY unimportable; stderr's last line names every such import that was tried, if any.
NO_TORCH = '''
import sys
assert "torch" not in sys.modules, "torch was imported before sgf started"
tried = []

class NoTorch:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in FULL_ONLY:
            tried.append(name)
            raise ModuleNotFoundError(f"No module named {name!r} (made unimportable by the test)", name=name)
        return None

FULL_ONLY = {FULL_ONLY!r}
sys.meta_path.insert(0, NoTorch())
sys.argv = ["sgf", *sys.argv[1:]]
from sgf_cli.cli import main
try:
    main()
finally:
    if tried:
        print(f"TORCH IMPORT TRIED: {sorted(set(tried))}", file=sys.stderr)
'''.replace("{FULL_ONLY!r}", repr(set(FULL_ONLY)))


def _sgf_without_torch(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", NO_TORCH, *args], capture_output=True, text=True, env=ENV,
                          timeout=120, cwd=cwd)


@pytest.fixture
def project(tmp_path: Path) -> Path:
    """A project folder: the checkout's params.yaml (every section) and an export made by `sgf export`'s stage
    from a policy.pt, under export/."""
    shutil.copy(PARAMS, tmp_path / "params.yaml")
    task = get_task("rendezvous", n_agents=5)  # params.yaml's task
    actor = GaussianActor(task.obs_dim, task.act_dim, (32, 32), generator=torch.Generator().manual_seed(0)).eval()
    (tmp_path / "model").mkdir()
    save_policy(tmp_path / "model" / "policy.pt", actor, task, {"algo": "ma-airl", "variant": "sad"})
    export_stage.run(ExportConfig(pairs=4), str(tmp_path / "model"), tmp_path / "export")
    assert (tmp_path / "export" / "policy.onnx").is_file() and (tmp_path / "export" / "policy.json").is_file()
    return tmp_path


def test_deploy_of_an_export_in_a_project_folder_never_imports_torch(project: Path):
    r = _sgf_without_torch("deploy", "--backend", "sim", "--policy", "export", "--duration", "2", "--out", "run",
                           cwd=project)
    assert "TORCH IMPORT TRIED" not in r.stderr, r.stderr
    assert r.returncode == 0, r.stderr
    m = json.loads((project / "run" / "metrics.json").read_text())
    assert m["completed"] and m["task"] == "rendezvous" and m["n_agents"] == 5 and m["algo"] == "ma-airl"
    assert (project / "run" / "run.parquet").is_file()


def test_a_builtin_policy_without_torch_is_one_line_naming_it(project: Path):
    """The built-in policies take the task's constants from the task classes (torch): an error, no traceback."""
    r = _sgf_without_torch("deploy", "--backend", "sim", "--policy", "scripted", "--duration", "1", "--out", "run",
                           cwd=project)
    assert r.returncode == 2, r.stderr
    assert "--policy scripted, unlike an export, needs torch" in r.stderr and "Traceback" not in r.stderr
    assert not (project / "run").exists()


def test_the_torch_free_task_names_are_the_registry_s():
    """params.yaml is checked against sgf_cli.task_names (no torch); the registry must name the same tasks."""
    assert tuple(TASKS) == TASK_NAMES


def test_the_torch_free_evader_count_is_the_task_s():
    """deploy/observe counts a task's uncontrolled bodies without torch; the task class says the same."""
    from sgf_cli.deploy.observe import DEPLOYABLE, evaders
    from sgf_cli.envs import get_task

    for name in DEPLOYABLE:
        assert evaders({"name": name}) == get_task(name).n_uncontrolled, name
