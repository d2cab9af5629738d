"""README and docs/ stay true: every command README shows exists (its `--help` runs), every
`make` target it names is in the Makefile, and every relative link in README and docs/
points at a file that is there."""

from __future__ import annotations

import os
import re
import shlex

import pytest
from click.testing import CliRunner

from hybridctl.cli import cli

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
README = os.path.join(ROOT, "README.md")
DOCS = os.path.join(ROOT, "docs")


def _code_lines(path: str) -> list[str]:
    """The lines of a Markdown file's code blocks (indented by four or more spaces, or fenced)."""
    out, fenced = [], False
    for line in open(path, encoding="utf-8").read().splitlines():
        if line.strip().startswith("```"):
            fenced = not fenced
            continue
        if fenced or line.startswith("    "):
            out.append(line.strip())
    return out


def _commands(lines: list[str]) -> list[list[str]]:
    """The hybridctl command paths in code lines: the words after `hybridctl` up to the first
    option or argument (a command is a subcommand name the group knows)."""
    out = []
    for line in lines:
        line = line.split("#", 1)[0]
        m = re.search(r"(?:^|\s)(?:\.venv/bin/)?hybridctl\s+(.*)", line)
        if not m:
            continue
        words = shlex.split(m.group(1).replace("\\", ""))
        path: list[str] = []
        group = cli
        for w in words:
            sub = getattr(group, "commands", {}).get(w)
            if sub is None:
                break
            path.append(w)
            group = sub
        out.append(path or words[:1])
    return out


def test_readme_shows_commands_that_exist():
    cmds = _commands(_code_lines(README))
    assert len(cmds) >= 15, cmds
    runner = CliRunner()
    seen = set()
    for path in cmds:
        key = " ".join(path)
        if key in seen:
            continue
        seen.add(key)
        r = runner.invoke(cli, [*path, "--help"])
        assert r.exit_code == 0, f"hybridctl {key} --help: {r.output}"
    for needed in ("demo", "teach", "run", "eval", "replay", "transport", "flash", "servo setup", "calibrate"):
        assert needed in seen, (needed, sorted(seen))


def test_readme_make_targets_exist():
    makefile = open(os.path.join(ROOT, "Makefile"), encoding="utf-8").read()
    targets = set(re.findall(r"^([a-z][a-z0-9-]*):", makefile, re.M))
    named = {m for line in _code_lines(README) for m in re.findall(r"(?:^|\s)make\s+([a-z][a-z0-9-]*)", line)}
    assert {"demo", "test"} <= named, named
    assert named <= targets, named - targets


def _links(path: str) -> list[str]:
    text = open(path, encoding="utf-8").read()
    return [m for m in re.findall(r"\]\(([^)\s]+)\)", text) if not re.match(r"[a-z]+:", m) and not m.startswith("#")]


@pytest.mark.parametrize("doc", ["README.md"] + sorted(f"docs/{f}" for f in os.listdir(DOCS) if f.endswith(".md")))
def test_relative_links_point_at_files(doc):
    path = os.path.join(ROOT, doc)
    base = os.path.dirname(path)
    missing = [link for link in _links(path) if not os.path.exists(os.path.join(base, link.split("#", 1)[0]))]
    assert missing == [], f"{doc} links to {missing}"


def test_readme_is_a_users_document():
    n = len(open(README, encoding="utf-8").read().splitlines())
    assert n <= 260, n
    heads = re.findall(r"^## (.+)$", open(README, encoding="utf-8").read(), re.M)
    for h in ("Quick start", "Real hardware, step by step", "Evaluate", "Tests and benchmarks", "Not yet"):
        assert any(x.startswith(h) for x in heads), (h, heads)
