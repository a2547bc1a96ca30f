"""Every relative link and image in the docs points at a file the repository tracks.

A file that exists only in a working copy (an ignored output) is a broken image on a fresh
clone, so tracked files are what counts where git can say.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LINK = re.compile(r"\]\(([^)\s]+)\)")


def _tracked() -> set[str] | None:
    try:
        out = subprocess.run(
            ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return None  # not a git checkout (an sdist): fall back to the files present
    return set(out.splitlines())


def _docs() -> list[Path]:
    found = [ROOT / "README.md", ROOT / "bench" / "README.md", *(ROOT / "docs").rglob("*.md")]
    return sorted(p for p in found if p.is_file())


@pytest.mark.parametrize("doc", _docs(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_point_at_tracked_files(doc: Path) -> None:
    tracked = _tracked()
    broken = []
    for target in LINK.findall(doc.read_text()):
        if re.match(r"^[a-z]+:", target) or target.startswith("#"):
            continue  # a URL or an anchor
        path = (doc.parent / target.split("#")[0]).resolve()
        rel = path.relative_to(ROOT).as_posix() if path.is_relative_to(ROOT) else None
        if rel is None:
            broken.append(target)
        elif tracked is not None:
            if rel not in tracked and not any(t.startswith(rel + "/") for t in tracked):
                broken.append(target)
        elif not path.exists():
            broken.append(target)
    assert not broken, f"{doc.relative_to(ROOT)}: links to untracked or missing files: {broken}"


MACHINE_PATH = re.compile(rb"sqlite:////|/root/|/home/[a-z]|/tmp/[A-Za-z0-9_]")


def test_committed_docs_and_figures_name_no_machine_path():
    """Reports, sidecars and figures are shared: a store is named as `shown_uri` names it
    (relative or under ~), never by this machine's absolute path (also inside PNG/PDF metadata)."""
    tracked = _tracked()
    files = (
        [ROOT / f for f in tracked if f.startswith("docs/")]
        if tracked is not None
        else [p for p in (ROOT / "docs").rglob("*") if p.is_file()]
    )
    files += [ROOT / "README.md", ROOT / "bench" / "README.md"]
    bad = [
        str(p.relative_to(ROOT))
        for p in files
        if p.exists() and MACHINE_PATH.search(p.read_bytes())
    ]
    assert not bad, f"machine paths in: {bad}"
