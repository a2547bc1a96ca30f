"""The peers beside REAL and the baseline: a summary table and the robustness table.

    .venv/bin/python bench/peers/table.py --env pendulum [--profile paper] [--peers DIR]

Reads REAL eps=0's and the baseline's runs of grid ``--env`` at ``--profile`` from the store
(``--tracking-uri``, else $MLFLOW_TRACKING_URI: import docs/runs/paper first) and the peers'
per-seed files under ``--peers`` (default bench/out/peers): the domain-randomisation peer's
``dr_<env>_<kind>_s<seed>.csv/.json`` (bench/peers/domain_rand.py) and, where they exist,
MBPO's ``mbpo_<env>_s<seed>.csv`` (bench/peers/mbpo.py). Writes to ``--dest`` (default
docs/figures/peers):

- ``peers_<env>.md/.csv``: per method, what it may see, its real-sample budget, the real
  samples to the first nominal evaluation at or above the threshold (CartPole 475, gymnasium's
  reward_threshold; Pendulum -250, the pre-registered PPO test's reach), median over the seeds
  that reach it, with how many do; the final return (mean of the last 10 evaluations, mean ±
  std over seeds; none for a run stopped at the threshold, MBPO's ``--stop-at``); and the
  robustness sweep's mean and worst case where the method's policy was evaluated on it.
- ``peers_<env>.png/.pdf`` and ``peers_<env>_curves.csv``: nominal return against real samples
  (log scale), mean and std band over seeds per method (`curve_frame`, `plot_curves`).
- ``robust_<env>.md/.csv``: `realctl robustness`'s table (`realctl.report.robustness.table`)
  of REAL eps=0 and the baseline with the peer's rows added, every row from the same evaluator.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path[:0] = [str(ROOT)]

THRESHOLDS = {"cartpole": 475.0, "pendulum": -250.0}
FINAL_WINDOW = 10
SEES = {
    "REAL ε=0": "real samples; no simulator parameters",
    "Model-based baseline": "real samples; no simulator parameters",
    "PPO + DR (uniform)": "the simulator, setting its parameters",
    "PPO + DR (EPOpt)": "the simulator, setting its parameters",
    "MBPO (mbrl-lib)": "real samples; no simulator parameters",
}


def first_reach(samples: np.ndarray, returns: np.ndarray, threshold: float) -> float:
    """Real samples at the first evaluation with return >= threshold; inf if none."""
    hit = np.flatnonzero(np.asarray(returns) >= threshold)
    return float(np.asarray(samples)[hit[0]]) if len(hit) else math.inf


@dataclasses.dataclass
class Curve:
    """One seed of one method: real samples and nominal return per evaluation."""

    method: str
    seed: int
    samples: np.ndarray
    returns: np.ndarray
    to_the_end: bool = True  # False: stopped at the threshold, so no final return


def summary(curves: list[Curve], robust: pd.DataFrame, threshold: float) -> pd.DataFrame:
    """One row per method (REAL, the baseline, the peers: `SEES` order) from its seeds' curves
    and, where present, its per-seed robustness statistics (``robust``: method, seed, mean,
    worst)."""
    rows = []
    known = list(SEES)  # REAL, the baseline, then the peers; any other method after them
    methods = sorted(
        dict.fromkeys(c.method for c in curves),
        key=lambda m: (m not in known, known.index(m) if m in known else 0),
    )
    for method in methods:
        cs = [c for c in curves if c.method == method]
        reach = np.array([first_reach(c.samples, c.returns, threshold) for c in cs])
        hit = reach[np.isfinite(reach)]
        final = np.array([np.mean(c.returns[-FINAL_WINDOW:]) for c in cs if c.to_the_end])
        rob = robust[robust["method"] == method] if not robust.empty else robust
        rows.append(
            {
                "method": method,
                "sees": SEES.get(method, ""),
                "seeds": len(cs),
                "budget": int(max(c.samples[-1] for c in cs)),
                "reach_median": float(np.median(hit)) if len(hit) else math.inf,
                "reached": int(len(hit)),
                "final_mean": float(final.mean()) if len(final) else math.nan,
                "final_sd": float(final.std(ddof=1)) if len(final) > 1 else math.nan,
                "sweep_mean": float(rob["mean"].mean()) if len(rob) else math.nan,
                "sweep_worst": float(rob["worst"].mean()) if len(rob) else math.nan,
            }
        )
    return pd.DataFrame(rows)


def curve_frame(curves: list[Curve]) -> pd.DataFrame:
    """Per method and evaluation index: mean real samples, mean and std of the return over
    the seeds that have that evaluation (columns method, i, samples, mean, std, n_seeds)."""
    rows = []
    for method in dict.fromkeys(c.method for c in curves):
        cs = [c for c in curves if c.method == method]
        for i in range(max(len(c.returns) for c in cs)):
            have = [c for c in cs if i < len(c.returns)]
            r = np.array([c.returns[i] for c in have], dtype=float)
            rows.append(
                {
                    "method": method,
                    "i": i + 1,
                    "samples": float(np.mean([c.samples[i] for c in have])),
                    "mean": float(r.mean()),
                    "std": float(r.std(ddof=1)) if len(r) > 1 else 0.0,
                    "n_seeds": len(r),
                }
            )
    return pd.DataFrame(rows)


def plot_curves(ax, frame: pd.DataFrame, threshold: float, title: str = ""):
    """Return against real samples per method of `curve_frame`, the threshold dashed; -> ax."""
    from realctl.report.plots import label_ax, style_ax

    for method, g in frame.groupby("method", sort=False):
        (line,) = ax.plot(g["samples"], g["mean"], label=method, linewidth=1.4)
        ax.fill_between(
            g["samples"], g["mean"] - g["std"], g["mean"] + g["std"], alpha=0.15,
            color=line.get_color(), linewidth=0,
        )  # fmt: skip
    ax.axhline(threshold, color="0.4", linestyle="--", linewidth=0.8)
    ax.set_xscale("log")
    style_ax(ax)
    return label_ax(ax, xlabel="real samples", ylabel="return (nominal physics)", title=title)


def _num(x: float, digits: int = 4) -> str:
    return "–" if not math.isfinite(x) else f"{x:.{digits}g}"


def summary_markdown(tab: pd.DataFrame, threshold: float) -> str:
    head = (
        f"| method | sees | seeds | real samples | samples to {threshold:g} (median, reached)"
        " | final return | mean over sweep | worst case |"
    )
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for r in tab.to_dict("records"):
        reach = (
            f"never (0/{r['seeds']})"
            if not r["reached"]
            else f"{r['reach_median']:,.0f} ({r['reached']}/{r['seeds']})"
        )
        final = _num(r["final_mean"]) + (
            "" if math.isnan(r["final_sd"]) else f" ± {r['final_sd']:.2g}"
        )
        lines.append(
            f"| {r['method']} | {r['sees']} | {r['seeds']} | {r['budget']:,} | {reach} | {final}"
            f" | {_num(r['sweep_mean'])} | {_num(r['sweep_worst'])} |"
        )
    return "\n".join(lines)


def peer_files(env: str, peers: Path) -> tuple[list[Curve], pd.DataFrame]:
    """The peers' curves and per-seed robustness rows (method, seed, stats...)."""
    curves, robust = [], []
    for path in sorted(peers.glob(f"dr_{env}_*_s*.json")):
        doc = json.loads(path.read_text())
        c = pd.read_csv(path.with_suffix(".csv"))
        curves.append(
            Curve(doc["label"], doc["seed"], c["env_samples"].to_numpy(), c["return"].to_numpy())
        )
        robust.append({"method": doc["label"], "seed": doc["seed"], **doc["stats"]})
    for path in sorted(peers.glob(f"mbpo_{env}_s*.csv")):
        c = pd.read_csv(path)
        seed = int(path.stem.rsplit("_s", 1)[1])
        meta = path.with_suffix(".json")
        stopped = meta.exists() and json.loads(meta.read_text()).get("stopped_at_threshold")
        curves.append(
            Curve(
                "MBPO (mbrl-lib)",
                seed,
                c["env_samples"].to_numpy(),
                c["return"].to_numpy(),
                to_the_end=not stopped,
            )
        )
    return curves, pd.DataFrame(robust)


def store_curves(uri: str, env: str, profile: str) -> list[Curve]:
    """REAL eps=0's and the baseline's FINISHED runs of grid ``env`` at ``profile``."""
    from realctl.report.collect import collect_finished
    from realctl.report.plots import curve_label

    df = collect_finished(uri, env, profile, ["eval/return", "env/samples"])
    df = df[(df["variant"] == "mean") | np.isclose(df["eps"].fillna(-1.0), 0.0)]
    idx = ["variant", "eps", "seed", "run_id", "step"]
    wide = df.pivot(index=idx, columns="metric", values="value").reset_index()  # fmt: skip
    out = []
    for (variant, eps, seed, _run), g in wide.groupby(
        ["variant", "eps", "seed", "run_id"], dropna=False, sort=True
    ):
        g = g.sort_values("step")
        label = curve_label(variant, None if pd.isna(eps) else float(eps))
        out.append(
            Curve(label, int(seed), g["env/samples"].to_numpy(), g["eval/return"].to_numpy())
        )
    order = {"REAL ε=0": 0, "Model-based baseline": 1}
    return sorted(out, key=lambda c: (order.get(c.method, 2), c.seed))


def robustness_rows(uri: str, env: str, profile: str, exps, peers: pd.DataFrame):
    """`realctl.report.robustness.table` of REAL eps=0, the baseline and the peers."""
    from realctl.report import robustness as rr
    from realctl.robustness import load_results

    res = load_results(uri, env, profile, exps.robustness(env, profile))
    if res.empty:
        raise SystemExit(
            f"no robustness results for {env}/{profile} in the store: "
            f"run `realctl robustness --grid {env} --profile {profile}` first"
        )
    ours = res.runs[(res.runs["variant"] == "mean") | np.isclose(res.runs["eps"], 0.0)]
    theirs = peers.rename(columns={"method": "variant"}).assign(
        eps=np.nan, run_id=peers.get("method")
    )
    n_points = int(ours["n_points"].max())
    theirs["n_points"] = n_points
    both = dataclasses.replace(res, runs=pd.concat([ours, theirs], ignore_index=True))
    tab = rr.table(both)
    return tab, rr.markdown_table(tab), res


def main(argv: list[str] | None = None) -> None:
    from realctl.cli.common import resolve_tracking_uri
    from realctl.grid import load

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", choices=sorted(THRESHOLDS), required=True)
    ap.add_argument("--profile", default="paper")
    ap.add_argument("--config", type=Path, help="experiments.toml (default: realctl's)")
    ap.add_argument(
        "--tracking-uri", help="default: $MLFLOW_TRACKING_URI, else sqlite:///mlflow.db"
    )
    ap.add_argument("--peers", type=Path, default=ROOT / "bench" / "out" / "peers")
    ap.add_argument("--dest", type=Path, default=ROOT / "docs" / "figures" / "peers")
    args = ap.parse_args(argv)
    from realctl.report.collect import ReportError, check_store

    uri = resolve_tracking_uri(args.tracking_uri)
    try:
        check_store(uri)  # reading never creates a store
    except ReportError as err:
        raise SystemExit(f"bench/peers/table.py: {err}") from None
    exps = load(args.config)
    curves, peer_robust = peer_files(args.env, args.peers)
    if not curves:
        raise SystemExit(f"no peer results for {args.env} under {args.peers}")
    rob_tab, rob_md, res = robustness_rows(uri, args.env, args.profile, exps, peer_robust)
    ours = res.runs[(res.runs["variant"] == "mean") | np.isclose(res.runs["eps"], 0.0)]
    from realctl.report.plots import curve_label

    our_robust = pd.DataFrame(
        {
            "method": [
                curve_label(v, None if pd.isna(e) else e)
                for v, e in zip(ours["variant"], ours["eps"], strict=True)
            ],
            "seed": ours["seed"].to_numpy(),
            "mean": ours["mean"].to_numpy(),
            "worst": ours["worst"].to_numpy(),
        }
    )
    threshold = THRESHOLDS[args.env]
    every = store_curves(uri, args.env, args.profile) + curves
    tab = summary(
        every,
        pd.concat([our_robust, peer_robust], ignore_index=True),
        threshold,
    )
    args.dest.mkdir(parents=True, exist_ok=True)
    tab.to_csv(args.dest / f"peers_{args.env}.csv", index=False)
    md = summary_markdown(tab, threshold)
    (args.dest / f"peers_{args.env}.md").write_text(md + "\n")
    frame = curve_frame(every)
    frame.to_csv(args.dest / f"peers_{args.env}_curves.csv", index=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.0), layout="constrained")
    from realctl.report.figures import ENV_TITLES

    title = f"{ENV_TITLES.get(args.env, args.env)}: REAL beside its peers"
    plot_curves(fig.add_subplot(), frame, threshold, title)
    for ext in ("png", "pdf"):
        fig.savefig(args.dest / f"peers_{args.env}.{ext}", dpi=150)
    rob_tab.to_csv(args.dest / f"robust_{args.env}.csv", index=False)
    (args.dest / f"robust_{args.env}.md").write_text(rob_md + "\n")
    print(md, "", rob_md, sep="\n")


if __name__ == "__main__":
    main()
