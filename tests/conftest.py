"""Every test process runs torch on one thread, as realctl's workers do: with `make test`'s two
processes on two cores, two threads each would oversubscribe and collapse (see the brief).

Tests never depend on the caller's environment: MLflow's variables (a user with a tracking
server exports MLFLOW_TRACKING_URI) are removed for every test, so a command that falls back to
its default store does so in the test's own folder, never in the user's store."""

import os

import pytest
import torch

torch.set_num_threads(1)

# Read at import by MLflow or by realctl; a test that needs one sets it itself.
CALLER_VARIABLES = tuple(k for k in os.environ if k.startswith("MLFLOW_"))


@pytest.fixture(autouse=True)
def _no_caller_environment(monkeypatch):
    for key in CALLER_VARIABLES:
        monkeypatch.delenv(key, raising=False)
