"""SGDA: augmented rows are exactly rho(g) of their source rows and replay through the simulator;
`sgf augment` refuses bad input with one line and leaves outputs alone."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from cli_support import run_cli
from conftest import TASK_NAMES

from sgf_cli.data import augment, augmented_meta, collect, read_demos, read_meta, replay, write_demos
from sgf_cli.envs import get_task
from sgf_cli.envs.rollout import scripted_policy
from sgf_cli.symmetry import dihedral


def small(name: str, n: int = 4):
    return get_task(name, n_agents=n, max_steps={"pursuit": 80}.get(name, 30))


def demos_of(task, episodes: int = 8, with_obs: bool = True):
    pol = scripted_policy(task, torch.Generator().manual_seed(5))
    return collect(task, pol, episodes, 5, {"expert": "scripted"}, with_obs=with_obs, num_envs=8)[0]


@pytest.mark.parametrize("name", TASK_NAMES)
def test_augmented_rows_are_exactly_rho_g_of_their_source_rows(name):
    task = small(name)
    d = demos_of(task)
    group = dihedral(4)
    aug = augment(d, task, group, augmented_meta(d.meta, group, True, "0" * 64))
    assert len(aug) == 8 * len(d)
    lay = task.layouts
    for g in range(8):
        rows = aug.g == g
        src = aug.source[rows]
        assert torch.equal(src, torch.arange(len(d)))
        assert torch.equal(aug.state[rows], lay.state.transform(d.state, group, g))
        assert torch.equal(aug.next_state[rows], lay.state.transform(d.next_state, group, g))
        assert torch.equal(aug.action[rows], task.transform_action(d.action, g))
        assert torch.equal(aug.obs[rows], lay.obs.transform(d.obs, group, g))
        assert torch.equal(aug.next_obs[rows], lay.obs.transform(d.next_obs, group, g))
        for col in ("episode", "step", "reward", "terminated", "truncated"):
            assert torch.equal(getattr(aug, col)[rows], getattr(d, col)), col
    # A reflection really moves things: the images are not copies.
    assert not torch.equal(aug.state[aug.g == 4], d.state)


@pytest.mark.parametrize("name", TASK_NAMES)
def test_replaying_augmented_rows_reproduces_their_next_states(name):
    task = small(name)
    d = demos_of(task, with_obs=False)
    if task.termination:
        assert bool(d.terminated.any())  # captures, whose next state is the final one
    group = dihedral(4)
    aug = augment(d, task, group, augmented_meta(d.meta, group, True, "0" * 64))
    res = replay(task, aug)
    assert res.rows == len(aug)
    assert res.state < 1e-4 and res.reward < 1e-5 and res.flags == 0
    # Observations of the transformed states are the transformed observations (the equivariance SGDA relies on).
    obs, next_obs = aug.observations(task)
    ref_obs, ref_next = demos_of(task).observations(task)
    for g in range(8):
        assert torch.allclose(obs[aug.g == g], task.layouts.obs.transform(ref_obs, group, g), atol=1e-4)
        assert torch.allclose(next_obs[aug.g == g], task.layouts.obs.transform(ref_next, group, g), atol=1e-4)
    # And the check does detect a wrong transition: pair each state with another row's action.
    wrong = dataclasses.replace(aug, action=aug.action.roll(8, 0))
    assert replay(task, wrong).state > 1e-2


def test_an_approximate_group_is_marked_and_replays_inexactly():
    task = small("rendezvous")
    d = demos_of(task, with_obs=False)
    group = dihedral(8)
    with pytest.raises(ValueError, match="D8 is not an exact symmetry"):
        task.require_symmetry(group)
    aug = augment(d, task, group, augmented_meta(d.meta, group, False, "0" * 64))
    assert len(aug) == 16 * len(d) and aug.meta.augmented["exact"] is False
    assert torch.equal(aug.state[aug.g == 0], d.state)
    assert replay(task, aug).state > 1e-3  # the 45-degree images leave the square arena's dynamics


# -- the command -----------------------------------------------------------------------------


@pytest.fixture
def demo_file(tmp_path):
    task = small("pursuit")
    path = tmp_path / "demos.parquet"
    write_demos(path, demos_of(task, with_obs=False))
    return task, path


def test_sgf_augment_writes_provenance_and_checks(monkeypatch, capsys, demo_file, tmp_path):
    task, src = demo_file
    out = tmp_path / "aug.parquet"
    code, stdout, err = run_cli(monkeypatch, capsys, "augment", "--in", str(src), "--out", str(out), "--check", "300")
    assert code == 0, err
    meta = read_meta(out, task, augmented=True)
    src_meta = read_meta(src)
    assert meta.rows == 8 * src_meta.rows and meta.episodes == src_meta.episodes
    prov = meta.augmented
    from sgf_cli.data import file_sha256

    assert prov["source_sha256"] == file_sha256(src) and prov["group"] == "D4" and prov["exact"] is True
    assert prov["images"] == 8 and prov["source_rows"] == src_meta.rows
    assert meta.group["name"] == "D4" and meta.producer == src_meta.producer
    line = [x for x in stdout.splitlines() if x.startswith("check:")][0]
    assert "300 random augmented transitions" in line and "0 flag mismatches" in line
    dev = float(line.split("max |step(s,a) - s'| ")[1].split(" ")[0])
    excess = float(line.split("at most ")[1].split(" ")[0])
    assert dev < 1e-4 and excess < 1e-4
    aug = read_demos(out, task, augmented=True, transitions=10)
    assert len(aug) == 80
    # D2 is a subgroup of D4 (exact); D8 needs --approximate.
    code, _, err = run_cli(monkeypatch, capsys, "augment", "--in", str(src), "--out", str(tmp_path / "d2.parquet"),
                           "--group", "D2")
    assert code == 0, err
    assert read_meta(tmp_path / "d2.parquet").augmented["images"] == 4
    code, _, err = run_cli(monkeypatch, capsys, "augment", "--in", str(src), "--out", str(tmp_path / "d8.parquet"),
                           "--group", "D8", "--approximate", "--check", "50")
    assert code == 0, err
    assert read_meta(tmp_path / "d8.parquet").augmented["exact"] is False


def test_a_recorded_file_keeps_its_block_and_drops_untransformable_columns(monkeypatch, capsys, tmp_path):
    task = small("rendezvous")
    d = demos_of(task, episodes=2)
    rec = {"rate_hz": 20.0, "scale": 0.02}
    # A robot does not move as the simulator says: its next states are off by up to 0.5.
    off = (torch.rand(d.next_state.shape, generator=torch.Generator().manual_seed(0)) - 0.5)
    d = dataclasses.replace(d, meta=dataclasses.replace(d.meta, recorded=rec), next_state=d.next_state + off,
                            extra={"command": torch.zeros(len(d), task.n_agents, 2)})
    write_demos(tmp_path / "rec.parquet", d)
    code, out, err = run_cli(monkeypatch, capsys, "augment", "--in", str(tmp_path / "rec.parquet"),
                             "--out", str(tmp_path / "aug.parquet"), "--check", "200")
    assert code == 0 and "extra columns command" in err
    # The images replay as badly as their source rows, and no worse: the check judges the augmenter.
    line = [x for x in out.splitlines() if x.startswith("check:")][0]
    dev = float(line.split("max |step(s,a) - s'| ")[1].split(" ")[0])
    source = float(line.split("s'| ")[1].split("(")[1].split(" ")[0])
    excess = float(line.split("at most ")[1].split(" ")[0])
    assert dev > 0.3 and source > 0.3 and excess < 1e-4
    aug = read_demos(tmp_path / "aug.parquet", task, augmented=True)
    assert aug.meta.recorded == rec and not aug.extra and len(aug) == 8 * len(d)
    assert torch.equal(aug.obs[aug.g == 3], task.layouts.obs.transform(d.obs, dihedral(4), 3))


def _bad_inputs(tmp_path: Path, src: Path, aug: Path) -> dict[str, tuple[list[str], str]]:
    text = tmp_path / "notes.parquet"
    text.write_text("not parquet\n")
    cut = tmp_path / "cut.parquet"
    raw = src.read_bytes()
    cut.write_bytes(raw[: len(raw) - 100])
    return {
        "missing": (["--in", str(tmp_path / "none.parquet")], "error: demos: no such file"),
        "not parquet": (["--in", str(text)], "is not a Parquet file"),
        "truncated": (["--in", str(cut)], "is truncated"),
        "inexact group": (["--in", str(src), "--group", "D8"], "error: augment.group: D8 is not an exact symmetry"),
        "bad group": (["--in", str(src), "--group", "Z3"], "error: augment.group: expected a dihedral group"),
        "already augmented": (["--in", str(aug)], "is already augmented (D4)"),
        "another task": (["--in", str(src), "--task", "rendezvous", "--n-agents", "4"],
                         "error: demos: task is pursuit, expected rendezvous"),
        "another n": (["--in", str(src), "--task", "pursuit", "--n-agents", "6",
                       "--set", "task.params={max_steps: 80}"],
                      "error: demos: n_agents is 4, expected 6"),
        "same file": (["--in", str(src), "--out", str(src)], "is, or holds, the input"),
    }


def test_bad_input_gets_one_line_and_leaves_outputs_alone(monkeypatch, capsys, demo_file, tmp_path):
    _, src = demo_file
    aug = tmp_path / "aug.parquet"
    assert run_cli(monkeypatch, capsys, "augment", "--in", str(src), "--out", str(aug))[0] == 0
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    earlier = tmp_path / "earlier.parquet"
    earlier.write_bytes(b"an earlier output")
    for what, (args, message) in _bad_inputs(tmp_path, src, aug).items():
        fresh = tmp_path / f"out_{what.replace(' ', '_')}.parquet"
        for out in (fresh, earlier):
            argv = ["augment", "--out", str(out), *args] if "--out" not in args else ["augment", *args]
            code, _, err = run_cli(monkeypatch, capsys, *argv)
            lines = err.strip().splitlines()
            assert code == 2 and len(lines) == 1 and message in lines[0], (what, err)
            assert not fresh.exists(), what
            assert earlier.read_bytes() == b"an earlier output", what
    for name, data in before.items():
        assert (tmp_path / name).read_bytes() == data
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_installed_command_exits_non_zero_with_one_line(tmp_path):
    bad = tmp_path / "x.parquet"
    bad.write_text("hello")
    sgf = Path(sys.executable).parent / "sgf"
    proc = subprocess.run([str(sgf), "augment", "--in", str(bad), "--out", str(tmp_path / "o.parquet")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"error: demos: {bad} is not a Parquet file"
    assert not (tmp_path / "o.parquet").exists()


def test_check_fails_when_simulator_demos_do_not_replay(tmp_path, monkeypatch, capsys):
    """Collected demos replay through their simulator to ~1e-6; a file whose rows do not (changed values,
    a stale file without its checksum) fails --check instead of printing 16.7 and exiting 0."""
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    from sgf_cli.data.schema import META_KEY

    src = tmp_path / "d.parquet"
    assert run_cli(monkeypatch, capsys, "collect", "--task", "rendezvous", "--n-agents", "3", "--expert", "scripted",
                   "--episodes", "4", "--out", str(src), "--set", "task.params={max_steps: 20}")[0] == 0
    table = pq.read_table(src)
    s = table.column("next_state").combine_chunks().to_numpy_ndarray().copy()
    s[:, :] += 5.0
    i = table.column_names.index("next_state")
    table = table.set_column(i, "next_state", pa.FixedShapeTensorArray.from_numpy_ndarray(s))
    bad = tmp_path / "bad.parquet"
    pq.write_table(table.replace_schema_metadata({META_KEY: table.schema.metadata[META_KEY]}), bad)
    assert json.loads(table.schema.metadata[META_KEY])["producer"]["stage"] == "collect"
    code, _, err = run_cli(monkeypatch, capsys, "augment", "--in", str(bad), "--out", str(tmp_path / "a.parquet"),
                           "--check", "20")
    assert code != 0 and "deviate by" in err and not (tmp_path / "a.parquet").exists()
    code, _, err = run_cli(monkeypatch, capsys, "augment", "--in", str(src), "--out", str(tmp_path / "a.parquet"),
                           "--check", "20")
    assert code == 0, err
