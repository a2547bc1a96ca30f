"""`realctl bundle` / `realctl import` between real temporary MLflow stores (fake_store.py)."""

from __future__ import annotations

import json
import math
import shutil
import tarfile
from pathlib import Path

import pytest
from mlflow import MlflowClient
from mlflow.entities import Metric
from typer.testing import CliRunner

from realctl import schema
from realctl.bundle import TAG_IMPORTED_FROM
from realctl.cli.main import app
from realctl.report import collect as col
from tests.realctl import fake_store

cli = CliRunner()


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> fake_store.FakeStore:
    return fake_store.shared(tmp_path_factory)


def _fresh(tmp_path, source, name="target.db") -> str:
    shutil.copyfile(source.empty_db, tmp_path / name)  # tables, no runs
    return f"sqlite:///{tmp_path / name}"


def _bundle(uri, out, grid="frozenlake", profile="paper", *more: str):
    args = ["bundle", "--grid", grid, "--profile", profile, "--tracking-uri", uri, *more]
    return cli.invoke(app, [*args, "--out", str(out)])


def _import(path, uri):
    return cli.invoke(app, ["import", str(path), "--tracking-uri", uri])


def _finished(uri, grid="frozenlake", profile="paper") -> dict[str, object]:
    """FINISHED runs of one experiment by cell tag."""
    c = MlflowClient(uri)
    exp = c.get_experiment_by_name(schema.experiment_name(grid, profile))
    runs = c.search_runs([exp.experiment_id], max_results=1000)
    return {r.data.tags[schema.TAG_CELL]: r for r in runs if r.info.status == "FINISHED"}


def test_round_trip_keeps_every_point_param_tag_time_and_artifact(source, tmp_path):
    out = tmp_path / "b" / "frozenlake.tar.gz"
    res = _bundle(source.uri, out)
    assert res.exit_code == 0, res.output
    want = _finished(source.uri)
    assert f"{len(want)} runs" in res.output
    target = _fresh(tmp_path, source)
    res = _import(out, target)
    assert res.exit_code == 0, res.output
    assert f"imported {len(want)} runs, skipped 0" in res.output
    got = _finished(target)
    assert set(got) == set(want)  # the FAILED, KILLED and RUNNING runs stay behind
    c_src, c_dst = MlflowClient(source.uri), MlflowClient(target)
    for cell, old in want.items():
        new = got[cell]
        assert new.info.run_id != old.info.run_id
        assert new.info.run_name == old.info.run_name
        assert (new.info.start_time, new.info.end_time) == (old.info.start_time, old.info.end_time)
        assert new.data.params == old.data.params
        assert new.data.tags == {
            **old.data.tags,
            TAG_IMPORTED_FROM: old.info.run_id,
            schema.TAG_BUNDLE: "frozenlake.tar.gz",  # what REPORT.md names as the source
        }
        assert set(new.data.metrics) == set(old.data.metrics)
        for key in old.data.metrics:
            pts = [
                sorted((m.step, m.timestamp, m.value) for m in c.get_metric_history(r, key))
                for c, r in ((c_src, old.info.run_id), (c_dst, new.info.run_id))
            ]
            assert pts[0] == pts[1], key
        arts = [
            sorted(a.path for a in c.list_artifacts(r.info.run_id))
            for c, r in ((c_src, old), (c_dst, new))
        ]
        assert arts[0] == arts[1]
        for name in arts[0]:
            a = c_src.download_artifacts(old.info.run_id, name, str(tmp_path / "a"))
            b = c_dst.download_artifacts(new.info.run_id, name, str(tmp_path / "b2"))
            assert Path(a).read_bytes() == Path(b).read_bytes()
    # What the reports read is the same frame, run ids aside.
    frames = [
        col.collect(u, "frozenlake", "paper").drop(columns="run_id").reset_index(drop=True)
        for u in (source.uri, target)
    ]
    assert frames[0].equals(frames[1])
    records = col.run_records(target, "frozenlake", "paper")
    from realctl.report import markdown

    assert markdown.sources_line(records["bundle"]) == (
        "from the runs of 1 bundle(s) (`frozenlake.tar.gz`)"
    )
    assert markdown.sources_line(col.run_records(source.uri, "frozenlake", "paper")["bundle"]) == ""


def test_bundle_bytes_are_stable_and_imports_do_not_duplicate(source, tmp_path):
    a, b = tmp_path / "a.tar.gz", tmp_path / "b.tar.gz"
    assert _bundle(source.uri, a).exit_code == 0
    assert _bundle(source.uri, b).exit_code == 0
    assert a.read_bytes() == b.read_bytes()
    target = _fresh(tmp_path, source)
    assert _import(a, target).exit_code == 0
    n = len(_finished(target))
    again = _import(a, target)
    assert again.exit_code == 0 and f"imported 0 runs, skipped {n}" in again.output
    # Carried back to where they came from: every cell is finished there already.
    back = tmp_path / "back.tar.gz"
    assert _bundle(target, back).exit_code == 0
    before = len(
        MlflowClient(source.uri).search_runs(
            [MlflowClient(source.uri).get_experiment_by_name("frozenlake/paper").experiment_id]
        )
    )
    third = _fresh(tmp_path, source, "third.db")  # a second hop keeps the first origin
    assert _import(back, third).exit_code == 0
    origin = {cell: r.info.run_id for cell, r in _finished(source.uri).items()}
    got = {cell: r.data.tags[TAG_IMPORTED_FROM] for cell, r in _finished(third).items()}
    assert got == origin
    home = tmp_path / "home.db"
    shutil.copyfile(source.uri.removeprefix("sqlite:///"), home)
    res = _import(back, f"sqlite:///{home}")
    assert res.exit_code == 0 and f"imported 0 runs, skipped {n}" in res.output
    c = MlflowClient(f"sqlite:///{home}")
    assert (
        len(c.search_runs([c.get_experiment_by_name("frozenlake/paper").experiment_id])) == before
    )


def test_non_finite_points_of_a_diverged_run_survive(source, tmp_path):
    uri = _fresh(tmp_path, source, "src.db")
    c = MlflowClient(uri)
    exp = c.create_experiment("pendulum/paper")
    tags = {schema.TAG_CELL: "abc", schema.TAG_DIVERGED: "diverged at iteration 2: eval/return"}
    rid = c.create_run(exp, tags=tags, run_name="pendulum-real-eps0-s0").info.run_id
    values = [-150.0, float("nan"), float("inf"), float("-inf")]
    c.log_batch(rid, metrics=[Metric("eval/return", v, 1000 + i, i) for i, v in enumerate(values)])
    c.set_terminated(rid, "FINISHED")
    out = tmp_path / "p.tar.gz"
    assert _bundle(uri, out, grid="pendulum").exit_code == 0
    target = _fresh(tmp_path, source)
    assert _import(out, target).exit_code == 0
    (new,) = _finished(target, "pendulum").values()
    got = sorted(
        MlflowClient(target).get_metric_history(new.info.run_id, "eval/return"),
        key=lambda m: m.step,
    )
    back = [MlflowClient(uri).get_metric_history(rid, "eval/return")]
    want = sorted(back[0], key=lambda m: m.step)  # as the store gives them back (inf may clip)
    assert len(got) == 4 and math.isnan(got[1].value)
    assert [m.value for m in got if not math.isnan(m.value)] == [
        m.value for m in want if not math.isnan(m.value)
    ]
    assert new.data.tags[schema.TAG_DIVERGED] == tags[schema.TAG_DIVERGED]


def _tar(path, files: dict[str, bytes]) -> None:
    import io

    with tarfile.open(path, "w:gz") as tar:
        for name, data in files.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))


def test_bad_bundles_are_one_line_errors_and_write_nothing(source, tmp_path):
    target = tmp_path / "never.db"
    uri = f"sqlite:///{target}"
    junk = tmp_path / "junk.tar.gz"
    junk.write_bytes(b"not a tarball")
    empty = tmp_path / "empty.tar.gz"
    _tar(empty, {"x.txt": b"x"})
    manifest = {"format": "realctl-bundle/1", "experiment": "frozenlake/paper", "runs": ["r1"]}
    unfinished = tmp_path / "unfinished.tar.gz"
    record = {"status": "RUNNING", "tags": {schema.TAG_CELL: "c"}, "run_name": "x"}
    _tar(
        unfinished,
        {
            "bundle.json": json.dumps(manifest).encode(),
            "runs/r1/run.json": json.dumps(record).encode(),
        },
    )
    future = tmp_path / "future.tar.gz"
    _tar(future, {"bundle.json": json.dumps({**manifest, "format": "realctl-bundle/9"}).encode()})
    cases = {
        tmp_path / "missing.tar.gz": "no bundle at",
        junk: "not a readable bundle",
        empty: "bundle.json missing",
        unfinished: "run r1 is not a finished realctl cell",
        future: "this realctl reads 'realctl-bundle/1'",
    }
    for path, msg in cases.items():
        res = _import(path, uri)
        assert res.exit_code == 2, res.output
        assert msg in res.output and len(res.output.strip().splitlines()) == 1, res.output
        assert not target.exists()  # checked whole before any store is opened


def test_bundle_of_nothing_is_a_one_line_error(source, tmp_path):
    out = tmp_path / "x.tar.gz"
    res = _bundle(source.uri, out, grid="cartpole", profile="quick")
    assert res.exit_code == 2 and "no experiment 'cartpole/quick'" in res.output
    res = _bundle(f"sqlite:///{tmp_path / 'none.db'}", out)
    assert res.exit_code == 2 and "no MLflow store" in res.output
    assert not out.exists() and not (tmp_path / "none.db").exists()


def test_bundles_of_seed_batches_add_up_to_the_whole(source, tmp_path):
    parts = [tmp_path / "s0.tar.gz", tmp_path / "s1-2.tar.gz"]
    for seeds, out in zip(("0", "1-2"), parts, strict=True):
        res = _bundle(source.uri, out, "frozenlake", "paper", "--seeds", seeds)
        assert res.exit_code == 0, res.output
    target = _fresh(tmp_path, source)
    first = _import(parts[0], target)
    assert first.exit_code == 0, first.output
    assert {r.data.tags[schema.TAG_SEED] for r in _finished(target).values()} == {"0"}
    assert _import(parts[1], target).exit_code == 0
    assert set(_finished(target)) == set(_finished(source.uri))
    for seeds, msg in (("7", "no FINISHED runs of seeds 7"), ("x", "--seeds")):
        res = _bundle(source.uri, tmp_path / "none.tar.gz", "frozenlake", "paper", "--seeds", seeds)
        assert res.exit_code == 2 and msg in res.output, res.output


def test_no_models_leaves_frozenlake_runs_whole(source, tmp_path):
    """FrozenLake has no ensemble in a policy.pt: `--no-models` changes only the manifest."""
    from realctl.bundle import TAG_MODELS_LEFT_OUT

    whole, lean = tmp_path / "whole.tar.gz", tmp_path / "lean.tar.gz"
    assert _bundle(source.uri, whole).exit_code == 0
    assert _bundle(source.uri, lean, "frozenlake", "paper", "--no-models").exit_code == 0
    files = []
    for path in (whole, lean):
        with tarfile.open(path, "r:gz") as tar:
            files.append({m.name: tar.extractfile(m).read() for m in tar.getmembers()})
    assert json.loads(files[1].pop("bundle.json"))["models"] is False
    assert "models" not in json.loads(files[0].pop("bundle.json"))
    assert files[0] == files[1]
    target = _fresh(tmp_path, source)
    assert _import(lean, target).exit_code == 0
    assert all(TAG_MODELS_LEFT_OUT not in r.data.tags for r in _finished(target).values())


def test_bundles_of_eps_batches_hold_only_those_real_runs(source, tmp_path):
    """`--eps` picks REAL runs by eps (the baseline has none); with `--seeds` both must hold,
    and the batches import beside a bundle of the rest to the whole store."""
    picked = tmp_path / "eps.tar.gz"
    res = _bundle(source.uri, picked, "frozenlake", "paper", "--eps", "0.3,0.9", "--seeds", "0-1")
    assert res.exit_code == 0, res.output
    target = _fresh(tmp_path, source)
    assert _import(picked, target).exit_code == 0
    got = {
        (r.data.tags[schema.TAG_EPS], r.data.tags[schema.TAG_SEED])
        for r in _finished(target).values()
    }
    want = {
        (r.data.tags[schema.TAG_EPS], r.data.tags[schema.TAG_SEED])
        for r in _finished(source.uri).values()
        if r.data.tags[schema.TAG_EPS] in ("0.3", "0.9")
        and r.data.tags[schema.TAG_SEED] in ("0", "1")
    }
    assert got == want and {e for e, _ in got} == {"0.3", "0.9"}
    rest = tmp_path / "rest.tar.gz"
    assert _bundle(source.uri, rest).exit_code == 0
    assert _import(rest, target).exit_code == 0
    assert set(_finished(target)) == set(_finished(source.uri))
    for eps, msg in (("0.5", "no FINISHED runs at eps 0.5"), ("2", "--eps[0]: must be in [0, 1]")):
        res = _bundle(source.uri, tmp_path / "none.tar.gz", "frozenlake", "paper", "--eps", eps)
        assert res.exit_code == 2 and msg in res.output, res.output
        assert len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "none.tar.gz").exists()
