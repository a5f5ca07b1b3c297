"""`--help` shows the value each params-backed flag takes now (params.yaml, --params, --set, else the default)."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
from cli_support import run_cli

from sgf_cli.config import DeployConfig, TrainConfig


@pytest.fixture
def help_of(monkeypatch, capsys, tmp_path):
    """`sgf ARGS --help` in tmp_path (no params.yaml of the checkout applies), as one line of text."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COLUMNS", "400")  # rich wraps help to the terminal; keep each option on one line

    def run(*args: str) -> str:
        code, out, err = run_cli(monkeypatch, capsys, *args)
        assert code == 0 and "Usage: " in out, (args, code, err)
        return re.sub(r"\s+", " ", out.replace("│", " "))  # and rejoin any wrapped line

    return run


def test_help_shows_params_yaml_values(help_of, tmp_path):
    (tmp_path / "params.yaml").write_text("task:\n  n_agents: 7\ntrain:\n  iterations: 37\n  algo: ma-gail\n"
                                          "  sgda: false\n")
    out = help_of("train", "--help")
    assert "(train.iterations) [now: 37]." in out
    assert "(task.n_agents) [now: 7]." in out
    assert "(train.algo) [now: ma-gail]." in out
    assert "(train.sgda) [now: false]." in out
    assert f"(train.seed) [now: {TrainConfig().seed}]." in out  # a key the file leaves out: the default
    assert "(train.iterations) [now: 37]." in help_of("retrain", "-h")  # every command naming the key


def test_help_without_params_yaml_shows_the_dataclass_defaults(help_of):
    out = help_of("train", "--help")
    assert f"(train.iterations) [now: {TrainConfig().iterations}]." in out
    out = help_of("deploy", "--help")  # a group's own options too
    assert f"(deploy.url) [now: {DeployConfig().url}]." in out
    assert f"(deploy.rate) [now: {DeployConfig().rate}]." in out
    assert "(deploy.config) [now: '']." in out


def test_params_and_set_given_before_or_after_help(help_of, tmp_path):
    (tmp_path / "params.yaml").write_text("train:\n  iterations: 37\n")
    (tmp_path / "other.yaml").write_text("train:\n  iterations: 12\ndeploy:\n  url: ws://10.0.0.2:9090\n")
    assert "(train.iterations) [now: 12]." in help_of("train", "--params", "other.yaml", "--help")
    assert "(train.iterations) [now: 99]." in help_of("train", "--help", "--params=other.yaml", "--set",
                                                      "train.iterations=99")
    assert "(deploy.url) [now: ws://10.0.0.2:9090]." in help_of("deploy", "check", "--params", "other.yaml", "-h")


def test_broken_params_still_give_help_with_the_defaults(help_of, tmp_path):
    default = TrainConfig().iterations
    for text in ("train: [oops\n", "- a list\n", "train:\n  iterations: lots\n"):
        (tmp_path / "params.yaml").write_text(text)
        out = help_of("train", "--help")
        assert f"(train.iterations) [default: {default}]." in out, text
        assert "The params could not be read" in out, text
        assert ("[now:" in out) == ("lots" in text), text  # the whole file unreadable: no value is "now"
    (tmp_path / "params.yaml").write_bytes(bytes(range(256)))
    assert f"(train.iterations) [default: {default}]." in help_of("train", "--help")
    (tmp_path / "params.yaml").unlink()
    out = help_of("train", "--params", "missing.yaml", "--help")
    assert f"(train.iterations) [default: {default}]." in out and "no such file" in out


def test_a_bad_section_elsewhere_leaves_the_others_now(help_of, tmp_path):
    (tmp_path / "params.yaml").write_text("task:\n  n_agents: 7\ntrain:\n  iterations: lots\n")
    out = help_of("train", "--help")
    assert "(task.n_agents) [now: 7]." in out
    assert f"(train.iterations) [default: {TrainConfig().iterations}]." in out


def test_values_are_shown_literally_not_as_rich_markup(help_of, tmp_path):
    (tmp_path / "params.yaml").write_text("evaluate:\n  expert: 'data/[bold]x'\n")
    assert "(evaluate.expert) [now: data/[bold]x]." in help_of("evaluate", "--help")


def test_every_flag_naming_a_key_shows_its_value(monkeypatch, tmp_path):
    """Each option declared as `None: take (section.key)` gets the annotation; nothing else does."""
    import typer

    from sgf_cli.cli import app
    from sgf_cli.help_params import KEY_IN_HELP, backed_options

    monkeypatch.chdir(tmp_path)

    def walk(cmd, path):
        yield path, cmd
        for name, sub in getattr(cmd, "commands", {}).items():
            yield from walk(sub, [*path, name])

    root = typer.main.get_command(app)
    seen = 0
    for path, cmd in walk(root, ["sgf"]):
        backed = {opt.name for opt, *_ in backed_options(cmd)}
        for p in cmd.params:
            names_key = p.param_type_name == "option" and p.help and any(
                m.group(0).startswith(("(train.", "(task.", "(deploy.", "(collect.", "(augment.", "(evaluate.",
                                       "(export.", "(sweep.", "(report.", "(train_expert."))
                for m in KEY_IN_HELP.finditer(p.help))
            if names_key and p.default is None and not p.required:
                assert p.name in backed, (path, p.name, p.help)
                seen += 1
            elif p.name in backed:
                raise AssertionError(f"{' '.join(path)} --{p.name} is not a params flag: {p.help}")
    assert seen > 40
    # `sgf cell --demos` mentions train.demo_unit but is the count M, required: no value shown
    cell = root.commands["cell"]
    assert "demos" not in {opt.name for opt, *_ in backed_options(cell)}


def test_help_imports_no_torch(tmp_path):
    r = subprocess.run([sys.executable, "-X", "importtime", "-m", "sgf_cli.cli", "train", "--help"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "[now:" in r.stdout
    assert not [line for line in r.stderr.splitlines() if re.search(r"\btorch\b", line)]
