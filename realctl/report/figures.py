"""The thesis's figures, one function each: (Figure, the exact plotted numbers, a warning).

Each function is pure: it takes a tidy frame from `realctl.report.collect.collect` (or a
snapshot dict for fig3) and builds a ``matplotlib.figure.Figure`` without pyplot, so no global
backend state is touched; the CLI saves it. The returned ``data`` frame holds exactly the
numbers drawn, so the CSV next to the image can be checked against the store.

Curve CSV layout (fig2, cosine, fig4, fig5): ``panel, variant, eps, label, step, mean, lo, hi,
n_seeds, sweep``; a curve drawn in both panels appears once per panel. In a grid with a
[sweep] each requested (variant, eps) is drawn once per combination (``sweep`` its label, ""
without one).
fig3 CSV layout: ``panel, label, member, s_next, value`` (panel "a": p(s'|s,a) per member and
"true", member -1 for the true dynamics; panel "b": the adversary's Q per member, s_next -1).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from realctl.report.collect import (
    Curve,
    NoRunsError,
    curves_in,
    expand_curves,
    missing_seeds_in,
    select_curve,
)
from realctl.report.plots import (
    aggregate,
    curve_label,
    plot_adversary_q,
    plot_curves,
    plot_transition_probs,
)

PAPER_EPS = (0.0, 0.3, 0.6, 0.9)
BASELINE: Curve = ("mean", None)
RETURN = "eval/return"
COSINE = "model/cosine"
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
) -> FigureResult:
    """(a) REAL at every eps; (b) REAL at ``compare_eps`` vs the mean baseline."""
    curves_a = expand_curves(df, _real(eps_values))
    curves_b = expand_curves(df, [("real", float(compare_eps)), BASELINE])
    _require(df, metric, curves_a + curves_b)
    agg_a = aggregate(df, metric, band, curves=curves_a)
    agg_b = aggregate(df, metric, band, curves=curves_b)
    fig = Figure(figsize=(10, 4), layout="constrained")
    ax_a, ax_b = fig.subplots(1, 2, sharey=True)
    plot_curves(ax_a, agg_a, xlabel=xlabel, ylabel=ylabel, title="(a) REAL instances")
    plot_curves(
        ax_b, agg_b, xlabel=xlabel, title=f"(b) {curve_label('real', compare_eps)} vs baseline"
    )
    fig.suptitle(f"{suptitle} (band: {band})")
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
    )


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
    sub = df[df["metric"] == COSINE]
    if eps_values is None:
        curves = [c for c in curves_in(sub) if c[0] != BASELINE[0]]
    else:
        curves = expand_curves(sub, _real(eps_values))
    curves += expand_curves(sub, [BASELINE])
    _require(df, COSINE, curves)
    agg = aggregate(df, COSINE, band, curves=curves)
    fig = Figure(figsize=(6, 4), layout="constrained")
    ax = fig.subplots()
    plot_curves(
        ax,
        agg,
        xlabel="real env samples",
        ylabel="cosine similarity to true model",
        title=f"FrozenLake: model accuracy (band: {band})",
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


class CurveFigure(NamedTuple):
    """A curve figure of the thesis: its default grid, the metric it draws, and its builder."""

    grid: str
    metric: str
    build: object  # Callable[..., FigureResult]; `object` keeps the NamedTuple simple
    caption: str


# The curve figures `realctl report all` draws, in the report's order (fig3 is a snapshot).
CURVE_FIGURES: dict[str, CurveFigure] = {
    "fig2": CurveFigure(
        "frozenlake",
        RETURN,
        fig2,
        "FrozenLake success rate vs real env samples: (a) REAL ε∈{0,0.3,0.6,0.9}; "
        "(b) ε=0.3 vs the model-based baseline.",
    ),
    "cosine": CurveFigure(
        "frozenlake",
        COSINE,
        cosine,
        "FrozenLake: average cosine similarity of the models to the true dynamics vs samples, "
        "every instance and the baseline (thesis Fig. 2.14).",
    ),
    "fig4": CurveFigure(
        "cartpole",
        RETURN,
        fig4,
        "CartPole average return vs iteration: (a) REAL ε∈{0,0.3,0.6,0.9}; (b) ε=0 vs baseline.",
    ),
    "fig5": CurveFigure(
        "pendulum",
        RETURN,
        fig5,
        "Pendulum average return vs iteration: (a) REAL ε∈{0,0.3,0.6,0.9}; (b) ε=0 vs baseline.",
    ),
}
FIG3_CAPTION = (
    "FrozenLake snapshot: each member's and the true p(s'|s=7, a=Down), and the adversary's "
    "Q-values at (7, Down) per member."
)


def drawn_curves(data: pd.DataFrame) -> list[Curve]:
    """The (variant, eps) curves present in a curve figure's ``data`` (any panel)."""
    return curves_in(data)
