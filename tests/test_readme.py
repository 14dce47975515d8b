"""The README's Python snippets run as written, and its command lines parse."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()
SNIPPETS = re.findall(r"```python\n(.*?)```", README, flags=re.S)
COMMANDS = [
    ln.split("#")[0].strip()
    for block in re.findall(r"```bash\n(.*?)```", README, flags=re.S)
    for ln in block.splitlines()
    if ln.strip().startswith("atvsnet ")
]


def test_readme_has_snippets_and_commands():
    assert len(SNIPPETS) >= 2 and len(COMMANDS) >= 5


@pytest.mark.parametrize("index", range(len(SNIPPETS)))
def test_python_snippet_runs_as_written(index):
    exec(
        compile(SNIPPETS[index], f"README.md python snippet {index + 1}", "exec"),
        {"__name__": "__readme__"},
    )


@pytest.mark.parametrize("line", COMMANDS)
def test_command_line_parses(line):
    from atvsnet.cli import build_parser

    args = build_parser().parse_args(shlex.split(line)[1:])
    assert callable(args.func)
