"""Watching what was learned: PettingZoo frames, the evader's cell against scipy, `sgf render` side by side
and over a demo file's D4 images, evaluate's clip, and bad input (one line, exit 2, nothing written)."""

from __future__ import annotations

import math
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch
from cli_support import run_cli
from conftest import TASK_NAMES
from pettingzoo.test import parallel_api_test
from test_voronoi import configurations, mirrored_voronoi

from sgf_cli.config import AugmentConfig, CollectConfig, EvaluateConfig, TaskConfig, TrainConfig
from sgf_cli.envs import get_task, parallel_env
from sgf_cli.envs.render import Renderer, evader_cell
from sgf_cli.envs.rollout import rollout, scripted_policy
from sgf_cli.evaluation.render import demo_tracks, frames, play, write_video
from stages import augment, collect, evaluate, train
from stages import render as stage
from stages.policies import load_policy

TASK = TaskConfig(name="rendezvous", n_agents=3, params={"max_steps": 8})


def gif_frames(path: Path) -> np.ndarray:
    return iio.imread(path, index=None, extension=".gif")


# --- the PettingZoo env -----------------------------------------------------------------------------


@pytest.mark.parametrize("name", TASK_NAMES)
def test_parallel_env_rgb_array_frame_changes_after_a_step(name):
    env = parallel_env(name, n_agents=4, render_mode="rgb_array")
    assert set(env.metadata["render_modes"]) == {"human", "rgb_array"} and env.render_mode == "rgb_array"
    env.reset(seed=0)
    first = env.render()
    assert isinstance(first, np.ndarray) and first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    assert first.shape[0] > 100 and first.shape[1] > 100
    assert first.min() < 100 and first.max() == 255  # something is drawn on the white
    env.step({a: np.full(env.task.act_dim, 1.0, np.float32) for a in env.agents})
    second = env.render()
    assert second.shape == first.shape
    assert (second != first).any(axis=-1).sum() > 20  # the agents moved (and the title's t changed)
    env.close()


def test_parallel_env_still_passes_the_api_test_while_rendering():
    parallel_api_test(parallel_env("pursuit", n_agents=3, render_mode="rgb_array"), num_cycles=5)


def test_parallel_env_render_modes_refused_in_one_line(monkeypatch):
    with pytest.warns(UserWarning, match="without specifying any render mode"):  # PettingZoo's convention
        assert parallel_env("vicsek", n_agents=3).render() is None
    with pytest.raises(ValueError, match="render_mode") as e:
        parallel_env("vicsek", n_agents=3, render_mode="ansi")
    assert len(str(e.value).splitlines()) == 1
    monkeypatch.setattr("sys.platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(RuntimeError, match="needs a display") as e:
        parallel_env("vicsek", n_agents=3, render_mode="human")
    assert len(str(e.value).splitlines()) == 1 and "rgb_array" in str(e.value)
    from sgf_cli.envs.parallel import _require_interactive

    _require_interactive("TkAgg")
    with pytest.raises(RuntimeError, match="interactive matplotlib backend") as e:  # a display, but no GUI toolkit
        _require_interactive("agg")
    assert len(str(e.value).splitlines()) == 1


# --- drawing --------------------------------------------------------------------------------------


def _area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


@pytest.mark.parametrize("sense", [math.inf, 40.0])
def test_evader_cell_is_scipys_voronoi_cell(sense):
    """The drawn cell (pursuit's cell_edges closed by the arena's corners) is scipy's region of the evader
    in the mirrored-points diagram: same area, same vertices."""
    checked = 0
    for e, p in configurations(seed=21, count=60):
        sensed = np.flatnonzero(np.linalg.norm(p - e, axis=1) <= sense)
        vor = mirrored_voronoi(np.vstack([e, p[sensed]]))
        ref = vor.vertices[vor.regions[vor.point_region[0]]]
        ref = ref[np.argsort(np.arctan2(*(ref - ref.mean(0)).T[::-1]))]
        ours = evader_cell(e, p, 50.0, sense)
        assert _area(ours) == pytest.approx(_area(ref), rel=1e-6, abs=1e-6)
        for v in ref:  # every scipy vertex is one of ours (ours may repeat a vertex two edges share)
            assert np.min(np.linalg.norm(ours - v, axis=1)) < 1e-6
        checked += 1
    assert checked >= 40


def test_renderer_reuses_one_figure_and_sizes_its_panels():
    task = get_task("pursuit", n_agents=4)
    s = task.reset(torch.Generator().manual_seed(0), 3)
    one, two = Renderer(task, 1, 1, dpi=40), Renderer(task, 1, 2, dpi=40)
    from sgf_cli.envs.render import Panel

    a = one.draw([Panel(s, "a", world=0)])
    b = one.draw([Panel(s, "a", world=1)])
    assert one.figure is one.figure and a.shape == b.shape == one.shape and (a != b).any()
    c = two.draw([Panel(s, "a"), Panel(s, "b", world=2)])
    assert c.shape[0] == a.shape[0] and c.shape[1] == 2 * a.shape[1]


# --- sgf render -----------------------------------------------------------------------------------


def test_render_two_policies_side_by_side(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    base = ["render", "--task", "rendezvous", "--n-agents", "3", "--steps", "5", "--dpi", "40"]
    code, out, err = run_cli(monkeypatch, capsys, *base, "--policy", "scripted", "--policy", "random",
                             "--out", "two.gif")
    assert code == 0, err
    code, _, err = run_cli(monkeypatch, capsys, *base, "--policy", "scripted", "--out", "one.gif")
    assert code == 0, err
    two, one = gif_frames(tmp_path / "two.gif"), gif_frames(tmp_path / "one.gif")
    assert len(two) == len(one) == 6  # the start and 5 steps
    assert two.shape[1] == one.shape[1] and two.shape[2] == 2 * one.shape[2]
    w = one.shape[2]
    assert np.abs(two[0, :, :w].astype(int) - one[0]).mean() < 2  # the left panel is the one policy alone: same start
    assert (two[-1, :, :w] != two[-1, :, w:]).any()  # scripted and random part
    assert (two[0] != two[-1]).any()
    assert "scripted" in out and "random" in out and not list(tmp_path.glob(".*"))  # no temp or lock file left


def test_render_starts_where_rollout_does_and_names_the_run(tmp_path):
    """A panel's last return is `sgf rollout --episodes 1 --seed S`'s; a run folder plays its own task and
    is named by its method (params.yaml's task, here vicsek, is not used)."""
    task = get_task("rendezvous", n_agents=3, max_steps=8)
    res = stage.run_policies(TASK, ["scripted", "expert=random"], tmp_path / "r.gif", seed=4, dpi=20)
    for spec, name in (("scripted", "scripted"), ("random", "expert")):
        want = rollout(task, load_policy(spec, task, seed=5), 1, seed=4).summary()["return_mean"]
        assert res["returns"][name] == pytest.approx(want, abs=1e-4)
    assert res["frames"] == 9


def test_play_stops_at_capture():
    task = get_task("pursuit", n_agents=8)
    start = stage.start_state(task, 3)
    track = play(task, scripted_policy(task, law="cornering"), start, task.horizon)
    assert track.terminated and len(track) < task.horizon + 1
    assert len(track.returns) == len(track)


def test_mp4_through_imageio_ffmpeg(tmp_path):
    import imageio_ffmpeg

    task = get_task("vicsek", n_agents=3)
    start = stage.start_state(task, 0)
    track = play(task, scripted_policy(task, torch.Generator().manual_seed(0)), start, 6)
    n = write_video(tmp_path / "v.tmp", frames(Renderer(task, dpi=30), [track], ["rule"]), fps=10, fmt="mp4")
    reader = imageio_ffmpeg.read_frames(str(tmp_path / "v.tmp"))
    meta = next(reader)
    assert n == 7 and sum(1 for _ in reader) == 7 and all(s % 2 == 0 for s in meta["size"])


@pytest.fixture(scope="module")
def demo_files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("demos")
    tiny = TaskConfig(name="rendezvous", n_agents=3, params={"max_steps": 6})
    collect.run(tiny, CollectConfig(expert="scripted", episodes=3, seed=1), d / "demos.parquet")
    augment.run(AugmentConfig(), d / "demos.parquet", d / "aug.parquet", None)
    return {"plain": d / "demos.parquet", "aug": d / "aug.parquet"}


def test_demo_tracks_are_the_group_images(demo_files):
    from sgf_cli.data import read_demos

    demos = read_demos(demo_files["aug"])
    task = demos.meta.make_task()
    tracks = demo_tracks(task, demos, 1)
    assert sorted(tracks) == list(range(8))
    base = tracks[0]
    assert len(base) == 7 and base.returns[-1] == pytest.approx(float(demos.reward[demos.episode == 1][::8, 0].sum()))
    for g, t in tracks.items():
        assert t.returns == base.returns
        for k in (0, 3, 6):
            torch.testing.assert_close(task.global_state(t.states[k]),
                                       task.global_state(task.transform_state(base.states[k], g)))


def test_render_demos_of_an_augmented_file_is_a_3x3_grid(demo_files, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(monkeypatch, capsys, "render", "--demos", str(demo_files["aug"]), "--episode", "2",
                           "--out", "grid.gif", "--dpi", "30")
    assert code == 0, err
    grid = gif_frames(tmp_path / "grid.gif")
    task = get_task("rendezvous", n_agents=3, max_steps=6)
    assert grid.shape[0] == 7 and grid.shape[1:] == Renderer(task, 3, 3, size=3.0, dpi=30).shape
    code, _, err = run_cli(monkeypatch, capsys, "render", "--demos", str(demo_files["plain"]), "--episode", "2",
                           "--out", "one.gif", "--dpi", "30")
    assert code == 0, err
    assert gif_frames(tmp_path / "one.gif").shape[1:] == Renderer(task, 1, 1, dpi=30).shape


@pytest.mark.parametrize("args,what", [
    (["--policy", "scripted", "--policy", "nope"], "policy:"),
    (["--policy", "no/such/policy.pt"], "policy:"),
    (["--policy", "scripted", "--out", "clip.avi"], "out:"),
    (["--policy", "scripted", "--steps", "-1"], "steps:"),
    (["--demos", "DEMOS", "--episode", "9"], "episode:"),
    (["--demos", "DEMOS", "--task", "pursuit"], "render:"),
    (["--demos", "DEMOS", "--policy", "scripted"], "render:"),
    ([], "render:"),
])
def test_bad_input_is_one_line_exit_2_and_nothing_written(demo_files, tmp_path, monkeypatch, capsys, args, what):
    monkeypatch.chdir(tmp_path)
    old = tmp_path / "old.gif"
    old.write_bytes(b"an earlier render")
    args = [str(demo_files["aug"]) if a == "DEMOS" else a for a in args]
    out = [] if "--out" in args else ["--out", "old.gif"]
    code, _, err = run_cli(monkeypatch, capsys, "render", *args, *out, "--dpi", "20")
    assert code == 2 and err.startswith(f"error: {what}") and len(err.strip().splitlines()) == 1, err
    assert old.read_bytes() == b"an earlier render"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.gif"]


# --- evaluate's clip --------------------------------------------------------------------------------


def test_evaluate_writes_a_short_clip_unless_told_not_to(tmp_path, demo_files):
    cfg = TrainConfig(sgda=False, sad=False, n_demos=12, iterations=1, num_envs=4, rollout_steps=6, epochs=1,
                      minibatches=1, disc_steps=1, disc_batch=16)
    train.run(None, cfg, demo_files["plain"], tmp_path / "model")
    evaluate.run(None, EvaluateConfig(episodes=2, recovery_episodes=1), tmp_path / "model", tmp_path / "eval")
    clip = gif_frames(tmp_path / "eval" / "clip.gif")
    assert len(clip) == 7 and clip.shape[2] > clip.shape[1]  # the whole 6-step episode, two panels
    evaluate.run(None, EvaluateConfig(episodes=2, recovery_episodes=1, clip=False), tmp_path / "model",
                 tmp_path / "eval2")
    assert not (tmp_path / "eval2" / "clip.gif").exists()
    # The run folder plays its own task (not params' vicsek) under its method's name.
    res = stage.run_policies(TaskConfig(name="vicsek", n_agents=7), [str(tmp_path / "model"), "scripted"],
                             tmp_path / "r.gif", dpi=20)
    assert list(res["returns"]) == ["MA-AIRL", "scripted"] and res["frames"] == 7


def test_clip_of_a_long_episode_keeps_about_100_frames(tmp_path):
    task = get_task("rendezvous", n_agents=3, max_steps=250)
    n = stage.write_clip(tmp_path / "c.gif", task, {"a": scripted_policy(task)}, seed=0, episodes=1, dpi=20)
    assert n == len(gif_frames(tmp_path / "c.gif")) and 80 <= n <= 101
