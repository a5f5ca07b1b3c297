"""The Parquet demo format: round trip, plain-pyarrow readability, selection, and refusing bad files."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from conftest import TASK_NAMES

from sgf_cli.data import (
    META_KEY,
    DemoMeta,
    Demos,
    DemoWriter,
    augment,
    augmented_meta,
    collect,
    read_demos,
    read_meta,
    write_demos,
)
from sgf_cli.envs import get_task
from sgf_cli.envs.rollout import scripted_policy
from sgf_cli.errors import SgfError
from sgf_cli.symmetry import dihedral

COLUMNS = ("episode", "step", "state", "action", "reward", "next_state", "terminated", "truncated", "g", "source",
           "obs", "next_obs")


def small(name: str, n: int = 4, **params):
    steps = {"pursuit": 60}.get(name, 25)
    return get_task(name, n_agents=n, max_steps=params.pop("max_steps", steps), **params)


def demos_of(task, episodes: int = 6, with_obs: bool = False, seed: int = 3) -> Demos:
    pol = scripted_policy(task, torch.Generator().manual_seed(seed))
    d, _ = collect(task, pol, episodes, seed, {"expert": "scripted", "seed": seed}, with_obs=with_obs, num_envs=4)
    return d


def assert_same(a: Demos, b: Demos) -> None:
    for name in COLUMNS:
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            assert x is None and y is None, name
            continue
        assert x.dtype == y.dtype and x.shape == y.shape and torch.equal(x, y), name


@pytest.mark.parametrize("name", TASK_NAMES)
def test_round_trip_keeps_every_column_and_the_metadata(tmp_path, name):
    task = small(name)
    d = demos_of(task, with_obs=True)
    path = tmp_path / "d.parquet"
    write_demos(path, d)
    back = read_demos(path, task)
    assert_same(d, back)
    assert back.meta == d.meta
    assert back.meta.task_params == task.params()  # pursuit's infinite sense radius survives
    assert read_meta(path) == d.meta


def test_file_opens_with_plain_pyarrow_and_strict_json(tmp_path):
    task = small("pursuit")
    d = demos_of(task, with_obs=True)
    path = tmp_path / "d.parquet"
    write_demos(path, d)
    table = pq.read_table(path)
    assert table.num_rows == len(d)
    assert set(COLUMNS) <= set(table.column_names)
    assert table.column("action").combine_chunks().to_numpy_ndarray().shape == (len(d), task.n_agents, 2)
    assert table.column("state").type.shape == [task.state_dim]
    np.testing.assert_array_equal(table.column("reward").combine_chunks().to_numpy_ndarray(), d.reward.numpy())
    assert str(table.schema.field("episode").type) == "int64" and str(table.schema.field("g").type) == "int8"

    def refuse(token):
        raise AssertionError(f"non-standard JSON token {token}")

    meta = json.loads(table.schema.metadata[META_KEY], parse_constant=refuse)
    assert meta["task"] == "pursuit" and meta["n_agents"] == 4 and meta["schema_version"] == 1
    assert meta["task_params"]["sense_radius"] == "inf"
    assert meta["layouts"] == task.layouts.to_json()
    assert meta["group"]["name"] == "D4" and len(meta["group"]["matrices"]) == 8
    assert meta["producer"]["expert"] == "scripted" and meta["episodes"] == 6 and meta["augmented"] is None


def test_extra_columns_and_a_recorded_block_are_kept(tmp_path):
    task = small("rendezvous")
    d = demos_of(task)
    cmd = torch.randn(len(d), task.n_agents, 2)
    rec = {"rate_hz": 20.0, "scale": 0.02, "columns": {"command": "(v, omega) sent to each robot"}}
    d = dataclasses.replace(d, meta=dataclasses.replace(d.meta, recorded=rec),
                            extra={"command": cmd, "stamp": torch.arange(len(d), dtype=torch.float64)})
    write_demos(tmp_path / "r.parquet", d)
    back = read_demos(tmp_path / "r.parquet", task)
    assert back.meta.recorded == rec
    assert torch.equal(back.extra["command"], cmd) and back.extra["stamp"].dtype == torch.float64
    assert len(back.rows(slice(0, 7)).extra["command"]) == 7


def test_first_transitions_run_episode_after_episode_across_row_groups(tmp_path):
    task = small("pursuit")
    d = demos_of(task, episodes=8)
    path = tmp_path / "d.parquet"
    with DemoWriter(path, d.meta, row_group_size=37) as w:  # many small row groups
        w.write(d)
    assert pq.ParquetFile(path).num_row_groups > 3
    lengths = torch.bincount(d.episode).tolist()
    assert len(set(lengths)) > 1  # captures end some episodes early
    for m in (1, lengths[0], lengths[0] + 1, 150, len(d)):
        part = read_demos(path, task, transitions=m)
        assert len(part) == m
        assert_same(part, d.rows(slice(0, m)))
        keys = (part.episode * 1000 + part.step.long()).tolist()
        assert keys == sorted(keys)
    for e in (1, 3, 8):
        part = read_demos(path, task, episodes=e)
        assert part.episode.unique().tolist() == list(range(e))
        assert len(part) == sum(lengths[:e])
    with pytest.raises(SgfError, match=f"has {len(d)} transitions, {len(d) + 1} requested"):
        read_demos(path, task, transitions=len(d) + 1)
    with pytest.raises(SgfError, match="has 8 episodes, 9 requested"):
        read_demos(path, task, episodes=9)
    with pytest.raises(SgfError, match="transitions or episodes"):
        read_demos(path, task, transitions=2, episodes=2)
    with pytest.raises(SgfError, match="positive integer"):
        read_demos(path, task, transitions=0)


def test_augmented_selection_brings_every_image_of_each_source_row(tmp_path):
    task = small("vicsek")
    d = demos_of(task, episodes=3)
    group = dihedral(4)
    path = tmp_path / "a.parquet"
    aug = augment(d, task, group, augmented_meta(d.meta, group, True, "0" * 64))
    with DemoWriter(path, aug.meta, row_group_size=100) as w:
        w.write(aug)
    part = read_demos(path, task, augmented=True, transitions=30)
    assert len(part) == 240
    assert part.source.tolist() == [s for s in range(30) for _ in range(8)]
    assert part.g.tolist() == list(range(8)) * 30
    assert torch.equal(part.state[part.g == 0], d.state[:30])
    ep = read_demos(path, task, episodes=2)
    assert len(ep) == 8 * int((d.episode < 2).sum()) and set(ep.episode.tolist()) == {0, 1}
    with pytest.raises(SgfError, match="has 75 transitions, 76 requested"):
        read_demos(path, task, transitions=76)


# -- refusing bad files ----------------------------------------------------------------------


@pytest.fixture
def demo_file(tmp_path):
    task = small("rendezvous")
    d = demos_of(task, episodes=3)
    path = tmp_path / "d.parquet"
    write_demos(path, d)
    return task, d, path


def rewrite(path, out, meta: dict | None = None, drop_meta: bool = False, table_fn=None):
    table = pq.read_table(path)
    if table_fn is not None:
        table = table_fn(table)
    md = {} if drop_meta else {META_KEY: json.dumps(meta) if meta is not None else table.schema.metadata[META_KEY]}
    pq.write_table(table.replace_schema_metadata(md), out)
    return out


@pytest.mark.parametrize(("expected", "message"), [
    (dict(name="pursuit"), "demos: task is rendezvous, expected pursuit"),
    (dict(n_agents=5), "demos: n_agents is 4, expected 5"),
    (dict(max_steps=30), "demos: max_steps is 25, expected 30"),
    (dict(r_c=30.0), "demos: r_c is 40.0, expected 30.0"),
])
def test_another_task_n_or_parameter_is_refused_naming_the_field(demo_file, expected, message):
    _, _, path = demo_file
    params = {"name": "rendezvous", "n_agents": 4, "max_steps": 25, **expected}
    other = get_task(params.pop("name"), **params)
    with pytest.raises(SgfError) as e:
        read_demos(path, other)
    assert str(e.value) == message


def test_augmented_or_not_is_checked(demo_file):
    task, _, path = demo_file
    read_demos(path, task, augmented=False)
    with pytest.raises(SgfError, match="not augmented, expected an augmented file"):
        read_demos(path, task, augmented=True)


def test_another_layout_is_refused(demo_file, tmp_path):
    task, d, path = demo_file
    meta = json.loads(d.meta.to_json())
    meta["layouts"]["obs"][2] = {"name": "nb0.rel_pos", "kind": "scalar", "count": 2}
    bad = rewrite(path, tmp_path / "bad.parquet", meta)
    with pytest.raises(SgfError, match=r"demos: obs layout differs at feature 2: the file has nb0.rel_pos \(scalar"):
        read_demos(bad, task)


@pytest.mark.parametrize(("edit", "message"), [
    (lambda m: m.update(schema_version=99), "schema version 99"),
    (lambda m: m.pop("layouts"), "metadata field layouts missing"),
    (lambda m: m.update(n_agents="four"), "metadata field n_agents is malformed"),
    (lambda m: m.update(task="soccer"), "the file's task cannot be rebuilt"),
    (lambda m: m.update(rows=5), "holds 75 rows, its metadata says 5"),
])
def test_broken_metadata_is_refused(demo_file, tmp_path, edit, message):
    task, d, path = demo_file
    meta = json.loads(d.meta.to_json())
    edit(meta)
    with pytest.raises(SgfError, match=message):
        read_demos(rewrite(path, tmp_path / "bad.parquet", meta), task)


def test_files_that_are_not_demo_files_are_refused(demo_file, tmp_path):
    task, _, path = demo_file
    cases = {
        "missing": (tmp_path / "nope.parquet", "no such file"),
        "text": (tmp_path / "t.parquet", "is not a Parquet file"),
        "truncated": (tmp_path / "cut.parquet", "is truncated"),
        "no metadata": (rewrite(path, tmp_path / "plain.parquet", drop_meta=True), "has no sgf metadata"),
        "no column": (rewrite(path, tmp_path / "nocol.parquet", table_fn=lambda t: t.drop_columns(["next_state"])),
                      "column next_state missing"),
        "folder": (tmp_path, "is not a file"),
    }
    (tmp_path / "t.parquet").write_text("episode,step\n0,0\n")
    raw = path.read_bytes()
    (tmp_path / "cut.parquet").write_bytes(raw[: len(raw) // 2])
    for what, (p, message) in cases.items():
        with pytest.raises(SgfError, match=message) as e:
            read_demos(p, task)
        assert str(e.value).startswith("demos: ") and "\n" not in str(e.value), what


def test_nan_is_refused_by_the_writer_and_the_reader(demo_file, tmp_path):
    task, d, path = demo_file
    state = d.state.clone()
    state[11, 3] = float("nan")
    with pytest.raises(SgfError, match=r"column state holds NaN \(row 11\)"):
        write_demos(tmp_path / "w.parquet", dataclasses.replace(d, state=state))
    assert not (tmp_path / "w.parquet").exists()

    def poison(table: pa.Table) -> pa.Table:
        a = table.column("action").combine_chunks().to_numpy_ndarray().copy()
        a[40, 1, 0] = np.inf
        i = table.column_names.index("action")
        return table.set_column(i, "action", pa.FixedShapeTensorArray.from_numpy_ndarray(a))

    with pytest.raises(SgfError, match=r"column action holds an infinite value \(row 40\)"):
        read_demos(rewrite(path, tmp_path / "inf.parquet", table_fn=poison), task)


def test_meta_json_round_trip():
    task = small("pursuit", n=3)
    meta = DemoMeta.for_task(task, {"expert": "scripted"}, episodes=2, rows=10)
    assert DemoMeta.from_json(meta.to_json()) == meta
    with pytest.raises(SgfError, match="not valid JSON"):
        DemoMeta.from_json("{")


def test_changed_content_fails_its_checksum(demo_file, tmp_path):
    """One state value changed behind the writer's back (the metadata kept) is refused on read; rows before
    the changed block still read, since a prefix is verified block by block."""
    from sgf_cli.data.parquet import CHECK_BLOCK, CHECKSUM_KEY

    task, d, path = demo_file
    check = pq.ParquetFile(path).metadata.metadata[CHECKSUM_KEY]
    assert json.loads(check)["block"] == CHECK_BLOCK
    row = len(d) - 1

    def nudge(table: pa.Table) -> pa.Table:
        s = table.column("state").combine_chunks().to_numpy_ndarray().copy()
        s[row, 0] += 1e-3
        i = table.column_names.index("state")
        return table.set_column(i, "state", pa.FixedShapeTensorArray.from_numpy_ndarray(s))

    bad = tmp_path / "nudged.parquet"
    table = nudge(pq.read_table(path))
    with pq.ParquetWriter(bad, table.schema) as w:
        w.write_table(table)
        w.add_key_value_metadata({CHECKSUM_KEY: check})
    with pytest.raises(SgfError, match="content checksum fails at rows"):
        read_demos(bad, task)
    assert len(read_demos(path, task)) == len(d)  # the original still reads


@pytest.mark.parametrize("record", [{"block": 0}, {"block": -4}, {"block": True}, {"block": "4096"},
                                    {"block": 2.5}, {"block": None}, {}, [4096]])
def test_a_malformed_checksum_block_size_is_one_line(demo_file, tmp_path, record):
    """The reader hashes in the block size the file records, so that value must be a positive integer:
    anything else is refused in one line, not a traceback (or, for 0, a loop that never ends)."""
    from sgf_cli.data.parquet import CHECKSUM_KEY

    task, _, path = demo_file
    check = json.loads(pq.ParquetFile(path).metadata.metadata[CHECKSUM_KEY])
    if isinstance(record, dict):
        record = {**check, **record} if record else {"sha256": check["sha256"]}
    bad = tmp_path / "bad_block.parquet"
    table = pq.read_table(path)
    with pq.ParquetWriter(bad, table.schema) as w:
        w.write_table(table)
        w.add_key_value_metadata({CHECKSUM_KEY: json.dumps(record)})
    with pytest.raises(SgfError, match=r"malformed content checksum: its block size is .*, expected a "
                                       r"positive integer$"):
        read_demos(bad, task)


def test_flipped_bytes_in_a_data_page_are_caught(tmp_path):
    """The issue's probe: bytes flipped inside a data page. Whether the decoder notices or not, the read fails."""
    task = small("rendezvous", n=4)
    d = demos_of(task, episodes=40)
    path = tmp_path / "d.parquet"
    write_demos(path, d)
    raw = bytearray(path.read_bytes())
    caught = 0
    for k, at in enumerate(range(len(raw) // 5, len(raw) // 2, len(raw) // 20)):
        flipped = bytearray(raw)
        for i in range(at, at + 64):
            flipped[i] ^= 0x5A
        p = tmp_path / f"f{k}.parquet"
        p.write_bytes(bytes(flipped))
        with pytest.raises(SgfError, match="corrupt|not a demo file|metadata"):
            read_demos(p, task)
        caught += 1
    assert caught >= 5


def test_actions_outside_the_box_are_refused_at_load(demo_file, tmp_path):
    task, d, path = demo_file

    def push(table: pa.Table) -> pa.Table:
        a = table.column("action").combine_chunks().to_numpy_ndarray().copy()
        a[7, 0, 1] = 1.5
        i = table.column_names.index("action")
        return table.set_column(i, "action", pa.FixedShapeTensorArray.from_numpy_ndarray(a))

    with pytest.raises(SgfError, match=r"column action holds 1.5 \(row 7\), outside every task's action box"):
        read_demos(rewrite(path, tmp_path / "box.parquet", table_fn=push), task)
