"""[sweep] tables: any config field's values become cells; names, tags, reports per combination.

Parsing and validation are unit tests; one smoke-size grid goes through the CLI (run, resume,
status, fig2, export, claims within each combination, and the ablation forest plot).
"""

from __future__ import annotations

import pandas as pd
import pytest
from typer.testing import CliRunner

from realctl import schema
from realctl.cli.main import app
from realctl.grid import GridError, load
from realctl.report import ablation

cli = CliRunner()

TINY = (
    "total_samples = 200\nimagined_episodes = 20\nmodel_epochs = 2\neval_episodes = 10\n"
    "snapshot_samples = []\n"
)


def toml(sweep: str, mode: str = "", eps: str = "[0.3]", extra: str = "") -> str:
    return (
        f'[grids.sw]\nenv = "frozenlake"\neps = {eps}\nbaselines = ["mean"]\nseeds = "0-1"\n'
        f"{mode}\n[grids.sw.params]\n{TINY}{extra}\n[grids.sw.sweep]\n{sweep}\n"
    )


def _load(tmp_path, text: str):
    path = tmp_path / "e.toml"
    path.write_text(text)
    return load(path)


def test_product_sweep_makes_cells_per_value(tmp_path):
    exps = _load(tmp_path, toml('delta = [0.5, 1.0]\nargmax_ties = ["random", "lowest"]'))
    cells = exps.cells("sw")
    assert len(cells) == 4 * 2 * 2  # combinations x (REAL eps=0.3, baseline) x seeds
    assert len({c.key for c in cells}) == len(cells)
    names = {c.name for c in cells}
    assert "sw-real-eps0.3-s0" in names  # the reference combination keeps the plain name
    assert "sw-real-eps0.3-delta=1-argmax_ties=lowest-s1" in names
    assert "sw-mean-argmax_ties=lowest-s0" in names
    c = next(c for c in cells if c.name == "sw-mean-delta=1-s0")
    assert c.config.delta == 1.0 and c.config.argmax_ties == "random"
    assert c.sweep == (("delta", 1.0), ("argmax_ties", "random"))
    assert c.sweep_label == "delta=1, argmax_ties=random"
    assert c.params()["delta"] == "1.0"


def test_ablation_mode_both_ends_then_each_field_alone(tmp_path):
    sweep = "\n".join(
        [
            "delta = [0.5, 1.0]",
            'argmax_ties = ["random", "lowest"]',
            'real_reset = ["carry", "iteration"]',
        ]
    )
    exps = _load(tmp_path, toml(sweep, 'sweep_mode = "ablation"'))
    combos = exps.grid("sw").combinations()
    ref = (("delta", 0.5), ("argmax_ties", "random"), ("real_reset", "carry"))
    alt = (("delta", 1.0), ("argmax_ties", "lowest"), ("real_reset", "iteration"))
    assert combos[:2] == [ref, alt]
    assert combos[2] == (("delta", 1.0), ("argmax_ties", "random"), ("real_reset", "carry"))
    assert combos[3] == (("delta", 0.5), ("argmax_ties", "lowest"), ("real_reset", "iteration"))
    assert len(combos) == 2 + 2 * 3 and len(set(combos)) == len(combos)
    arms = ablation.arms(exps.grid("sw").sweep)
    assert [a.direction for a in arms] == [
        "ref",
        "on",
        "on",
        "on",
        "alt",
        "off",
        "off",
        "off",
        "all",
    ]
    assert {a.combination for a in arms} == {schema.sweep_label(c) for c in combos}


@pytest.mark.parametrize(
    ("sweep", "where", "words"),
    [
        ("deltaa = [0.5]", "grids.sw.sweep.deltaa", "did you mean 'delta'"),
        ("delta = 0.5", "grids.sw.sweep.delta", "non-empty list"),
        ("delta = []", "grids.sw.sweep.delta", "non-empty list"),
        ('delta = [0.5, "x"]', "grids.sw.sweep.delta[1]", "must be a number"),
        ("delta = [0.5, 0.5]", "grids.sw.sweep.delta[1]", "duplicate value"),
        ("delta = [0.5, 2.0]", "grids.sw.sweep.delta", "must be in [0, 1]"),
        ('argmax_ties = ["random", "first"]', "grids.sw.sweep.argmax_ties", "must be one of"),
        ("eps = [0.1]", "grids.sw.sweep.eps", "set per cell"),
        ("total_samples = [200]", "grids.sw.sweep.total_samples", "also set in params"),
    ],
)
def test_bad_sweep_names_the_key(tmp_path, sweep, where, words):
    with pytest.raises(GridError) as info:
        _load(tmp_path, toml(sweep))
    msg = str(info.value)
    assert where in msg and words in msg and "\n" not in msg, msg


def test_bad_sweep_mode(tmp_path):
    with pytest.raises(GridError, match=r"grids.sw.sweep_mode: unknown sweep mode 'abl'"):
        _load(tmp_path, toml("delta = [0.5]", 'sweep_mode = "abl"'))


def test_bad_sweep_through_the_cli_is_one_line_exit_2(tmp_path):
    path = tmp_path / "e.toml"
    path.write_text(toml("delta = [0.5, 7]"))
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    res = cli.invoke(app, ["run", "--grid", "sw", "--config", str(path), "--tracking-uri", uri])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "grids.sw.sweep.delta" in lines[0], res.output
    assert not (tmp_path / "mlflow.db").exists()


def test_sweep_grid_runs_resumes_and_reports(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    sweep = 'delta = [0.5, 1.0]\nargmax_ties = ["random", "lowest"]'
    cfg = tmp_path / "e.toml"
    cfg.write_text(toml(sweep, 'sweep_mode = "ablation"'))
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    common = ["--grid", "sw", "--config", str(cfg), "--tracking-uri", uri]
    res = cli.invoke(app, ["run", *common, "--jobs", "2"])
    assert res.exit_code == 0, res.output
    assert "16 finished" in res.output  # 4 combinations x 2 curves x 2 seeds
    res = cli.invoke(app, ["run", *common])  # resume: nothing left to run
    assert res.exit_code == 0 and "0 finished, 16 already done" in res.output, res.output
    res = cli.invoke(app, ["status", *common])
    assert res.exit_code == 0 and "16 finished" in res.output and "grid complete" in res.output

    # fig2 draws one REAL eps=0.3 and one baseline curve per combination
    res = cli.invoke(app, ["report", "fig2", *common, "--out", "figs"])
    assert res.exit_code == 0, res.output
    data = pd.read_csv(tmp_path / "figs" / "fig2.csv", keep_default_na=False)
    panel_b = data[data["panel"] == "b"]
    assert panel_b.groupby("variant")["sweep"].nunique().to_dict() == {"mean": 4, "real": 4}
    assert "Model-based baseline [delta=1, argmax_ties=lowest]" in set(panel_b["label"])

    res = cli.invoke(app, ["export", "--grid", "sw", "--tracking-uri", uri, "--out", "runs.csv"])
    assert res.exit_code == 0, res.output
    df = pd.read_csv(tmp_path / "runs.csv", keep_default_na=False, dtype={"delta": str})
    assert list(df.columns)[-3:] == ["sweep", "delta", "argmax_ties"]
    assert set(df["delta"]) == {"0.5", "1"} and set(df["argmax_ties"]) == {"random", "lowest"}
    assert df.groupby("run_id")["sweep"].nunique().max() == 1

    res = cli.invoke(app, ["report", "ablation", *common, "--out", "figs", "--resamples", "200"])
    assert res.exit_code == 0, res.output
    table = pd.read_csv(tmp_path / "figs" / "ablation_sw.csv")
    assert len(table) == 7 and table["claim"].notna().all()
    assert table.loc[table["direction"] == "on", "d_base"].notna().all()
    for suffix in ("png", "provenance.json"):
        assert (tmp_path / "figs" / f"ablation_sw.{suffix}").stat().st_size > 100
    # the arm's change of the baseline is its combination's AUC minus the anchor's
    ref, on = table.iloc[0], table[table["label"] == "on: delta=1"].iloc[0]
    assert on["d_base"] == pytest.approx(on["base_auc"] - ref["base_auc"])

    # `report all` draws the ablation of every grid that sweeps
    res = cli.invoke(
        app,
        [
            "report",
            "all",
            "--tracking-uri",
            uri,
            "--config",
            str(cfg),
            "-p",
            "paper",
            "--out",
            "all",
            "--resamples",
            "1000",
        ],
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "all" / "ablation_sw.png").exists()
    assert "ablation_sw" in (tmp_path / "all" / "REPORT.md").read_text()


def test_ablation_needs_a_sweep(tmp_path):
    path = tmp_path / "e.toml"
    path.write_text(toml("delta = [0.5]").split("[grids.sw.sweep]")[0])
    (tmp_path / "mlflow.db").write_text("")
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    res = cli.invoke(
        app, ["report", "ablation", "--grid", "sw", "--config", str(path), "--tracking-uri", uri]
    )
    assert res.exit_code == 2 and "has no [sweep]" in res.output
