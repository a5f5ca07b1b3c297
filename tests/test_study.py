"""The sample-efficiency study: its cells (sgf sweep --study), its statistics, and its pages (sgf study)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from sgf_cli.config import Params, StudyConfig
from sgf_cli.errors import SgfError
from sgf_cli.evaluation import stats as sst
from sgf_cli.evaluation import study as st
from stages.grid import cell_job, expand, study_cells, team_job
from tests.cli_support import run_cli

# The normalised score a method reaches at M: the S- method gets there with 1/5 of the demos.
LEVEL = {"none": lambda m: min(0.95, m / 1000), "normal": lambda m: min(0.95, m / 400),
         "sad": lambda m: min(0.97, m / 200)}
DEMOS = (10, 30, 100, 300, 1000)


def synthetic_study(root: Path, seeds=(0, 1, 2, 3, 4)) -> None:
    rng = np.random.default_rng(3)
    for v, level in LEVEL.items():
        for m in DEMOS:
            for s in seeds:
                d = root / "cells" / f"rendezvous-n10-m{m}-ma-airl-{v}-s{s}"
                d.mkdir(parents=True)
                score = level(m) + rng.normal(0, 0.01)
                (d / "metrics.json").write_text(json.dumps({
                    "task": "rendezvous", "n_agents": 10, "demos": m, "algo": "ma-airl", "variant": v, "seed": s,
                    "return_mean": -170 + 144 * score, "normalized_score": score, "expert_return": -26.0,
                    "reward_pearson_expert": 0.7 if v == "sad" else 0.2, "cell": {"train_s": 250.0},
                    "eval_seed": 777}))


def test_cells_cpu_seconds_add_up_and_old_cells_are_left_out():
    timed = {"cell": {"train_cpu_s": 200.0, "evaluate_cpu_s": 5.0}}
    retrained = {"cell": {"train_cpu_s": 200.0, "evaluate_cpu_s": 5.0},
                 "retrained": {"train_cpu_s": 100.0, "evaluate_cpu_s": 4.0}}
    old = {"cell": {"train_s": 250.0}}  # wall time only: a cell made before sgf recorded CPU time
    assert st.cpu_seconds(timed) == 205.0 and st.cpu_seconds(retrained) == 309.0
    assert st.cpu_seconds(old) is None
    assert st.cpu_seconds({"cell": {"train_cpu_s": 200.0, "evaluate_cpu_s": 5.0}, "retrained": {"train_s": 9}}) is None
    spent = st.cost([timed, retrained, old])
    assert spent.cpu_s == 514.0 and spent.as_dict()["timed_cells"] == 2 and spent.as_dict()["median_cpu_s"] == 257.0
    assert "2 of the 3 cells recorded their CPU time: 514 CPU-s (0.1 CPU-hours), a median of 257 CPU-s per cell" \
        in spent.text() and "and the 1 cell made before" in spent.text()
    assert "made before" not in st.cost([timed]).text()
    assert st.cost([old]).text().startswith("No cell here records its CPU time")
    assert st.cpu_seconds({"cell": {"train_cpu_s": math.nan, "evaluate_cpu_s": 5.0}}) is None
    cells = [{"task": "t", "n_agents": 1, "algo": "ma-airl", "variant": "sad", "demos": 10, "seed": s,
              "normalized_score": 0.5, **c} for s, c in enumerate([timed, retrained, old])]
    (point,) = st.curves(cells, "t", 1)[("ma-airl", "sad")]
    assert point.cpu_s == pytest.approx(257.0)  # the mean of the cells that recorded it


def test_holm_matches_the_step_down_definition():
    p = [0.01, 0.04, 0.03, 0.005, math.nan]
    adj = sst.holm(p)
    # sorted: 0.005*4, 0.01*3, 0.03*2, 0.04*1 -> monotone: 0.02, 0.03, 0.06, 0.06
    assert adj[:4] == pytest.approx([0.03, 0.06, 0.06, 0.02]) and math.isnan(adj[4])


def test_holm_counts_untested_comparisons_only_in_a_declared_family():
    assert sst.holm([0.01, math.nan]) == [0.01, pytest.approx(math.nan, nan_ok=True)]
    adj = sst.holm([0.01, 0.03, math.nan, math.nan], count_untested=True)  # a family of 4, 2 of them untested
    assert adj[:2] == pytest.approx([0.04, 0.09]) and all(math.isnan(x) for x in adj[2:])


def test_a_claim_short_of_its_declared_seeds_is_untested_with_its_effect_shown():
    """5 against 10 seeds apart gives p = 1/3003, which holds alone; with 10 seeds declared it is an interim
    look and stays untested (no p), while 10 against 10 is decided."""
    def cells(variant, base, seeds):
        return [{"task": "rendezvous", "n_agents": 10, "demos": 100, "algo": "ma-airl", "variant": variant,
                 "seed": s, "normalized_score": base + 0.01 * s} for s in range(seeds)]

    confirm = {"rendezvous": 100}
    interim = st.family(cells("normal", 0.9, 5) + cells("none", 0.1, 10), confirm, min_seeds=10)
    decided = st.family(cells("normal", 0.9, 10) + cells("none", 0.1, 10), confirm, min_seeds=10)
    key = ("rendezvous", 10, 100, ("ma-airl", "normal"), ("ma-airl", "none"))
    v = interim[key].verdict
    assert v.holds is None and math.isnan(v.p) and v.diff == pytest.approx(0.8 - 0.025)
    assert v.text().startswith("untested (Δ +0.78")
    assert decided[key].verdict.holds is True
    assert st.family(cells("normal", 0.9, 5) + cells("none", 0.1, 10), confirm)[key].verdict.holds is True


def test_a_declared_family_counts_the_claims_whose_cells_are_not_run_yet():
    """5 v 5 apart gives p = 1/252: it holds alone, but not once the study's 18 declared claims (9 a task)
    are counted; and adding another claim's cells never makes the correction stricter."""
    def cells(task, variant, base):
        return [{"task": task, "n_agents": 10, "demos": 100, "algo": "ma-airl", "variant": variant, "seed": s,
                 "normalized_score": base + 0.01 * s} for s in range(5)]

    runs = cells("rendezvous", "sad", 0.9) + cells("rendezvous", "none", 0.1)
    confirm = {"rendezvous": 100, "vicsek": 100}
    planned = [(t, 10, (a, v)) for t in confirm for a in ("ma-airl", "ma-gail", "bc") for v in ("none", "normal", "sad")
               if a != "bc" or v != "sad"]
    key = ("rendezvous", 10, 100, ("ma-airl", "sad"), ("ma-airl", "none"))
    assert list(st.family(runs, confirm)) == [key] and st.family(runs, confirm)[key].holds
    fam = st.family(runs, confirm, planned)
    assert len(fam) == 18 and fam[key].verdict.p_holm == pytest.approx(18 / 252) and fam[key].holds is False
    assert sum(c.holds is None for c in fam.values()) == 17
    more = st.family(runs + cells("vicsek", "sad", 0.5) + cells("vicsek", "none", 0.45), confirm, planned)
    assert len(more) == 18 and more[key].verdict.p_holm <= fam[key].verdict.p_holm
    page = st.task_markdown(runs, "rendezvous", 10, fam, "f.png", "sgf study")
    assert "over all 18 comparisons the study declares (every task; the 17 not yet tested count at p = 1" in page


def test_rank_test_is_one_sided_and_needs_two_a_side():
    a, b = [5.0, 6, 7, 8, 9], [1.0, 2, 3, 4, 0]
    assert sst.rank_p(a, b) == pytest.approx(1 / 252)  # complete separation, 5 v 5
    assert sst.rank_p(b, a) > 0.99
    assert sst.rank_p(a, b, higher_is_better=False) > 0.99
    assert math.isnan(sst.rank_p([1.0], b))
    assert sst.rank_p(a, b) == pytest.approx(stats.mannwhitneyu(a, b, alternative="greater").pvalue)


def test_rank_test_is_exact_at_ten_seeds_a_side_without_ties():
    a, b = [1.0 + 0.1 * i for i in range(10)], [0.1 * i for i in range(10)]
    # 184,756 arrangements: more than a permutation test draws, whose p could go no lower than 1/20,001
    assert sst.rank_p(a, b) == pytest.approx(1 / math.comb(20, 10))
    # U = 91 of 100: the arrangements at least as extreme are those 0..9 short of complete, p(0) + ... + p(9) = 97
    # (p the partition numbers: no part above 10, no more than 10 parts)
    assert sst.rank_p(a[:9] + [0.05], b) == pytest.approx(97 / math.comb(20, 10))
    # ties: the permutation distribution, every arrangement counted, so the same complete separation's p
    assert sst.rank_p([1.0] * 10, [0.0] * 10) == pytest.approx(1 / math.comb(20, 10))


def test_iqm_and_its_ci():
    x = [0.1, 0.9, 0.91, 0.92, 5.0, 0.93, 0.94, 0.95]
    assert sst.iqm(x) == pytest.approx(np.mean(sorted(x)[2:6]))
    lo, hi = sst.iqm_ci(x)
    assert lo <= sst.iqm(x) <= hi
    lo, hi = sst.iqm_ci([0.90, 0.91, 0.92, 0.93, 0.94])
    assert 0.90 <= lo < hi <= 0.94
    assert all(math.isnan(v) for v in sst.iqm_ci([0.5]))  # one seed: no interval
    assert sst.rank_p([1.0] * 5, [0.0] * 5) == pytest.approx(1 / 252)  # ties: still the exact permutation p


def test_demos_to_90_and_the_multiplier():
    pts = st.curves([{"task": "t", "n_agents": 1, "algo": "ma-airl", "variant": v, "demos": m, "seed": 0,
                      "normalized_score": LEVEL[v](m)} for v in LEVEL for m in DEMOS], "t", 1)
    base, sad = pts["ma-airl", "none"], pts["ma-airl", "sad"]
    assert st.demos_to(base) == 1000 and st.demos_to(sad) == 300 and st.demos_to(pts["ma-airl", "normal"]) == 1000
    assert st.multiplier(base, sad).text() == "3.33"
    never = base[:-1]  # the baseline never reaches 0.9 within M <= 300
    m = st.multiplier(never, sad)
    assert m.lower_bound and m.value == pytest.approx(1.0) and m.text().startswith("≥")
    dip = [st.Point(d, (s,), s, (s, s), (), math.nan, math.nan) for d, s in ((10, 0.95), (30, 0.5), (100, 0.92))]
    assert st.demos_to(dip) == 100  # it must stay above from there on


def test_the_study_pages(tmp_path, monkeypatch, capsys):
    root = tmp_path / "study"
    synthetic_study(root)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "pages"
    code, stdout, err = run_cli(monkeypatch, capsys, "study", str(root), "--out", str(out), "--set",
                                "study.confirm={rendezvous: 100}")
    assert code == 0, err
    page = (out / "rendezvous-n10.md").read_text()
    assert (out / "rendezvous-n10.png").read_bytes()[:4] == b"\x89PNG"
    data = json.loads((out / "study.json").read_text())
    tests = data["tests"]
    assert {(t["method"], t["baseline"]) for t in tests} == {("sad", "none"), ("normal", "none"), ("sad", "normal")}
    assert all(t["demos"] == 100 for t in tests)  # only the confirmatory M is tested
    by = {(t["method"], t["baseline"]): t for t in tests}
    assert by["sad", "none"]["holds"] is True  # 5 v 5 complete separation survives Holm over 3
    assert by["sad", "none"]["p_holm"] == pytest.approx(3 / 252)
    assert by["sad", "none"]["diff"] == pytest.approx(0.5 - 0.1, abs=0.02)
    methods = {m["variant"]: m for m in data["teams"][0]["methods"]}
    assert methods["sad"]["demos_to_90"] == 300 and methods["none"]["demos_to_90"] == 1000
    assert "S-MA-AIRL" in page and "holds (Δ" in page and "| 3.33 |" in page  # the multiplier 1000 / 300
    # the remake names every study key, the cells' root and the evaluation seed they were scored with
    remake = page.split("## Remake")[1]
    assert "--set 'study.confirm={\"rendezvous\": 100}'" in remake and "--set 'study.seeds=[0, 1, 2, 3, 4]'" in remake
    assert f"--set study.root={root} --set evaluate.seed=777\n" in remake
    assert f"sgf study {root} --set" in remake


def test_few_seeds_are_not_shown(tmp_path):
    from stages import study as stage

    root = tmp_path / "study"
    synthetic_study(root, seeds=(0, 1))
    one = root / "cells" / "rendezvous-n10-m10-ma-airl-none-s0" / "metrics.json"  # made before eval_seed was kept
    one.write_text(json.dumps({k: v for k, v in json.loads(one.read_text()).items() if k != "eval_seed"}))
    res = stage.run(StudyConfig(confirm={"rendezvous": 300}), [root], tmp_path / "pages")
    assert "evaluate.seed=THE_SEED" in (tmp_path / "pages" / "rendezvous-n10.md").read_text()  # never a guess
    assert res["tests"] and not any(t["holds"] for t in res["tests"])  # 2 v 2 can never reach p < 0.05
    assert "not shown (Δ" in (tmp_path / "pages" / "rendezvous-n10.md").read_text()


def test_no_cells_is_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "empty").mkdir()
    code, _, err = run_cli(monkeypatch, capsys, "study", "empty", "--out", "pages")
    assert code != 0 and "no cells" in err and not (tmp_path / "pages").exists()


def test_cells_of_another_team_are_refused_by_name(tmp_path, monkeypatch, capsys):
    """An expert trained again (on another CPU, say) makes other demos and another normalised scale: the
    study names such cells instead of mixing them in; a difference far below the scale's 0.1% is no team."""
    root = tmp_path / "study"
    synthetic_study(root)
    monkeypatch.chdir(tmp_path)
    cell = root / "cells" / "rendezvous-n10-m100-ma-airl-sad-s3" / "metrics.json"
    m = json.loads(cell.read_text())
    cell.write_text(json.dumps({**m, "expert_return": -26.0 + 1e-4, "cell": {"id": cell.parent.name}}))
    code, _, err = run_cli(monkeypatch, capsys, "study", str(root), "--out", "pages")
    assert code == 0, err
    cell.write_text(json.dumps({**m, "expert_return": -31.0, "cell": {"id": cell.parent.name}}))
    code, _, err = run_cli(monkeypatch, capsys, "study", str(root), "--out", "other")
    assert code == 2 and not (tmp_path / "other").exists()
    assert len(err.strip().splitlines()) == 1
    assert "1 of 75 cells" in err and "-31.00, not -26.00" in err and "rendezvous-n10-m100-ma-airl-sad-s3" in err


def test_study_cells_carry_their_overrides():
    params = Params({"study": {"extent": ["full"], "root": "st", "demos": {"rendezvous": [30, 100]}, "seeds": [0],
                               "variants": ["none", "sad"]}})
    teams, cells = expand(params)
    mine = [c for c in cells if c.root == "st"]
    assert len(mine) == 4 and [t for t in teams if t.root == "st"][0].sets == ("train_expert.expert=scripted",)
    job = team_job(mine[0].team, params)
    assert job.train_expert.expert == "scripted"  # the study's override
    mappo = Params(params.file, ("train_expert.expert=mappo",))
    assert team_job(mine[0].team, mappo).train_expert.expert == "mappo"  # --set wins
    assert cell_job(mine[0], params).team_hash == job.hash
    assert study_cells(StudyConfig()) == []  # off by default


def test_study_config_is_checked():
    with pytest.raises(SgfError, match="study.variants: unknown 'both'"):
        StudyConfig(variants=["both"])
    with pytest.raises(SgfError, match="--set: expected section.key=value"):
        StudyConfig(sets={"rendezvous": ["nonsense"]})
    with pytest.raises(SgfError, match="study.sets: unknown task 'rendevous'"):  # a typo would drop its overrides
        StudyConfig(sets={"rendevous": ["train_expert.expert=scripted"]})
    with pytest.raises(SgfError, match="study.demos: no list of M for 'vicsek'"):
        StudyConfig(tasks=["rendezvous", "vicsek"], demos={"rendezvous": [10]}, confirm={})
    with pytest.raises(SgfError, match="study.confirm.rendezvous: expected an integer"):
        StudyConfig(confirm={"rendezvous": "many"})
    with pytest.raises(SgfError, match="study.retrain: 'vicsek' has no confirmatory M"):
        StudyConfig(retrain={"vicsek": [0]})
    with pytest.raises(SgfError, match="study.retrain: expected a mapping task"):
        StudyConfig(retrain=["rendezvous"])
    with pytest.raises(SgfError, match=r"study.confirm_seeds: values must be >= 0"):
        StudyConfig(confirm_seeds=[-1])
    with pytest.raises(SgfError, match=r"study.demos.rendezvous: repeated values"):
        StudyConfig(demos={"rendezvous": [10, 10]}, confirm={})


def test_confirm_seeds_add_cells_only_at_the_confirmatory_m_and_retrain_follows_its_seeds():
    from stages.grid import study_cells

    cfg = StudyConfig(extent=["full"], tasks=["rendezvous"], demos={"rendezvous": [30, 300]},
                      algos=["ma-airl", "bc"], seeds=[0, 1], confirm={"rendezvous": 300}, confirm_seeds=[0, 1, 2, 3],
                      retrain={"rendezvous": [1, 3]}, sets={})
    cells = study_cells(cfg)
    seeds: dict = {}
    for c in cells:
        seeds.setdefault((c.algo, c.variant, c.demos), []).append(c.seed)
    methods = (("ma-airl", "none"), ("ma-airl", "normal"), ("ma-airl", "sad"), ("bc", "none"), ("bc", "normal"))
    assert {k: sorted(v) for k, v in seeds.items()} == {**{(a, v, 30): [0, 1] for a, v in methods},
                                                        **{(a, v, 300): [0, 1, 2, 3] for a, v in methods}}
    # only the baseline and the S- method retrain (bc has no reward), at the confirmatory M, on retrain's seeds
    assert sorted((c.variant, c.seed) for c in cells if c.retrain) == [("none", 1), ("none", 3), ("sad", 1), ("sad", 3)]
    assert all(c.algo == "ma-airl" and c.demos == 300 for c in cells if c.retrain)


def test_sweep_study_runs_only_the_study(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli(monkeypatch, capsys, "sweep", "--study", "--dry-run", "--set", "study.seeds=[0]",
                             "--set", "study.demos={rendezvous: [100]}")
    assert code == 0, err
    lines = [ln for ln in out.splitlines() if ln.startswith("would run")]
    assert lines and all("docs/results/study" in ln for ln in lines)
    assert sum("cell" in ln for ln in lines) == 3 and "1 teams and 3 cells" in out


def test_a_method_there_at_its_smallest_m_gives_bounds():
    pts = st.curves([{"task": "t", "n_agents": 1, "algo": "ma-airl", "variant": v, "demos": m, "seed": 0,
                      "normalized_score": s} for v, m, s in (("none", 100, 0.2), ("none", 300, 0.5), ("sad", 100, 0.95),
                                                             ("sad", 300, 0.97), ("normal", 300, 0.95))], "t", 1)
    assert st.demos_to_text(pts["ma-airl", "none"]) == "> 300" and st.demos_to_text(pts["ma-airl", "sad"]) == "≤ 100"
    assert st.demos_to_text(pts["ma-airl", "normal"]) == "≤ 300"
    m = st.multiplier(pts["ma-airl", "none"], pts["ma-airl", "sad"])
    assert m.lower_bound and m.text() == "≥ 3"


def test_bc_is_tested_against_s_and_with_sgda():
    runs = [{"task": "rendezvous", "n_agents": 10, "demos": 100, "algo": a, "variant": v, "seed": s,
             "normalized_score": base + 0.01 * s}
            for (a, v, base) in (("ma-airl", "sad", 0.9), ("bc", "normal", 0.5), ("bc", "none", 0.2))
            for s in range(5)]
    fam = st.family(runs, {"rendezvous": 100})
    assert set(fam) == {("rendezvous", 10, 100, ("ma-airl", "sad"), ("bc", "normal")),
                        ("rendezvous", 10, 100, ("bc", "normal"), ("bc", "none"))}
    assert all(c.holds for c in fam.values())  # 5 v 5 apart, Holm over 2
    assert st.claim_text(("ma-airl", "sad"), ("bc", "normal")) == "S- beats BC + SGDA"
    table = st.verdict_table(fam, "rendezvous", 10)
    assert "S-MA-AIRL vs BC + SGDA" in table and "BC + SGDA vs BC" in table


def test_choose_plateau_reads_the_committed_curves_and_picks_a_rule(tmp_path, monkeypatch, capsys):
    """`sgf study --choose-plateau` on full-budget curves: a rule that stops in a flat start loses score on
    that curve, so the chosen one waits; the pages are not written."""
    levels = [-100 + 2.0 * t for t in range(40)] + [-20.0] * 110
    late = [-100.0] * 60 + [-100 + 1.0 * t for t in range(60)] + [-40.0] * 30
    for seed, curve in enumerate((levels, late)):
        m = {"task": "rendezvous", "n_agents": 10, "demos": 300, "algo": "ma-airl", "variant": "sad", "seed": seed,
             "return_mean": -30.0, "expert_return": -20.0, "random_return": -100.0, "curve": curve,
             "rounds_used": 150, "stopped_by": "budget", "cell": {"id": f"cell-s{seed}"}}
        (tmp_path / f"c{seed}").mkdir()
        (tmp_path / f"c{seed}" / "metrics.json").write_text(json.dumps(m))
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli(monkeypatch, capsys, "study", ".", "--choose-plateau", "--out", "pages")
    assert code == 0, err
    assert "## rendezvous: 2 curves of 150 rounds (cell-s0, cell-s1)" in out
    assert "| 5 | 0.05 | " in out and "| 30 | 0.05 | " in out
    chosen = out.split("chosen (fewest rounds, worst loss <= 0.02): ")[1].splitlines()[0]
    window = int(chosen.split("plateau_window=")[1].split(" ")[0])
    assert window == 30, chosen  # any shorter stops `late` in its flat start of 60 rounds
    assert not (tmp_path / "pages").exists()
    code, _, err = run_cli(monkeypatch, capsys, "study", "--choose-plateau")  # never on the study's own seeds
    assert code == 2 and "name the folder of the validation seeds' cells" in err
