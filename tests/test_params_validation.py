"""params.yaml: complete and valid; an unknown key or a wrong type fails before any work, naming the key."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from sgf_cli import config
from sgf_cli.cli import app
from sgf_cli.errors import SgfError

ROOT = Path(__file__).resolve().parents[1]
PARAMS = ROOT / "params.yaml"


def _params() -> dict:
    return yaml.safe_load(PARAMS.read_text())


def test_params_yaml_validates():
    config.Params.read(PARAMS)


def test_params_yaml_has_every_section_and_key():
    """DVC tracks the keys params.yaml holds: a key left to its dataclass default would not rerun a stage."""
    data = _params()
    assert set(data) == set(config.SECTIONS), "params.yaml sections differ from sgf_cli.config.SECTIONS"
    for section, cls in config.SECTIONS.items():
        fields = {f.name for f in dataclasses.fields(cls)}
        assert set(data[section]) == fields, f"params.yaml {section}: {set(data[section]) ^ fields}"


def _write(tmp_path: Path, edit) -> Path:
    data = _params()
    edit(data)
    p = tmp_path / "params.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: d["train"].update(n_demo=100), "train.n_demo: unknown parameter"),
    (lambda d: d["train"].update(n_demos="many"), "train.n_demos: expected an integer"),
    (lambda d: d["grid"].update(seeds=[0, "one"]), r"grid.seeds\[1\]: expected an integer"),
    (lambda d: d["grid"].update(variants=["none", "symmetric"]), "grid.variants: unknown 'symmetric'"),
    (lambda d: d["grid"].update(tasks="rendezvous"), "grid.tasks: expected a list"),
    (lambda d: d["paper"].update(extent=["all"]), "paper.extent: unknown 'all'"),
    (lambda d: d["paper"].update(count_agents=[7]), "paper.count_agents: N = 7 has no team"),
    (lambda d: d["augment"].update(approximate="yes"), "augment.approximate: expected true or false"),
    (lambda d: d["evaluate"].update(episodes=2.5), "evaluate.episodes: expected an integer"),
    (lambda d: d.update(trian={"n_demos": 5}), "trian: unknown section"),
    (lambda d: d.update(train=[1, 2]), "train: must be a mapping"),
])
def test_bad_params_name_the_key(tmp_path, edit, message):
    p = _write(tmp_path, edit)
    with pytest.raises(SgfError, match=message):
        config.Params.read(p)


@pytest.mark.parametrize("argv", [
    ["cell", "--task", "rendezvous", "--n-agents", "5", "--demos", "100", "--algo", "ma-airl", "--variant",
     "sad", "--seed", "0"],
    ["sweep", "--dry-run"],
    ["report"],
    ["collect", "--episodes", "1"],
])
def test_every_command_checks_the_whole_file_first(tmp_path, monkeypatch, argv):
    """A typo in any section stops any command before it does anything, naming the key."""
    p = _write(tmp_path, lambda d: d["train"].update(n_demo=100))
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, [*argv, "--params", str(p), "--set", "train.seed=1"])
    assert res.exit_code != 0
    assert isinstance(res.exception, SgfError) and "train.n_demo: unknown parameter" in str(res.exception)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["params.yaml"]  # nothing written


def test_set_overrides_any_key_and_checks_it():
    grid = config.Params.read(PARAMS, ["grid.seeds=[3, 4, 5]", "grid.demos=[300]"]).section(config.GridConfig)
    assert grid.seeds == [3, 4, 5] and grid.demos == [300]
    with pytest.raises(SgfError, match=r"grid.seeds\[0\]: expected an integer"):
        config.Params.read(PARAMS, ["grid.seeds=[x]"])
    with pytest.raises(SgfError, match="--set train.n_demo: unknown parameter"):
        config.Params.read(PARAMS, ["train.n_demo=3"])
    with pytest.raises(SgfError, match="--set: unknown section 'trian'"):
        config.Params.read(PARAMS, ["trian.n_demos=3"])


def test_a_mapping_set_replaces_the_files_except_task_params_which_it_updates(tmp_path):
    # A study's remake command spells its mappings whole: a task the file adds later must not leak in.
    study = config.Params.read(PARAMS, ["study.retrain={}", 'study.confirm={"rendezvous": 100}']).section(
        config.StudyConfig)
    assert study.retrain == {} and study.confirm == {"rendezvous": 100}
    assert config.Params.read(PARAMS).section(config.StudyConfig).retrain  # the file does retrain some
    f = tmp_path / "params.yaml"
    f.write_text("task:\n  name: rendezvous\n  params: {max_steps: 50, r_c: 20}\n")
    task = config.Params.read(f, ["task.params={r_c: 30}"]).section(config.TaskConfig)
    assert task.params == {"max_steps": 50, "r_c": 30}


@pytest.mark.parametrize(("args", "message"), [
    (["train", "--set", "train.lr=.inf"], "train.lr: expected a finite number, got inf"),
    (["train", "--set", "train.entropy_coef=.nan"], "train.entropy_coef: expected a finite number, got nan"),
    (["rollout", "--n-agents", "10000"], "task.n_agents: 10000 agents need ~1.1 GiB"),
])
def test_values_that_would_fail_late_are_refused_up_front(args, message, monkeypatch, capsys, tmp_path):
    from tests.cli_support import run_cli

    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(monkeypatch, capsys, *args, "--task", "rendezvous")
    assert code != 0 and message in err and len(err.strip().splitlines()) == 1, err


def test_a_binary_params_file_and_a_bad_url_are_one_line(monkeypatch, capsys, tmp_path):
    from tests.cli_support import run_cli

    monkeypatch.chdir(tmp_path)
    (tmp_path / "params.yaml").write_bytes(bytes(range(256)))
    code, _, err = run_cli(monkeypatch, capsys, "rollout", "--task", "rendezvous")
    assert code != 0 and "not a text file" in err and len(err.strip().splitlines()) == 1
    (tmp_path / "params.yaml").unlink()
    for url in ("not a url", "http://host:9090", "ws://:9090"):
        code, _, err = run_cli(monkeypatch, capsys, "deploy", "--url", url, "--duration", "1")
        assert code != 0 and "deploy.url: expected ws://HOST:PORT" in err, (url, err)


def test_version_short_help_and_completion(monkeypatch, capsys):
    from cli_support import run_cli

    from sgf_cli import __version__

    code, out, _ = run_cli(monkeypatch, capsys, "--version")
    assert code == 0 and out.strip() == f"sgf {__version__}"
    for args in (("-h",), ("train", "-h"), ("deploy", "-h"), ("bench", "-h")):
        code, out, _ = run_cli(monkeypatch, capsys, *args)
        assert code == 0 and "Usage: " in out and "Options" in out, args
    code, out, _ = run_cli(monkeypatch, capsys, "--help")
    assert "--install-completion" in out


def test_every_key_is_declared_with_its_help_and_params_yaml_comments_it():
    """A key's help is written once (config.param): params.yaml's comments are made from it (sgf_cli.params_doc),
    so a changed help or a new key shows here until `python -m sgf_cli.params_doc` is run."""
    from sgf_cli import params_doc

    for section, cls in config.SECTIONS.items():
        for f in dataclasses.fields(cls):
            assert "help" in f.metadata and "range" in f.metadata, f"{section}.{f.name}: declare it with config.param"
    text = PARAMS.read_text()
    assert params_doc.comment(text) == text, "params.yaml's comments differ from the keys' help: run " \
                                             "python -m sgf_cli.params_doc"


def test_the_generator_takes_every_field_from_a_key():
    """No MappoConfig field is left to the library's defaults (which DVC cannot see): each comes from one of the
    shared PPO keys, in train-expert's section and in train's."""
    from sgf_cli.marl.mappo import MappoConfig

    library = {f.name for f in dataclasses.fields(MappoConfig)} - {"freeze_actor_norm"}
    assert library == {f.name for f in dataclasses.fields(config.PpoKeys)} - {"layers"}
    for cls in (config.TrainExpertConfig, config.TrainConfig):
        cfg = cls()
        mappo = config.mappo_config(cfg)
        assert mappo.hidden == (cfg.hidden,) * cfg.layers and mappo.critic_hidden == (cfg.critic_hidden,) * cfg.layers
        assert all(getattr(mappo, k) == getattr(cfg, k) for k in library - {"hidden", "critic_hidden"}), cls


def test_the_committed_study_cells_stay_complete(monkeypatch):
    """A key joining params.yaml at the value it had hashes as absent (stages.grid): the cells made before it,
    committed under study.root, are still complete."""
    from stages import study
    from stages.cell import cell_state
    from stages.grid import cell_job

    monkeypatch.chdir(ROOT)
    params = config.Params.read(PARAMS)
    jobs = [cell_job(c, params) for c in study.cells(params) if c.metrics.is_file()]
    assert jobs and all(cell_state(j) == "complete" for j in jobs), [j.cell.id for j in jobs
                                                                      if cell_state(j) != "complete"]
