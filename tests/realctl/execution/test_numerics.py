"""Portable numerics: FrozenLake cells start with the kernels that give the same floats on every
x86 CPU kind with AVX2, and say so on the run (realctl/execution/numerics.py)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import types
from pathlib import Path

import pytest
from typer.testing import CliRunner

from real.models.precision import cpu_kind
from realctl import schema
from realctl.cli.main import app
from realctl.execution import numerics
from tests.realctl.probe_grid import runs as grid_runs
from tests.realctl.probe_grid import uri_for

ROOT = Path(__file__).resolve().parents[3]
HAS_AVX2 = cpu_kind().startswith(("AVX2", "AVX512"))

# A smoke FrozenLake cell (REAL eps=0.3, seed 1) under portable numerics: model/cosine at 0,
# 100 and 200 samples and the model loss, as an AVX2-only AMD EPYC computed them. The cosine's
# last digits move with any change of kernel (native kernels on that machine give
# 0.36204446300626725 at step 0), so these pin the promise itself: the same floats on every
# CPU kind. If this fails on a machine of another kind, portable numerics do not hold there;
# docs/REPRODUCTION.md ("Portable numerics") says what was checked.
PINNED = {
    "cosine": [0.36204446297948917, 0.3742195715829192, 0.3843662533078454],
    "loss": [2.619540214538574, 2.427138328552246],
}
SCRIPT = """
import json, torch
torch.set_num_threads(1)
from real.algorithm import run
from real.rng import Rngs
from real.sink import MemorySink
from realctl.execution.numerics import in_effect
from realctl.grid import load
cell = next(c for c in load().cells("frozenlake", "smoke")
            if c.variant == "real" and c.eps == 0.3 and c.seed == 1)
sink = MemorySink()
run(cell.config, sink, Rngs.from_seed(cell.seed))
print(json.dumps({"numerics": in_effect(cell.config), "cosine": sink.curve("model/cosine"),
                  "loss": sink.curve("model/loss")}))
"""


def _cell_numbers(env: dict[str, str]) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT],
        env=dict(os.environ, **env, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1"),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not HAS_AVX2, reason="portable numerics need a CPU with AVX2")
def test_a_portable_frozenlake_cell_gives_the_pinned_floats():
    got = _cell_numbers(numerics.portable_env())
    assert got["numerics"] == numerics.PORTABLE
    assert got["cosine"] == PINNED["cosine"]
    assert got["loss"] == PINNED["loss"]


def test_only_portable_configs_get_the_caps():
    portable = types.SimpleNamespace(numerics="portable")
    native = types.SimpleNamespace(numerics="native")
    continuous = types.SimpleNamespace(precision="auto")  # no numerics field
    env = numerics.process_env([portable])
    assert env["ATEN_CPU_CAPABILITY"] == "avx2" and env["MKL_CBWR"] == "COMPATIBLE"
    assert numerics.process_env([native]) == {} == numerics.process_env([continuous])
    assert numerics.is_portable({"numerics": "portable"})
    assert not numerics.is_portable({"numerics": "native"})
    # numpy's AVX-512 groups are disabled only where this CPU has them (numpy warns otherwise).
    if not cpu_kind().startswith("AVX512"):
        assert "NPY_DISABLE_CPU_FEATURES" not in env


def test_in_effect_tells_native_from_portable():
    # This process was not started with the caps (tests run with the machine's kernels).
    assert numerics.in_effect(types.SimpleNamespace(numerics="portable")).startswith("native (")
    assert numerics.in_effect(types.SimpleNamespace(numerics="native")).startswith("native (")


@pytest.mark.skipif(not HAS_AVX2, reason="portable numerics need a CPU with AVX2")
def test_the_runner_starts_frozenlake_cells_portable_and_tags_them(tmp_path):
    args = ["run", "--grid", "frozenlake", "--profile", "smoke", "--seeds", "0"]
    args += ["--variants", "mean", "--jobs", "1"]
    args += ["--config", str(ROOT / "experiments.toml"), "--tracking-uri", uri_for(tmp_path)]
    for method in ("forkserver", "spawn"):
        res = CliRunner().invoke(app, [*args, "--start-method", method, "--force"])
        assert res.exit_code == 0, res.output
    found = grid_runs(tmp_path, "frozenlake", "smoke")
    assert len(found) == 2
    for r in found:
        assert r.data.tags[schema.TAG_NUMERICS] == numerics.PORTABLE
        assert r.data.params["numerics"] == "portable"
        assert r.data.tags[schema.TAG_CPU] == cpu_kind()
