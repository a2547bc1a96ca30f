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

# The metrics the figures read (the loops log them: real/diagnostics.py and the run loops).
RETURN = "eval/return"
SAMPLES = "env/samples"  # real env samples after each iteration (the continuous loop logs it)
COSINE = "model/cosine"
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
    help ``command`` is; ``env`` the env whose runs it draws; ``grid`` its default grid;
    ``build`` the drawing function as ``"module:function"``; ``metrics`` what it reads from
    each run (``metric`` first, the one its curves plot); ``caption`` its line in REPORT.md.
    """

    name: str
    env: str
    grid: str
    build: str
    metric: str
    caption: str
    command: str | None = None
    reads: tuple[str, ...] = ()

    @property
    def metrics(self) -> tuple[str, ...]:
        return (self.metric, *self.reads)

    def builder(self) -> Callable[..., Any]:
        module, function = self.build.split(":")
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
