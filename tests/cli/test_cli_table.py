"""Every ``foamlab`` command has a row in docs/model.md's command table (§6, "Command line"),
and the docs that describe a command are linked from the README's docs list."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from foamlab.cli.main import build_parser

ROOT = Path(__file__).resolve().parents[2]


def _commands() -> set[str]:
    ap = build_parser()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    return set(sub.choices)


def test_every_command_has_a_row_in_the_model_table():
    text = (ROOT / "docs" / "model.md").read_text()
    table = text.split("### Command line (`foamlab`)", 1)[1].split("Exit codes", 1)[0]
    rows = set(re.findall(r"^\| `foamlab (\w+)", table, flags=re.M))
    assert {"analyse", "reproduce", "sweep", "run"} <= _commands()
    assert _commands() <= rows, sorted(_commands() - rows)


def test_readme_links_the_study_docs():
    readme = (ROOT / "README.md").read_text()
    for doc in ("model", "service", "analysis", "reproduction", "jamming", "benchmarks"):
        assert f"(docs/{doc}.md)" in readme, doc
        assert (ROOT / "docs" / f"{doc}.md").is_file(), doc


_REPO_PATH = re.compile(r"(?<![\w/.])((?:tests|benchmarks|backend|frontend|docs)/[\w./-]+"
                        r"\.(?:py|md|json|js|css|html|csv|npz|png))(?![\w])")


def test_every_repository_file_the_docs_name_exists():
    """A file of this repository named in README.md or docs/*.md (a test, a benchmark, a data
    file) is where the text says: files move, and a reader follows the path."""
    missing = []
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for path in set(_REPO_PATH.findall(doc.read_text())):
            if "*" not in path and not (ROOT / path).exists():
                missing.append(f"{doc.relative_to(ROOT)}: {path}")
    assert not missing, missing
