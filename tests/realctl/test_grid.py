"""experiments.toml parsing: the shipped file is the thesis grid; bad input names its key."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import pytest

from real.config import FrozenLakeConfig
from realctl.grid import GridError, load, packaged_config, parse_seeds, study_files

ROOT = Path(__file__).resolve().parents[2]


def test_shipped_config_is_the_top_level_file():
    assert packaged_config().read_text() == (ROOT / "experiments.toml").read_text()
    shipped = study_files(packaged_config())
    assert [p.name for p in shipped] == [p.name for p in study_files(ROOT / "experiments.toml")]
    assert all(p.read_text() == (ROOT / "studies" / p.name).read_text() for p in shipped)


def test_users_profiles_in_the_config_studies_beside_it_run_by_name():
    raw = tomllib.loads((ROOT / "experiments.toml").read_text())
    assert set(raw["profiles"]) == {"paper", "quick", "smoke", "authors", "quick_authors"}
    exps = load(ROOT / "experiments.toml")
    for name in ("paper_v1", "tune_c3", "paper_bf16", "paper_scorer", "quick_gaussian"):
        assert name in exps.profiles and exps.cells("frozenlake", name)
    # A study extends the config's profiles: paper_bf16 is the paper profile at bf16.
    bf16 = exps.grid("pendulum", "paper_bf16").params
    assert bf16["precision"] == "bf16" and bf16["ppo_lr"] == exps.grid("pendulum").params["ppo_lr"]


def _with_study(tmp_path: Path, study: str, config: str = "") -> Path:
    tmp_path.mkdir(parents=True, exist_ok=True)
    cfg = tmp_path / "experiments.toml"
    cfg.write_text((ROOT / "experiments.toml").read_text() + config)
    (tmp_path / "studies").mkdir()
    (tmp_path / "studies" / "mine.toml").write_text(study)
    return cfg


def test_a_config_elsewhere_merges_only_its_own_studies(tmp_path):
    cfg = tmp_path / "experiments.toml"
    cfg.write_text((ROOT / "experiments.toml").read_text())
    assert "paper_v1" not in load(cfg).profiles  # no studies/ beside it
    exps = load(_with_study(tmp_path / "b", '[profiles.mine]\nextends = "quick"\n'))
    assert exps.cells("frozenlake", "mine") and "paper_v1" not in exps.profiles


def test_a_config_parses_once_per_text_and_again_when_a_file_changes(tmp_path):
    cfg = tmp_path / "experiments.toml"
    text = (ROOT / "experiments.toml").read_text()
    cfg.write_text(text)
    first = load(cfg)
    assert load(cfg) is first  # the same files' text: the same parse
    cfg.write_text(text.replace('seeds = "0-9"', 'seeds = "0-2"', 1))
    edited = load(cfg)
    assert edited is not first and len(edited.grid("frozenlake").seeds) == 3
    (tmp_path / "studies").mkdir()
    (tmp_path / "studies" / "mine.toml").write_text('[profiles.mine]\nextends = "quick"\n')
    assert "mine" in load(cfg).profiles and "mine" not in edited.profiles
    (tmp_path / "studies" / "mine.toml").write_text("[profiles.mine\n")
    with pytest.raises(GridError, match="TOML syntax"):
        load(cfg)


@pytest.mark.parametrize(
    ("study", "config", "where", "words"),
    [
        ('[profiles.quick]\ndescription = "again"\n', "", "profiles.quick", "also defined in"),
        ("[grids.x]\nenv = 'frozenlake'\n", "", "grids", "unknown table 'grids'"),
        (
            "[profiles.mine.frozenlake]\nparams = { delta = -1.0 }\n",
            "",
            "profiles.mine.frozenlake.params.delta",
            "",
        ),
        ("[profiles.mine]\nextends = 'nope'\n", "", "profiles.mine.extends", "unknown profile"),
    ],
)
def test_a_bad_study_is_one_error_naming_its_file_and_key(tmp_path, study, config, where, words):
    cfg = _with_study(tmp_path, study, config)
    with pytest.raises(GridError) as err:
        load(cfg)
    assert err.value.source == str(tmp_path / "studies" / "mine.toml")
    assert err.value.where == where and words in err.value.problem
    if "also defined" in words:
        assert str(cfg) in err.value.problem  # both files named


def test_paper_frozenlake_grid_is_the_thesis_grid():
    exps = load(ROOT / "experiments.toml")
    cells = exps.cells("frozenlake", "paper")
    assert len(cells) == 50  # (4 eps + mean) x 10 seeds
    real = sorted({c.eps for c in cells if c.variant == "real"})
    assert real == [0.0, 0.3, 0.6, 0.9]
    assert sorted({c.seed for c in cells}) == list(range(10))
    # The paper profile is the thesis's defaults, field for field.
    base = FrozenLakeConfig()
    cfg = cells[0].config
    for f in (
        "n_members",
        "hidden",
        "model_lr",
        "model_epochs",
        "model_batch",
        "buffer_size",
        "steps_per_iter",
        "total_samples",
        "imagined_episodes",
        "delta",
        "q_lr",
        "gamma",
        "eval_episodes",
        "slip_success",
        "map",
    ):
        assert getattr(cfg, f) == getattr(base, f), f
    assert len({c.key for c in cells}) == 50


def test_profiles_scale_the_grid():
    exps = load(ROOT / "experiments.toml")
    quick = exps.cells("frozenlake", "quick")
    assert len(quick) == 15 and quick[0].config.total_samples == 3000
    smoke = exps.cells("frozenlake", "smoke")
    assert sorted({c.seed for c in smoke}) == [0, 1]
    assert smoke[0].key != exps.cells("frozenlake", "paper")[0].key


def test_cli_narrowing():
    exps = load(ROOT / "experiments.toml")
    cells = exps.cells("frozenlake", "smoke", eps=(0.3,), seeds=(5,), variants=("real",))
    assert [(c.variant, c.eps, c.seed) for c in cells] == [("real", 0.3, 5)]


def test_seed_forms():
    assert parse_seeds("0-2", "s") == (0, 1, 2)
    assert parse_seeds("0,3,5-6", "s") == (0, 3, 5, 6)
    assert parse_seeds([4, 1], "s") == (4, 1)


GOOD = """
[grids.fl]
env = "frozenlake"
eps = [0.0, 0.3]
baselines = ["mean"]
seeds = "0-1"
[grids.fl.params]
total_samples = 300
[profiles.smoke.fl]
seeds = [0]
"""

BAD = [
    # (replace this, with this, expected key path in the error, expected words)
    ("eps = [0.0, 0.3]", "eps = [0.0, 0.3, 1.5]", "grids.fl.eps[2]", "must be in [0, 1]"),
    ("eps = [0.0, 0.3]", "eps = [0.0, nan]", "grids.fl.eps[1]", "finite"),
    ("eps = [0.0, 0.3]", "eps = [0.0, inf]", "grids.fl.eps[1]", "finite"),
    ("eps = [0.0, 0.3]", 'eps = [0.0, "x"]', "grids.fl.eps[1]", "must be a number"),
    ("eps = [0.0, 0.3]", "eps = []", "grids.fl.eps", "must not be empty"),
    ("eps = [0.0, 0.3]", "eps = 0.3", "grids.fl.eps", "must be a list"),
    ("eps = [0.0, 0.3]", "eps = [0.3, 0.3]", "grids.fl.eps[1]", "duplicate"),
    ("eps = [0.0, 0.3]", "epz = [0.0]", "grids.fl.epz", "did you mean 'eps'"),
    ('env = "frozenlake"', 'env = "frozenlak"', "grids.fl.env", "did you mean 'frozenlake'"),
    ('env = "frozenlake"', "", "grids.fl.env", "missing"),
    ('seeds = "0-1"', "seeds = []", "grids.fl.seeds", "must not be empty"),
    ('seeds = "0-1"', "seeds = [-1]", "grids.fl.seeds[0]", ">= 0"),
    ('seeds = "0-1"', "seeds = [0, 0]", "grids.fl.seeds", "duplicate seed"),
    ('seeds = "0-1"', 'seeds = "3-1"', "grids.fl.seeds", "empty range"),
    ('seeds = "0-1"', "seeds = [0.5]", "grids.fl.seeds[0]", "must be an integer"),
    ('baselines = ["mean"]', 'baselines = ["median"]', "grids.fl.baselines[0]", "unknown baseline"),
    (
        "total_samples = 300",
        "total_sample = 300",
        "grids.fl.params.total_sample",
        "did you mean 'total_samples'",
    ),
    ("total_samples = 300", "total_samples = 0", "grids.fl.params.total_samples", "must be > 0"),
    ("total_samples = 300", "total_samples = -5", "grids.fl.params.total_samples", "must be > 0"),
    (
        "total_samples = 300",
        'total_samples = "300"',
        "grids.fl.params.total_samples",
        "must be an integer",
    ),
    (
        "total_samples = 300",
        "total_samples = 3.5",
        "grids.fl.params.total_samples",
        "must be an integer",
    ),
    ("total_samples = 300", "model_lr = nan", "grids.fl.params.model_lr", "finite"),
    ("total_samples = 300", "delta = 1.5", "grids.fl.params.delta", "must be in [0, 1]"),
    ("total_samples = 300", "eps = 0.5", "grids.fl.params.eps", "set per cell"),
    ("total_samples = 300", 'map = "SFFF"', "grids.fl.params.map", "must be a list"),
    ("[profiles.smoke.fl]", "[profiles.smoke.fll]", "profiles.smoke.fll", "did you mean 'fl'"),
    ("seeds = [0]", "seedz = [0]", "profiles.smoke.fl.seedz", "did you mean 'seeds'"),
    (
        "seeds = [0]",
        "params = { imagined_episodes = 0 }",
        "profiles.smoke.fl.params.imagined_episodes",
        "> 0",
    ),
    ("[grids.fl.params]", "[grids.fl.params]]", "", "TOML syntax error"),
]


@pytest.mark.parametrize(("old", "new", "where", "words"), BAD, ids=[b[2] or b[3] for b in BAD])
def test_bad_config_names_key(tmp_path, old, new, where, words):
    assert old in GOOD
    path = tmp_path / "experiments.toml"
    path.write_text(GOOD.replace(old, new, 1))
    with pytest.raises(GridError) as info:
        load(path)
    msg = str(info.value)
    assert msg.startswith(str(path)), msg
    assert where in msg and words in msg, msg
    assert "\n" not in msg


def test_good_config_loads(tmp_path):
    path = tmp_path / "e.toml"
    path.write_text(GOOD)
    exps = load(path)
    assert len(exps.cells("fl")) == 6 and len(exps.cells("fl", "smoke")) == 3


def test_unknown_grid_and_profile_list_valid_ones(tmp_path):
    path = tmp_path / "e.toml"
    path.write_text(GOOD)
    exps = load(path)
    with pytest.raises(GridError, match=r"unknown grid 'f'.*valid: fl"):
        exps.cells("f")
    with pytest.raises(GridError, match=r"unknown profile 'smok'.*did you mean 'smoke'"):
        exps.cells("fl", "smok")


def test_toml_syntax_error_gives_line(tmp_path):
    path = tmp_path / "e.toml"
    path.write_text(GOOD.replace('seeds = "0-1"', 'seeds = "0-1'))
    with pytest.raises(GridError, match="line"):
        load(path)


def test_cell_params_hold_every_hyperparameter():
    exps = load(ROOT / "experiments.toml")
    cell = exps.cells("frozenlake", "paper")[0]
    params = cell.params()
    for f in ("model_lr", "imagined_episodes", "delta", "map", "seed", "eps", "variant"):
        assert f in params
    assert not math.isnan(float(params["model_lr"]))


def test_device_is_a_param_not_part_of_the_cell():
    exps = load(ROOT / "experiments.toml")
    cpu = exps.cells("cartpole", "smoke")
    gpu = exps.cells("cartpole", "smoke", device="cuda")
    assert [c.key for c in cpu] == [c.key for c in gpu]  # resumes, not restarts
    assert gpu[0].config.device == "cuda" and gpu[0].params()["device"] == "cuda"


# Hashes of paper cells as stored before any field was added after CELL_SCHEMA 1: a stored grid
# (one that spans sessions) must keep resuming when a config gains a field at its neutral value.
PINNED_KEYS = {
    ("frozenlake", "frozenlake-real-eps0-s0"): "1fe22dac6e170ad9",
    ("cartpole", "cartpole-real-eps0-s0"): "67206f29fe06a047",
    ("pendulum", "pendulum-real-eps0-s0"): "b86ee0ddd80e490b",
}


def test_added_fields_at_their_neutral_value_keep_the_cell_hash():
    import dataclasses

    from realctl.grid import ADDED_FIELDS, EXECUTION_FIELDS, SCHEMA1_FIELDS, _family

    exps = load(ROOT / "experiments.toml")
    for (grid, name), key in PINNED_KEYS.items():
        # paper_v1: the schema-1 settings (paper's PPO rate is not an added field).
        cell = next(c for c in exps.cells(grid, "paper_v1") if c.name == name)
        fam = _family(cell.env)
        names = {f.name for f in dataclasses.fields(cell.config)}
        # Every field is from schema 1, registered with its neutral value, or an execution
        # field (never hashed).
        assert names - SCHEMA1_FIELDS[fam] - set(EXECUTION_FIELDS) <= set(ADDED_FIELDS[fam]), grid
        neutral = dataclasses.replace(
            cell.config, **{k: v for k, v in ADDED_FIELDS[fam].items() if k in names}
        )
        assert dataclasses.replace(cell, config=neutral).key == key, grid


# What the paper and quick profiles of PPO_WINNER_GRIDS change against paper_v1 / quick_v1:
# the winners of the pre-registered PPO test and its amendment 2 (docs/studies/ppo-test.md), and
# each field's value in the v1 profiles (the thesis's: no clip, no early stop, its rate).
PPO_WINNER = {"ppo_max_grad_norm": 0.5, "ppo_target_kl": 0.02, "ppo_lr": 1e-3}
PPO_WINNER_GRIDS = ("cartpole", "pendulum")
PPO_V1 = {"ppo_max_grad_norm": None, "ppo_target_kl": None, "ppo_lr": 5e-3}


@pytest.mark.parametrize("profile", ["paper", "quick"])
def test_the_v1_profiles_differ_from_paper_and_quick_only_by_the_ppo_winner(profile):
    import dataclasses

    exps = load(ROOT / "experiments.toml")
    for grid in ("frozenlake", "cartpole", "pendulum"):
        new = {c.name: c for c in exps.cells(grid, profile)}
        old = {c.name: c for c in exps.cells(grid, f"{profile}_v1")}
        assert new.keys() == old.keys(), grid
        want = PPO_WINNER if grid in PPO_WINNER_GRIDS else {}
        for name, cell in new.items():
            fields = [f.name for f in dataclasses.fields(cell.config)]
            a, b = cell.config, old[name].config
            diff = {f: getattr(a, f) for f in fields if getattr(a, f) != getattr(b, f)}
            assert diff == want, name
            assert all(getattr(b, f) == PPO_V1[f] for f in want), name
            assert (cell.key == old[name].key) == (not want), name


def test_paper_c3_is_paper_at_the_first_tests_winner_and_keeps_its_runs_keys():
    """paper_c3 names the Pendulum paper runs made under candidate 3 (amendment 2's "Why"):
    the paper profile at the thesis's rate, with the keys those runs were stored under."""
    import dataclasses

    exps = load(ROOT / "experiments.toml")
    for grid in ("frozenlake", "cartpole", "pendulum"):
        new = {c.name: c for c in exps.cells(grid, "paper")}
        old = {c.name: c for c in exps.cells(grid, "paper_c3")}
        assert new.keys() == old.keys(), grid
        for name, cell in new.items():
            a, b = cell.config, old[name].config
            fields = [f.name for f in dataclasses.fields(a)]
            diff = {
                f: (getattr(a, f), getattr(b, f)) for f in fields if getattr(a, f) != getattr(b, f)
            }
            assert diff == ({"ppo_lr": (1e-3, 5e-3)} if grid != "frozenlake" else {}), name
    keys = {c.name: c.key for c in exps.cells("pendulum", "paper_c3")}
    assert keys["pendulum-real-eps0-s0"] == "4c5224f901da4e15"
    assert keys["pendulum-mean-s0"] == "54ce5517cff6ae62"


def test_an_added_field_off_its_neutral_value_changes_the_hash(monkeypatch):
    from realctl import grid as grid_mod

    exps = load(ROOT / "experiments.toml")
    cell = exps.cells("frozenlake", "paper_native")[0]  # numerics at its neutral value
    # Pretend `delta` were an added field. Off its neutral value it is hashed (as it always was);
    # at its neutral value it drops out of the hash.
    added = dict(grid_mod.ADDED_FIELDS["frozenlake"])  # the real added fields stay neutral

    # (ADDED_FIELDS is a constant: keys are cached per config and per cell, so each pretence
    # starts from a fresh cell and an empty cache.)
    def key() -> str:
        grid_mod._hashed_config.cache_clear()
        return dataclasses.replace(cell).key

    monkeypatch.setitem(grid_mod.ADDED_FIELDS, "frozenlake", {**added, "delta": 1.0})
    assert key() == PINNED_KEYS[("frozenlake", cell.name)]
    monkeypatch.setitem(grid_mod.ADDED_FIELDS, "frozenlake", {**added, "delta": 0.5})
    assert key() != PINNED_KEYS[("frozenlake", cell.name)]
    grid_mod._hashed_config.cache_clear()


@pytest.mark.parametrize(
    ("line", "where", "words"),
    [
        (
            'model = "gausian"',
            "grids.cp.params.model",
            "must be one of 'deterministic', 'gaussian'",
        ),
        ('bootstrap = "yes"', "grids.cp.params.bootstrap", "must be true or false"),
    ],
)
def test_bad_member_options_name_the_key(tmp_path, line, where, words):
    path = tmp_path / "experiments.toml"
    path.write_text(
        f'[grids.cp]\nenv = "cartpole"\neps = [0.0]\nseeds = [0]\n[grids.cp.params]\n{line}\n'
    )
    with pytest.raises(GridError) as info:
        load(path)
    assert where in str(info.value) and words in str(info.value), str(info.value)


def test_member_options_are_in_the_cell_hash():
    exps = load(ROOT / "experiments.toml")
    keys = {
        p: {c.name: c.key for c in exps.cells("cartpole", p)}
        for p in ("quick", "quick_gaussian", "quick_bootstrap")
    }
    name = "cartpole-real-eps0-s0"
    assert len({keys[p][name] for p in keys}) == 3
    cell = next(c for c in exps.cells("cartpole", "quick_gaussian") if c.name == name)
    assert cell.params()["model"] == "gaussian" and cell.params()["bootstrap"] == "False"
    fl = next(c for c in exps.cells("frozenlake", "paper_bootstrap") if c.name.endswith("s0"))
    assert fl.config.bootstrap and fl.params()["bootstrap"] == "True"


def test_a_switch_to_the_authors_code_changes_the_hash():
    import dataclasses

    exps = load(ROOT / "experiments.toml")
    cell = exps.cells("frozenlake", "paper_native")[0]  # numerics at its neutral value
    assert cell.key == PINNED_KEYS[("frozenlake", cell.name)]
    lowest = dataclasses.replace(cell.config, argmax_ties="lowest")
    assert dataclasses.replace(cell, config=lowest).key != cell.key


@pytest.mark.parametrize("kind", ["critic_min", "scorer"])
@pytest.mark.parametrize("base", ["paper", "authors", "smoke"])
def test_an_adversary_kind_profile_is_its_base_with_the_kind_and_the_same_baselines(base, kind):
    """`extends` + profile-wide params: the kind profile differs from its base only in REAL's
    adversary_kind, and its baseline cells have the base profile's keys (no adversary)."""
    import dataclasses

    exps = load(ROOT / "experiments.toml")
    for grid in ("frozenlake", "cartpole", "pendulum"):
        new = {c.name: c for c in exps.cells(grid, f"{base}_{kind}")}
        old = {c.name: c for c in exps.cells(grid, base)}
        assert new.keys() == old.keys(), grid
        for name, cell in new.items():
            a, b = cell.config, old[name].config
            fields = [f.name for f in dataclasses.fields(a)]
            diff = {f: getattr(a, f) for f in fields if getattr(a, f) != getattr(b, f)}
            assert diff == {"adversary_kind": kind}, name
            assert (cell.key == old[name].key) == (cell.variant == "mean"), name


def test_paper_bf16_and_fp32_are_paper_with_the_precision_and_its_keys():
    exps = load(ROOT / "experiments.toml")
    for precision in ("bf16", "fp32"):
        for grid in ("cartpole", "pendulum"):
            new = {c.name: c for c in exps.cells(grid, f"paper_{precision}")}
            old = {c.name: c for c in exps.cells(grid, "paper")}
            assert {n: c.key for n, c in new.items()} == {n: c.key for n, c in old.items()}
            for name, cell in new.items():
                assert cell.config == dataclasses_replace(old[name].config, precision=precision)


def dataclasses_replace(cfg, **kw):
    import dataclasses

    return dataclasses.replace(cfg, **kw)


EXTENDS = """
[grids.fl]
env = "frozenlake"
eps = [0.0]
seeds = [0, 1]

[grids.fl.params]
total_samples = 300

[profiles.small]
fl = { seeds = [0], params = { imagined_episodes = 10, model_epochs = 2 } }

[profiles.smaller]
extends = "small"
params = { model_epochs = 1 }
fl = { params = { eval_episodes = 5 } }
"""


def test_extends_merges_params_key_by_key_and_the_child_wins(tmp_path):
    path = tmp_path / "e.toml"
    path.write_text(EXTENDS)
    cfg = load(path).cells("fl", "smaller")[0].config
    assert (cfg.imagined_episodes, cfg.model_epochs, cfg.eval_episodes) == (10, 1, 5)
    assert [c.seed for c in load(path).cells("fl", "smaller")] == [0]  # the base's seeds


@pytest.mark.parametrize(
    ("old", "new", "where", "words"),
    [
        ('extends = "small"', 'extends = "smal"', "profiles.smaller.extends", "did you mean"),
        (
            "[profiles.small]\n",
            '[profiles.small]\nextends = "smaller"\n',
            "extends",
            "in a circle",
        ),
        (
            "params = { model_epochs = 1 }",
            "params = { model_epoch = 1 }",
            "profiles.smaller.params.model_epoch",
            "not a field",
        ),
        (
            "params = { model_epochs = 1 }",
            "params = { model_epochs = 0 }",
            "profiles.smaller.fl.params.model_epochs",
            "> 0",
        ),
    ],
)
def test_bad_extends_or_profile_params_name_the_key(tmp_path, old, new, where, words):
    assert old in EXTENDS
    path = tmp_path / "e.toml"
    path.write_text(EXTENDS.replace(old, new, 1))
    with pytest.raises(GridError) as info:
        load(path)
    msg = str(info.value)
    assert where in msg and words in msg and "\n" not in msg, msg
