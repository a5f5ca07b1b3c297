"""`sgf export`: a trained policy (policy.pt) -> policy.onnx + policy.json for the robot side."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from sgf_cli.config import ExportConfig
from sgf_cli.data import file_sha256
from sgf_cli.deploy.runner import PolicyMismatch
from sgf_cli.envs import TaskParamError, task_from_params
from sgf_cli.errors import SgfError
from stages.io import atomic_dir, claim
from stages.policies import resolve


def run(cfg: ExportConfig, policy: str, out: str | Path, force: bool = False) -> dict:
    """force: replace an --out folder sgf did not write."""
    inputs = () if policy in ("scripted", "random") else (policy,)
    with claim(out, inputs, force=force):
        return _run(cfg, policy, Path(out), force)


def _run(cfg: ExportConfig, policy: str, out: Path, force: bool) -> dict:
    from sgf_cli.deploy.export import export_policy
    from sgf_cli.marl import load_policy_file

    path = resolve(policy)
    if path.suffix == ".json":
        raise SgfError(f"export: {path} is a scripted expert, which has no network to export "
                       "(deploy it with --policy scripted)")
    actor, task_params, meta = load_policy_file(path)
    try:
        task = task_from_params(task_params)
    except TaskParamError as e:
        raise SgfError(f"export: the task in {path} cannot be rebuilt ({e})") from None
    try:
        onnx_bytes, spec = export_policy(actor, task, file_sha256(path), meta={**meta, "file": path.name},
                                         pairs=cfg.pairs, seed=cfg.seed, atol=cfg.atol, opset=cfg.opset)
    except PolicyMismatch as e:
        raise SgfError(f"export: {e}") from None
    with atomic_dir(out, force=force) as tmp:
        (tmp / "policy.onnx").write_bytes(onnx_bytes)
        (tmp / "policy.json").write_text(json.dumps(spec, indent=1, sort_keys=True) + "\n")
    typer.echo(f"wrote {out}/policy.onnx ({len(onnx_bytes) / 1024:.0f} KiB, opset {cfg.opset}) and policy.json: "
               f"{task.name} N={task.n_agents}, obs_dim {task.obs_dim}, {cfg.pairs} recorded pairs checked "
               "with onnxruntime")
    return {"path": str(out), "sha256": spec["onnx"]["sha256"], "task": task.name, "n_agents": task.n_agents}
