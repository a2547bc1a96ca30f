"""The env registry: one entry per env the library runs, consistent with each family's own
tables, light to import, and strict about names."""

from __future__ import annotations

import subprocess
import sys

import pytest

from real import env_registry
from real.config import CONTINUOUS_ENVS, ContinuousConfig, FrozenLakeConfig, config_class


def test_the_registry_holds_exactly_the_envs_the_families_run():
    from real import continuous_envs as ce
    from real.config import ROBUST_DEFAULTS, ROBUST_PARAMS, default_robustness

    tabular = {n for n, e in env_registry.ENVS.items() if e.tabular}
    continuous = set(env_registry.ENVS) - tabular
    assert tabular == {"frozenlake"}
    assert continuous == set(CONTINUOUS_ENVS) == set(env_registry.continuous_names())
    protocol = {m for m in vars(ce.ContinuousEnv) if not m.startswith("_")} - {"spec"}
    for name in continuous:
        impl = ce.dynamics(name)
        assert impl.spec.name == name and all(callable(getattr(impl, m)) for m in protocol)
        assert set(impl.nominal_params()) == set(env_registry.get(name).robust_params)
    for name, env in env_registry.ENVS.items():
        assert ROBUST_PARAMS[name] == env.robust_params
        assert default_robustness(name).claim_eps == env.robust_sweep["claim_eps"]
        assert set(ROBUST_DEFAULTS) == set(env_registry.ENVS)
    for name, env in env_registry.ENVS.items():
        assert env.name == name
        assert config_class(name) is (FrozenLakeConfig if env.tabular else ContinuousConfig)
        assert env.x_label == ("real env samples" if env.tabular else "iteration")
        lo, hi = env.return_bounds
        assert lo is None or hi is None or lo < hi, name


def test_mujoco_flags_match_the_mujoco_tasks():
    from real import mujoco_envs

    assert {n for n, e in env_registry.ENVS.items() if e.mujoco} == set(mujoco_envs.TASKS)


def test_an_unknown_name_is_an_error_naming_the_known_ones():
    with pytest.raises(ValueError, match=r"unknown env 'pendulm' \(one of: frozenlake, cartpole"):
        env_registry.get("pendulm")
    assert not env_registry.is_tabular("pendulm") and not env_registry.is_tabular("probe")
    assert env_registry.is_tabular("frozenlake") and not env_registry.is_tabular("cartpole")


def test_realctl_reads_its_env_tables_from_the_registry():
    from realctl.grid import CONFIG_CLASSES
    from realctl.report import figures

    assert {k: v for k, v in CONFIG_CLASSES.items() if k != "probe"} == {
        n: config_class(n) for n in env_registry.ENVS
    }
    for name, env in env_registry.ENVS.items():
        assert figures.ENV_TITLES[name] == env.title
        assert figures.BOUNDS[(name, figures.RETURN)] == env.return_bounds


def test_importing_it_pulls_in_neither_torch_nor_gymnasium():
    code = "import sys, real.env_registry; print(sorted({'torch', 'gymnasium'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_a_new_continuous_env_runs_through_the_registry_alone(monkeypatch):
    """A toy env declared by one registry entry (tests/real/toy_env_entry.py) and one
    `ContinuousEnv` object (tests/real/toy_env.py), nothing else: a tiny REAL cell trains and
    evaluates on it, and the robustness pass sweeps its physical parameter. (Through the CLI, as
    an installed plugin: tests/test_e2e_plugin_env.py.)"""
    import io

    import numpy as np
    import torch

    from real import continuous_envs as ce
    from real import robustness as rb
    from real.config import default_robustness
    from real.continuous import run_continuous
    from real.rng import Rngs
    from real.sink import MemorySink
    from tests.real.toy_env_entry import ENV as entry

    monkeypatch.setitem(env_registry.ENVS, "toy_drift", entry)
    monkeypatch.delitem(ce._LOADED, "toy_drift", raising=False)
    assert "toy_drift" in env_registry.continuous_names()
    assert config_class("toy_drift") is ContinuousConfig

    torch.set_num_threads(1)
    cfg = ContinuousConfig(
        env="toy_drift", iterations=2, samples_per_iter=100, model_epochs=2,
        imagined_steps=400, eval_episodes=4, buffer_size=200, model_hidden=(16, 16),
    )  # fmt: skip
    sink = MemorySink()
    run_continuous(cfg, sink, Rngs.from_seed(0))
    ret = sink.curve("eval/return")
    assert len(ret) == 2 and all(-20.0 <= r <= 0.0 for r in ret)  # 20 steps of -x^2, |x| < 2
    assert "adversary/picks_worst" in sink.metrics

    state = torch.load(io.BytesIO(sink.artifacts["policy.pt"]), weights_only=True)
    policy = rb.load_policy(state, cfg)
    res = rb.continuous_robustness(policy, "toy_drift", default_robustness("toy_drift"))
    assert [p.params["gain"] for p in res.points if p.kind == "1d"] == [0.05, 0.1, 0.2]
    assert np.all(np.isfinite(res.mean)) and np.all(res.mean <= 0.0)
    with pytest.raises(ValueError, match="unknown continuous env 'toy_drft'"):
        ce.spec("toy_drft")
