"""The adversary kinds through the real commands (issue 40): `realctl run` of REAL eps=0 under
the smoke_critic_min and smoke_scorer profiles on every task, into a temporary store, and
`realctl report adversary` of what they stored."""

from __future__ import annotations

import pandas as pd
import pytest
from typer.testing import CliRunner

from realctl import schema, store
from realctl.cli.main import app

cli = CliRunner()
GRIDS = ("frozenlake", "cartpole", "pendulum", "inverted_pendulum", "inverted_double_pendulum")
KINDS = ("critic_min", "scorer")


@pytest.fixture(scope="module")
def kind_store(tmp_path_factory):
    folder = tmp_path_factory.mktemp("kinds")
    uri = f"sqlite:///{folder / 'mlflow.db'}"
    for kind in KINDS:
        for grid in GRIDS:
            args = ["run", "--grid", grid, "--profile", f"smoke_{kind}", "--variants", "real"]
            args += ["--eps", "0", "--seeds", "0", "--jobs", "2", "--tracking-uri", uri]
            res = cli.invoke(app, args)
            assert res.exit_code == 0, res.output
    return folder, uri


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("grid", GRIDS)
def test_every_kind_runs_on_every_task(kind_store, grid, kind):
    _, uri = kind_store
    c = store.client(uri)
    exp = c.get_experiment_by_name(schema.experiment_name(grid, f"smoke_{kind}"))
    (run,) = store.search_cell_runs(c, exp.experiment_id)
    assert run.info.status == "FINISHED"
    assert run.data.params["adversary_kind"] == kind
    used = [m.value for m in c.get_metric_history(run.info.run_id, "adversary/picks_worst_sampled")]
    assert used
    if kind == "critic_min":  # the exact argmin: every pick is a worst member
        assert used == [1.0] * len(used)
        assert not c.get_metric_history(run.info.run_id, "adversary/loss")


def test_report_adversary_writes_the_summary(kind_store):
    folder, uri = kind_store
    out = folder / "figs"
    args = ["report", "adversary", "--grid", "cartpole", "--profile", "smoke_scorer"]
    res = cli.invoke(app, [*args, "--tracking-uri", uri, "--out", str(out)])
    assert res.exit_code == 0, res.output
    data = pd.read_csv(out / "adversary_cartpole.csv")
    summary = data[data["panel"] == "summary"]
    want = {"greedy", "sampled", "random", "dominant", "persistence", "chance"}
    assert set(summary["metric"]) == want
    assert set(summary["window"]) == {"first 20", "last 20"}
