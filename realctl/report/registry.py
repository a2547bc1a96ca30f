"""What realctl reports, each declared once: the grids a report covers, the curve figures (what
each draws, from which grid and env, and the `realctl report` command that draws it alone), the
snapshot figure and the thesis's claims.

`realctl report <name>` (realctl/cli/report.py) and `realctl report all` (realctl/report_all.py)
both loop over `FIGURES`, so a figure drawn alone and in REPORT.md is the same function with the
same fallbacks. (fig3, a snapshot, and the adversary figure, one per grid of any env, have
commands and report_all steps of their own: realctl/report/snapshot.py,
`realctl.report.figures.adversary`.) This module is light (no pandas or matplotlib): the CLI
reads it at start-up to build its commands; `FigureSpec.builder` imports the drawing function
when a figure is drawn.

Adding a curve figure: a drawing function in `realctl.report.figures` (a tidy frame in, a
`FigureResult` out) and one `FigureSpec` here.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from realctl.schema import SIGNAL_SHARE

# The metrics the figures read (the loops log them: real/diagnostics.py and the run loops).
RETURN = "eval/return"
SAMPLES = "env/samples"  # real env samples after each iteration (the continuous loop logs it)
COSINE = "model/cosine"
# What the adversary figure reads (real/diagnostics.py logs them; signal_share: continuous REAL
# runs from 2026-12-18 on); the first, the members' disagreement, every run of a grid has.
DISAGREEMENT = "model/disagreement"
PICKS_WORST = "adversary/picks_worst"
PICKS_WORST_RANDOM = "adversary/picks_worst_random"
PICKS_WORST_SAMPLED = "adversary/picks_worst_sampled"
WORST_PERSISTENCE = "adversary/worst_persistence"
CHOICES = tuple(f"adversary/choice_{k}" for k in range(8))  # the member shares, up to 8 members
ADVERSARY_METRICS = (
    DISAGREEMENT,
    PICKS_WORST,
    PICKS_WORST_RANDOM,
    SIGNAL_SHARE,
    PICKS_WORST_SAMPLED,
    WORST_PERSISTENCE,
    *CHOICES,
)
SUMMARY_WINDOW = 20  # evaluation points at the start and at the end of a run (its summary)

# The range of a metric whatever the env (a return's is the env registry's `return_bounds`):
# cosine similarity of two probability vectors is in [0, 1].
METRIC_BOUNDS: dict[str, tuple[float | None, float | None]] = {COSINE: (0.0, 1.0)}

# The thesis's grids, in its order: what `realctl reproduce` runs and a report notes the absence
# of. Beyond the thesis: grids a report draws, tests and summarises where the store has their
# runs, and leaves out silently where it has none (`realctl reproduce` runs only THESIS_GRIDS
# unless --grids names them: their paper scale is days on 2 cores, docs/studies/mujoco-tasks.md).
THESIS_GRIDS: tuple[str, ...] = ("frozenlake", "cartpole", "pendulum")
EXTENSION_GRIDS: tuple[str, ...] = ("inverted_pendulum", "inverted_double_pendulum")
REPORT_GRIDS: tuple[str, ...] = THESIS_GRIDS + EXTENSION_GRIDS
DEFAULT_GRID = THESIS_GRIDS[0]  # a command's --grid where it names none of its own


@dataclass(frozen=True)
class FigureSpec:
    """One curve figure.

    ``name`` is its file name and, with ``command`` set, its `realctl report` command, whose
    help ``command`` is; ``env`` the env whose runs it draws (None: any env's, one figure per
    grid named ``<name>_<grid>``, `file_name`); ``grid`` its default grid; ``build`` the drawing
    function as ``"module:function"``; ``metrics`` what it reads from each run (``metric``
    first: a grid without it gets no figure); ``caption`` its line in REPORT.md (``{grid}``
    filled in); ``table`` a ``"module:function"`` giving REPORT.md a markdown table of the
    figure's data.
    """

    name: str
    env: str | None
    grid: str
    build: str
    metric: str
    caption: str
    command: str | None = None
    reads: tuple[str, ...] = ()
    table: str | None = None

    @property
    def per_grid(self) -> bool:
        return self.env is None

    def file_name(self, grid: str) -> str:
        return f"{self.name}_{grid}" if self.per_grid else self.name

    @property
    def metrics(self) -> tuple[str, ...]:
        return (self.metric, *self.reads)

    def builder(self) -> Callable[..., Any]:
        return _load(self.build)

    def tabler(self) -> Callable[..., str] | None:
        return _load(self.table) if self.table else None


def _load(path: str) -> Callable[..., Any]:
    module, function = path.split(":")
    return getattr(importlib.import_module(module), function)


_FIG = "realctl.report.figures:"

FIGURES: dict[str, FigureSpec] = {
    spec.name: spec
    for spec in (
        FigureSpec(
            "fig2",
            "frozenlake",
            "frozenlake",
            _FIG + "fig2",
            RETURN,
            "FrozenLake success rate vs real env samples: (a) REAL ε∈{0,0.3,0.6,0.9}; "
            "(b) ε=0.3 vs the model-based baseline.",
            command="FrozenLake success rate vs samples: (a) REAL eps 0/0.3/0.6/0.9, "
            "(b) eps=0.3 vs baseline.",
        ),
        FigureSpec(
            "cosine",
            "frozenlake",
            "frozenlake",
            _FIG + "cosine",
            COSINE,
            "FrozenLake: average cosine similarity of the models to the true dynamics vs "
            "samples, every instance and the baseline (thesis Fig. 2.14).",
            command="FrozenLake: the models' cosine similarity to the true dynamics vs samples, "
            "every instance.",
        ),
        FigureSpec(
            "fig4",
            "cartpole",
            "cartpole",
            _FIG + "fig4",
            RETURN,
            "CartPole average return vs iteration: (a) REAL ε∈{0,0.3,0.6,0.9}; "
            "(b) ε=0 vs baseline.",
            command="CartPole return vs iteration: (a) REAL eps 0/0.3/0.6/0.9, "
            "(b) eps=0 vs baseline.",
        ),
        FigureSpec(
            "fig5",
            "pendulum",
            "pendulum",
            _FIG + "fig5",
            RETURN,
            "Pendulum average return vs iteration: (a) REAL ε∈{0,0.3,0.6,0.9}; "
            "(b) ε=0 vs baseline.",
            command="Pendulum return vs iteration: (a) REAL eps 0/0.3/0.6/0.9, "
            "(b) eps=0 vs baseline.",
        ),
        # Beyond the thesis: gymnasium's MuJoCo tasks on the same loop
        # (docs/studies/mujoco-tasks.md); `report all` draws them, no command of their own.
        *(
            FigureSpec(
                env,
                env,
                env,
                _FIG + env,
                RETURN,
                f"{title}-v5 (MuJoCo) average return vs real env samples: (a) REAL "
                "ε∈{0,0.3,0.6,0.9}; (b) ε=0 vs baseline. Not in the thesis.",
                reads=(SAMPLES,),
            )
            for env, title in (
                ("inverted_pendulum", "InvertedPendulum"),
                ("inverted_double_pendulum", "InvertedDoublePendulum"),
            )
        ),
        # Beyond the thesis: what the adversary does, one figure per grid of any env
        # (real/diagnostics.py; docs/studies/adversary-at-chance.md).
        FigureSpec(
            "adversary",
            None,
            DEFAULT_GRID,
            _FIG + "adversary",
            DISAGREEMENT,
            "{grid}: (a) how often the adversary's greedy pick (solid) and the members it "
            "actually used (dotted, eps mixed in) are the member worst for the main player, "
            "against a random pick (dashed); (b) the members' disagreement; (c) the greedy rate "
            "minus the random rate against disagreement (r: Pearson's over the runs' points). "
            "The table: per instance, the seed mean over the first and the last "
            f"{SUMMARY_WINDOW} points of the greedy, used and random rates, the largest share "
            "one member index carried (dominant), and how often a probe point's worst member "
            "stayed the previous iteration's (persistence; chance = 1/N when every refit "
            "redraws the ranking). Not in the thesis (real/diagnostics.py).",
            command="What the adversary does: how often its greedy pick and the members it used "
            "are the worst for the main player against a random pick, disagreement, the two "
            "together, the share of its signal the pick can move, and a summary (dominant "
            "member, persistence of the worst member).\n\nWrites adversary_<grid>.<format>/"
            ".csv/.provenance.json; needs runs that logged model/disagreement and "
            "adversary/picks_worst (real/diagnostics.py).",
            reads=ADVERSARY_METRICS[1:],
            table=_FIG + "adversary_summary_markdown",
        ),
    )
}


@dataclass(frozen=True)
class SnapshotSpec:
    """The snapshot figure (fig3): one run's models and adversary at one point of its training,
    drawn from the artifact the run saved there (`realctl.report.snapshot`)."""

    name: str
    env: str
    grid: str
    eps: float  # the REAL instance shown
    samples: int  # after this many real samples (the nearest snapshot the run has)


FIG3 = SnapshotSpec("fig3", "frozenlake", "frozenlake", eps=0.0, samples=900)


# ------------------------------------------------------------------------------- claims

Curve = tuple  # (variant, eps) or (variant, eps, sweep): realctl.report.collect's curves


@dataclass(frozen=True)
class Claim:
    """One claim of the thesis, tested by `realctl.report.claims`: ``kind`` "beats" (``instance``
    against the baseline on the AUC of ``window``, "early" or "all") or "same_pace" (every curve
    of ``metric`` within an equivalence margin)."""

    id: str
    grid: str
    text: str
    kind: str  # "beats" or "same_pace"
    metric: str
    instance: Curve | None = None  # for "beats"; compared with the baseline
    window: str = "early"  # "early" or "all"
    # Not a thesis claim: left out of the table (no "not shown" row) when its grid has no runs.
    optional: bool = False


CLAIMS: tuple[Claim, ...] = (
    *(
        Claim(
            f"frozenlake-eps{e:g}",
            "frozenlake",
            f"REAL ε={e:g} beats the model-based baseline early on FrozenLake",
            "beats",
            RETURN,
            ("real", e),
            "early",
        )
        for e in (0.0, 0.3, 0.6)
    ),
    Claim(
        "cartpole-eps0",
        "cartpole",
        "REAL ε=0 beats the model-based baseline on CartPole",
        "beats",
        RETURN,
        ("real", 0.0),
        "all",
    ),
    Claim(
        "pendulum-eps0",
        "pendulum",
        "REAL ε=0 beats the model-based baseline early on Pendulum",
        "beats",
        RETURN,
        ("real", 0.0),
        "early",
    ),
    *(
        Claim(
            f"{grid}-eps0",
            grid,
            f"REAL ε=0 beats the model-based baseline on {title}-v5 (MuJoCo)",
            "beats",
            RETURN,
            ("real", 0.0),
            "all",
            optional=True,
        )
        for grid, title in (
            ("inverted_pendulum", "InvertedPendulum"),
            ("inverted_double_pendulum", "InvertedDoublePendulum"),
        )
    ),
    Claim(
        "frozenlake-cosine",
        "frozenlake",
        "The models' cosine similarity improves at the same pace for every instance "
        "(REAL at every ε and the baseline)",
        "same_pace",
        COSINE,
        None,
        "all",
    ),
)


def commands() -> dict[str, FigureSpec]:
    """The figures with a `realctl report` command of their own."""
    return {name: spec for name, spec in FIGURES.items() if spec.command}
