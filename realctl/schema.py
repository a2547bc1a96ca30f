"""How a cell is laid out in MLflow: the one place that names experiments, runs, tags and params.

Writers (runner, worker) and readers (status, report, export) both import these names.

- Experiment: one per (grid, profile), named ``"<grid>/<profile>"``.
- Run: one per cell, named ``"<grid>-<variant>-eps<eps>-s<seed>"`` (``"<grid>-mean-s<seed>"``
  for the baseline), so the MLflow UI lists runs by what they are.
- Params: ``env``, ``variant``, ``eps`` (``"none"`` for the baseline), ``seed`` and every field
  of the cell's config dataclass.
- Metrics: FrozenLake at step = real env samples; CartPole/Pendulum at step = iteration, with
  ``env/samples`` logged as a metric too.
"""

from __future__ import annotations

TAG_PREFIX = "realctl."
TAG_GRID = "realctl.grid"
TAG_PROFILE = "realctl.profile"
TAG_ENV = "realctl.env"
TAG_VARIANT = "realctl.variant"
TAG_EPS = "realctl.eps"  # "none" for the mean baseline
TAG_SEED = "realctl.seed"
TAG_CELL = "realctl.cell"  # hash of the resolved cell config
TAG_CODE_VERSION = "realctl.code_version"
TAG_COMMAND = "realctl.command"
TAG_HOST = "realctl.host"
TAG_PID = "realctl.pid"  # the worker process
TAG_RUNNER_PID = "realctl.runner_pid"
TAG_HEARTBEAT = "realctl.heartbeat"  # unix time of the worker's last sign of life
TAG_ITERATION = "realctl.iteration"  # "i/n"
TAG_FAILURE = "realctl.failure"  # why a run ended FAILED or KILLED
# On a FAILED or KILLED attempt of a cell that a later run finished: that run's id. Such an
# attempt is also moved to MLflow's deleted lifecycle, out of the UI's default runs view (the
# grouped mean curve there would average it in); `realctl status` counts it.
TAG_SUPERSEDED_BY = "realctl.superseded_by"
TAG_BUNDLE = "realctl.bundle"  # on an imported run: the bundle file's name it came from
TAG_EXPECTED_POINTS = "realctl.expected_points"  # points of eval/return a finished run must hold
# The swept fields of a cell of a grid with a [sweep] (absent otherwise): a JSON object
# {field: value as in the params}, in the grid's sweep order.
TAG_SWEEP = "realctl.sweep"
# Set by the worker, from the machine that ran the cell: the model fit's matrix precision
# ("fp32" / "bf16", the config's "auto" resolved there), torch's CPU capability ("AVX2",
# "AVX512", ...) and whether that CPU has native bf16 matrix units ("yes" / "no").
TAG_PRECISION = "realctl.precision"
TAG_CPU = "realctl.cpu"
TAG_BF16_UNITS = "realctl.bf16_units"
# FrozenLake: "portable" (kernels giving the same numbers on every x86 CPU kind) or "native
# (torch AVX512, MKL AUTO)" (realctl/execution/numerics.py).
TAG_NUMERICS = "realctl.numerics"
# A FINISHED run that stopped early because its values turned non-finite ("diverged at
# iteration 23: eval/return, ppo/value_loss non-finite"): `status` shows it DIVERGED, a resume
# does not rerun it (it would diverge again: cells are deterministic), --force does.
TAG_DIVERGED = "realctl.diverged"

EPS_NONE = "none"

# Metric names per env family.
FROZENLAKE_METRICS = ("eval/return", "eval/learned_return", "model/cosine", "model/loss")
CONTINUOUS_METRICS = (
    "eval/return",
    "env/samples",
    "model/loss",
    "reward/loss",
    "ppo/policy_loss",
    "ppo/value_loss",
    "ppo/entropy",
    "ppo/kl",
    "ppo/steps",
    "model/disagreement",
)
# Logged by both families (real/diagnostics.py): disagreement always, the two rates REAL only.
DIAGNOSTIC_METRICS = ("model/disagreement", "adversary/picks_worst", "adversary/picks_worst_random")
SIGNAL_SHARE = "adversary/signal_share"  # continuous REAL only (real/diagnostics.py)
CHOICE_METRIC = "adversary/choice_{}"  # .format(member)

# Artifacts.
FROZENLAKE_ARTIFACT = "frozenlake.npz"  # final q_main, q_adv, model_probs, true_probs
FROZENLAKE_SNAPSHOT = "frozenlake_{samples}.npz"  # the same keys at a given sample count (fig3)
CONTINUOUS_ARTIFACT = "policy.pt"
STDERR_ARTIFACT = "worker_stderr.txt"


def experiment_name(grid: str, profile: str) -> str:
    return f"{grid}/{profile}"


def format_eps(eps: float | None) -> str:
    """eps as stored in tags and params: ``"0.3"``, or ``"none"`` for the baseline."""
    return EPS_NONE if eps is None else repr(float(eps))


def parse_eps(text: str) -> float | None:
    return None if text == EPS_NONE else float(text)


def format_value(value: object) -> str:
    """A config value as run names and sweep labels show it: 1.0 -> "1", True -> "true"."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(format_value(v) for v in value) + "]"
    return str(value)


def sweep_label(sweep: object) -> str:
    """``"delta=1, argmax_ties=lowest"`` from ((field, value), ...) or {field: value}; "" if
    empty. The one label a combination of swept values has in frames, legends and tables."""
    items = sweep.items() if isinstance(sweep, dict) else sweep
    return ", ".join(f"{k}={format_value(v)}" for k, v in items)  # type: ignore[union-attr]


def sweep_tag(sweep: tuple[tuple[str, object], ...]) -> str:
    """The TAG_SWEEP value: JSON {field: formatted value} in sweep order."""
    import json

    return json.dumps({k: format_value(v) for k, v in sweep})


def run_name(
    grid: str,
    variant: str,
    eps: float | None,
    seed: int,
    sweep: tuple[tuple[str, object], ...] = (),
) -> str:
    """``<grid>-<variant>[-eps<eps>][-<field>=<value>...]-s<seed>``; `sweep` lists the swept
    fields off their first listed value (a sweep's reference cell has the plain name)."""
    parts = [grid, variant]
    if variant != "mean" and eps is not None:
        parts.append(f"eps{float(eps):g}")
    parts += [f"{k}={format_value(v)}" for k, v in sweep]
    return "-".join([*parts, f"s{seed}"])
