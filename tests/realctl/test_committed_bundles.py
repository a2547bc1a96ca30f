"""Every run bundled under docs/runs is still a finished cell of today's config (issue 43's
"must not change"): importing the bundles into a store and running their grids finds nothing to
run. Checked without a store: each bundled run's cell hash (the `realctl.cell` tag the runner
resumes by) must be the key, or a legacy key, of the cell of today's experiments.toml and
studies with the run's name, grid and profile."""

from __future__ import annotations

from pathlib import Path

import pytest

from realctl import schema
from realctl.bundle import _read
from realctl.grid import load

ROOT = Path(__file__).resolve().parents[2]
BUNDLES = sorted((ROOT / "docs" / "runs").rglob("*.tar.gz"))


@pytest.fixture(scope="module")
def cells():
    exps = load(ROOT / "experiments.toml")
    index: dict[tuple[str, str, int], dict[str, set[str]]] = {}

    def of(grid: str, profile: str, seed: int) -> dict[str, set[str]]:
        # by seed: a tuning run (seeds 100-109) is a cell of its profile at that seed
        if (grid, profile, seed) not in index:
            index[grid, profile, seed] = {
                c.name: {c.key, *c.legacy_keys} for c in exps.cells(grid, profile, seeds=(seed,))
            }
        return index[grid, profile, seed]

    return of


def test_the_bundles_are_there():
    assert len(BUNDLES) >= 40


@pytest.mark.parametrize("path", BUNDLES, ids=[str(p.relative_to(ROOT)) for p in BUNDLES])
def test_every_bundled_run_is_a_finished_cell_of_todays_config(path, cells):
    _, records, _ = _read(path)
    assert records
    for rec in records.values():
        tags = rec["tags"]
        known = cells(tags[schema.TAG_GRID], tags[schema.TAG_PROFILE], int(tags[schema.TAG_SEED]))
        assert rec["run_name"] in known, f"{path.name}: {rec['run_name']} is no cell of today's"
        assert tags[schema.TAG_CELL] in known[rec["run_name"]], (
            f"{path.name}: {rec['run_name']}'s cell hash changed: it would run again"
        )
