"""`realctl export` against a real temporary MLflow sqlite store (see fake_store.py)."""

from __future__ import annotations

import shutil

import numpy as np
import pandas as pd
import pytest
from mlflow import MlflowClient
from typer.testing import CliRunner

from realctl.cli.main import app
from realctl.report import collect as col
from tests.realctl import fake_store

runner = CliRunner()


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> fake_store.FakeStore:
    return fake_store.shared(tmp_path_factory)


def test_export_writes_every_stored_point_of_every_status(store, tmp_path):
    out = tmp_path / "sub" / "frozenlake.csv"
    res = runner.invoke(
        app,
        [
            "export",
            "--grid",
            "frozenlake",
            "--profile",
            "paper",
            "--tracking-uri",
            store.uri,
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    assert str(out) in res.output
    df = pd.read_csv(out, float_precision="round_trip")  # exact on pandas 2 and 3
    assert list(df.columns) == list(col.EXPORT_COLUMNS)
    assert set(df["status"]) == {"FINISHED", "FAILED", "KILLED", "RUNNING"}
    ids = [rid for (g, p, *_), rid in store.runs.items() if (g, p) == ("frozenlake", "paper")]
    truth = fake_store.histories(store.uri, ids)
    want = {(r, m, s): v for (r, m), h in truth.items() for s, v in h.items()}
    got = {
        (r, m, s): v
        for r, m, s, v in df[["run_id", "metric", "step", "value"]].itertuples(index=False)
    }
    assert got == want  # CSV round-trips floats exactly (pandas writes repr precision)
    # Per-run identity columns agree with the run's tags.
    client = MlflowClient(store.uri)
    for rid, rows in df.groupby("run_id"):
        run = client.get_run(rid)
        tags = run.data.tags
        assert set(rows["status"]) == {run.info.status}
        assert set(rows["seed"]) == {int(tags["realctl.seed"])}
        assert set(rows["variant"]) == {tags["realctl.variant"]}
        eps = rows["eps"].to_numpy()
        if tags["realctl.eps"] == "none":
            assert np.isnan(eps).all()
        else:
            assert (eps == float(tags["realctl.eps"])).all()


def test_export_requires_out_and_reports_empty_store(store, tmp_path):
    res = runner.invoke(app, ["export", "--grid", "frozenlake", "--tracking-uri", store.uri])
    assert res.exit_code == 2
    res = runner.invoke(
        app,
        [
            "export",
            "--grid",
            "nosuchgrid",
            "--profile",
            "paper",
            "--tracking-uri",
            store.uri,
            "--out",
            str(tmp_path / "x.csv"),
        ],
    )
    assert res.exit_code == 2 and "error:" in res.output
    assert not (tmp_path / "x.csv").exists()
    shutil.copyfile(store.empty_db, tmp_path / "empty.db")
    res = runner.invoke(
        app,
        [
            "export",
            "--grid",
            "frozenlake",
            "--tracking-uri",
            f"sqlite:///{tmp_path}/empty.db",
            "--out",
            str(tmp_path / "x.csv"),
        ],
    )
    assert res.exit_code == 2 and "error:" in res.output and "Traceback" not in res.output
