"""The thesis's figures, one function each: (Figure, the exact plotted numbers, a warning).

Each function is pure: it takes a tidy frame from `realctl.report.collect.collect` (or a
snapshot dict for fig3) and builds a ``matplotlib.figure.Figure`` without pyplot, so no global
backend state is touched; the CLI saves it. The returned ``data`` frame holds exactly the
numbers drawn, so the CSV next to the image can be checked against the store.

Curve CSV layout (fig2, cosine, fig4, fig5): ``panel, variant, eps, label, step, mean, lo, hi,
n_seeds, sweep``; a curve drawn in both panels appears once per panel. In a grid with a
[sweep] each requested (variant, eps) is drawn once per combination (``sweep`` its label, ""
without one). ``lo``/``hi`` are the band clipped to the metric's possible range (`BOUNDS`), as
drawn; each figure refuses runs of another env than its own (`FIGURE_ENV`, `WrongEnvError`).
fig3 CSV layout: ``panel, label, member, s_next, value`` (panel "a": p(s'|s,a) per member and
"true", member -1 for the true dynamics; panel "b": the adversary's Q per member, s_next -1).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from typing import NamedTuple

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from real import env_registry
from realctl.report.collect import (
    Curve,
    NoRunsError,
    ReportError,
    curves_in,
    expand_curves,
    missing_seeds_in,
    select_curve,
)
from realctl.report.plots import (
    Bounds,
    aggregate,
    curve_color,
    curve_label,
    plot_adversary_q,
    plot_curves,
    plot_transition_probs,
    style_ax,
)
from realctl.report.registry import (  # noqa: F401 (re-exported)
    ADVERSARY_METRICS,
    CHOICES,
    COSINE,
    DISAGREEMENT,
    FIG3,
    FIGURES,
    METRIC_BOUNDS,
    PICKS_WORST,
    PICKS_WORST_RANDOM,
    PICKS_WORST_SAMPLED,
    RETURN,
    SAMPLES,
    SIGNAL_SHARE,
    SUMMARY_WINDOW,
    WORST_PERSISTENCE,
)

PAPER_EPS = (0.0, 0.3, 0.6, 0.9)
BASELINE: Curve = ("mean", None)
LEVERAGE = "adversary/leverage"  # derived per (run, step): picks_worst - picks_worst_random
ADVERSARY_COLUMNS = (
    "panel",
    "variant",
    "eps",
    "label",
    "metric",
    "step",
    "mean",
    "lo",
    "hi",
    "n_seeds",
    "x",
    "window",
)
# The summary rows of the adversary figure (panel "summary"): per REAL instance and window, the
# seed mean (lo/hi: the seeds' min and max) of each of these, each run averaged over the window.
SUMMARY_METRICS = {
    "greedy": PICKS_WORST,
    "sampled": PICKS_WORST_SAMPLED,
    "random": PICKS_WORST_RANDOM,
    "persistence": WORST_PERSISTENCE,
}
CURVE_COLUMNS = (
    "panel",
    "variant",
    "eps",
    "label",
    "step",
    "mean",
    "lo",
    "hi",
    "n_seeds",
    "sweep",
)
FIG3_COLUMNS = ("panel", "label", "member", "s_next", "value")
FROZENLAKE_DOWN = 1  # gymnasium FrozenLake actions: 0 Left, 1 Down, 2 Right, 3 Up


# The possible range of each figure's metric, per env: bands are clipped to it (a success rate's
# mean - std can fall below 0). A return's is the env registry's, another metric's the report
# registry's (`METRIC_BOUNDS`: cosine similarity in [0, 1]) for every env.
BOUNDS: dict[tuple[str, str], Bounds] = {
    **{(name, RETURN): env.return_bounds for name, env in env_registry.ENVS.items()},
    **{(name, m): b for name in env_registry.ENVS for m, b in METRIC_BOUNDS.items()},
}


# The env whose runs each figure draws (a figure refuses a grid of another env).
# The env each figure draws: the curve figures' from their registry entries, and fig3's.
FIGURE_ENV = {
    **{name: spec.env for name, spec in FIGURES.items() if spec.env is not None},
    FIG3.name: FIG3.env,
}


class WrongEnvError(ReportError):
    """The runs are of another env than the figure draws (fig4 of a FrozenLake grid)."""


# How titles name an env (a runs' tag holds the registry name or the gymnasium id).
ENV_TITLES = {name: env.title for name, env in env_registry.ENVS.items()}


def _x_label(env: str) -> str:
    """What a curve's step counts for runs of ``env`` (iterations for an unknown one)."""
    return env_registry.ENVS[env].x_label if env in env_registry.ENVS else "iteration"


def env_family(env: str) -> str:
    """The registry name for a runs' env tag: ``frozenlake`` for ``frozenlake`` and
    ``FrozenLake-v1`` alike."""
    return re.sub(r"-v\d+$", "", str(env)).lower()


def check_env(name: str, env: str, envs: Iterable[str], grid: str | None = None) -> None:
    """Raise `WrongEnvError` (one line) unless every run's env in ``envs`` is ``env``."""
    found = sorted({env_family(e) for e in envs if isinstance(e, str) and e} - {env})
    if found:
        where = f"grid {grid!r}" if grid else "the runs"
        raise WrongEnvError(
            f"{name} draws {env} runs, but {where} holds {', '.join(found)} runs "
            f"(pass --grid with a {env} grid)"
        )


def _envs(df: pd.DataFrame) -> Sequence[str]:
    # A hand-made frame without the env column (the library's own use) is not checked.
    return df["env"].unique() if "env" in df.columns else ()


def _band_note(band: str, bounds: Bounds | None) -> str:
    """ "band: std, clipped to <= 0" style: only the finite side(s) of the metric's range."""
    if bounds is None or bounds == (None, None):
        return f"band: {band}"
    lo, hi = bounds
    if lo is None:
        return f"band: {band}, clipped to ≤ {hi:g}"
    if hi is None:
        return f"band: {band}, clipped to ≥ {lo:g}"
    return f"band: {band}, clipped to [{lo:g}, {hi:g}]"


class FigureResult(NamedTuple):
    figure: Figure
    data: pd.DataFrame
    warning: str | None


def _real(eps_values: Sequence[float]) -> list[Curve]:
    return [("real", float(e)) for e in eps_values]


def seed_warning(
    df: pd.DataFrame, metric: str, curves: Sequence[Curve], expected_seeds: Sequence[int] | None
) -> str | None:
    """One line naming, per curve, the expected seeds with no ``metric`` points in ``df``.

    ``expected_seeds`` None means every seed seen anywhere in ``df``. None when complete.
    """
    sub = df[df["metric"] == metric]
    expected = sorted(set(df["seed"].astype(int))) if expected_seeds is None else expected_seeds
    if not len(expected):
        return None
    missing = missing_seeds_in(sub, expected, curves)
    if not missing:
        return None
    parts = [f"{curve_label(*c)}: {', '.join(map(str, s))}" for c, s in missing.items()]
    return "missing seeds: " + "; ".join(parts)


def _require(df: pd.DataFrame, metric: str, curves: Sequence[Curve]) -> None:
    sub = df[df["metric"] == metric]
    if not any(select_curve(sub, c).any() for c in curves):
        raise NoRunsError(f"no runs with metric {metric!r} for the curves of this figure")


def _two_panel(
    df: pd.DataFrame,
    metric: str,
    *,
    eps_values: Sequence[float],
    compare_eps: float,
    band: str,
    expected_seeds: Sequence[int] | None,
    xlabel: str,
    ylabel: str,
    suptitle: str,
    name: str,
    env: str,
) -> FigureResult:
    """(a) REAL at every eps; (b) REAL at ``compare_eps`` vs the mean baseline.

    Refuses (`WrongEnvError`) runs of another env than ``env``; bands are clipped to
    ``BOUNDS[(env, metric)]``. In a swept grid each curve is drawn per combination.
    """
    check_env(name, env, _envs(df))
    bounds = BOUNDS.get((env, metric))
    curves_a = expand_curves(df, _real(eps_values))
    curves_b = expand_curves(df, [("real", float(compare_eps)), BASELINE])
    _require(df, metric, curves_a + curves_b)
    agg_a = aggregate(df, metric, band, curves=curves_a, bounds=bounds)
    agg_b = aggregate(df, metric, band, curves=curves_b, bounds=bounds)
    fig = Figure(figsize=(10, 4), layout="constrained")
    ax_a, ax_b = fig.subplots(1, 2, sharey=True)
    integer_x = xlabel == "iteration"
    plot_curves(
        ax_a, agg_a, xlabel=xlabel, ylabel=ylabel, title="(a) REAL instances", integer_x=integer_x
    )
    plot_curves(
        ax_b,
        agg_b,
        xlabel=xlabel,
        title=f"(b) {curve_label('real', compare_eps)} vs baseline",
        integer_x=integer_x,
    )
    profiles = sorted({str(p) for p in df["profile"].dropna().unique()}) if "profile" in df else []
    where = f", profile {', '.join(profiles)}" if profiles else ""
    fig.suptitle(f"{suptitle}{where} ({_band_note(band, bounds)}; n = seeds per curve)")
    data = pd.concat([agg_a.assign(panel="a"), agg_b.assign(panel="b")], ignore_index=True)
    all_curves = list(dict.fromkeys(curves_a + curves_b))
    return FigureResult(
        fig, data[list(CURVE_COLUMNS)], seed_warning(df, metric, all_curves, expected_seeds)
    )


def fig2(
    df: pd.DataFrame,
    *,
    band: str = "std",
    expected_seeds: Sequence[int] | None = None,
    eps_values: Sequence[float] = PAPER_EPS,
    compare_eps: float = 0.3,
) -> FigureResult:
    """FrozenLake success rate (eval/return) vs real env samples.

    ``df``: tidy frame of the frozenlake grid (step = real samples). Panel a: REAL at each of
    ``eps_values``; panel b: REAL ε=``compare_eps`` vs the model-based baseline.
    """
    return _two_panel(
        df,
        RETURN,
        eps_values=eps_values,
        compare_eps=compare_eps,
        band=band,
        expected_seeds=expected_seeds,
        xlabel="real env samples",
        ylabel="success rate (eval/return)",
        suptitle="FrozenLake",
        name="fig2",
        env=FIGURES["fig2"].env,
    )


def by_samples(df: pd.DataFrame, metric: str) -> pd.DataFrame:
    """The rows of ``metric`` with ``step`` replaced by the run's real env samples at that step
    (its `SAMPLES` point), so runs of any samples_per_iter share one x axis. Steps without a
    `SAMPLES` point are dropped; raises `NoRunsError` if no run logged `SAMPLES`."""
    samples = df.loc[df["metric"] == SAMPLES, ["run_id", "step", "value"]]
    if samples.empty:
        raise NoRunsError(f"no runs with metric {SAMPLES!r} (the x axis of real samples)")
    rows = df[df["metric"] == metric].merge(
        samples.rename(columns={"value": "_samples"}), on=["run_id", "step"]
    )
    rows["step"] = rows.pop("_samples").round().astype("int64")
    return rows


def continuous_returns(
    df: pd.DataFrame,
    *,
    env: str,
    band: str = "std",
    expected_seeds: Sequence[int] | None = None,
    eps_values: Sequence[float] = PAPER_EPS,
    compare_eps: float = 0.0,
) -> FigureResult:
    """A continuous env's eval/return vs real env samples: (a) REAL at each eps, (b) REAL
    ε=``compare_eps`` vs the baseline. ``df`` needs `RETURN` and `SAMPLES` rows; the figure
    is named after the env (the MuJoCo tasks' curve figures)."""
    check_env(env, env, _envs(df))
    return _two_panel(
        by_samples(df, RETURN),
        RETURN,
        eps_values=eps_values,
        compare_eps=compare_eps,
        band=band,
        expected_seeds=expected_seeds,
        xlabel="real env samples",
        ylabel="average return",
        suptitle=ENV_TITLES.get(env, env),
        name=env,
        env=env,
    )


def inverted_pendulum(df: pd.DataFrame, **kw) -> FigureResult:
    """InvertedPendulum-v5 return vs real samples (`continuous_returns`)."""
    return continuous_returns(df, env="inverted_pendulum", **kw)


def inverted_double_pendulum(df: pd.DataFrame, **kw) -> FigureResult:
    """InvertedDoublePendulum-v5 return vs real samples (`continuous_returns`)."""
    return continuous_returns(df, env="inverted_double_pendulum", **kw)


def fig4(
    df: pd.DataFrame,
    *,
    band: str = "std",
    expected_seeds: Sequence[int] | None = None,
    eps_values: Sequence[float] = PAPER_EPS,
    compare_eps: float = 0.0,
) -> FigureResult:
    """CartPole eval/return vs iteration: (a) REAL at each eps, (b) ε=0 vs baseline."""
    return _two_panel(
        df,
        RETURN,
        eps_values=eps_values,
        compare_eps=compare_eps,
        band=band,
        expected_seeds=expected_seeds,
        xlabel="iteration",
        ylabel="average return",
        suptitle="CartPole",
        name="fig4",
        env="cartpole",
    )


def fig5(
    df: pd.DataFrame,
    *,
    band: str = "std",
    expected_seeds: Sequence[int] | None = None,
    eps_values: Sequence[float] = PAPER_EPS,
    compare_eps: float = 0.0,
) -> FigureResult:
    """Pendulum eval/return vs iteration: (a) REAL at each eps, (b) ε=0 vs baseline."""
    return _two_panel(
        df,
        RETURN,
        eps_values=eps_values,
        compare_eps=compare_eps,
        band=band,
        expected_seeds=expected_seeds,
        xlabel="iteration",
        ylabel="average return",
        suptitle="Pendulum",
        name="fig5",
        env="pendulum",
    )


def cosine(
    df: pd.DataFrame,
    *,
    band: str = "std",
    expected_seeds: Sequence[int] | None = None,
    eps_values: Sequence[float] | None = None,
) -> FigureResult:
    """FrozenLake: average cosine similarity of the models to the true p(.|s,a) vs samples.

    One curve per REAL eps (default: every eps present in ``df``; ``eps_values`` forces a list,
    so an absent instance is reported missing) and the baseline.
    """
    check_env("cosine", FIGURES["cosine"].env, _envs(df))
    bounds = METRIC_BOUNDS[COSINE]
    sub = df[df["metric"] == COSINE]
    if eps_values is None:
        curves = [c for c in curves_in(sub) if c[0] != BASELINE[0]]
    else:
        curves = expand_curves(sub, _real(eps_values))
    curves += expand_curves(sub, [BASELINE])
    _require(df, COSINE, curves)
    agg = aggregate(df, COSINE, band, curves=curves, bounds=bounds)
    fig = Figure(figsize=(6, 4), layout="constrained")
    ax = fig.subplots()
    plot_curves(
        ax,
        agg,
        xlabel="real env samples",
        ylabel="cosine similarity to true model",
        title=f"FrozenLake: model accuracy ({_band_note(band, bounds)})",
    )
    data = agg.assign(panel="a")[list(CURVE_COLUMNS)]
    return FigureResult(fig, data, seed_warning(df, COSINE, curves, expected_seeds))


def fig3(
    snapshot: dict[str, np.ndarray],
    *,
    state: int = 7,
    action: int = FROZENLAKE_DOWN,
    title: str | None = None,
) -> FigureResult:
    """FrozenLake snapshot at one (s, a): members' and true p(s'|s,a); adversary Q per member.

    ``snapshot``: arrays of a FrozenLake npz (`realctl.report.collect.load_snapshot`):
    ``model_probs`` (N, 16, 4, 16), ``true_probs`` (16, 4, 16), ``q_adv`` (16, 4, N) and
    ``samples``. Defaults follow the thesis: s=7, a=Down. ``title`` names the run in the
    figure's heading (e.g. "REAL ε=0, seed 0").
    """
    try:
        members = np.asarray(snapshot["model_probs"], dtype=float)[:, state, action, :]  # (N, S')
        true = np.asarray(snapshot["true_probs"], dtype=float)[state, action, :]  # (S',)
        q = np.asarray(snapshot["q_adv"], dtype=float)[state, action, :]  # (N,)
    except KeyError as exc:
        raise NoRunsError(f"snapshot lacks array {exc.args[0]!r}") from exc
    n, n_next = members.shape
    if q.shape != (n,):
        raise NoRunsError(f"q_adv has {q.shape[0]} members but model_probs has {n}")
    labels = [f"model {i}" for i in range(n)]
    action_name = {0: "Left", 1: "Down", 2: "Right", 3: "Up"}.get(action, str(action))
    fig = Figure(figsize=(10, 4), layout="constrained")
    ax_a, ax_b = fig.subplots(1, 2, width_ratios=[2.2, 1])
    plot_transition_probs(
        ax_a, members, true, member_labels=labels, title=f"(a) p(s' | s={state}, a={action_name})"
    )
    plot_adversary_q(
        ax_b, q, member_labels=labels, title=f"(b) adversary Q({state}, {action_name}, ·)"
    )
    samples = snapshot.get("samples")
    head = "FrozenLake"
    if samples is not None and np.size(samples) == 1:
        head += f" after {int(np.asarray(samples).item())} samples"
    if title:
        head += f" ({title})"
    fig.suptitle(head)
    s_next = np.arange(n_next)
    rows = [
        pd.DataFrame(
            {"panel": "a", "label": labels[i], "member": i, "s_next": s_next, "value": members[i]}
        )
        for i in range(n)
    ]
    rows.append(
        pd.DataFrame({"panel": "a", "label": "true", "member": -1, "s_next": s_next, "value": true})
    )
    rows.append(
        pd.DataFrame(
            {"panel": "b", "label": labels, "member": np.arange(n), "s_next": -1, "value": q}
        )
    )
    data = pd.concat(rows, ignore_index=True)[list(FIG3_COLUMNS)]
    return FigureResult(fig, data, None)


def _leverage(df: pd.DataFrame) -> pd.DataFrame:
    """Tidy rows of LEVERAGE = picks_worst - picks_worst_random per (run, step)."""
    keys = ["grid", "profile", "env", "variant", "eps", "seed", "step", "run_id", "status"]
    worst = df[df["metric"] == PICKS_WORST]
    rand = df[df["metric"] == PICKS_WORST_RANDOM][["run_id", "step", "value"]]
    both = worst.merge(rand, on=["run_id", "step"], suffixes=("", "_random"))
    out = both[keys].copy()
    out["metric"] = LEVERAGE
    out["value"] = both["value"] - both["value_random"]
    return out


def adversary(
    df: pd.DataFrame,
    *,
    band: str = "std",
    expected_seeds: Sequence[int] | None = None,
    title: str | None = None,
) -> FigureResult:
    """What the adversary does, per instance, over training (real/diagnostics.py).

    ``df``: tidy frame with ``model/disagreement``, ``adversary/picks_worst`` and
    ``adversary/picks_worst_random`` (any grid). Panel a: how often the adversary's greedy pick
    is the member worst for the main player (solid), and a random pick's rate (dashed), per
    REAL instance; panel b: the members' disagreement per instance, the baseline included;
    panel c: leverage (picks_worst - random) against disagreement, one point per (instance,
    step), seed means; the legend gives Pearson's r over the (run, step) points. Panel d, where
    runs logged ``adversary/signal_share`` (continuous REAL): how far the pick can move the
    adversary's own training signal, per REAL instance.

    CSV layout `ADVERSARY_COLUMNS`: ``panel, variant, eps, label, metric, step, mean, lo, hi,
    n_seeds, x``; x is the mean disagreement at that step in panel c, empty elsewhere.
    """
    if not (df["metric"] == DISAGREEMENT).any():
        raise NoRunsError(f"no runs with metric {DISAGREEMENT!r} (made before it existed?)")
    disagree_curves = curves_in(df[df["metric"] == DISAGREEMENT])
    adv_curves = [c for c in curves_in(df[df["metric"] == PICKS_WORST]) if c != BASELINE]
    env = str(df["env"].iloc[0]) if len(df) else ""
    xlabel = _x_label(env)
    share = df[df["metric"] == SIGNAL_SHARE]
    n_panels = 4 if len(share) else 3
    fig = Figure(figsize=(5 * n_panels, 4.2), layout="constrained")
    ax_a, ax_b, ax_c, *ax_d = fig.subplots(1, n_panels)
    parts = []

    agg_w = aggregate(df, PICKS_WORST, band, curves=adv_curves)
    agg_r = aggregate(df, PICKS_WORST_RANDOM, band, curves=adv_curves)
    plot_curves(ax_a, agg_w, xlabel=xlabel, ylabel="fraction of (s, a)", legend=False)
    _mean_lines(ax_a, agg_r, linestyle="--", linewidth=1.0)
    agg_s = aggregate(df, PICKS_WORST_SAMPLED, band, curves=adv_curves)
    _mean_lines(ax_a, agg_s, linestyle=":", linewidth=1.2)
    if not agg_s.empty:
        ax_a.plot([], [], color="0.4", linestyle=":", linewidth=1.2, label="members used (dotted)")
        parts += [agg_s.assign(panel="a", metric=PICKS_WORST_SAMPLED)]
    ax_a.plot([], [], color="0.4", linestyle="--", linewidth=1.0, label="random pick (dashed)")
    if not agg_w.empty:
        ax_a.legend(frameon=False, fontsize="small")
    ax_a.set_title("(a) adversary picks the worst member")
    parts += [agg_w.assign(panel="a", metric=PICKS_WORST)]
    parts += [agg_r.assign(panel="a", metric=PICKS_WORST_RANDOM)]

    agg_d = aggregate(df, DISAGREEMENT, band, curves=disagree_curves)
    unit = "JSD, bits" if env_registry.is_tabular(env) else "std over members / target std"
    plot_curves(ax_b, agg_d, xlabel=xlabel, ylabel=f"disagreement ({unit})", title="(b) members")
    parts.append(agg_d.assign(panel="b", metric=DISAGREEMENT))

    lev = _leverage(df)
    agg_l = aggregate(lev, LEVERAGE, band, curves=adv_curves)
    means_d = agg_d.set_index(["label", "step"])["mean"]
    keys = zip(agg_l["label"], agg_l["step"], strict=True)
    agg_l["x"] = [means_d.get(key, np.nan) for key in keys]
    per_point = lev.merge(
        df[df["metric"] == DISAGREEMENT][["run_id", "step", "value"]],
        on=["run_id", "step"],
        suffixes=("", "_d"),
    )
    for curve in adv_curves:
        rows = agg_l[select_curve(agg_l, curve)]
        pts = per_point[select_curve(per_point, curve)]
        r = (
            float(np.corrcoef(pts["value_d"], pts["value"])[0, 1])
            if len(pts) > 2 and pts["value"].std() > 0 and pts["value_d"].std() > 0
            else float("nan")
        )
        ax_c.scatter(
            rows["x"],
            rows["mean"],
            s=12,
            color=curve_color(*curve),
            label=f"{curve_label(*curve)} (r={r:.2f})",
        )
    ax_c.axhline(0, color="0.5", linewidth=0.6)
    off = _clip_outliers(ax_c, agg_l["mean"].to_numpy(dtype=float))
    if off:
        ax_c.annotate(
            f"{off} point{'s' if off > 1 else ''} off the axis",
            xy=(0.99, 0.01),
            xycoords="axes fraction",
            ha="right",
            va="bottom",
            fontsize="x-small",
            color="0.4",
        )
    ax_c.set_xlabel(f"disagreement ({unit})")
    ax_c.set_ylabel("worst-member rate − random rate")
    ax_c.set_title("(c) greedy − random rate vs disagreement")
    if adv_curves:
        ax_c.legend(frameon=False, fontsize="small")
    style_ax(ax_c)
    parts.append(agg_l.assign(panel="c", metric=LEVERAGE))
    if ax_d:
        agg_s = aggregate(share, SIGNAL_SHARE, band, curves=adv_curves)
        plot_curves(
            ax_d[0],
            agg_s,
            xlabel=xlabel,
            ylabel="pick's reach in signal stds",
            title="(d) what the pick can move",
        )
        parts.append(agg_s.assign(panel="d", metric=SIGNAL_SHARE))
    name = title or ENV_TITLES.get(env_family(env), env or "all envs")
    fig.suptitle(f"{name}: what the adversary does (band: {band})")
    parts.append(adversary_summary(df))
    data = pd.concat([p for p in parts if not p.empty], ignore_index=True)
    data = data.reindex(columns=list(ADVERSARY_COLUMNS))
    warn = seed_warning(df, DISAGREEMENT, disagree_curves, expected_seeds)
    return FigureResult(fig, data, warn)


def _clip_outliers(ax, y: np.ndarray, keep: float = 0.98) -> int:
    """Fit ``ax``'s y range to the central ``keep`` share of ``y`` (padded by its spread) when a
    few far points would otherwise stretch it; returns how many points fall outside (0: the
    range is left alone)."""
    y = y[np.isfinite(y)]
    if len(y) < 20:
        return 0
    lo, hi = np.quantile(y, [(1 - keep) / 2, (1 + keep) / 2])
    pad = 0.25 * (hi - lo) if hi > lo else 0.05
    lo, hi = lo - pad, hi + pad
    outside = int(((y < lo) | (y > hi)).sum())
    if outside:
        ax.set_ylim(lo, hi)
    return outside


def _mean_lines(ax, agg: pd.DataFrame, **style) -> None:
    """Each curve's mean of `agg` on ``ax`` in its instance's colour, no band (``style``:
    matplotlib line keywords)."""
    for _, rows in agg.groupby("label", sort=False):
        first = rows.iloc[0]
        eps = None if pd.isna(first["eps"]) else float(first["eps"])
        ax.plot(rows["step"], rows["mean"], color=curve_color(first["variant"], eps), **style)


def adversary_summary(df: pd.DataFrame, window: int = SUMMARY_WINDOW) -> pd.DataFrame:
    """What the adversary does, in numbers: per REAL instance (variant, eps) and window (its
    first and last ``window`` evaluation points), the seed mean of

    - ``greedy`` / ``sampled`` / ``random``: the worst-member rate of the greedy pick, of the
      members actually used (eps mixed in), of a uniform pick (real/diagnostics.py);
    - ``dominant``: the largest share any one member index carried over the window (the
      adversary committing to one index: 1/N for an even spread);
    - ``persistence``: how often a probe point's worst member is the previous iteration's;
    - ``chance``: 1/N, what persistence is when every refit redraws the ranking.

    lo/hi are the seeds' min and max. Columns `ADVERSARY_COLUMNS` (panel "summary", label the
    instance, metric one of the names above, window "first k" / "last k", step and x empty).
    """
    real = df[df["variant"] != BASELINE[0]]
    rows = []
    for curve in curves_in(real[real["metric"] == PICKS_WORST]):
        sel = real[select_curve(real, curve)]
        n_members = sum((sel["metric"] == c).any() for c in CHOICES)
        for part in ("first", "last"):
            per_run: dict[str, list[float]] = {}
            for name, metric in SUMMARY_METRICS.items():
                per_run[name] = _window_means(sel[sel["metric"] == metric], part, window)
            choice = sel[sel["metric"].isin(CHOICES)]
            dominant = []
            for _, run in choice.groupby("run_id"):
                steps = sorted(run["step"].unique())
                keep = steps[:window] if part == "first" else steps[-window:]
                shares = run[run["step"].isin(keep)].groupby("metric")["value"].mean()
                dominant.append(float(shares.max()))
            per_run["dominant"] = dominant
            per_run["chance"] = [1.0 / n_members] if n_members else []
            for name, values in per_run.items():
                if not values:
                    continue
                rows.append(
                    {
                        "panel": "summary",
                        "variant": curve[0],
                        "eps": curve[1],
                        "label": curve_label(*curve),
                        "metric": name,
                        "mean": float(np.mean(values)),
                        "lo": float(np.min(values)),
                        "hi": float(np.max(values)),
                        "n_seeds": len(values) if name != "chance" else np.nan,
                        "window": f"{part} {window}",
                    }
                )
    return pd.DataFrame(rows).reindex(columns=list(ADVERSARY_COLUMNS))


def _window_means(df: pd.DataFrame, part: str, window: int) -> list[float]:
    """Per run, the mean of its first or last ``window`` points of one metric."""
    out = []
    for _, run in df.groupby("run_id"):
        run = run.sort_values("step")
        vals = run["value"].head(window) if part == "first" else run["value"].tail(window)
        if len(vals):
            out.append(float(vals.mean()))
    return out


def adversary_summary_markdown(data: pd.DataFrame) -> str:
    """The summary rows of an adversary figure's data as a markdown table ("" without them)."""
    rows = data[data["panel"] == "summary"]
    if rows.empty:
        return ""
    cols = ["greedy", "sampled", "random", "dominant", "persistence", "chance"]
    head = "| instance | window | " + " | ".join(cols) + " |"
    lines = [head, "|" + "---|" * (len(cols) + 2)]
    for (label, window), g in rows.groupby(["label", "window"], sort=False):
        vals = g.set_index("metric")["mean"]
        cells = [f"{vals[c]:.2f}" if c in vals and np.isfinite(vals[c]) else "–" for c in cols]
        lines.append(f"| {label} | {window} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


FIG3_CAPTION = (
    "FrozenLake snapshot: each member's and the true p(s'|s=7, a=Down), and the adversary's "
    "Q-values at (7, Down) per member."
)


def drawn_curves(data: pd.DataFrame) -> list[Curve]:
    """The (variant, eps) curves present in a curve figure's ``data`` (any panel)."""
    return curves_in(data)
