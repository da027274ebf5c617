"""docs/parameters.md is what scripts/parameters_doc.py makes of JobRequest (JobParams and the
service's fields), and the docs' relative links resolve."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path
from urllib.parse import unquote

import pytest

from worker.request import JobRequest

REPO = Path(__file__).resolve().parents[1]

SCRIPT = REPO / "scripts" / "parameters_doc.py"
DOC = REPO / "docs" / "parameters.md"


def run_script(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], cwd=REPO, capture_output=True, text=True, timeout=120, check=False
    )


def test_parameters_doc_matches_job_params():
    done = run_script("--check")
    assert done.returncode == 0, done.stderr


def test_a_stale_parameters_doc_fails_the_check_and_says_how_to_fix_it(tmp_path):
    stale = tmp_path / "parameters.md"
    stale.write_text(DOC.read_text(encoding="utf-8").replace("| `time_budget` |", "| `time_limit` |"))
    done = run_script("--check", "--output", str(stale))
    assert done.returncode == 1
    assert "is stale" in done.stderr
    assert "scripts/parameters_doc.py" in done.stderr  # the command that fixes it
    assert "time_limit" in done.stderr  # the diff shows what differs


def test_a_missing_parameters_doc_fails_the_check(tmp_path):
    done = run_script("--check", "--output", str(tmp_path / "absent.md"))
    assert done.returncode == 1
    assert "does not exist" in done.stderr


def test_the_script_writes_the_same_file_every_time(tmp_path):
    first, second = tmp_path / "a.md", tmp_path / "b.md"
    assert run_script("--output", str(first)).returncode == 0
    assert run_script("--output", str(second)).returncode == 0
    assert first.read_bytes() == second.read_bytes() == DOC.read_bytes()


def test_the_parameters_doc_has_a_row_for_every_field():
    text = DOC.read_text(encoding="utf-8")
    for name in JobRequest.model_fields:
        assert f"| `{name}` | `--{name.replace('_', '-')}" in text, name


# ---- relative links in the README and docs/ ---------------------------------------------------------------------
DOCS = [REPO / "README.md", REPO / "CHANGELOG.md", *sorted((REPO / "docs").glob("*.md"))]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^```.*?^```", re.MULTILINE | re.DOTALL)
CODE = re.compile(r"`[^`\n]*`")


def anchors(path: Path) -> set[str]:
    """GitHub's ids for a markdown file's headings: lower case, punctuation dropped, spaces as hyphens."""
    text = FENCE.sub("", path.read_text(encoding="utf-8"))
    ids = set()
    for heading in re.findall(r"^#{1,6}\s+(.+?)\s*$", text, re.MULTILINE):
        ids.add(re.sub(r"[^\w\- ]", "", heading.lower()).replace(" ", "-"))
    return ids


def relative_links(path: Path) -> list[str]:
    text = CODE.sub("", FENCE.sub("", path.read_text(encoding="utf-8")))
    return [t for t in LINK.findall(text) if not re.match(r"[a-z][a-z0-9+.-]*:", t)]  # no http:, mailto:, ...


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_in_the_readme_and_docs_resolves(doc):
    broken = []
    for target in relative_links(doc):
        file_part, _, fragment = target.partition("#")
        linked = (doc.parent / unquote(file_part)).resolve() if file_part else doc
        if not linked.exists():
            broken.append(f"{target} (no such file)")
        elif fragment and linked.suffix == ".md" and fragment not in anchors(linked):
            broken.append(f"{target} (no heading #{fragment} in {linked.relative_to(REPO)})")
    assert not broken, f"{doc.relative_to(REPO)}: broken links: {', '.join(broken)}"


def test_the_link_check_sees_links_and_their_anchors(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("# A title, with punctuation\n\n[x](other.md#part) ![y](img.png) [z](https://e.org) `[c](d)`\n")
    assert relative_links(page) == ["other.md#part", "img.png"]
    assert anchors(page) == {"a-title-with-punctuation"}
