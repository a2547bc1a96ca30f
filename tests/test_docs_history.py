"""The documents speak to a reader of the repository: no sentence points at the development
history (issue numbers, "this work period"), which that reader cannot follow."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = [
    ROOT / "README.md",
    ROOT / "experiments.toml",
    *sorted((ROOT / "studies").glob("*.toml")),
    *sorted((ROOT / "docs").glob("*.md")),
]
HISTORY = re.compile(
    r"\bissues? #?\d+|\(#\d+\)|\bthis work period\b|\bthis round\b"
    r"|\bsessions? \d+|\bthis session\b",
    re.I,
)


def test_no_document_refers_to_the_development_history():
    hits = [
        f"{path.relative_to(ROOT)}:{n}: {line.strip()}"
        for path in DOCS
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if HISTORY.search(line)
    ]
    assert len(DOCS) >= 6
    assert not hits, "\n".join(hits)
