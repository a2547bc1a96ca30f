"""One FrozenLake cell: REAL (eps-greedy ensemble adversary) or the ensemble-mean baseline.

Per iteration (thesis Table 1; deviations in docs/REPRODUCTION.md), step unit = real env samples:

1. Evaluate (before the iteration, at step = real samples so far: 0, 100, ..., total - 100).
2. Collect `steps_per_iter` real steps, eps_pi-greedy on the main Q table, into a FIFO buffer.
   The real episode carries on across iterations (the env is reset only when an episode ends),
   as one stream of interaction would.
3. Refit the N categorical models on the whole buffer.

The switches of `FrozenLakeConfig` that restore quirks of the authors' code (argmax_ties,
action_input, real_reset, collect_one_less, model_shuffle, adversary_bootstrap,
learned_eval_start; docs/REPRODUCTION.md) act where their comments in the loop say; at their
defaults the loop draws exactly the random numbers it drew before they existed.
4. Run `imagined_episodes` episodes of at most `max_episode_steps` in the learned model, each
   starting from a uniformly drawn buffer state with probability `delta`, else from S. Both
   players learn by Q-learning (`real.planners.q_learning`); the main player explores with the
   same eps_pi in imagination (the thesis names no other exploration rate).

Metrics, all at step = real samples before the iteration:

- ``eval/return``: success rate of `eval_episodes` greedy episodes on the true dynamics (simulated
  from the env's own transition table, which is the same process as stepping gymnasium's env).
- ``eval/learned_return``: the same in the learned env, against the greedy adversary (REAL) or in
  the ensemble-mean model (baseline).
- ``model/cosine``: cosine similarity of each member's p(.|s,a) to the true one, averaged over
  non-terminal (s, a) and members.
- ``model/disagreement`` (every member pair's Jensen-Shannon divergence, bits, over non-terminal
  (s, a)) and, REAL only, ``adversary/picks_worst`` / ``adversary/picks_worst_random`` (how often
  the greedy / a random adversary picks the member worst for the main player):
  real/diagnostics.py. NaN values are not logged.
  ``adversary/picks_worst_sampled`` (the eps-greedy pick's rate) and
  ``adversary/worst_persistence`` (how often each (s, a)'s worst member stays the same from one
  iteration to the next) say what the adversary's choices meet. ``adversary_kind`` picks who
  chooses (real/planners/q_learning.py); for "critic_min" and "scorer" q_adv holds the kind's
  scores at the evaluation point (its argmax is the pick), recomputed before every evaluation.
- ``model/loss`` and ``adversary/choice_0..N-1`` describe the preceding iteration's fit and
  imagination, so they start at step 100: there is no fit or imagination before step 0. The
  choice keys (fraction of imagined transitions carried out by each member) are logged only for
  REAL; the baseline has no adversary.

Artifacts (np.savez): ``frozenlake_{samples}.npz`` at each eval point in `snapshot_samples`, and
``frozenlake.npz`` at the end, with q_main (S, A), q_adv (S, A, N), model_probs (N, S, A, S),
true_probs (S, A, S) and samples (int). The baseline's q_adv stays all zeros.
"""

from __future__ import annotations

import io

import gymnasium as gym
import numpy as np

from real.config import FrozenLakeConfig
from real.diagnostics import (
    WorstPersistence,
    js_disagreement,
    tabular_adversary_scores,
    tabular_member_values,
    tabular_picks_worst,
    tabular_sampled_picks_worst,
)
from real.envs import frozenlake_facts, frozenlake_true_probs, make_frozenlake
from real.models.categorical import CategoricalEnsemble
from real.planners.q_learning import choose_action, greedy_return, q_learning_episodes
from real.rng import Rngs
from real.sink import MetricsSink


def mean_cosine(model_probs: np.ndarray, true_probs: np.ndarray, terminal: np.ndarray) -> float:
    """Cosine of each member's p(.|s,a) (N, S, A, S) to the true one (S, A, S), averaged over the
    members and the (s, a) with s not terminal."""
    p = model_probs[:, ~terminal]  # (N, S', A, S)
    q = true_probs[~terminal][None]
    cos = (p * q).sum(-1) / (np.linalg.norm(p, axis=-1) * np.linalg.norm(q, axis=-1))
    return float(cos.mean())


def _npz(**arrays: object) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def collect_real(
    env: gym.Env, obs: int, q_main: np.ndarray, cfg: FrozenLakeConfig, rng: np.random.Generator
) -> tuple[np.ndarray, int]:
    """One iteration's real steps from observation `obs`, eps_pi-greedy on q_main (S, A).

    Returns (rows (n, 3) int64 of (s, a, s'), the observation to continue from). n is
    `steps_per_iter`, or one less with `collect_one_less` (the authors' counter). The episode
    carries on from `obs` (the env is reset only when it ends), or with
    ``real_reset="iteration"`` the env is reset first, as the authors' `collect_samples` does.
    """
    lowest = cfg.argmax_ties == "lowest"
    if cfg.real_reset == "iteration":
        obs = env.reset()[0]
    n_collect = cfg.steps_per_iter - (1 if cfg.collect_one_less else 0)
    rows = np.empty((n_collect, 3), dtype=np.int64)
    for t in range(n_collect):
        a = choose_action(q_main, obs, cfg.explore_eps, rng.random(), lowest)
        obs2, _r, terminated, truncated, _ = env.step(a)
        rows[t] = (obs, a, obs2)
        obs = env.reset()[0] if terminated or truncated else obs2
    return rows, int(obs)


def fifo_add(buf: np.ndarray, rows: np.ndarray, size: int) -> np.ndarray:
    """The FIFO buffer (N, 3) after appending rows (n, 3): its newest `size` rows, oldest first."""
    return np.concatenate([buf, rows])[-size:]


def run_frozenlake(cfg: FrozenLakeConfig, sink: MetricsSink, rngs: Rngs) -> None:
    """Train one FrozenLake cell to `cfg.total_samples` real samples, logging to `sink`.

    All randomness comes from `rngs` (numpy for the env seed, exploration, start states and
    imagination; torch for the models), so the same seed gives the same curves bit for bit.
    Calls ``sink.progress(i, n)`` with i the iterations done: 0 before the first, then 1..n.
    """
    facts = frozenlake_facts(cfg)
    true_probs = frozenlake_true_probs(cfg)
    true_table = true_probs[None]  # (1, S, A, S)
    n_s, n_a, n_m = facts.n_states, facts.n_actions, cfg.n_members
    adversarial = cfg.variant == "real"

    q_main = np.zeros((n_s, n_a))
    q_adv = np.zeros((n_s, n_a, n_m))
    kind = cfg.adversary_kind
    w_adv = np.zeros(n_s)  # the scorer's own values of next states (unused by other kinds)
    persistence = WorstPersistence()
    lowest = cfg.argmax_ties == "lowest"
    model = CategoricalEnsemble(
        n_s,
        n_a,
        n_m,
        cfg.hidden,
        rngs.torch,
        lr=cfg.model_lr,
        action_input=cfg.action_input,
        shuffle=cfg.model_shuffle,
    )
    buf = np.zeros((0, 3), dtype=np.int64)  # FIFO rows (s, a, s'), oldest first

    env = make_frozenlake(cfg)
    obs, _ = env.reset(seed=rngs.env_seed())
    n_iter = cfg.total_samples // cfg.steps_per_iter
    snapshots = set(cfg.snapshot_samples)
    after_iter: dict[str, float] = {}  # keys describing the last fit and imagination
    model_probs = model.probs()

    def artifact(samples: int) -> bytes:
        return _npz(
            q_main=q_main,
            q_adv=q_adv,
            model_probs=model_probs,
            true_probs=true_probs,
            samples=np.int64(samples),
        )

    sink.progress(0, n_iter)  # the runner's display knows the length before the first ends
    # learned_eval_start = "buffer" draws its start states from a stream of its own (a child of
    # the cell's seed sequence; spawning draws nothing), so the switch moves no other draw: it
    # changes eval/learned_return and nothing else.
    eval_start_rng = (
        np.random.default_rng(rngs.np.bit_generator.seed_seq.spawn(1)[0])
        if cfg.learned_eval_start == "buffer"
        else None
    )

    for i in range(n_iter):
        samples = i * cfg.steps_per_iter
        # -- 1. evaluate the current tables and models
        if adversarial and kind != "q_table":
            # The kind's scores as a table, so the learned-env evaluation, the diagnostics and
            # the artifacts read every kind as they read the Q table (argmax = its pick).
            q_adv = tabular_adversary_scores(
                kind, q_main, q_adv, model_probs, facts.terminal, facts.reward, cfg.gamma, w_adv
            )
        eval_starts = None  # learned env: from S, or (authors) like imagination's starts
        if eval_start_rng is not None and len(buf):
            n_ev = cfg.eval_episodes
            from_buffer = eval_start_rng.random(n_ev) < cfg.delta
            picks = buf[eval_start_rng.integers(0, len(buf), n_ev), 0]
            eval_starts = np.where(from_buffer, picks, facts.start)
        learned = (
            greedy_return(
                q_main,
                q_adv,
                model_probs,
                facts.start,
                facts.terminal,
                facts.reward,
                rngs.np,
                n_episodes=cfg.eval_episodes,
                max_steps=cfg.max_episode_steps,
                lowest_ties=lowest,
                starts=eval_starts,
            )
            if adversarial
            else greedy_return(
                q_main,
                None,
                model_probs.mean(0, keepdims=True),
                facts.start,
                facts.terminal,
                facts.reward,
                rngs.np,
                n_episodes=cfg.eval_episodes,
                max_steps=cfg.max_episode_steps,
                lowest_ties=lowest,
                starts=eval_starts,
            )
        )
        metrics = {
            "eval/return": greedy_return(
                q_main,
                None,
                true_table,
                facts.start,
                facts.terminal,
                facts.reward,
                rngs.np,
                n_episodes=cfg.eval_episodes,
                max_steps=cfg.max_episode_steps,
                lowest_ties=lowest,
            ),
            "eval/learned_return": learned,
            "model/cosine": mean_cosine(model_probs, true_probs, facts.terminal),
            "model/disagreement": js_disagreement(model_probs, facts.terminal),
            **after_iter,
        }
        if adversarial:  # real/diagnostics.py; draws no random numbers
            worst, worst_random = tabular_picks_worst(
                q_main, q_adv, model_probs, facts.terminal, facts.reward, cfg.gamma
            )
            if np.isfinite(worst):  # NaN: no (s, a) where the members' values differ
                metrics["adversary/picks_worst"] = worst
                metrics["adversary/picks_worst_random"] = worst_random
                metrics["adversary/picks_worst_sampled"] = tabular_sampled_picks_worst(
                    q_main, q_adv, model_probs, facts.terminal, facts.reward, cfg.gamma, cfg.eps
                )
            values = tabular_member_values(
                q_main, model_probs, facts.terminal, facts.reward, cfg.gamma
            )[~facts.terminal]
            persist = persistence.update(values.reshape(-1, n_m))
            if np.isfinite(persist):
                metrics["adversary/worst_persistence"] = persist
        sink.log_metrics(metrics, step=samples)
        if samples in snapshots:
            sink.log_artifact(f"frozenlake_{samples}.npz", artifact(samples))

        # -- 2. collect real steps, eps_pi-greedy on the main table
        rows, obs = collect_real(env, obs, q_main, cfg, rngs.np)
        buf = fifo_add(buf, rows, cfg.buffer_size)

        # -- 3. refit the ensemble on the buffer
        loss = model.fit(
            buf[:, 0],
            buf[:, 1],
            buf[:, 2],
            cfg.model_epochs,
            cfg.model_batch,
            bootstrap=cfg.bootstrap,
        )
        model_probs = model.probs()

        # -- 4. imagination: buffer start states with probability delta, else S
        n_ep = cfg.imagined_episodes
        from_buffer = rngs.np.random(n_ep) < cfg.delta
        picks = buf[rngs.np.integers(0, len(buf), n_ep), 0]
        starts = np.where(from_buffer, picks, facts.start)
        counts = q_learning_episodes(
            q_main,
            q_adv if adversarial else None,
            model_probs if adversarial else model_probs.mean(0, keepdims=True),
            starts,
            facts.terminal,
            facts.reward,
            rngs.np,
            eps_main=cfg.explore_eps,
            eps_adv=cfg.eps,
            lr=cfg.q_lr,
            gamma=cfg.gamma,
            max_steps=cfg.max_episode_steps,
            lowest_ties=lowest,
            separate_bootstrap=cfg.adversary_bootstrap == "separate",
            adversary_kind=kind,
            w_adv=w_adv,
        )
        after_iter = {"model/loss": loss}
        if adversarial:
            frac = counts / max(int(counts.sum()), 1)
            after_iter.update({f"adversary/choice_{m}": float(frac[m]) for m in range(n_m)})
        sink.progress(i + 1, n_iter)

    env.close()
    sink.log_artifact("frozenlake.npz", artifact(n_iter * cfg.steps_per_iter))
