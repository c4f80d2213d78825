"""The documentation builds, says only what the code does, and its commands run."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from kneepipe.cli import main as cli
from kneepipe.config import reference_markdown

REPO = Path(__file__).resolve().parents[2]
DOCS = [*sorted((REPO / "docs").rglob("*.md")), REPO / "README.md"]


def _code(text: str) -> list[str]:
    """Every fenced block and inline code span of a Markdown text."""
    blocks = re.findall(r"```[a-z]*\n(.*?)```", text, flags=re.S)
    spans = re.findall(r"`([^`\n]+)`", re.sub(r"```.*?```", "", text, flags=re.S))
    return blocks + spans


def _kneepipe_calls(text: str) -> list[list[str]]:
    calls = []
    for code in _code(text):
        for line in code.splitlines():
            line = re.split(r"(?:^|\s)#", line)[0]  # drop shell comments
            m = re.search(r"(?:^|\s|/)kneepipe\s+([a-z][\w-]*)(.*)", line)
            if m:
                rest = m.group(2)
                try:
                    args = shlex.split(rest)
                except ValueError:
                    args = rest.split()
                calls.append([m.group(1), *args])
    return calls


def test_the_config_reference_is_generated_from_the_code() -> None:
    assert (REPO / "docs" / "config.md").read_text() == reference_markdown(), (
        "docs/config.md is stale: run `make docs`"
    )


def test_the_docs_build_without_a_warning(tmp_path: Path) -> None:
    res = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path)],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    assert "WARNING" not in res.stderr
    assert (tmp_path / "api" / "index.html").read_text().count("Parameters") > 5


@pytest.mark.parametrize("page", DOCS, ids=lambda p: p.relative_to(REPO).as_posix())
def test_every_kneepipe_command_and_option_in_the_docs_exists(page: Path) -> None:
    for name, *args in _kneepipe_calls(page.read_text()):
        assert name in cli.commands, f"{page.name}: kneepipe {name} is not a command"
        options = {o for p in cli.commands[name].params for o in getattr(p, "opts", [])}
        options |= {o for p in cli.commands[name].params for o in getattr(p, "secondary_opts", [])}
        for a in args:
            if a.startswith("--"):
                assert a.split("=")[0] in options | {"--help"}, f"{page.name}: {name} {a}"


def test_every_make_target_in_the_docs_exists() -> None:
    targets = set(re.findall(r"^([a-z][\w-]*):", (REPO / "Makefile").read_text(), flags=re.M))
    for page in DOCS:
        for target in re.findall(r"`make ([a-z][\w-]*)", page.read_text()):
            assert target in targets, f"{page.name}: make {target}"


@pytest.mark.slow
def test_the_readme_worked_example_runs(tmp_path: Path) -> None:
    """The 'Bring your own data' commands, as a new user types them, on the committed sample."""
    text = (REPO / "README.md").read_text()
    section = text.split("## Bring your own data")[1].split("\n## ")[0]
    script = re.findall(r"```sh\n(.*?)```", section, flags=re.S)[0]
    script = script.replace(".venv/bin/kneepipe", f"{shlex.quote(sys.executable)} -m kneepipe")
    (tmp_path / "data-samples").symlink_to(REPO / "data-samples")
    res = subprocess.run(
        ["bash", "-e", "-c", script],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"},
    )
    assert res.returncode == 0, res.stdout + res.stderr
    report = tmp_path / "mystudy" / "output" / "report"
    assert (report / "table1.md").is_file() and (report / "qc.md").is_file()
    assert "valid" in res.stdout and "QC:" in res.stderr
