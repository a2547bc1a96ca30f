"""`realctl ui` without a browser: the tags and URLs it prepares, and its one-line refusals.

The browser side (the URLs really open the model-training runs table with eps, seed and variant
as columns) is tests/integration/test_cluster.py's Chromium check.
"""

from __future__ import annotations

import json
import shutil
import socket

from mlflow import MlflowClient
from typer.testing import CliRunner

from realctl import store
from realctl.cli import ui
from realctl.cli.main import app
from tests.realctl import fake_store

cli = CliRunner()


def _copy(src: fake_store.FakeStore, tmp_path) -> str:
    db = tmp_path / "mlflow.db"
    shutil.copyfile(src.root / "mlflow.db", db)
    return f"sqlite:///{db}"


def test_ui_urls_tag_experiments_as_model_training_with_realctl_views(tmp_path_factory, tmp_path):
    uri = _copy(fake_store.shared(tmp_path_factory), tmp_path)
    lines = ui.ui_urls(uri, "127.0.0.1", 5123, "frozenlake")
    c = MlflowClient(uri)
    exp = c.get_experiment_by_name("frozenlake/paper")
    runs = f"http://127.0.0.1:5123/#/experiments/{exp.experiment_id}/runs?workflowType=machine_learning"
    assert f"frozenlake/paper: runs   {runs}&viewStateShareKey=realctl-runs" in lines
    assert (
        f"frozenlake/paper: curves {runs}&viewStateShareKey=realctl-curves&compareRunsMode=CHART"
        in lines
    )
    assert not [ln for ln in lines if "cartpole" in ln]  # --grid frozenlake
    assert lines[0].endswith("/#/experiments?workflowType=machine_learning")
    every = [ln.split(":")[0] for ln in ui.ui_urls(uri, "127.0.0.1", 5123, None)[1::2]]
    paper = [n for n in every if n.endswith("/paper")]
    assert every[: len(paper)] == sorted(paper) and len(paper) < len(every)  # main job first
    tags = exp.tags
    assert tags["mlflow.experimentKind"] == "custom_model_development"
    table = json.loads(tags["mlflow.sharedViewState.realctl-runs"])
    assert table["selectedColumns"] == [
        "metrics.`eval/return`",  # the final return: the run's latest value
        "params.`variant`",
        "params.`eps`",
        "params.`seed`",
    ]
    curves = json.loads(tags["mlflow.sharedViewState.realctl-curves"])
    keys = [k["groupByData"] for k in curves["groupBy"]["groupByKeys"]]
    assert keys == ["variant", "eps"] and curves["useGroupedValuesInCharts"] is True


def test_experiments_are_model_training_on_creation_and_on_reopen(tmp_path_factory, tmp_path):
    uri = _copy(fake_store.shared(tmp_path_factory), tmp_path)
    c = MlflowClient(uri)
    new = store.get_or_create_experiment(c, "newgrid/paper")
    assert c.get_experiment(new).tags["mlflow.experimentKind"] == "custom_model_development"
    old = c.get_experiment_by_name("cartpole/paper")  # made without the tag (fake store)
    assert "mlflow.experimentKind" not in old.tags
    assert store.get_or_create_experiment(c, "cartpole/paper") == old.experiment_id
    tags = c.get_experiment(old.experiment_id).tags
    assert tags["mlflow.experimentKind"] == "custom_model_development"


def test_ui_on_an_empty_store_says_what_to_do(tmp_path_factory, tmp_path):
    shutil.copyfile(fake_store.shared(tmp_path_factory).empty_db, tmp_path / "e.db")
    lines = ui.ui_urls(f"sqlite:///{tmp_path}/e.db", "127.0.0.1", 5000, None)
    assert lines[0] == "http://127.0.0.1:5000/#/experiments?workflowType=machine_learning"
    assert len(lines) == 2
    assert "no grid experiments yet" in lines[1] and "realctl run --grid" in lines[1]


def test_ui_refuses_a_missing_store_and_a_busy_port_in_one_line(tmp_path_factory, tmp_path):
    missing = f"sqlite:///{tmp_path}/absent.db"
    res = cli.invoke(app, ["ui", "--tracking-uri", missing])
    assert res.exit_code == 2 and res.output.startswith("error: no MLflow store at"), res.output
    assert list(tmp_path.iterdir()) == []
    uri = _copy(fake_store.shared(tmp_path_factory), tmp_path)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        res = cli.invoke(app, ["ui", "--port", str(port), "--tracking-uri", uri])
    assert res.exit_code == 2, res.output
    assert res.output.strip().splitlines() == [
        f"error: port {port} on 127.0.0.1 is in use (pass --port with a free one)"
    ]


def test_the_charts_open_on_eval_return():
    """MLflow sorts chart sections by name (adversary first) unless the view says they were
    reordered; both views list realctl's sections with eval first, eval/return its first chart,
    and every metric family realctl logs has its place in that order."""
    from realctl import schema

    for key in (ui.VIEW_RUNS, ui.VIEW_CURVES):
        state = json.loads(ui.view_states()[ui.SHARED_VIEW_PREFIX + key])
        assert state["isAccordionReordered"] is True
        sections = state["compareRunSections"]
        assert [s["name"] for s in sections][:2] == ["eval", "model"]
        assert len({s["uuid"] for s in sections}) == len(sections)
        (first,) = state["compareRunCharts"]
        assert first["metricKey"] == "eval/return" and first["type"] == "LINE"
        eval_section = next(s for s in sections if s["name"] == "eval")
        # reordered: MLflow appends eval/learned_return after it instead of sorting it first
        assert first["metricSectionId"] == eval_section["uuid"] and eval_section["isReordered"]
    logged = {*schema.FROZENLAKE_METRICS, *schema.CONTINUOUS_METRICS, *schema.DIAGNOSTIC_METRICS}
    assert {m.split("/")[0] for m in logged} <= set(ui.SECTION_ORDER)
