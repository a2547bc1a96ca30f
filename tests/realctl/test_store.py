"""realctl.store: where a store's artifacts live."""

from __future__ import annotations

from pathlib import Path

from mlflow import MlflowClient
from typer.testing import CliRunner

from realctl import schema, store
from realctl.cli.main import app

cli = CliRunner()


def test_artifact_location_is_beside_a_sqlite_file_and_none_for_a_server(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    here = store.artifact_location("sqlite:///mlflow.db", "frozenlake/paper")
    assert here is not None and Path(here).parent == tmp_path.resolve() / "mlruns"
    assert Path(here).name.startswith("frozenlake-paper-")
    away = store.artifact_location(f"sqlite:///{tmp_path}/s/x.db", "frozenlake/paper")
    assert Path(away).parent == tmp_path.resolve() / "s" / "mlruns"
    assert store.artifact_location("sqlite:///x.db", "a/b") != store.artifact_location(
        "sqlite:///x.db", "a-b"
    )
    assert store.artifact_location("http://localhost:5000", "a/b") is None


def test_a_store_outside_the_working_folder_keeps_its_artifacts(tmp_path, monkeypatch):
    # A grid run from one folder into a store kept elsewhere (the paper grids' ~/realctl-store):
    # the snapshots must land beside the store, not in the folder the command ran in.
    work, db = tmp_path / "work", tmp_path / "store" / "paper.db"
    work.mkdir()
    monkeypatch.chdir(work)
    uri = f"sqlite:///{db}"
    res = cli.invoke(
        app,
        ["run", "--grid", "frozenlake", "--profile", "smoke", "--seeds", "0", "--eps", "0"]
        + ["--variants", "real", "--jobs", "1", "--tracking-uri", uri],
        catch_exceptions=False,
    )
    assert res.exit_code == 0, res.output
    c = MlflowClient(uri)
    exp = c.get_experiment_by_name(schema.experiment_name("frozenlake", "smoke"))
    assert Path(exp.artifact_location).parent == db.parent.resolve() / "mlruns"
    (run,) = store.search_cell_runs(c, exp.experiment_id)
    logged = {a.path for a in c.list_artifacts(run.info.run_id)}
    on_disk = {p.name for p in Path(run.info.artifact_uri.removeprefix("file://")).iterdir()}
    assert logged and logged == on_disk  # the cell's snapshots, beside the store
    assert not (work / "mlruns").exists()
