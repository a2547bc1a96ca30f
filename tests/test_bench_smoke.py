"""bench/run.py at its tiny size (no worker subprocesses): it runs and writes the report keys."""

import importlib.util
import json
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent


def _bench_module():
    spec = importlib.util.spec_from_file_location("bench_run", ROOT / "bench" / "run.py")
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow  # ~10 s of CPU (mostly imports); more on a busy machine
def test_bench_tiny_writes_json_and_markdown(tmp_path: Path) -> None:
    threads = torch.get_num_threads()
    try:
        bench = _bench_module()
        bench.bench(
            ["frozenlake", "cartpole", "pendulum"], tiny=True, worker=False, out_dir=tmp_path
        )
    finally:
        torch.set_num_threads(threads)
        torch.set_flush_denormal(False)  # the bench flushes denormals, as workers do
    data = json.loads((tmp_path / "bench.json").read_text())
    assert {"meta", "envs"} <= set(data)
    assert {"loadavg_start", "loadavg_end", "bench_wall_s", "torch_threads"} <= set(data["meta"])
    for env in ("cartpole", "pendulum"):
        e = data["envs"][env]
        assert set(bench.PHASES) | {"total"} <= set(e["iteration"])
        assert {"model_fit", "imagination", "evaluation"} == set(e["refs"])
        for r in e["refs"].values():
            assert {"ours_s", "ref_s", "ratio", "target", "ok", "kind"} <= set(r)
            assert r["ours_s"] > 0 and r["ref_s"] > 0
        fit = e["refs"]["model_fit"]
        assert set(fit["precisions"]) == {"fp32", "bf16"} and fit["bf16_speedup"] > 0
        for v in fit["precisions"].values():
            assert v["fit_s"] > 0 and v["bound_s"] > 0 and v["fraction_of_bound"] > 0
            # Against the fastest precision's bound: an emulated one cannot pass as healthy.
            assert v["fraction_of_fastest_bound"] <= v["fraction_of_bound"] + 1e-12
        assert fit["precision"] == data["meta"]["auto_precision"][env]
        assert fit["default_iteration_vs_fp32"] > 0
    fl = data["envs"]["frozenlake"]
    assert {"collect", "model_fit", "imagination", "eval"} <= set(fl["cell"]["phases"])
    assert fl["cell"]["total_s"] > 0
    assert {"model_fit", "imagination", "evaluation"} == set(fl["refs"])
    nm = fl["numerics"]
    assert nm["portable_s"] > 0 and nm["native_s"] > 0
    assert nm["in_effect"]["native"].startswith("native")
    md = (tmp_path / "bench.md").read_text()
    assert "CPU kind" in md and "precision auto picks" in md and "FrozenLake numerics" in md
    assert "| cartpole | model fit |" in md and "paper cell" in md
    assert "| cartpole | bf16 |" in md and "| pendulum | fp32 |" in md


@pytest.mark.slow  # two FrozenLake worker processes at the tiny size, one forked, one spawned
def test_bench_tiny_times_forked_and_spawned_workers(tmp_path: Path) -> None:
    threads = torch.get_num_threads()
    try:
        bench = _bench_module()
        bench.bench(["frozenlake"], tiny=True, worker=True, out_dir=tmp_path)
    finally:
        torch.set_num_threads(threads)
        torch.set_flush_denormal(False)
    fl = json.loads((tmp_path / "bench.json").read_text())["envs"]["frozenlake"]
    assert fl["worker"]["method"] == "forkserver" and fl["worker_spawn"]["method"] == "spawn"
    for w in (fl["worker"], fl["worker_spawn"]):
        assert w["iterations"] == 3 and w["wall_s"] > 0 and w["peak_rss_mib"] > 50
    assert fl["worker"]["server_preload_s"] > 0
    md = (tmp_path / "bench.md").read_text()
    assert "| frozenlake | forkserver |" in md and "| frozenlake | spawn |" in md
