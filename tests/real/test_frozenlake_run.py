"""run_frozenlake end to end at a tiny size: keys, steps, artifacts, determinism."""

from __future__ import annotations

import io

import numpy as np
import pytest

from real import frozenlake
from real.config import FrozenLakeConfig
from real.envs import frozenlake_facts
from real.frozenlake import fifo_add, run_frozenlake
from real.rng import Rngs
from real.sink import MemorySink
from tests.cpukind import pinned_kind_only

TINY = dict(
    total_samples=300,
    imagined_episodes=50,
    model_epochs=5,
    eval_episodes=20,
    snapshot_samples=(100,),
)
EVERY_POINT = ("eval/return", "eval/learned_return", "model/cosine", "model/disagreement")
ADVERSARY_EVERY_POINT = (
    "adversary/picks_worst",
    "adversary/picks_worst_random",
    "adversary/picks_worst_sampled",
)
AFTER_FIRST = (
    "model/loss",
    "adversary/choice_0",
    "adversary/choice_1",
    "adversary/choice_2",
    "adversary/worst_persistence",  # compares an iteration's worst members with the last's
)


def _run(seed: int, **kw: object) -> MemorySink:
    sink = MemorySink()
    run_frozenlake(FrozenLakeConfig(**{**TINY, **kw}), sink, Rngs.from_seed(seed))
    return sink


def _npz(data: bytes) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(data)) as z:
        return dict(z)


def test_real_logs_keys_steps_and_artifacts() -> None:
    sink = _run(0, eps=0.3)
    assert set(sink.metrics) == set(EVERY_POINT) | set(AFTER_FIRST) | set(ADVERSARY_EVERY_POINT)
    for key in EVERY_POINT + ADVERSARY_EVERY_POINT:
        assert [s for s, _ in sink.metrics[key]] == [0, 100, 200]
    for key in AFTER_FIRST:
        assert [s for s, _ in sink.metrics[key]] == [100, 200]
    for key, points in sink.metrics.items():
        assert all(np.isfinite(v) for _, v in points), key
    for key in ("eval/return", "eval/learned_return"):
        assert all(0.0 <= v <= 1.0 for v in sink.curve(key))
    assert all(-1.0 <= v <= 1.0 for v in sink.curve("model/cosine"))
    for key in ("model/disagreement", *ADVERSARY_EVERY_POINT):
        assert all(0.0 <= v <= 1.0 for v in sink.curve(key)), key
    # Before any imagination q_adv is all zeros: the greedy pick is a random one.
    assert sink.curve("adversary/picks_worst")[0] == sink.curve("adversary/picks_worst_random")[0]
    assert sink.curve("adversary/picks_worst_sampled")[0] == sink.curve("adversary/picks_worst")[0]
    assert all(0.0 <= v <= 1.0 for v in sink.curve("adversary/worst_persistence"))
    choices = np.array([sink.curve(f"adversary/choice_{m}") for m in range(3)])
    np.testing.assert_allclose(choices.sum(0), 1.0)
    assert sink.iterations == [(0, 3), (1, 3), (2, 3), (3, 3)]

    assert set(sink.artifacts) == {"frozenlake_100.npz", "frozenlake.npz"}
    for name, samples in (("frozenlake_100.npz", 100), ("frozenlake.npz", 300)):
        z = _npz(sink.artifacts[name])
        assert z["q_main"].shape == (16, 4)
        assert z["q_adv"].shape == (16, 4, 3)
        assert z["model_probs"].shape == (3, 16, 4, 16)
        assert z["true_probs"].shape == (16, 4, 16)
        assert int(z["samples"]) == samples
        np.testing.assert_allclose(z["model_probs"].sum(-1), 1.0)
    final = _npz(sink.artifacts["frozenlake.npz"])
    assert np.any(final["q_main"] != 0) and np.all(final["q_adv"] <= 0)


def test_mean_baseline_has_no_adversary() -> None:
    sink = _run(0, variant="mean")
    assert set(sink.metrics) == set(EVERY_POINT) | {"model/loss"}
    assert np.all(_npz(sink.artifacts["frozenlake.npz"])["q_adv"] == 0)


def test_same_seed_same_curves_other_seed_other_curves() -> None:
    a, b, c = _run(7, eps=0.3), _run(7, eps=0.3), _run(8, eps=0.3)
    assert a.metrics == b.metrics
    assert a.artifacts == b.artifacts
    assert a.metrics != c.metrics


def test_bootstrap_option_runs_and_changes_the_fit() -> None:
    plain, boot, boot2 = _run(3), _run(3, bootstrap=True), _run(3, bootstrap=True)
    assert set(boot.metrics) == set(plain.metrics)
    assert boot.metrics == boot2.metrics  # the resample comes from the seeded generator
    assert boot.curve("model/loss") != plain.curve("model/loss")
    # Same initial models: the first point is before any fit.
    assert boot.curve("model/disagreement")[0] == plain.curve("model/disagreement")[0]


def _optimal_q(probs: np.ndarray, robust: bool) -> np.ndarray:
    """Value iteration on members (M, S, A, S): Q (S, A) of the best main player against the
    worst member per (s, a) when `robust`, else on the single table probs[0]."""
    facts = frozenlake_facts(FrozenLakeConfig())
    q = np.zeros(probs.shape[:3])
    for _ in range(2000):
        v = np.where(facts.terminal, 0.0, (q.min(0) if robust else q[0]).max(1))
        q = (probs * (facts.reward + 0.99 * v)).sum(-1)
    return q.min(0) if robust else q[0]


@pytest.mark.parametrize("variant", ["real", "mean"])
def test_planning_uses_the_learned_members_not_the_true_dynamics(variant: str) -> None:
    """Members wrong in a known way: one fit step at lr 1e-9 leaves them at their random init,
    next states spread almost uniformly over the 16 states (so V is ~0.34 everywhere, against
    0.76 at S and 0.98 next to G in truth). The main table that imagination learns must be the
    optimum of those members (robust against them for REAL eps=0, of their mean for the
    baseline), far from the true dynamics' optimum."""
    sink = _run(
        0,
        variant=variant,
        total_samples=100,
        imagined_episodes=3000,
        model_epochs=1,
        model_lr=1e-9,
        snapshot_samples=(),
    )
    z = _npz(sink.artifacts["frozenlake.npz"])
    probs = z["model_probs"]
    on_members = (
        _optimal_q(probs, robust=True)
        if variant == "real"
        else _optimal_q(probs.mean(0, keepdims=True), robust=False)
    )
    on_truth = _optimal_q(z["true_probs"][None], robust=False)
    live = ~frozenlake_facts(FrozenLakeConfig()).terminal
    to_members = np.abs(z["q_main"] - on_members)[live].mean()
    to_truth = np.abs(z["q_main"] - on_truth)[live].mean()
    # measured (seed 0): 0.06-0.07 to the members' optimum, 0.42-0.44 to the truth's
    assert to_members < 0.1 and to_truth > 0.3, (to_members, to_truth)


@pinned_kind_only
def test_pinned_smoke_values_at_seed_0() -> None:
    """A smoke cell's numbers at seed 0, as measured (tests/cpukind.py names the CPU kind):
    the default path must draw exactly the random numbers it drew when they were pinned, so a
    change that draws one more (or one fewer) fails here even where every property test passes."""
    sink = _run(0, snapshot_samples=())
    assert sink.curve("eval/return") == [0.05, 0.0, 0.0]
    assert sink.curve("eval/learned_return") == [0.25, 0.3, 0.25]
    assert sink.curve("model/loss") == pytest.approx([2.6024646759, 2.3710286617], rel=1e-6)
    assert sink.curve("model/cosine") == pytest.approx(
        [0.3598557547450, 0.3732585630558, 0.3796538533059], rel=1e-6
    )
    z = _npz(sink.artifacts["frozenlake.npz"])
    assert float(z["q_main"].sum()) == pytest.approx(3.866983476830, rel=1e-6)
    assert float(z["q_adv"].sum()) == pytest.approx(-4.505537356424, rel=1e-6)


def test_the_runs_eps_reaches_the_adversary() -> None:
    """REAL eps=1 picks members uniformly (each carries out 1/3 of ~20k imagined transitions,
    +- 0.01), whatever its table says; at eps=0 the greedy adversary's preferences show
    (measured at seed 0: member 0 carries 0.45)."""
    # total 200: the first iteration's choices are logged at step 100
    kw = dict(total_samples=200, imagined_episodes=2000, model_epochs=1, snapshot_samples=())
    uniform = _run(0, eps=1.0, **kw)
    greedy = _run(0, eps=0.0, **kw)
    shares = np.array([uniform.curve(f"adversary/choice_{m}")[0] for m in range(3)])
    np.testing.assert_allclose(shares, 1 / 3, atol=0.01)
    shares = np.array([greedy.curve(f"adversary/choice_{m}")[0] for m in range(3)])
    assert np.abs(shares - 1 / 3).max() > 0.05, shares


def test_the_buffer_keeps_the_newest_rows() -> None:
    rows = np.arange(15).reshape(5, 3)
    buf = fifo_add(np.zeros((0, 3), dtype=np.int64), rows, 3)
    assert buf.tolist() == rows[2:].tolist()
    buf = fifo_add(buf, np.full((1, 3), 99), 3)
    assert buf.tolist() == [*rows[3:].tolist(), [99, 99, 99]]


@pytest.mark.parametrize("variant", ["real", "mean"])
def test_the_configs_q_learning_settings_reach_imagination(monkeypatch, variant: str) -> None:
    """The real q_learning_episodes and FIFO, called through recorders: every iteration's call
    gets the config's rates and buffer size (values off the defaults, so a constant in place of
    a field shows)."""
    calls = []
    inner = frozenlake.q_learning_episodes

    def recorded(*args, **kw):
        calls.append((args, kw))
        return inner(*args, **kw)

    sizes = []
    fifo = frozenlake.fifo_add
    monkeypatch.setattr(frozenlake, "q_learning_episodes", recorded)
    monkeypatch.setattr(frozenlake, "fifo_add", lambda *a: sizes.append(len(fifo(*a))) or fifo(*a))
    cfg = dict(q_lr=0.3, gamma=0.9, explore_eps=0.2, max_episode_steps=40, eps=0.6)
    _run(0, variant=variant, buffer_size=150, **cfg)
    assert len(calls) == 3  # 300 samples, 100 an iteration
    assert sizes == [100, 150, 150]
    for args, kw in calls:
        assert (kw["lr"], kw["gamma"], kw["eps_main"], kw["max_steps"]) == (0.3, 0.9, 0.2, 40)
        assert kw["eps_adv"] == 0.6 or variant == "mean"  # the baseline has no adversary
        assert len(args[3]) == 50  # imagined_episodes start states
        assert (args[1] is None) == (variant == "mean")
