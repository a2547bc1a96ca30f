"""The env registry: one entry per env the library runs, consistent with each family's own
tables, light to import, and strict about names."""

from __future__ import annotations

import subprocess
import sys

import pytest

from real import env_registry
from real.config import CONTINUOUS_ENVS, ContinuousConfig, FrozenLakeConfig


def test_the_registry_holds_exactly_the_envs_the_families_run():
    from real.continuous_envs import SPECS

    tabular = {n for n, e in env_registry.ENVS.items() if e.tabular}
    continuous = set(env_registry.ENVS) - tabular
    assert tabular == {"frozenlake"}
    assert continuous == set(CONTINUOUS_ENVS) == set(SPECS)
    for name, env in env_registry.ENVS.items():
        assert env.name == name
        assert env.config_class is (FrozenLakeConfig if env.tabular else ContinuousConfig)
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
        n: e.config_class for n, e in env_registry.ENVS.items()
    }
    for name, env in env_registry.ENVS.items():
        assert figures.ENV_TITLES[name] == env.title
        assert figures.BOUNDS[(name, figures.RETURN)] == env.return_bounds


def test_importing_it_pulls_in_neither_torch_nor_gymnasium():
    code = "import sys, real.env_registry; print(sorted({'torch', 'gymnasium'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
