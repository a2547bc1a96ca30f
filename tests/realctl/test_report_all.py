"""`realctl report all`, provenance, the one-config-per-curve rule, and reproduce's plan/ETA."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mlflow import MlflowClient
from mlflow.entities import Metric, Param
from PIL import Image
from typer.testing import CliRunner

from realctl import reproduce as rp
from realctl import schema
from realctl.cli.main import app
from realctl.grid import load
from realctl.report import figures, provenance
from tests.realctl import fake_store

runner = CliRunner()
FIGS = ("fig2", "fig3", "cosine", "fig4", "fig5")


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> fake_store.FakeStore:
    return fake_store.shared(tmp_path_factory)


@pytest.fixture(scope="module")
def everything(store, tmp_path_factory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("all")
    res = runner.invoke(
        app, ["report", "all", "--tracking-uri", store.uri, "--profile", "paper", "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    return out, res.output


def test_report_all_writes_every_figure_table_and_report(everything):
    out, output = everything
    for name in FIGS:
        for ext in ("png", "pdf", "csv", "provenance.json"):
            assert (out / f"{name}.{ext}").stat().st_size > 0, (name, ext)
    assert (out / "fig2.pdf").read_bytes()[:5] == b"%PDF-"
    for name in ("summary", "claims", "aggregate", "aggregate_scores"):
        assert (out / f"{name}.csv").exists() and (out / f"{name}.provenance.json").exists()
    # The curve CSVs keep their documented columns: provenance lives beside them.
    assert list(pd.read_csv(out / "fig4.csv").columns) == list(figures.CURVE_COLUMNS)
    text = (out / "REPORT.md").read_text()
    for head in (
        "# REAL reproduction report: profile `paper`",
        "## Claims",
        "## Figures",
        "## Aggregate over tasks",
        "## Summary",
        "## Settings",
        "*How the claims are tested:*",
        "![aggregate](aggregate.png)",
    ):
        assert head in text
    for name in FIGS:
        assert f"![{name}]({name}.png)" in text
    assert text.count("| **") == 6  # one verdict per claim
    assert "REPORT.md" in output


def _finished(store, grid, curves):
    want = set()
    for (g, p, variant, eps, _seed, status), rid in store.runs.items():
        if g == grid and p == "paper" and status == "FINISHED" and (variant, eps) in curves:
            want.add(rid)
    return sorted(want)


def test_provenance_in_png_pdf_and_sidecar_names_exactly_the_runs_used(store, everything):
    out, _ = everything
    side = provenance.read_sidecar(out / "fig2.csv")
    png = provenance.read_png(out / "fig2.png")
    assert png["run_ids"] == side["run_ids"]
    curves = [("real", e) for e in fake_store.EPS] + [("mean", None)]
    assert side["run_ids"] == _finished(store, "frozenlake", curves)
    assert side["profile"] == "paper" and side["grid"] == "frozenlake" and side["band"] == "std"
    assert side["code_versions"] == ["test"] and side["report_version"]
    assert sorted(side["curves"]["REAL ε=0.9"]) == _finished(store, "frozenlake", [("real", 0.9)])
    with Image.open(out / "fig2.png") as im:
        assert im.info["Software"].startswith("realctl")
    pdf = (out / "fig2.pdf").read_bytes()
    assert b"/Subject" in pdf and all(r.encode() in pdf for r in side["run_ids"])
    fig3 = provenance.read_png(out / "fig3.png")
    assert fig3["run_ids"] == [store.runs[("frozenlake", "paper", "real", 0.0, 0, "FINISHED")]]


def test_claims_and_summary_in_report_all_match_the_commands(store, everything, tmp_path):
    out, _ = everything
    claims = pd.read_csv(out / "claims.csv")
    assert claims.loc[claims["id"] == "cartpole-eps0", "effect"].item() == pytest.approx(45.0)
    res = runner.invoke(
        app, ["report", "claims", "--tracking-uri", store.uri, "-p", "paper", "-o", str(tmp_path)]
    )
    assert res.exit_code == 0, res.output
    again = pd.read_csv(tmp_path / "claims.csv")
    pd.testing.assert_frame_equal(claims, again)  # same RNG seed: same intervals


def test_the_aggregate_in_report_all_is_the_commands(store, everything, tmp_path):
    out, _ = everything
    res = runner.invoke(
        app,
        ["report", "aggregate", "--tracking-uri", store.uri, "-p", "paper", "-o", str(tmp_path)],
    )
    assert res.exit_code == 0, res.output
    for name in ("aggregate.csv", "aggregate_scores.csv"):
        pd.testing.assert_frame_equal(pd.read_csv(out / name), pd.read_csv(tmp_path / name))


# --- a small store of our own: one config per curve, code versions ---------------------------


def _store(tmp_path: Path, template: Path, runs: list[dict]) -> str:
    shutil.copyfile(template, tmp_path / "m.db")
    uri = f"sqlite:///{tmp_path}/m.db"
    client = MlflowClient(uri)
    exp = client.create_experiment(
        schema.experiment_name("frozenlake", "paper"), artifact_location=str(tmp_path / "a")
    )
    for i, r in enumerate(runs):
        variant, eps, seed = r["variant"], r["eps"], r["seed"]
        tags = {
            schema.TAG_GRID: "frozenlake",
            schema.TAG_PROFILE: "paper",
            schema.TAG_VARIANT: variant,
            schema.TAG_EPS: schema.format_eps(eps),
            schema.TAG_SEED: str(seed),
            schema.TAG_CELL: f"cell{i}",
            schema.TAG_CODE_VERSION: r.get("version", "v1"),
        }
        run = client.create_run(exp, tags=tags, start_time=1_000_000 + i * 1000)
        params = {
            "env": "frozenlake",
            "seed": str(seed),
            "eps": schema.format_eps(eps),
            "variant": variant,
            "total_samples": str(r.get("total_samples", 400)),
        }
        level = 1.0 if variant == "real" else 0.5
        pts = [
            Metric(m, level * s / 400 + 0.01 * seed, 1_000_000 + s, s)
            for m in ("eval/return", "model/cosine")
            for s in range(0, 400, 100)
        ]
        client.log_batch(
            run.info.run_id, metrics=pts, params=[Param(k, v) for k, v in params.items()]
        )
        client.set_terminated(run.info.run_id, "FINISHED", end_time=1_000_000 + i * 1000 + 20_000)
    return uri


def _cells(**extra):
    out = []
    for variant, eps in [("real", e) for e in fake_store.EPS] + [("mean", None)]:
        for seed in (0, 1):
            out.append({"variant": variant, "eps": eps, "seed": seed, **extra})
    return out


def test_mixing_configs_in_one_curve_is_refused(store, tmp_path):
    runs = _cells()
    runs[2]["total_samples"] = 10_000  # REAL eps=0.3 seed 0 from another config
    uri = _store(tmp_path, store.empty_db, runs)
    res = runner.invoke(
        app, ["report", "fig2", "--tracking-uri", uri, "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 2, res.output
    assert "REAL ε=0.3" in res.output and "total_samples" in res.output
    assert not (tmp_path / "o").exists()
    res = runner.invoke(app, ["report", "all", "--tracking-uri", uri, "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "mixes runs of different configs" in res.output
    assert not (tmp_path / "o").exists()  # refused before writing anything


def test_mixed_code_versions_warn_and_missing_grids_are_skipped(store, tmp_path):
    runs = _cells()
    runs[0]["version"] = "v2"
    uri = _store(tmp_path, store.empty_db, runs)
    out = tmp_path / "o"
    res = runner.invoke(
        app,
        ["report", "all", "--tracking-uri", uri, "--out", str(out), "--band", "ci95"]
        + ["--resamples", "1000"],
    )
    assert res.exit_code == 0, res.output
    assert "runs come from 2 code versions: v1 (9 runs), v2 (1 runs)" in res.output
    assert "fig4: skipped" in res.output and "fig5: skipped" in res.output
    assert "fig3: skipped" in res.output  # no snapshot artifacts in this store
    assert (out / "fig2.png").exists() and not (out / "fig4.png").exists()
    text = (out / "REPORT.md").read_text()
    assert "fig4: skipped" in text and "band = ci95" in text
    assert json.loads((out / "cosine.provenance.json").read_text())["code_versions"] == ["v1", "v2"]
    claims = pd.read_csv(out / "claims.csv").set_index("id")
    assert claims.loc["cartpole-eps0", "verdict"] == "no runs"  # untested, not inconclusive
    assert "no FINISHED runs" in claims.loc["cartpole-eps0", "note"]


# --- reproduce: plan and ETA -----------------------------------------------------------------


class _AllMissing:
    def __init__(self, cells):
        self.states = [type("S", (), {"cell": c, "needs_run": True})() for c in cells]


def _status(exps, grid, profile, uri, cells):
    return _AllMissing(cells)


def test_plan_uses_this_cpu_kinds_durations_else_a_probe(store, monkeypatch, tmp_path):
    from real.models import precision
    from tests.realctl.fake_store import FAKE_CPU

    exps = load(None)  # the packaged experiments.toml: 10 seeds, 5 curves = 50 cells a grid
    probed = []

    def probe(cell):
        probed.append(cell)
        return 123.0

    kw = dict(status_fn=_status, probe_fn=probe)
    monkeypatch.setattr(precision, "cpu_kind", lambda: FAKE_CPU)
    p = rp.plan(exps, "paper", ["frozenlake", "cartpole"], store.uri, 2, **kw)
    fl, cp = p.grids
    assert p.n_cells == 100 and p.n_todo == 100
    # fake_store's FINISHED runs last 10 s each (end_time = start_time + 10 000 ms)
    assert set(fl.seconds.values()) == {10.0} and "finished real runs on this CPU" in fl.source
    assert fl.eta(2) == pytest.approx(50 * 10 / 2)
    assert p.eta == pytest.approx(fl.eta(2) + cp.eta(2))
    text = rp.format_plan(p)
    assert "100 cells" in text and "ETA" in text and "frozenlake" in text
    # The same runs on another CPU kind say nothing of this one: one probe for the grid.
    monkeypatch.setattr(precision, "cpu_kind", lambda: "AVX512+AMX")
    probed.clear()
    (g,) = rp.plan(exps, "paper", ["frozenlake"], store.uri, 2, **kw).grids
    assert set(g.seconds.values()) == {123.0} and g.source == "probe on this AVX512+AMX CPU"
    assert len(probed) == 1
    # CartPole's fake runs are fp32; a bf16 cell is another machine's cost.
    monkeypatch.setattr(precision, "cpu_kind", lambda: FAKE_CPU)
    (g,) = rp.plan(exps, "paper", ["cartpole"], store.uri, 2, precision="bf16", **kw).grids
    assert "probe" in g.source
    (g,) = rp.plan(exps, "paper", ["cartpole"], store.uri, 2, precision="fp32", **kw).grids
    assert "on this CPU kind" in g.source
    # No store yet: the probe, and nothing created by planning.
    missing = f"sqlite:///{tmp_path / 'none.db'}"
    (g,) = rp.plan(exps, "paper", ["frozenlake"], missing, 2, **kw).grids
    assert "probe" in g.source and not (tmp_path / "none.db").exists()


def test_probe_runs_the_cells_own_code_and_scales_the_fit():
    exps = load(None)
    cell = exps.cells("cartpole", "smoke")[0]
    short = rp.probe_seconds(cell)
    assert 0 < short < 120
    heavy = dataclasses.replace(cell.config, model_epochs=200)
    # 200 epochs scaled from the probe's 3: well above the smoke cell's 1 epoch.
    assert rp.probe_seconds(dataclasses.replace(cell, config=heavy)) > short
    fl = exps.cells("frozenlake", "smoke")[0]
    assert 0 < rp.probe_seconds(fl) < 120


def test_reproduce_rejects_an_unknown_grid(tmp_path):
    res = runner.invoke(
        app, ["reproduce", "--grids", "frozenlak", "--tracking-uri", f"sqlite:///{tmp_path}/x.db"]
    )
    assert res.exit_code == 2 and "frozenlake" in res.output
    assert not (tmp_path / "x.db").exists()


def test_a_field_added_since_a_run_stands_for_its_neutral_value():
    """A grid resumed across a new config field: old runs lack its param, new ones hold the
    neutral value; one curve. Off the neutral value it is another config."""
    old = {"env": "frozenlake", "seed": "0", "delta": "0.5"}
    new = {**old, "seed": "1", "bootstrap": "False"}
    other = {**old, "seed": "2", "bootstrap": "True"}
    records = pd.DataFrame({"run_id": ["a", "b", "c"], "params": [old, new, other]})
    curve = ("real", 0.0)
    provenance.check_one_config(records, {curve: ["a", "b"]})
    with pytest.raises(provenance.MixedConfigError, match="bootstrap"):
        provenance.check_one_config(records, {curve: ["a", "c"]})
    cont = {"env": "cartpole", "seed": "0"}
    records = pd.DataFrame(
        {"run_id": ["a", "b"], "params": [cont, {**cont, "seed": "1", "model": "deterministic"}]}
    )
    provenance.check_one_config(records, {curve: ["a", "b"]})


def test_report_md_names_its_store_without_this_machines_paths(store, everything, tmp_path):
    from realctl.report.uri import shown_uri

    out, _ = everything
    text = (out / "REPORT.md").read_text()
    assert str(store.root) not in text  # was `sqlite:////tmp/.../mlflow.db`
    assert "from `sqlite:///…/mlflow.db`" in text
    cwd, home = tmp_path / "work", tmp_path
    assert shown_uri(f"sqlite:///{cwd}/figs/mlflow.db", cwd, home) == "sqlite:///figs/mlflow.db"
    assert shown_uri(f"sqlite:///{home}/s/mlflow.db", cwd, home) == "sqlite:///~/s/mlflow.db"
    assert shown_uri("http://me:secret@host:5000", cwd, home) == "http://host:5000"
    assert shown_uri("sqlite:///mlflow.db", cwd, home) == "sqlite:///mlflow.db"


def test_report_all_and_claims_of_a_profile_without_runs_write_nothing(store, tmp_path):
    for cmd in ("all", "claims"):
        out = tmp_path / cmd
        res = runner.invoke(
            app, ["report", cmd, "--tracking-uri", store.uri, "-p", "smoke", "-o", str(out)]
        )
        assert res.exit_code == 2, res.output
        assert "no experiments of profile 'smoke'" in res.output
        assert "the store has profile(s) paper, quick: pass --profile" in res.output
        assert not out.exists()


def _store_sweep_results(c, eid: str, grid: str, profile: str, real_up: float) -> None:
    """A robustness result on every run of the experiment, as `realctl robustness` stores it:
    return -10 * (seed + 1) - point index at each point of the configured sweep, REAL eps=0
    ``real_up`` above that."""
    from real.robustness import SweepResult, sweep_points, sweep_stats
    from realctl.robustness import store_result, sweep_key

    rcfg = load(None).robustness(grid, profile)
    names = {n for n, _ in rcfg.sweep} | set(rcfg.grid2d or ())
    pts = sweep_points(rcfg, dict.fromkeys(sorted(names), 1.0))
    for run in c.search_runs([eid]):
        seed = int(run.data.params["seed"])
        up = real_up if run.data.params["variant"] == "real" else 0.0
        mean = np.array([-10.0 * (seed + 1) - i + up for i in range(len(pts))])
        result = SweepResult(pts, mean, np.ones_like(mean), 4, sweep_stats(pts, mean))
        store_result(c, run.info.run_id, sweep_key(rcfg), rcfg, result, {})


def test_beside_states_another_profiles_claims_and_compares_it(store, tmp_path, monkeypatch):
    """`report all --beside authors`: the claims at `authors` (as `report claims` gives them) and
    `authors` against the report's profile, only for the grids that have runs of both."""
    db = tmp_path / "mlflow.db"
    shutil.copyfile(store.uri.removeprefix("sqlite:///"), db)
    uri = f"sqlite:///{db}"
    c = MlflowClient(uri)
    eid = c.create_experiment("cartpole/authors", artifact_location=str(tmp_path / "art"))
    mine = fake_store.FakeStore(uri=uri, root=tmp_path)
    paper_value = fake_store.value
    # REAL's curves at `authors` sit 100 above the paper's, the baseline's on them: the
    # comparison must see A - B = +100 and 0, the claim 100 more than at `paper`.
    monkeypatch.setattr(
        fake_store, "value", lambda *a: paper_value(*a) + (100.0 if a[2] == "real" else 0.0)
    )
    for variant, eps in (("real", 0.0), ("mean", None)):
        for seed in (0, 1):  # the paper store's seeds: paired
            fake_store._log_run(
                c, mine, eid, grid="cartpole", profile="authors", variant=variant, eps=eps,
                seed=seed, steps=list(range(10)), metrics=("eval/return", "env/samples"),
                status="FINISHED", start_time=1_700_000_000_000 + seed,
            )  # fmt: skip
    # Robustness results on the `authors` runs only, REAL 50 above the baseline at every
    # point: the section must report them under their own file names.
    _store_sweep_results(c, eid, "cartpole", "authors", real_up=50.0)
    # Every run as if imported from a bundle, one per profile: REPORT.md names both sources.
    for exp in c.search_experiments():
        for run in c.search_runs([exp.experiment_id]):
            c.set_tag(run.info.run_id, schema.TAG_BUNDLE, exp.name.split("/")[-1] + ".tar.gz")
    out = tmp_path / "figs"
    args = ["report", "all", "--tracking-uri", uri, "-p", "paper", "--resamples", "1000"]
    args += ["--out", str(out)]
    res = runner.invoke(app, [*args, "--beside", "authors"])
    assert res.exit_code == 0, res.output
    text = (out / "REPORT.md").read_text()
    assert "from the runs of 2 bundle(s) (`authors.tar.gz`, `paper.tar.gz`)" in text
    section = text.split("## Beside profile `authors`", 1)[1].split("\n## ", 1)[0]
    assert "### Robustness at `authors`" in section and "#### CartPole (`cartpole`)" in section
    assert "![robust_cartpole_authors](robust_cartpole_authors.png)" in section
    assert not (out / "robust_cartpole.png").exists()  # `paper` has no results: no such file
    assert "## Robustness" not in text.replace("### Robustness at", "")
    rob = pd.read_csv(out / "robust_cartpole_authors_claims.csv").set_index("id")["effect"]
    assert rob["cartpole-robust-worst"] == pytest.approx(50.0)
    assert rob["cartpole-robust-mean"] == pytest.approx(50.0)
    assert "### cartpole: `authors` (A) against `paper` (B)" in section
    assert "### pendulum" not in section and "frozenlake" not in section
    assert text.index("## Beside profile") < text.index("## Figures")
    mine_claims = pd.read_csv(out / "claims_authors.csv")
    assert set(mine_claims["grid"]) == {"cartpole"}
    res = runner.invoke(
        app,
        ["report", "claims", "--tracking-uri", uri, "-p", "authors", "-o", str(tmp_path)]
        + ["--resamples", "1000"],  # as report all above
    )
    assert res.exit_code == 0, res.output
    cmd = pd.read_csv(tmp_path / "claims.csv")
    pd.testing.assert_frame_equal(
        mine_claims.reset_index(drop=True),
        cmd[cmd["grid"] == "cartpole"].reset_index(drop=True),
        check_dtype=False,  # the command's table has empty n_seeds rows of the other grids
    )
    table = pd.read_csv(out / "compare_cartpole_authors_vs_paper_table.csv")
    effect = dict(zip(table["variant"], table["effect"], strict=True))
    assert effect == pytest.approx({"real": 100.0, "mean": 0.0})  # the curves both have
    paper_claims = pd.read_csv(out / "claims.csv").set_index("id")["effect"]
    at = mine_claims.set_index("id")["effect"]
    assert at["cartpole-eps0"] == pytest.approx(paper_claims["cartpole-eps0"] + 100.0)
    assert (out / "compare_cartpole_authors_vs_paper.png").stat().st_size > 1000
    # A profile with no runs: one line, exit 2, nothing written.
    res = runner.invoke(app, [*args[:-1], str(tmp_path / "none"), "--beside", "nosuch"])
    assert res.exit_code == 2 and "--beside nosuch: no FINISHED runs" in res.output
    assert not (tmp_path / "none").exists()


def test_grids_reports_only_the_named_grids(store, tmp_path):
    """`report all --grids cartpole,inverted_pendulum`: CartPole's figure and claim alone, no
    "skipped" line or claim row for the thesis grids left out, and the named grid without runs
    noted; a grid it cannot report is one line naming the valid ones, and writes nothing."""
    out = tmp_path / "sel"
    args = ["report", "all", "--tracking-uri", store.uri, "-p", "paper", "-o", str(out)]
    res = runner.invoke(app, [*args, "--grids", "cartpole,inverted_pendulum"])
    assert res.exit_code == 0, res.output
    assert (out / "fig4.png").exists()
    assert not any((out / f"{n}.png").exists() for n in ("fig2", "fig3", "cosine", "fig5"))
    claims = pd.read_csv(out / "claims.csv")
    assert set(claims["grid"]) == {"cartpole"}, claims
    text = (out / "REPORT.md").read_text()
    assert "fig2: skipped" not in text and "frozenlake" not in text
    assert "inverted_pendulum: skipped (no FINISHED runs" in text
    full = pd.read_csv(everything_claims(store, tmp_path))
    want = full[full["grid"] == "cartpole"].reset_index(drop=True)
    for col in ("id", "verdict", "effect", "lo", "hi"):  # the same test as unfiltered
        assert claims[col].tolist() == want[col].tolist(), col

    bad = tmp_path / "bad"
    res = runner.invoke(app, [*args[:-1], str(bad), "--grids", "cartpole,nope"])
    assert res.exit_code == 2 and "--grids: cannot report 'nope' (one of: frozenlake" in res.output
    assert len(res.output.strip().splitlines()) == 1 and not bad.exists()


def everything_claims(store, tmp_path) -> Path:
    out = tmp_path / "claims-all"
    res = runner.invoke(
        app, ["report", "claims", "--tracking-uri", store.uri, "-p", "paper", "-o", str(out)]
    )
    assert res.exit_code == 0, res.output
    return out / "claims.csv"
