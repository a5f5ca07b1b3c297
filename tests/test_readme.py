"""The README, run as a new user would copy it: every ```sh block in README order, in one fresh project folder (what
one block writes, the next reads), each command line through bash with `set -euo pipefail`, and every ```python
block with the project's Python. The commands run as written; only the folder's params.yaml (the project's, with
budgets of seconds: 20-step episodes, 2 rounds, a few worlds) is small, since every command reads ./params.yaml and
the README's flags set no budget that matters at that size. N = 10, as in the README's commands.

A block that cannot run here carries a decision right above its fence, which this test honours and reports as a
skip (`pytest -ra`):

    <!-- doctest: skip (the reason) -->                   the whole block
    <!-- doctest: skip-line "TEXT" (the reason) -->       the block's lines that contain TEXT (sh blocks)

```text blocks are not code. A block of any other kind without `skip`, a directive that is malformed, lacks a
reason, is not attached to a block or skips no line fails `test_every_readme_block_is_run_or_skipped`.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml
from cli_support import run_cli

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
BIN = Path(sys.executable).parent  # the virtualenv's bin: `sgf` is installed there (pip install -e)
RUN = {"sh", "python"}  # blocks that are run
TEXT = {"text"}  # blocks that are not code
STEP_TIMEOUT = 300  # s for one command line

FENCE = re.compile(r"^(`{3,})\s*([\w+-]*)\s*$")
DIRECTIVE = re.compile(r'^<!--\s*doctest:\s*(?:(skip)|skip-line\s+"([^"]+)")\s*\((.*\S.*)\)\s*-->$')


@dataclass
class Block:
    line: int  # README line of the opening fence (1-based)
    lang: str
    body: list[str]
    skip: str | None = None  # the reason
    skip_lines: dict[str, str] = field(default_factory=dict)  # text -> reason

    @property
    def first(self) -> str:
        """The first command, to name the block."""
        return next((s.strip() for s in self.body if s.strip() and not s.lstrip().startswith("#")), "")


def parse(text: str) -> tuple[list[Block], list[str]]:
    """The fenced blocks with their directives, and the problems found (README line numbers)."""
    lines = text.splitlines()
    blocks: list[Block] = []
    problems: list[str] = []
    used: set[int] = set()
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        ticks, lang = m.group(1), m.group(2)
        end = next((j for j in range(i + 1, len(lines)) if lines[j].strip() == ticks), None)
        if end is None:
            problems.append(f"README.md:{i + 1}: a block that never closes")
            break
        block = Block(i + 1, lang, lines[i + 1:end])
        j = i - 1
        while j >= 0 and "doctest:" in lines[j]:  # the directives right above the fence
            used.add(j)
            d = DIRECTIVE.match(lines[j].strip())
            if not d:
                problems.append(f"README.md:{j + 1}: malformed directive (want <!-- doctest: skip (reason) --> or "
                                f'<!-- doctest: skip-line "TEXT" (reason) -->): {lines[j].strip()}')
            elif d.group(1):
                block.skip = d.group(3)
            else:
                block.skip_lines[d.group(2)] = d.group(3)
            j -= 1
        blocks.append(block)
        i = end + 1
    for k, s in enumerate(lines):
        if "doctest:" in s and k not in used:
            problems.append(f"README.md:{k + 1}: a directive not right above a block's fence")
    for b in blocks:
        where = f"README.md:{b.line}: a ```{b.lang or '(untagged)'} block ({b.first[:60]!r})"
        if b.lang not in RUN | TEXT and b.skip is None:
            problems.append(f"{where} without a decision: tag it sh or python (run), text (not code), or mark it "
                            f"<!-- doctest: skip (reason) -->")
        if b.skip_lines and b.lang != "sh":
            problems.append(f"{where}: skip-line is for sh blocks")
        for t in b.skip_lines:
            if not any(t in s for s in b.body):
                problems.append(f"{where}: skip-line {t!r} matches no line")
    return blocks, problems


@dataclass
class Step:
    line: int  # README line
    kind: str  # sh | python
    code: str
    skipped: str | None = None  # the reason


def steps(blocks: list[Block]) -> list[Step]:
    """What runs, in README order: each logical line of a sh block (continuations joined, comments left out), each
    python block whole; skipped lines and blocks kept with their reasons."""
    out: list[Step] = []
    for b in blocks:
        if b.lang not in RUN:
            continue
        if b.lang == "python":
            out.append(Step(b.line + 1, "python", "\n".join(b.body) + "\n", b.skip))
            continue
        k = 0
        while k < len(b.body):
            start, cmd = k, b.body[k].rstrip()
            while cmd.endswith("\\") and k + 1 < len(b.body):
                k += 1
                cmd = cmd[:-1] + " " + b.body[k].strip()
            k += 1
            if not cmd.strip() or cmd.lstrip().startswith("#"):
                continue
            why = b.skip or next((r for t, r in b.skip_lines.items() if t in cmd), None)
            out.append(Step(b.line + 1 + start, "sh", cmd.strip(), why))
    return out


def readme_blocks() -> list[Block]:
    return parse(README.read_text())[0]


def tiny_params() -> dict:
    """The project's params.yaml with a budget of seconds per command (every key kept, so it validates)."""
    p = yaml.safe_load((ROOT / "params.yaml").read_text())
    p["task"].update(name="rendezvous", n_agents=10, params={"max_steps": 20})
    p["train_expert"].update(iterations=1, num_envs=4, rollout_steps=20, epochs=1, minibatches=1, checkpoint_every=1,
                             eval_episodes=2, warm_start_rounds=1, warm_start_samples=400, warm_start_steps=20,
                             warm_start_epochs=1, critic_warmup=0)
    p["collect"].update(episodes=20, num_envs=8)
    p["train"].update(iterations=2, num_envs=4, rollout_steps=20, epochs=1, minibatches=1, disc_steps=1, disc_batch=32,
                      bc_steps=5, checkpoint_every=1)
    p["evaluate"].update(episodes=2, recovery_episodes=1)
    p["export"].update(pairs=2)
    p["deploy"].update(backend="sim", duration=0.5)
    # The grid of the README's `sgf cell` (its sad cell) plus its baseline, which `sgf sweep` then runs.
    p["grid"].update(tasks=["rendezvous"], agents=[10], demos=[300], algos=["ma-airl"], variants=["none", "sad"],
                     seeds=[0])
    p["study"].update(tasks=["rendezvous"], agents=[10], demos={"rendezvous": [300]}, algos=["ma-airl"],
                      variants=["none", "sad"], seeds=[0], confirm={"rendezvous": 300}, confirm_seeds=[],
                      retrain={"rendezvous": [0]},
                      sets={"rendezvous": ["train_expert.expert=scripted"]})
    p["sweep"].update(jobs=1)
    return p


# --- every block has a decision (fast) ---------------------------------------------------------------------


def test_every_readme_block_is_run_or_skipped():
    blocks, problems = parse(README.read_text())
    assert not problems, "\n".join(problems)
    assert any(b.lang == "sh" and b.skip is None for b in blocks)
    run = [s for s in steps(blocks) if s.skipped is None]
    # The first run at N = 10 is in there, each stage once at least.
    for command in ("train-expert", "collect", "augment", "train", "evaluate", "retrain", "render", "export",
                    "deploy", "cell", "report", "sweep", "study"):
        assert any(re.match(rf"sgf {command}\b", s.code) for s in run), command


def test_parse_finds_undecided_blocks_and_stale_directives():
    text = "\n".join([
        "```sh", "sgf --version", "```",
        "```", "a diagram", "```",
        "<!-- doctest: skip (no robot here) -->", "```console", "$ sgf deploy", "```",
        '<!-- doctest: skip-line "--paper" (hours) -->', "```sh", "sgf sweep", "```",
        "<!-- doctest: skip -->", "```sh", "x", "```",
        "<!-- doctest: skip (stray) -->", "", "text",
    ])
    blocks, problems = parse(text)
    assert [b.lang for b in blocks] == ["sh", "", "console", "sh", "sh"]
    assert blocks[2].skip == "no robot here"
    assert len(problems) == 4, problems
    assert any("README.md:4: a ```(untagged) block" in p and "without a decision" in p for p in problems)
    assert any("'--paper' matches no line" in p for p in problems)
    assert any("README.md:15: malformed" in p for p in problems)
    assert any("README.md:19: a directive not right above" in p for p in problems)
    body = ["sgf a \\", "  --b 1", "# a comment", "", "sgf c"]
    got = steps([Block(10, "sh", body, skip_lines={"sgf c": "why"})])
    assert [(s.line, s.code, s.skipped) for s in got] == [(11, "sgf a  --b 1", None), (15, "sgf c", "why")]


def skipped(blocks: list[Block]) -> list[Step]:
    """What the README run leaves out: each skipped block once (at its fence), each skipped line of the others."""
    whole = [Step(b.line, b.lang, b.first, b.skip) for b in blocks if b.skip is not None]
    lines = [s for s in steps([b for b in blocks if b.skip is None]) if s.skipped is not None]
    return sorted(whole + lines, key=lambda s: s.line)


@pytest.mark.parametrize("step", skipped(readme_blocks()), ids=lambda s: f"README.md:{s.line}")
def test_skipped_readme_block(step):
    """Reports each block or line the README run leaves out, and why (`pytest -ra` lists them)."""
    pytest.skip(f"README.md:{step.line} `{step.code.splitlines()[0][:60]}`: {step.skipped}")


def test_a_cell_without_its_team_says_how_to_make_it(tmp_path, monkeypatch, capsys):
    """The README's `sgf cell` without the team its block makes first: the hint names the DVC stage as DVC names it
    (values joined by '-', not the team's folder name) and the folder to make by hand."""
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(monkeypatch, capsys, "cell", "--task", "rendezvous", "--n-agents", "10", "--demos", "300",
                           "--algo", "ma-airl", "--variant", "sad", "--seed", "0")
    assert code == 2
    assert "`dvc repro grid_augment@rendezvous-10`" in err and "data/grid/teams/rendezvous-n10/" in err, err


# --- the README, run (tiny budget, about 30 commands at N = 10) --------------------------------------------


def _tail(text: str, n: int = 3000) -> str:
    return text if len(text) <= n else "..." + text[-n:]


@pytest.mark.slow
def test_readme_runs_in_order(tmp_path):
    project = tmp_path / "project"
    project.mkdir()
    (project / "params.yaml").write_text(yaml.safe_dump(tiny_params(), sort_keys=False))
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", "OMP_NUM_THREADS": "1",
           "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1", "DVC_NO_ANALYTICS": "1"}
    env.pop("VIRTUAL_ENV", None)
    done: list[str] = []
    for step in steps(readme_blocks()):
        if step.skipped is not None:
            continue
        if step.kind == "python":
            script = tmp_path / f"readme_{step.line}.py"
            script.write_text(step.code)
            argv = [sys.executable, str(script)]
        else:
            argv = ["bash", "-c", f"set -euo pipefail\n{step.code}"]
        t0 = time.perf_counter()
        try:
            res = subprocess.run(argv, cwd=project, env=env, capture_output=True, text=True, timeout=STEP_TIMEOUT)
        except subprocess.TimeoutExpired as e:
            pytest.fail(f"README.md:{step.line}: `{step.code.strip()[:200]}` ran past {STEP_TIMEOUT} s\n"
                        f"stderr:\n{_tail(e.stderr.decode() if isinstance(e.stderr, bytes) else e.stderr or '')}")
        took = time.perf_counter() - t0
        if res.returncode != 0:
            pytest.fail(f"README.md:{step.line}: `{step.code.strip()[:200]}` exited {res.returncode} after "
                        f"{took:.1f} s (earlier lines passed: {len(done)})\nstdout:\n{_tail(res.stdout, 1500)}\n"
                        f"stderr:\n{_tail(res.stderr)}")
        done.append(f"{took:6.1f} s  README.md:{step.line}  {step.code.splitlines()[0][:90]}")
    print("\n".join(done))
    # What the blocks promise is there: the first run's outputs, the cell, the report, the study's page.
    for path in ("data/expert/policy.pt", "data/model/disc.pt", "data/eval/metrics.json", "data/retrain-eval/clip.gif",
                 "data/rollout.gif", "pursuit.mp4", "data/demo.gif", "data/export/policy.onnx",
                 "data/deploy/run.parquet", "data/grid/cells/rendezvous-n10-m300-ma-airl-sad-s0/metrics.json",
                 "data/grid/cells/rendezvous-n10-m300-ma-airl-none-s0/metrics.json", "data/report/report.md",
                 "docs/results/sample-efficiency/README.md"):
        assert (project / path).exists(), path
