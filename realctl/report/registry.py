"""The curve figures realctl draws, each declared once: what it draws, from which grid and env,
and the `realctl report` command that draws it alone.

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


def commands() -> dict[str, FigureSpec]:
    """The figures with a `realctl report` command of their own."""
    return {name: spec for name, spec in FIGURES.items() if spec.command}
