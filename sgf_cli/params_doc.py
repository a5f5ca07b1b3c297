"""params.yaml's comments from the keys' help (sgf_cli.config), so a key's meaning is written once.

`python -m sgf_cli.params_doc` rewrites the comment of every section key of params.yaml (its line and the
comment lines under it) to that key's help; `--check` only says whether it would change anything (a test does
the same). Values, the sections' own header comments and the notes on nested values are left as they are.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

from sgf_cli.config import SECTIONS

COLUMN = 38  # where the comments start
WIDTH = 120
SECTION = re.compile(r"(?P<name>[a-z_]+):\s*(#.*)?$")
KEY = re.compile(r"  (?P<key>[a-z_]+):(?P<value>.*?)(?P<comment>\s+#.*)?$")
CONTINUED = re.compile(rf" {{{COLUMN // 2},}}#")  # a comment-only line under a key: more of its comment


def comment(text: str) -> str:
    """The params file's text with every section key's comment made its help."""
    out: list[str] = []
    section, owned = None, False  # owned: the comment lines that follow are a key's, to be replaced
    for line in text.splitlines():
        if owned and CONTINUED.match(line):
            continue
        owned = False
        if m := SECTION.match(line):
            section = m["name"] if m["name"] in SECTIONS else None
        elif section is not None and (m := KEY.match(line)):
            fields = SECTIONS[section].__dataclass_fields__
            if m["key"] in fields:
                out += _annotated(f"  {m['key']}:{m['value'].rstrip()}", fields[m["key"]].metadata["help"])
                owned = True
                continue
        out.append(line)
    return "\n".join(out) + "\n"


def _annotated(head: str, help_text: str) -> list[str]:
    """`head` with `help_text` as its comment, wrapped at WIDTH, the continuation lines at COLUMN."""
    if not help_text:
        return [head]
    lead = head.ljust(COLUMN) if len(head) < COLUMN - 1 else f"{head}  "
    lines: list[list[str]] = [[]]
    width = WIDTH - len(lead) - 2
    for word in help_text.split():
        if lines[-1] and len(" ".join([*lines[-1], word])) > width:
            lines.append([])
            width = WIDTH - COLUMN - 2
        lines[-1].append(word)
    return [f"{' ' * COLUMN if i else lead}# {' '.join(words)}" for i, words in enumerate(lines)]


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    check = "--check" in args
    path = Path(next((a for a in args if a != "--check"), "params.yaml"))
    text = path.read_text()
    new = comment(text)
    if check:
        if new != text:
            print(f"{path}: comments differ from the keys' help; run python -m sgf_cli.params_doc", file=sys.stderr)
            return 1
        return 0
    path.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
