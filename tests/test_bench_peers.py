"""bench/peers: the peers' table arithmetic, and the robustness peer's script at a tiny size."""

import importlib.util
import json
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parent.parent


def _module(name: str):
    spec = importlib.util.spec_from_file_location(
        f"peers_{name}", ROOT / "bench" / "peers" / f"{name}.py"
    )
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def test_first_reach_is_the_first_evaluation_at_or_above_the_threshold():
    t = _module("table")
    samples = np.array([1000, 2000, 3000, 4000])
    assert t.first_reach(samples, np.array([-900, -250, -300, -100]), -250.0) == 2000
    assert t.first_reach(samples, np.array([-900, -251, -300, -260]), -250.0) == math.inf


def test_summary_by_hand():
    """Median over the seeds that reach, how many do, the last-10 mean, robustness per method."""
    t = _module("table")
    s = np.arange(1, 13) * 1000
    low, high = np.full(12, 100.0), np.full(12, 480.0)
    curves = [
        t.Curve("PPO + DR (uniform)", 0, s, np.r_[low[:3], high[3:]]),  # reaches at 4000
        t.Curve("PPO + DR (uniform)", 1, s, np.r_[low[:7], high[7:]]),  # at 8000
        t.Curve("PPO + DR (uniform)", 2, s, low),  # never
        t.Curve("REAL ε=0", 0, s, high),  # at 1000
    ]
    robust = pd.DataFrame(
        {
            "method": ["PPO + DR (uniform)"] * 2,
            "seed": [0, 1],
            "mean": [10.0, 20.0],
            "worst": [1.0, 3.0],
        }
    )
    tab = t.summary(curves, robust, 475.0).set_index("method")
    assert list(tab.index) == ["REAL ε=0", "PPO + DR (uniform)"]  # REAL first, whatever the order
    dr = tab.loc["PPO + DR (uniform)"]
    assert (dr["seeds"], dr["reached"], dr["reach_median"], dr["budget"]) == (3, 2, 6000.0, 12000)
    # the last 10 of 12 evaluations: seed 0 one low and 9 high, seed 1 five of each, seed 2 low
    finals = [(100 + 9 * 480) / 10, (5 * 100 + 5 * 480) / 10, 100.0]
    assert dr["final_mean"] == pytest.approx(np.mean(finals))
    assert (dr["sweep_mean"], dr["sweep_worst"]) == (15.0, 2.0)
    assert math.isnan(tab.loc["REAL ε=0", "sweep_mean"])
    md = t.summary_markdown(tab.reset_index(), 475.0)
    assert "6,000 (2/3)" in md and "1,000 (1/1)" in md


def test_domain_rand_script_writes_what_the_table_reads(tmp_path: Path):
    """`domain_rand.py run` at a tiny size: its files are the curves and robustness rows the
    table reads back (a field renamed on one side fails here)."""
    dr = _module("domain_rand")
    dr.main(["run", "--env", "pendulum", "--kind", "epopt", "--seeds", "3", "--iterations", "2",
             "--steps-per-iter", "400", "--warmup", "1", "--out", str(tmp_path)])  # fmt: skip
    doc = json.loads((tmp_path / "dr_pendulum_epopt_s3.json").read_text())
    assert doc["seed"] == 3 and doc["randomisation"]["epopt_eps"] == 0.1
    assert {"nominal", "mean", "worst", "cvar10", "cvar25"} <= set(doc["stats"])
    assert doc["real_samples"] == 800 and "cpu" in doc
    curves, robust = _module("table").peer_files("pendulum", tmp_path)
    assert [(c.method, c.seed, c.samples.tolist()) for c in curves] == [
        ("PPO + DR (EPOpt)", 3, [400, 800])
    ]
    assert robust.loc[0, "mean"] == doc["stats"]["mean"]


def test_curve_frame_averages_seeds_per_evaluation_and_plots():
    from matplotlib.figure import Figure

    t = _module("table")
    curves = [
        t.Curve("A", 0, np.array([10, 20, 30]), np.array([1.0, 2.0, 3.0])),
        t.Curve("A", 1, np.array([14, 24]), np.array([3.0, 4.0])),  # one evaluation fewer
    ]
    f = t.curve_frame(curves)
    assert f[["i", "samples", "mean", "n_seeds"]].values.tolist() == [
        [1, 12.0, 2.0, 2],
        [2, 22.0, 3.0, 2],
        [3, 30.0, 3.0, 1],
    ]
    assert f["std"].iloc[0] == pytest.approx(np.std([1.0, 3.0], ddof=1))
    ax = Figure().add_subplot()
    assert t.plot_curves(ax, f, 2.5) is ax and ax.get_xscale() == "log"


def test_an_mbpo_run_stopped_at_the_threshold_has_no_final_return(tmp_path: Path):
    t = _module("table")
    pd.DataFrame(
        {"env_samples": [6000, 7000], "return": [-900.0, -240.0], "seconds": [1, 2]}
    ).to_csv(tmp_path / "mbpo_pendulum_s0.csv", index=False)
    (tmp_path / "mbpo_pendulum_s0.json").write_text(json.dumps({"stopped_at_threshold": True}))
    curves, robust = t.peer_files("pendulum", tmp_path)
    assert [(c.method, c.seed, c.to_the_end) for c in curves] == [("MBPO (mbrl-lib)", 0, False)]
    row = t.summary(curves, robust, -250.0).iloc[0]
    assert row["reach_median"] == 7000 and math.isnan(row["final_mean"])
    assert "| MBPO (mbrl-lib) |" in t.summary_markdown(t.summary(curves, robust, -250.0), -250.0)
