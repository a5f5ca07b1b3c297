"""`sgf report` on a synthetic grid: means, stds, directions, rank-test p-values and Holm, against values
computed here."""

from __future__ import annotations

import json
import math
import random
from pathlib import Path

import numpy as np
import pytest
from scipy import stats
from typer.testing import CliRunner

from sgf_cli.cli import app
from sgf_cli.errors import SgfError
from sgf_cli.evaluation import report as rep
from sgf_cli.evaluation.stats import Stat, compare

# (task, N, M) -> {(algo, variant): per-seed returns}, with unequal spreads.
EFFECT = {"none": 0.0, "normal": 4.0, "sad": 7.0}
SPREAD = {"none": 1.0, "normal": 3.0, "sad": 0.5}
SETTINGS = [("rendezvous", 10, 100), ("rendezvous", 10, 300), ("pursuit", 10, 500), ("rendezvous", 5, 300)]
MISSING_CELL = ("pursuit", 10, 500, "ma-gail", "normal")  # never run: must show as missing
ONE_SEED_CELL = ("rendezvous", 5, 300, "ma-gail", "none")  # one seed: a mean, no std, no test
WORSE = ("rendezvous", 10, 100, "ma-airl")  # here SAD loses to normal: the direction must read 'no'


def synthetic_grid(root: Path) -> dict[tuple, list[float]]:
    rng = random.Random(7)
    values: dict[tuple, list[float]] = {}
    for task, n, m in SETTINGS:
        for algo in ("ma-gail", "ma-airl"):
            for v in ("none", "normal", "sad"):
                key = (task, n, m, algo, v)
                if key == MISSING_CELL:
                    continue
                seeds = [0] if key == ONE_SEED_CELL else [0, 1, 2, 3]
                effect = EFFECT[v] if (task, n, m, algo) != WORSE or v != "sad" else -5.0
                for s in seeds:
                    r = -50.0 + m / 50 + effect + rng.gauss(0, SPREAD[v])
                    values.setdefault(key, []).append(r)
                    d = root / "cells" / f"{task}-n{n}-m{m}-{algo}-{v}-s{s}"
                    d.mkdir(parents=True)
                    metrics = {"task": task, "n_agents": n, "demos": m, "algo": algo, "variant": v, "seed": s,
                               "return_mean": r, "return_std": 2.0, "expert_return": -20.0 - n / 10,
                               "random_return": -176.0, "normalized_score": (r + 176.0) / (156.0 - n / 10),
                               "cell": {"id": d.name}}
                    (d / "metrics.json").write_text(json.dumps(metrics))
                    (d / "eval").mkdir()  # the evaluation's own copy: must not count twice
                    (d / "eval" / "metrics.json").write_text(json.dumps({k: metrics[k] for k in metrics
                                                                        if k != "cell"}))
    return values


def synthetic_deploys(root: Path) -> dict[str, list[float]]:
    dist = {"none": [700.0, 690.0, 720.0], "sad": [600.0, 640.0, 610.0]}
    for v, ds in dist.items():
        for i, d in enumerate(ds):
            p = root / f"{v}-{i}"
            p.mkdir(parents=True)
            (p / "metrics.json").write_text(json.dumps({"task": "rendezvous", "n_robots": 5, "policy": f"p-{v}",
                                                        "algo": "ma-airl", "variant": v, "cumulative_distance": d}))
    return dist


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    values = synthetic_grid(tmp / "grid")
    dist = synthetic_deploys(tmp / "deploy")
    out = tmp / "out"
    res = CliRunner().invoke(app, ["report", str(tmp / "grid"), str(tmp / "deploy"), "--out", str(out)])
    assert res.exit_code == 0, res.output
    data = json.loads((out / "report.json").read_text())
    return values, dist, out, data


def _row(data, table, **labels):
    rows = [r for r in data["comparisons"] if r["table"] == table and all(r[k] == v for k, v in labels.items())]
    assert len(rows) == 1, (table, labels, rows)
    return rows[0]


def test_every_run_counted_once(built):
    values, _, _, data = built
    assert data["runs"] == sum(len(v) for v in values.values())
    assert data["deploys"] == 6


@pytest.mark.parametrize(("table", "method", "baseline"), [("s_vs_baseline", "sad", "none"),
                                                           ("sad_vs_normal", "sad", "normal")])
def test_means_stds_directions_and_rank_test(built, table, method, baseline):
    values, _, _, data = built
    checked = 0
    for task, n, m in SETTINGS:
        for algo in ("ma-gail", "ma-airl"):
            a, b = values.get((task, n, m, algo, method)), values.get((task, n, m, algo, baseline))
            row = _row(data, table, task=task, n_agents=n, demos=m, algo=algo.upper())
            if not a or not b:
                assert row["holds"] is None
                assert (row["baseline_n"] if not b else row["method_n"]) == 0
                continue
            assert row["method_n"] == len(a) and row["baseline_n"] == len(b)
            assert row["method_mean"] == pytest.approx(sum(a) / len(a), abs=1e-12)
            assert row["baseline_mean"] == pytest.approx(sum(b) / len(b), abs=1e-12)
            sd = math.sqrt(sum((x - sum(b) / len(b)) ** 2 for x in b) / (len(b) - 1)) if len(b) > 1 else None
            assert row["baseline_std"] == (pytest.approx(sd, abs=1e-12) if sd is not None else None)
            assert row["direction"] is bool(np.mean(a) > np.mean(b))
            assert row["diff"] == pytest.approx(np.mean(a) - np.mean(b))
            if len(a) > 1 and len(b) > 1:
                mw = stats.mannwhitneyu(a, b, alternative="greater").pvalue
                assert row["p_value"] == pytest.approx(mw, rel=1e-9)
                lo, hi = row["diff_ci"]
                assert lo <= row["diff"] <= hi
                checked += 1
            else:
                assert row["p_value"] is None and row["holds"] is None
    assert checked >= 6


def test_holm_over_every_comparison_of_the_report(built):
    _, _, _, data = built
    rows = [r for r in data["comparisons"] if r["p_value"] is not None]
    ps = np.array([r["p_value"] for r in rows])
    order = np.argsort(ps)
    adj = np.maximum.accumulate(np.minimum(1, (len(ps) - np.arange(len(ps))) * ps[order]))
    expect = np.empty_like(adj)
    expect[order] = adj
    assert len(rows) >= 8
    for r, q in zip(rows, expect, strict=True):
        assert r["p_holm"] == pytest.approx(q)
        assert r["holds"] is bool(q < 0.05)
    assert any(r["direction"] and not r["holds"] for r in rows)  # leaning the paper's way is not enough


def test_directions_can_fail(built):
    _, _, _, data = built
    row = _row(data, "sad_vs_normal", task="rendezvous", n_agents=10, demos=100, algo="MA-AIRL")
    assert row["direction"] is False and row["holds"] is False
    row = _row(data, "s_vs_baseline", task="rendezvous", n_agents=10, demos=300, algo="MA-AIRL")
    assert row["direction"] is True


def test_paper_values_beside_ours(built):
    _, _, _, data = built
    row = _row(data, "s_vs_baseline", task="rendezvous", n_agents=10, demos=300, algo="MA-AIRL")
    assert (row["method_paper"], row["baseline_paper"]) == (-23.1, -47.4)  # the agent-count table
    row = _row(data, "sad_vs_normal", task="rendezvous", n_agents=10, demos=100, algo="MA-GAIL")
    assert (row["method_paper"], row["baseline_paper"]) == (-41.6, -42.2)  # the ablation table
    row = _row(data, "s_vs_baseline", task="rendezvous", n_agents=10, demos=100, algo="MA-GAIL")
    assert row["baseline_paper"] is None  # only in the paper's figure


def test_real_robot_table_lower_is_better(built):
    _, dist, out, data = built
    row = _row(data, "real", task="rendezvous", n_agents=5, algo="MA-AIRL")
    assert row["direction"] is True  # S- drove less
    assert row["method_mean"] == pytest.approx(np.mean(dist["sad"]))
    assert row["p_value"] == pytest.approx(stats.mannwhitneyu(dist["sad"], dist["none"], alternative="less").pvalue)
    assert (row["method_paper"], row["baseline_paper"]) == (580.8, 668.6)
    assert "S-MA-AIRL" in (out / "real.md").read_text()


def test_missing_cells_show_as_missing_never_zero(built):
    _, _, out, _ = built
    ablation = (out / "ablation.md").read_text().splitlines()
    line = next(ln for ln in ablation if ln.startswith("| pursuit | 10 | 500 | MA-GAIL |"))
    cols = [c.strip() for c in line.strip("|").split("|")]
    assert cols[4] == "missing" and cols[8] == "missing"  # normal (ours), the direction
    assert "0.0" not in cols[4]
    one = next(ln for ln in (out / "cells.md").read_text().splitlines()
               if ln.startswith("| rendezvous | 5 | 300 | MA-GAIL |"))
    assert "(n=1)" in one and "±" not in one.split("|")[5]


def test_tables_and_figure_written(built):
    _, _, out, _ = built
    for name in ("report.md", "main.md", "ablation.md", "agents.md", "real.md", "cells.md"):
        assert (out / name).read_text().count("|") > 20, name
    png = (out / "main_figure.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    main = (out / "main.md").read_text()
    assert "| rendezvous | 10 | 100 |" in main and "| rendezvous | 5 | 300 |" not in main  # N = 5 has one M
    agents = (out / "agents.md").read_text()
    assert "| rendezvous | 5 | 300 |" in agents and "| rendezvous | 10 | 100 |" not in agents


def test_stat_matches_numpy():
    x = [1.0, 2.5, 4.0, 7.5]
    s = Stat.of(x)
    assert (s.n, s.mean, s.std) == (4, pytest.approx(np.mean(x)), pytest.approx(np.std(x, ddof=1)))
    assert Stat.of([]).n == 0 and rep.fmt_stat(Stat.of([])) == "missing"
    assert compare([1.0], [2.0, 3.0]).holds is None  # one run a side: no test
    assert compare([3.0, 4.0, 5.0, 6.0, 7.0], [1.0, 0.0, -1.0, 2.0, 1.5]).holds is True
    assert compare([3.0, 4.0], [1.0, 0.0]).holds is False  # every run beats every other, but n = 2: p = 1/6


def test_bad_inputs(tmp_path):
    from sgf_cli.config import ReportConfig
    from stages import report as stage

    with pytest.raises(SgfError, match="no grid or deploy metrics"):
        stage.run(ReportConfig(), [tmp_path], tmp_path / "out")
    (tmp_path / "metrics.json").write_text("{not json")
    with pytest.raises(SgfError, match="metrics.json is not JSON"):
        stage.run(ReportConfig(), [tmp_path], tmp_path / "out")
    with pytest.raises(SgfError, match="no such file or folder"):
        stage.run(ReportConfig(), [tmp_path / "nope"], tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_the_deploy_table_says_what_ran_where():
    from sgf_cli.evaluation.report import real_table, real_title, where_deployed

    sim = {"task": "rendezvous", "n_robots": 5, "policy": "p", "algo": "ma-airl", "variant": "sad",
           "cumulative_distance": 600.0, "backend": "sim"}
    standin = {**sim, "backend": "rosbridge", "url": "ws://127.0.0.1:9090"}
    robots = {**sim, "backend": "rosbridge", "url": "ws://192.168.1.20:9090"}
    assert [where_deployed(m) for m in (sim, standin, robots)] == ["simulated fleet", "loopback bridge (stand-in?)",
                                                                   "robots"]
    assert "nothing here ran on hardware" in real_title([sim, standin])
    assert real_title([sim, robots]).startswith("Real robots")
    table = real_table([sim, standin], [])
    assert "| backend |" in table and "simulated fleet" in table and "loopback bridge" in table


def test_the_watch_page_links_clips_and_curves(tmp_path):
    from stages.report import watch_page

    cell = tmp_path / "grid" / "cells" / "rendezvous-n5-m100-ma-airl-sad-s0"
    (cell / "eval").mkdir(parents=True)
    (cell / "model").mkdir()
    (cell / "eval" / "clip.gif").write_bytes(b"GIF89a")
    (cell / "model" / "learning_curve.png").write_bytes(b"\x89PNG")
    page = watch_page([tmp_path / "grid"], tmp_path / "report")
    run = "rendezvous-n5-m100-ma-airl-sad-s0"
    assert f"| {run} | [clip](../grid/cells/{run}/eval/clip.gif)" in page and "model/learning_curve.png)" in page
    assert "No clips" in watch_page([tmp_path / "nothing"], tmp_path / "report")
