"""The app `realctl ui` serves: MLflow's own server, with its page opening realctl's views.

MLflow's UI keeps two choices in the browser's localStorage, not in a URL a runs table links
to (read from MLflow 3.18's JS bundle, mlflow/server/js/build; a test checks the names there):

- the mode, key ``mlflow.workflowType_v1``: unset, every page opens in the GenAI mode
  (sidebar "Evaluation runs", breadcrumb "Evaluations"), a run page opened from the runs
  table included, since its links carry no ``?workflowType``;
- a run page's chart layout, key ``MLflowLocalStorage-1.1-RunPage-<run id>-model-chartUIState``:
  unset, its metrics tab lists sections by name (``adversary`` first, ``eval/return`` below
  the fold).

This app passes every request to MLflow's (``mlflow.server.fastapi_app``, which `mlflow ui
--app-name realctl` starts with the store and options it was given; the name is this
package's ``mlflow.app`` entry point) and adds one script to the single page MLflow serves:
where the browser has no choice stored, it stores the model-training mode, and, before a run
page opens, that run's charts in realctl's order (eval first, `eval/return` its first chart).
A choice the user makes in the UI is stored over it and kept.
"""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable
from typing import Any

WORKFLOW_KEY = "mlflow.workflowType_v1"
MODEL_TRAINING = "machine_learning"
RUN_CHARTS_KEY = "MLflowLocalStorage-1.1-RunPage-{run_id}-model-chartUIState"

Scope = dict[str, Any]
Receive = Callable[[], Awaitable[dict[str, Any]]]
Send = Callable[[dict[str, Any]], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]


def run_charts_state() -> dict[str, Any]:
    """The chart state a run page opens with: realctl's sections and first chart (the same as
    its shared views', `realctl.cli.ui._charts`) and MLflow's own defaults for the rest."""
    from realctl.cli.ui import _charts

    return {
        **_charts(),
        "autoRefreshEnabled": True,
        "globalLineChartConfig": {
            "xAxisKey": "step",
            "lineSmoothness": 0,
            "selectedXAxisMetricKey": "",
        },
    }


def page_script() -> str:
    """The ``<script>`` put first in MLflow's page (it runs before MLflow's bundle, so the
    stored values are there when the UI reads them)."""
    prefix, suffix = RUN_CHARTS_KEY.split("{run_id}")
    body = f"""(function () {{
  var s = window.localStorage;
  try {{
    if (s.getItem({json.dumps(WORKFLOW_KEY)}) === null)
      s.setItem({json.dumps(WORKFLOW_KEY)}, {json.dumps(json.dumps(MODEL_TRAINING))});
  }} catch (e) {{ return; }}
  var charts = {json.dumps(json.dumps(run_charts_state(), separators=(",", ":")))};
  function seed(url) {{
    var m = /#\\/experiments\\/[^/?]+\\/runs\\/([0-9a-f]{{32}})/.exec(String(url));
    if (!m) return;
    var key = {json.dumps(prefix)} + m[1] + {json.dumps(suffix)};
    try {{ if (s.getItem(key) === null) s.setItem(key, charts); }} catch (e) {{}}
  }}
  seed(window.location.href);
  ["pushState", "replaceState"].forEach(function (name) {{
    var original = window.history[name];
    window.history[name] = function (state, title, url) {{
      if (url !== undefined && url !== null) seed(new URL(String(url), window.location.href));
      return original.apply(this, arguments);
    }};
  }});
  window.addEventListener("hashchange", function () {{ seed(window.location.href); }}, true);
}})();"""
    return f"<script>{body}</script>"


def with_page_script(inner: ASGIApp, script: str) -> ASGIApp:
    """``inner`` with ``script`` put after ``<head>`` of every HTML page it answers to a GET of
    ``/`` (MLflow's single page); every other request and response is passed through as is."""
    tag = script.encode()

    async def app(scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope.get("method") != "GET" or scope.get("path") != "/":
            await inner(scope, receive, send)
            return
        start: dict[str, Any] = {}
        body = bytearray()

        async def capture(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start":
                start.update(message)
                return
            if message["type"] != "http.response.body":
                await send(message)
                return
            body.extend(message.get("body", b""))
            if message.get("more_body"):
                return
            headers = list(start.get("headers", []))
            html = any(k.lower() == b"content-type" and b"text/html" in v for k, v in headers)
            encoded = any(k.lower() == b"content-encoding" for k, _ in headers)
            out = bytes(body)
            if html and not encoded and b"<head>" in out:
                out = out.replace(b"<head>", b"<head>" + tag, 1)
                headers = [(k, v) for k, v in headers if k.lower() != b"content-length"]
                headers.append((b"content-length", str(len(out)).encode()))
            await send({**start, "headers": headers})
            await send({"type": "http.response.body", "body": out})

        await inner(scope, receive, capture)

    return app


def _mlflow_app() -> ASGIApp:
    # Imported in the server process only: `mlflow ui` has set the store and options in its
    # environment before it starts uvicorn on this module.
    from mlflow.server.fastapi_app import app as mlflow_app

    return mlflow_app


class _App:
    """The ASGI app, built on its first request (an instance, not a function, so MLflow does not
    take it for an app factory)."""

    def __init__(self) -> None:
        self._app: ASGIApp | None = None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if self._app is None:
            self._app = with_page_script(_mlflow_app(), page_script())
        await self._app(scope, receive, send)


app = _App()
