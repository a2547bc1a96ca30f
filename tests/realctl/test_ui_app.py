"""The app `realctl ui` serves: MLflow's page with realctl's script, everything else as is."""

from __future__ import annotations

import asyncio
import json
import re
from pathlib import Path

import mlflow.server

from realctl import ui_app
from realctl.cli.ui import FIRST_CHART

PAGE = b"<!doctype html><html><head><title>MLflow</title></head><body></body></html>"


def _inner(body: bytes, content_type: bytes = b"text/html; charset=utf-8", chunks: int = 1):
    """A stand-in for MLflow's app: answers every request with ``body`` in ``chunks`` parts."""
    seen: list[dict] = []

    async def app(scope, receive, send):
        seen.append(scope)
        headers = [(b"content-type", content_type), (b"content-length", str(len(body)).encode())]
        await send({"type": "http.response.start", "status": 200, "headers": headers})
        step = -(-len(body) // chunks)
        for i in range(chunks):
            part = body[i * step : (i + 1) * step]
            await send({"type": "http.response.body", "body": part, "more_body": i < chunks - 1})

    return app, seen


def _get(app, path: str, method: str = "GET") -> tuple[dict, bytes]:
    sent: list[dict] = []

    async def receive():
        return {"type": "http.request", "body": b"", "more_body": False}

    async def send(message):
        sent.append(message)

    asyncio.run(app({"type": "http", "method": method, "path": path}, receive, send))
    start = next(m for m in sent if m["type"] == "http.response.start")
    body = b"".join(m.get("body", b"") for m in sent if m["type"] == "http.response.body")
    return dict(start["headers"]), body


def test_the_page_gets_the_script_first_in_head_and_a_matching_length():
    inner, _ = _inner(PAGE, chunks=3)
    headers, body = _get(ui_app.with_page_script(inner, "<script>x()</script>"), "/")
    assert body.startswith(b"<!doctype html><html><head><script>x()</script><title>")
    assert int(headers[b"content-length"]) == len(body)


def test_everything_else_passes_through_unchanged():
    script = "<script>x()</script>"
    for path, method, ctype in [
        ("/static-files/static/js/main.js", "GET", b"text/html"),
        ("/ajax-api/2.0/mlflow/runs/search", "POST", b"application/json"),
        ("/", "HEAD", b"text/html"),
        ("/", "GET", b"application/json"),  # not a page
    ]:
        inner, seen = _inner(PAGE, content_type=ctype)
        headers, body = _get(ui_app.with_page_script(inner, script), path, method)
        assert body == PAGE and int(headers[b"content-length"]) == len(PAGE), (path, method)
        assert seen[0]["path"] == path


def test_the_script_stores_the_model_training_mode_and_the_run_charts():
    script = ui_app.page_script()
    assert script.startswith("<script>") and script.endswith("</script>")
    assert json.dumps(ui_app.WORKFLOW_KEY) in script
    assert json.dumps(json.dumps(ui_app.MODEL_TRAINING)) in script
    # Only where nothing is stored: a user's own choice is kept.
    assert script.count("=== null") == 2
    state = ui_app.run_charts_state()
    assert state["isAccordionReordered"] is True
    assert state["compareRunSections"][0]["name"] == "eval"
    assert state["compareRunCharts"][0]["metricKey"] == FIRST_CHART
    assert json.dumps(json.dumps(state, separators=(",", ":"))) in script
    prefix, suffix = ui_app.RUN_CHARTS_KEY.split("{run_id}")
    assert json.dumps(prefix) in script and json.dumps(suffix) in script
    # The run id pattern matches the URL of a run page of the hash router.
    pattern = re.search(r"var m = /(.+)/\.exec", script).group(1).replace("\\/", "/")
    url = "http://127.0.0.1:5000/#/experiments/3/runs/" + "a" * 32 + "?x=1"
    assert re.search(pattern, url).group(1) == "a" * 32


def test_the_names_the_script_writes_are_the_ones_mlflows_ui_reads():
    # An MLflow upgrade that renames a key fails here, not silently in the browser. (Patterns,
    # not literal text: a rebuild renames the minified identifiers.)
    build = Path(mlflow.server.__file__).parent / "js" / "build" / "static" / "js"
    bundle = "".join(p.read_text(errors="replace") for p in build.glob("*.js"))
    patterns = [
        r'key:"mlflow\.workflowType",version:1\b',
        r"=\((\w+),(\w+)\)=>`\$\{\1\}_v\$\{\2\}`",  # useLocalStorage: <key>_v<version>
        r'MACHINE_LEARNING="machine_learning"',
        r'\["MLflowLocalStorage",\w+\.version,this\.scope,\w+\]\.join\("-"\)',
        r'\w+\.version="1\.1"',
        r'getStoreForComponent\("RunPage",\w+\)',
        r"`\$\{\w+\.runInfo\.runUuid\}-\$\{\w+\.mode\}`",
        r'mode:"model"',
        r'getItem\("chartUIState"\)',
    ]
    for pattern in patterns:
        assert re.search(pattern, bundle), pattern
    assert ui_app.WORKFLOW_KEY == "mlflow.workflowType_v1"
    assert ui_app.RUN_CHARTS_KEY == "MLflowLocalStorage-1.1-RunPage-{run_id}-model-chartUIState"


def test_mlflow_finds_the_app_by_its_entry_point_and_serves_it_as_an_instance():
    target = mlflow.server._find_app("realctl")
    assert target == "realctl.ui_app:app"
    assert not mlflow.server._is_factory(target)  # uvicorn serves it, never calls it first
