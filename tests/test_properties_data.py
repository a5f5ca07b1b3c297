"""Property tests (hypothesis) of reading a selection of a demo file, and of the row sort behind
nearest-first observations.

read_demos: for a generated file of any registered task (episodes of any lengths, ids increasing with gaps,
with or without obs, original or D4-augmented, written in row groups and checksum blocks of any size),
`transitions=M` is exactly the file's first M source rows with all their images, in order, and `episodes=M`
exactly the rows of its first M episodes, for every valid M; every invalid M is refused by name.

sort_columns / sorting_network / nearest_first: the network sorts every 0/1 sequence (so, by the 0-1 principle,
every sequence) for each length up to 16; sort_columns equals torch's sort of the rows and is idempotent;
nearest_first is the stable argsort of the distances with the diagonal left out, ties going to the lower index,
on both its float32 and float64 paths.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from property_support import TASK_NAMES, props, small_task
from test_data import assert_same

import sgf_cli.data.parquet as parquet
from sgf_cli.data import DemoMeta, Demos, DemoWriter, augment, augmented_meta, read_demos
from sgf_cli.envs.base import NETWORK_MIN_ROWS, nearest_first, sort_columns, sorting_network
from sgf_cli.errors import SgfError
from sgf_cli.symmetry import dihedral

# -- a generated demo file -------------------------------------------------------------------------------


def make_demos(task, lengths: list[int], gaps: list[int], with_obs: bool, seed: int) -> Demos:
    """Episodes of the given lengths, one after another, with distinct random contents per row."""
    gen = torch.Generator().manual_seed(seed)
    r, n = sum(lengths), task.n_agents
    ids = np.cumsum([g + (i > 0) for i, g in enumerate(gaps)])  # strictly increasing, gaps allowed
    episode = torch.tensor(np.repeat(ids, lengths), dtype=torch.int64)
    step = torch.cat([torch.arange(k, dtype=torch.int32) for k in lengths])
    last = torch.cat([torch.arange(k) == k - 1 for k in lengths])
    terminated = last & (torch.rand(r, generator=gen) < 0.5)
    meta = DemoMeta.for_task(task, {"expert": "generated", "seed": seed}, episodes=len(lengths), rows=r,
                             with_obs=with_obs)

    def rand(*shape):
        return torch.randn(*shape, generator=gen)

    obs = (rand(r, n, task.obs_dim), rand(r, n, task.obs_dim)) if with_obs else (None, None)
    return Demos(meta=meta, episode=episode, step=step, state=rand(r, task.state_dim),
                 action=(torch.rand(r, n, task.act_dim, generator=gen) * 2 - 1), reward=rand(r, n),
                 next_state=rand(r, task.state_dim), terminated=terminated, truncated=last & ~terminated,
                 obs=obs[0], next_obs=obs[1])


@st.composite
def demo_files(draw):
    name = draw(st.sampled_from(TASK_NAMES))
    task = small_task(name, draw(st.integers(2, 4)))
    e = draw(st.integers(1, 6))
    lengths = draw(st.lists(st.integers(1, 9), min_size=e, max_size=e))
    gaps = draw(st.lists(st.sampled_from([0, 0, 0, 1, 5]), min_size=e, max_size=e))
    with_obs = draw(st.booleans())
    augmented = draw(st.booleans())
    row_group = draw(st.integers(1, 40))
    block = draw(st.sampled_from([parquet.CHECK_BLOCK, 1, 2, 3, 7, 16]))
    return task, lengths, gaps, with_obs, augmented, row_group, block


def write(path: Path, demos: Demos, row_group: int, block: int) -> None:
    """The project's own writer, with a generated checksum block size (the file records it)."""
    with mock.patch.object(parquet, "CHECK_BLOCK", block), DemoWriter(path, demos.meta, row_group) as w:
        w.write(demos)


def read(path: Path, task, block: int, **kw) -> Demos:
    """read_demos with the same CHECK_BLOCK the file was written with: small blocks put block boundaries
    inside these small files (see test_known_reader_ignores_the_files_block_size for a different one)."""
    with mock.patch.object(parquet, "CHECK_BLOCK", block):
        return read_demos(path, task, **kw)


@props(40)
@given(demo_files(), st.data())
def test_selection_is_exactly_the_files_first_rows(case, data):
    task, lengths, gaps, with_obs, augmented, row_group, block = case
    src = make_demos(task, lengths, gaps, with_obs, seed=len(lengths) * 31 + sum(lengths))
    images = 1
    demos = src
    if augmented:
        group = dihedral(4)
        demos = augment(src, task, group, augmented_meta(src.meta, group, True, "0" * 64))
        images = group.order
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "d.parquet"
        write(path, demos, row_group, block)
        rows = len(src)
        whole = read(path, task, block)
        assert_same(whole, demos)
        m = data.draw(st.integers(1, rows), label="transitions")
        part = read(path, task, block, transitions=m)
        assert_same(part, demos.rows(slice(0, m * images)))
        assert part.source.tolist() == [s for s in range(m) for _ in range(images)]
        e = data.draw(st.integers(1, len(lengths)), label="episodes")
        part = read(path, task, block, episodes=e)
        assert_same(part, demos.rows(slice(0, sum(lengths[:e]) * images)))
        assert len(part.episode.unique()) == e
        # every M outside 1..size is refused, naming what was asked for
        with pytest.raises(SgfError, match=f"has {rows} transitions, {rows + 1} requested"):
            read(path, task, block, transitions=rows + 1)
        with pytest.raises(SgfError, match=f"has {len(lengths)} episodes, {len(lengths) + 1} requested"):
            read(path, task, block, episodes=len(lengths) + 1)
        bad = data.draw(st.sampled_from([0, -1, True, 1.0, "3"]), label="bad M")
        which = data.draw(st.sampled_from(["transitions", "episodes"]), label="bad key")
        with pytest.raises(SgfError, match=f"{which} must be a positive integer"):
            read(path, task, block, **{which: bad})


def test_reader_hashes_in_the_files_block_size():
    """What the property found when the writer's block size was generated and the reader's was not: the
    checksum record holds {"block": B, "sha256": [...]}, and _read_prefix read to a multiple of B but
    digested blocks of the module's CHECK_BLOCK, so a file written with another block size (an older or
    newer sgf) was called corrupt. The reader now hashes in the file's B."""
    task = small_task(TASK_NAMES[0], 2)
    demos = make_demos(task, [3, 2], [0, 0], False, seed=0)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "d.parquet"
        write(path, demos, 4, block=2)
        assert_same(read_demos(path, task), demos)


# -- sorting ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", range(1, 17))
def test_sorting_network_sorts_every_zero_one_sequence(n):
    """The 0-1 principle: a comparator network that sorts all 2^n sequences of 0s and 1s sorts everything."""
    pairs = sorting_network(n)
    assert all(0 <= i < j < n for i, j in pairs)
    x = ((torch.arange(2**n)[:, None] >> torch.arange(n)) & 1).to(torch.int8)
    cols = list(x.t().clone().unbind(0))
    for i, j in pairs:
        cols[i], cols[j] = torch.minimum(cols[i], cols[j]), torch.maximum(cols[i], cols[j])
    y = torch.stack(cols, 1)
    assert bool((y[:, 1:] >= y[:, :-1]).all())


KEY_DTYPES = {"int64": (np.int64, st.integers(-(2**62), 2**62) | st.sampled_from([0, 1, -1])),
              "float32": (np.float32, st.floats(width=32, allow_nan=False) | st.sampled_from([0.0, -0.0]))}


@props(40)
@given(st.sampled_from(sorted(KEY_DTYPES)), st.integers(1, 12), st.booleans(), st.data())
def test_sort_columns_is_torch_sort(dtype, k, many, data):
    """The columns of a table [M, K] sorted across, as torch.sort sorts its rows; sorting twice changes
    nothing. The generated rows (with repeats, extremes, infinities, -0.0) are tiled to a batch's worth."""
    np_dtype, elems = KEY_DTYPES[dtype]
    rows = data.draw(hnp.arrays(np_dtype, (data.draw(st.integers(1, 8)), k), elements=elems), label="rows")
    keys = torch.from_numpy(rows.copy())
    if many:
        keys = keys.repeat(-(-NETWORK_MIN_ROWS // len(keys)), 1)
        keys = keys[torch.randperm(len(keys), generator=torch.Generator().manual_seed(k))]
        keys = torch.stack([r[torch.randperm(k, generator=torch.Generator().manual_seed(i))]
                            for i, r in enumerate(keys)]) if k > 1 else keys

    def network(table: torch.Tensor) -> torch.Tensor:
        return torch.stack(sort_columns(list(table.t().clone().unbind(0))), 1)

    out = network(keys)
    want = keys.sort(dim=-1).values
    assert out.dtype == keys.dtype and out.shape == keys.shape
    assert torch.equal(out, want)
    assert torch.equal(network(out), out)  # idempotent
    assert torch.equal(out.sort(dim=-1).values, out)


def _reference_nearest(dist: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    n = dist.shape[-1]
    masked = dist.double().masked_fill(torch.eye(n, dtype=torch.bool), float("inf"))
    order = masked.argsort(dim=-1, stable=True)[..., : n - 1]
    return order, dist.gather(-1, order)


@props(40)
@given(st.integers(2, 9), st.integers(1, 4), st.booleans(), st.sampled_from(["grid", "any"]), st.data())
def test_nearest_first_is_the_stable_order(n, b, many, kind, data):
    """nearest_first = a stable sort of each row's distances without the diagonal: ties (coincident agents,
    equal distances on a grid, zeros) go to the lower index, on both its float32 key path (with the sorting
    network once B*N reaches NETWORK_MIN_ROWS) and its float64 path."""
    if kind == "grid":  # positions on a small integer grid: many exact ties, coincident agents
        pts = data.draw(hnp.arrays(np.float32, (b, n, 2), elements=st.integers(-2, 2).map(float)))
        p = torch.from_numpy(pts)
        dist = (p[:, None] - p[:, :, None]).square().sum(-1).sqrt()
    else:  # any non-negative float32, subnormals, zeros and the largest finite values included
        tiny = float(np.finfo(np.float32).smallest_subnormal)  # exact in float32, as hypothesis requires
        elems = st.floats(0.0, float(np.finfo(np.float32).max), width=32) | st.sampled_from([0.0, tiny, 1.0])
        dist = torch.from_numpy(data.draw(hnp.arrays(np.float32, (b, n, n), elements=elems)))
    if many:
        dist = dist.repeat(-(-NETWORK_MIN_ROWS // (b * n)), 1, 1)
    order, d = nearest_first(dist)
    ref_order, ref_d = _reference_nearest(dist)
    assert torch.equal(order, ref_order)
    assert torch.equal(d, ref_d) and d.dtype == torch.float32
    order64, d64 = nearest_first(dist.double())
    assert torch.equal(order64, ref_order) and torch.equal(d64, dist.double().gather(-1, ref_order))
