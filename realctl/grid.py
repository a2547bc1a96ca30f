"""experiments.toml -> validated, frozen grids and the cells they expand to.

The file is parsed once. Every problem is a `GridError` naming the file, the key path
(``grids.frozenlake.eps[2]``) and what is wrong; the CLI prints it as one line and exits 2.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import hashlib
import itertools
import json
import math
import re
import tomllib
import types
import typing
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from real import env_registry
from real.config import (
    CONTINUOUS_ENVS,
    ROBUST_DEFAULTS,
    ConfigError,
    ContinuousConfig,
    FrozenLakeConfig,
    RobustnessConfig,
    config_class,
    neutral_values,
)
from realctl.probe import ProbeConfig
from realctl.schema import format_value, run_name, sweep_label

CELL_SCHEMA = 1  # bump when a change makes old finished runs incomparable

# The env registry's envs and the test suite's probe cell kind.
CONFIG_CLASSES: dict[str, type] = {
    **{name: config_class(name) for name in env_registry.ENVS},
    "probe": ProbeConfig,
}
# The envs a user may name (the probe is the test suite's own cell kind: accepted, not offered).
USER_ENVS = tuple(e for e in CONFIG_CLASSES if e != "probe")
GRID_KEYS = ("env", "eps", "baselines", "seeds", "params", "sweep", "sweep_mode", "description")
# A profile's own keys beside its grids: `extends` names the profile it starts from (its
# grids' overrides and robustness tables, params merged key by key, this profile's winning);
# `params` sets config fields for every grid whose config has them (under each grid's own params).
PROFILE_KEYS = ("description", "robustness", "extends", "params")
ROBUSTNESS_KEYS = ("sweep", "grid2d", "episodes", "seed", "claim_eps")
PROFILE_GRID_KEYS = ("eps", "baselines", "seeds", "params", "sweep", "sweep_mode")
# How a grid's [sweep] lists become combinations (each one a set of cells, like an eps value):
# "product": every combination; "ablation": the first values of every list (the reference),
# the last values (the other end, e.g. the authors' code), and every field changed alone from
# each of those two (in that order: both ends, then field by field).
SWEEP_MODES = ("product", "ablation")
BASELINES = ("mean",)
# Fields that the grid sets itself, per cell: never from [params].
CELL_FIELDS = ("variant", "eps")
# Where and how fast a cell runs, not what it is: left out of the cell hash, so a grid started
# on the CPU is resumed, not restarted, with --device cuda, and one started on a CPU with bf16
# units (precision "auto" -> bf16 on CartPole) resumes on one without (-> fp32). The value asked
# for is stored as a param; the precision used, as the run's realctl.precision tag.
EXECUTION_FIELDS = ("device", "precision")
# Before precision became an execution field, a cell holding precision "bf16" hashed with it;
# such stored runs are found under `Cell.legacy_keys` (fp32 cells hashed as they do now).
LEGACY_HASHED = {"continuous": {"precision": "bf16"}}
# Config fields as they were when CELL_SCHEMA 1 was set. A field added since is listed in
# ADDED_FIELDS with the value that gives the behaviour from before it existed; a cell holding
# that value hashes as if the field did not exist, so runs stored before it stay valid and a
# grid spanning sessions resumes across the change. A field at any other value enters the hash.
# (The neutral value is fixed here, not the dataclass default: changing a default changes hashes.)
SCHEMA1_FIELDS: dict[str, frozenset[str]] = {
    env_registry.TABULAR: frozenset(
        [
            "variant",
            "eps",
            "n_members",
            "hidden",
            "model_lr",
            "model_epochs",
            "model_batch",
            "buffer_size",
            "steps_per_iter",
            "total_samples",
            "imagined_episodes",
            "max_episode_steps",
            "delta",
            "q_lr",
            "gamma",
            "explore_eps",
            "eval_episodes",
            "slip_success",
            "map",
            "snapshot_samples",
        ]
    ),
    env_registry.CONTINUOUS: frozenset(
        [
            "env",
            "variant",
            "eps",
            "n_members",
            "model_hidden",
            "reward_hidden",
            "model_lr",
            "model_epochs",
            "model_batch",
            "buffer_size",
            "samples_per_iter",
            "iterations",
            "imagined_steps",
            "rollout_len",
            "delta",
            "policy_hidden",
            "critic_hidden",
            "policy_var",
            "ppo_epochs",
            "ppo_minibatch",
            "ppo_clip",
            "ppo_lr",
            "gamma",
            "gae_lambda",
            "adversary_hidden",
            "adversary_lr",
            "adversary_epochs",
            "eval_episodes",
            "device",
            "model_residual",
            "imagine_parallel",
            "log_timing",
        ]
    ),
}
# Each config class declares its added fields' neutral values beside the fields
# (`real.config.added`); a field added since CELL_SCHEMA 1 without one fails a test
# (tests/realctl/test_grid.py). (precision, added later too, is an execution field: never
# hashed, see EXECUTION_FIELDS.)
ADDED_FIELDS: dict[str, dict[str, Any]] = {
    env_registry.TABULAR: neutral_values(FrozenLakeConfig),
    env_registry.CONTINUOUS: neutral_values(ContinuousConfig),
}
DEVICES = ("cpu", "cuda", "auto")


class GridError(ValueError):
    """A bad experiments.toml or CLI selection: `where` is the key path, e.g. grids.x.eps[2]."""

    def __init__(self, source: str, where: str, problem: str) -> None:
        self.source, self.where, self.problem = source, where, problem
        prefix = f"{source}: " if source else ""
        super().__init__(f"{prefix}{where}: {problem}" if where else f"{prefix}{problem}")


@dataclass(frozen=True)
class Cell:
    """One run of the grid: an env, a variant ("real" with an eps, or a baseline) and a seed."""

    grid: str
    profile: str
    env: str
    variant: str
    eps: float | None
    seed: int
    config: Any  # FrozenLakeConfig | ContinuousConfig | ProbeConfig, frozen
    # The swept fields' values of this cell, in the grid's [sweep] order (empty: no sweep), and
    # those off their first listed value (what the run name shows).
    sweep: tuple[tuple[str, Any], ...] = ()
    sweep_changed: tuple[tuple[str, Any], ...] = ()

    @functools.cached_property
    def key(self) -> str:
        """Hash of the resolved cell: env, seed and every config field but the execution
        fields (the realctl.cell tag)."""
        return self._hash(_hashed_config(self.env, self.config))

    @property
    def legacy_keys(self) -> tuple[str, ...]:
        """Keys that runs of this cell stored by older code carry (`LEGACY_HASHED`): the runner
        and `status` count a run under any of them as this cell's."""
        extra = LEGACY_HASHED.get(_family(self.env), {})
        if not extra:
            return ()
        return (self._hash({**_hashed_config(self.env, self.config), **_jsonable(extra)}),)

    @property
    def keys(self) -> tuple[str, ...]:
        return (self.key, *self.legacy_keys)

    def _hash(self, fields: dict[str, Any]) -> str:
        payload = {
            "schema": CELL_SCHEMA,
            "env": self.env,
            "seed": self.seed,
            "config": fields,
        }
        blob = json.dumps(payload, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    @property
    def name(self) -> str:
        return run_name(self.grid, self.variant, self.eps, self.seed, self.sweep_changed)

    @property
    def sweep_label(self) -> str:
        """``"delta=1, argmax_ties=lowest"``: every swept field (the realctl.sweep tag); ""."""
        return sweep_label(self.sweep)

    def params(self) -> dict[str, str]:
        """Every hyperparameter as an MLflow param (strings)."""
        out = {"env": self.env, "seed": str(self.seed), "grid": self.grid, "profile": self.profile}
        for k, v in dataclasses.asdict(self.config).items():
            out[k] = json.dumps(v) if isinstance(v, (list, tuple)) else str(v)
        out["eps"] = "none" if self.eps is None else repr(float(self.eps))
        return out


@functools.lru_cache(maxsize=8192)
def _hashed_config(env: str, config: Any) -> dict[str, Any]:
    """`hashed_fields` as JSON-ready values, once per distinct config: the seeds of a grid share
    one config, and loading experiments.toml hashes every cell of every profile. Read-only."""
    return _jsonable(hashed_fields(env, config))


def _family(env: str) -> str:
    # The probe hashes as a continuous cell always did.
    return env_registry.TABULAR if env_registry.is_tabular(env) else env_registry.CONTINUOUS


def hashed_fields(env: str, config: Any) -> dict[str, Any]:
    """The config fields that identify a cell: all but execution settings, and but fields added
    after CELL_SCHEMA 1 that hold their neutral value (ADDED_FIELDS)."""
    added = ADDED_FIELDS.get(_family(env), {})
    # A baseline has no adversary: which kind the profile names is not part of what it is, so
    # a kind profile's baseline is the same cell as its base profile's.
    unused = ("adversary_kind",) if getattr(config, "variant", "real") == "mean" else ()
    return {
        k: v
        for k, v in dataclasses.asdict(config).items()
        if k not in EXECUTION_FIELDS and k not in unused and not (k in added and v == added[k])
    }


@dataclass(frozen=True)
class Grid:
    name: str
    env: str
    eps: tuple[float, ...]
    baselines: tuple[str, ...]
    seeds: tuple[int, ...]
    params: dict[str, Any]  # validated overrides of the config dataclass's defaults
    sweep: tuple[tuple[str, tuple[Any, ...]], ...] = ()  # (field, values) in file order
    sweep_mode: str = "product"

    def combinations(self) -> list[tuple[tuple[str, Any], ...]]:
        """The sweep's combinations, each ((field, value), ...) in the sweep's field order;
        [()] without a sweep. See `SWEEP_MODES`."""
        if not self.sweep:
            return [()]
        names = [k for k, _ in self.sweep]
        if self.sweep_mode == "product":
            return [
                tuple(zip(names, vals, strict=True))
                for vals in itertools.product(*(v for _, v in self.sweep))
            ]
        # Both anchors first, then field by field its arms from either end, so a grid cut
        # short still holds whole comparisons for its first fields.
        ref, alt = [v[0] for _, v in self.sweep], [v[-1] for _, v in self.sweep]
        combos = [ref, alt]
        for i, (_, values) in enumerate(self.sweep):
            for anchor in (ref, alt):
                combos += [[*anchor[:i], v, *anchor[i + 1 :]] for v in values if v != anchor[i]]
        out: list[tuple[tuple[str, Any], ...]] = []
        for c in combos:
            combo = tuple(zip(names, c, strict=True))
            if combo not in out:
                out.append(combo)
        return out


@dataclass(frozen=True)
class Experiments:
    """The whole parsed file: grids at the paper scale plus per-profile overrides."""

    source: str
    grids: dict[str, Grid]
    profiles: dict[str, dict[str, dict[str, Any]]]  # profile -> grid -> overrides
    descriptions: dict[str, str]
    # [robustness.<grid>] and [profiles.<p>.robustness.<grid>]: checked values, by key
    robust_base: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    robust_profiles: dict[str, dict[str, dict[str, Any]]] = dataclasses.field(default_factory=dict)
    bases: dict[str, str] = dataclasses.field(default_factory=dict)  # profile -> its `extends`

    def robustness(self, name: str, profile: str = "paper") -> RobustnessConfig:
        """The robustness sweep of grid `name` at `profile`: the env's defaults (issue 13),
        then [robustness.<grid>], then the profile's [profiles.<p>.robustness.<grid>]."""
        g = self.grid(name, profile)
        if g.env not in ROBUST_DEFAULTS:
            raise GridError(self.source, f"robustness.{name}", f"no sweep for env {g.env!r}")
        base = self.robust_base.get(name, {})
        over = self.robust_profiles.get(profile, {}).get(name, {})
        fields = {**ROBUST_DEFAULTS[g.env], **base, **over}
        try:
            return RobustnessConfig(env=g.env, **fields)
        except ConfigError as err:
            top = err.field.split(".")[0].split("[")[0]
            where = f"profiles.{profile}.robustness.{name}" if top in over else f"robustness.{name}"
            raise GridError(self.source, f"{where}.{err.field}", err.problem) from None

    def grid(self, name: str, profile: str = "paper") -> Grid:
        """The grid `name` with `profile`'s overrides applied (validated)."""
        if name not in self.grids:
            raise GridError(self.source, "", _unknown("grid", name, self.grids))
        if profile not in self.profiles:
            raise GridError(self.source, "", _unknown("profile", profile, self.profiles))
        base = self.grids[name]
        over = self.profiles[profile].get(name, {})
        g = Grid(
            name=name,
            env=base.env,
            eps=over.get("eps", base.eps),
            baselines=over.get("baselines", base.baselines),
            seeds=over.get("seeds", base.seeds),
            params={**base.params, **over.get("params", {})},
            sweep=over.get("sweep", base.sweep),
            sweep_mode=over.get("sweep_mode", base.sweep_mode),
        )
        for key, _ in g.sweep:
            if key in g.params:
                where = f"profiles.{profile}.{name}" if "sweep" in over else f"grids.{name}"
                raise GridError(
                    self.source, f"{where}.sweep.{key}", "is also set in params; set it in one"
                )
        return g

    def cells(
        self,
        name: str,
        profile: str = "paper",
        *,
        eps: tuple[float, ...] | None = None,
        seeds: tuple[int, ...] | None = None,
        variants: tuple[str, ...] | None = None,
        device: str | None = None,
        precision: str | None = None,
    ) -> list[Cell]:
        """Expand a grid into cells: real x eps x seed, then each baseline x seed.

        `eps`, `seeds` and `variants` narrow (or, for eps and seeds, replace) the grid's lists,
        as the CLI's --eps, --seeds and --variants do; `device` (cpu, cuda, auto) sets where
        the cells of envs with a torch device (cartpole, pendulum) run, and `precision` (auto,
        fp32, bf16) their model fit's matrix precision, over the file's value.
        """
        g = self.grid(name, profile)
        eps_list = g.eps if eps is None else eps
        seed_list = g.seeds if seeds is None else seeds
        cls = CONFIG_CLASSES[g.env]
        specs: list[tuple[str, float | None]] = [("real", e) for e in eps_list]
        specs += [(b, None) for b in g.baselines]
        if variants is not None:
            specs = [s for s in specs if s[0] in variants]
        cells: list[Cell] = []
        where = (
            f"profiles.{profile}.{name}.params" if profile != "paper" else f"grids.{name}.params"
        )
        over = self.profiles[profile].get(name, {})
        sweep_where = (
            f"profiles.{profile}.{name}.sweep" if "sweep" in over else f"grids.{name}.sweep"
        )
        first = {k: v[0] for k, v in g.sweep}
        names = {f.name for f in dataclasses.fields(cls)}
        for combo in g.combinations():
            changed = tuple((k, v) for k, v in combo if v != first[k])
            for variant, e in specs:
                # The seed is the cell's, not its config's: one config serves every seed.
                fields = dict(g.params, variant=variant, eps=0.0 if e is None else e)
                fields.update(combo)
                if g.env in CONTINUOUS_ENVS:
                    fields["env"] = g.env
                if device is not None and "device" in names:
                    fields["device"] = device
                if precision is not None and "precision" in names:
                    fields["precision"] = precision
                try:
                    config = cls(**fields)
                except ConfigError as err:
                    at = sweep_where if err.field in dict(combo) else where
                    raise GridError(self.source, f"{at}.{err.field}", err.problem) from None
                for seed in seed_list:
                    cells.append(
                        Cell(name, profile, g.env, variant, e, seed, config, combo, changed)
                    )
        seen: dict[str, Cell] = {}
        for c in cells:
            if c.key in seen:
                raise GridError(self.source, f"grids.{name}", f"duplicate cell {c.name}")
            seen[c.key] = c
        return cells


# ------------------------------------------------------------------------------- loading


def packaged_config() -> Path:
    return Path(str(resources.files("realctl") / "experiments.toml"))


def default_config_path(config: Path | None) -> Path:
    """--config, else ./experiments.toml, else the copy shipped in the package."""
    if config is not None:
        return config
    local = Path("experiments.toml")
    return local if local.is_file() else packaged_config()


STUDIES = "studies"


def study_files(config_path: Path) -> list[Path]:
    """The study files merged into a config: ``studies/*.toml`` beside it, by name."""
    return sorted((config_path.parent / STUDIES).glob("*.toml"))


def _read_text(path: Path) -> str:
    try:
        return path.read_text()
    except OSError as err:
        raise GridError(str(path), "", f"cannot read: {err.strerror or err}") from None


def _parse_toml(source: str, text: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise GridError(source, "", f"TOML syntax error: {err}") from None


# Parsed configs by their files' contents: a report reads the config several times, and a parse
# validates every grid under every profile (~2 s with the studies' profiles). Experiments is
# frozen and nothing mutates its tables, so one parse serves every caller of the same text.
_PARSED: dict[tuple[tuple[str, str], ...], Experiments] = {}
_PARSED_MAX = 8


def load(config: Path | None = None) -> Experiments:
    """Parse and validate experiments.toml (see `default_config_path`) with the study files
    beside it (`study_files`): the profiles of studies (PPO tests, precision, adversary kinds,
    member diversity), which run by name like the config's own. A study holds profiles only; a
    profile defined twice is an error naming both files, and an error in a study's profile
    names the study's file. The same files' text parses once per process."""
    path = default_config_path(config)
    texts = tuple((str(p), _read_text(p)) for p in (path, *study_files(path)))
    hit = _PARSED.get(texts)
    if hit is not None:
        return hit
    exps = _load(texts)
    if len(_PARSED) >= _PARSED_MAX:
        _PARSED.pop(next(iter(_PARSED)))
    _PARSED[texts] = exps
    return exps


def _load(texts: tuple[tuple[str, str], ...]) -> Experiments:
    (source, text), studies = texts[0], texts[1:]
    raw = _parse_toml(source, text)
    origin: dict[str, str] = {}
    for study, study_text in studies:
        extra = _parse_toml(study, study_text)
        _check_keys(extra, ("profiles",), "", study, what="table")
        mine = _table(extra.get("profiles", {}), "profiles", study)
        profiles = raw.setdefault("profiles", {})
        if not isinstance(profiles, dict):
            break  # parse names the bad [profiles] of the config itself
        for name, table in mine.items():
            if name in profiles:
                other = origin.get(name, source)
                raise GridError(study, f"profiles.{name}", f"is also defined in {other}")
            profiles[name] = table
            origin[name] = study
    try:
        return parse(raw, source)
    except GridError as err:
        name = err.where.split(".")[1] if err.where.startswith("profiles.") else ""
        if name in origin:
            raise GridError(origin[name], err.where, err.problem) from None
        raise


def parse(raw: dict[str, Any], source: str = "experiments.toml") -> Experiments:
    _check_keys(raw, ("grids", "profiles", "robustness"), "", source)
    grids_raw = _table(raw.get("grids"), "grids", source)
    if not grids_raw:
        raise GridError(source, "grids", "no grids defined")
    grids = {name: _parse_grid(name, g, source) for name, g in grids_raw.items()}
    profiles_raw = _table(raw.get("profiles", {}), "profiles", source)
    profiles: dict[str, dict[str, dict[str, Any]]] = {"paper": {}}
    descriptions: dict[str, str] = {}
    robust_base = _parse_robustness(raw.get("robustness"), "robustness", source, grids)
    robust_profiles: dict[str, dict[str, dict[str, Any]]] = {}
    own: dict[str, dict[str, dict[str, Any]]] = {}
    bases: dict[str, str] = {}
    for pname, praw in profiles_raw.items():
        where = f"profiles.{pname}"
        praw = _table(praw, where, source)
        _check_keys(praw, (*PROFILE_KEYS, *grids), where, source, what="key or grid")
        descriptions[pname] = str(praw.get("description", ""))
        robust_profiles[pname] = _parse_robustness(
            praw.get("robustness"), f"{where}.robustness", source, grids
        )
        if "extends" in praw:
            base = praw["extends"]
            if not isinstance(base, str) or base not in profiles_raw.keys() | {"paper"}:
                names = sorted(profiles_raw.keys() | {"paper"})
                raise GridError(source, f"{where}.extends", _unknown("profile", str(base), names))
            bases[pname] = base
        shared = _table(praw.get("params", {}), f"{where}.params", source)
        prof: dict[str, dict[str, Any]] = {}
        for gname in grids:
            over = dict(_table(praw.get(gname, {}), f"{where}.{gname}", source))
            gwhere = f"{where}.{gname}"
            _check_keys(over, PROFILE_GRID_KEYS, gwhere, source)
            fields = {f.name for f in dataclasses.fields(CONFIG_CLASSES[grids[gname].env])}
            mine = {k: v for k, v in shared.items() if k in fields}
            if mine:
                over["params"] = {**mine, **over.get("params", {})}
            if over:
                prof[gname] = _parse_lists(over, gwhere, source, grids[gname].env)
        own[pname] = prof
        every = set().union(*(dataclasses.fields(c) for c in CONFIG_CLASSES.values()))
        for key in shared.keys() - {f.name for f in every}:
            raise GridError(source, f"{where}.params.{key}", "is not a field of any grid's config")
    for pname in own:
        profiles[pname] = _extended(pname, own, bases, robust_profiles, source)
    exps = Experiments(
        source, grids, profiles, descriptions, robust_base, robust_profiles, dict(bases)
    )
    # Expand every grid under every profile now, so a bad value anywhere fails before any run.
    for pname in profiles:
        for gname in grids:
            exps.cells(gname, pname)
            if grids[gname].env in ROBUST_DEFAULTS:
                exps.robustness(gname, pname)
    return exps


def _extended(
    pname: str,
    own: dict[str, dict[str, dict[str, Any]]],
    bases: dict[str, str],
    robust: dict[str, dict[str, dict[str, Any]]],
    source: str,
) -> dict[str, dict[str, Any]]:
    """Profile `pname`'s grid overrides with its `extends` chain applied (the base's first,
    params merged key by key); fills in the robustness tables it inherits. A cycle is an error."""
    chain = [pname]
    while chain[-1] in bases:
        nxt = bases[chain[-1]]
        if nxt in chain:
            loop = " -> ".join([*chain, nxt])
            raise GridError(
                source, f"profiles.{pname}.extends", f"profiles extend in a circle: {loop}"
            )
        chain.append(nxt)
    merged: dict[str, dict[str, Any]] = {}
    for name in reversed(chain):  # the root first, pname last
        for gname, over in own.get(name, {}).items():
            cur = dict(merged.get(gname, {}))
            params = {**cur.get("params", {}), **over.get("params", {})}
            cur.update(over)
            if params:
                cur["params"] = params
            merged[gname] = cur
    for name in chain[1:]:  # the nearest base's robustness table wins
        for gname, table in robust.get(name, {}).items():
            robust[pname].setdefault(gname, table)
    return merged


def _parse_robustness(
    raw: Any, where: str, source: str, grids: dict[str, Grid]
) -> dict[str, dict[str, Any]]:
    """[robustness.<grid>] tables -> {grid: {key: checked value}} (RobustnessConfig checks
    the values against the env when the sweep is resolved)."""
    out: dict[str, dict[str, Any]] = {}
    for gname, table in _table(raw, where, source).items():
        gwhere = f"{where}.{gname}"
        if gname not in grids:
            raise GridError(source, gwhere, _unknown("grid", gname, grids))
        if grids[gname].env not in ROBUST_DEFAULTS:
            raise GridError(source, gwhere, f"env {grids[gname].env!r} has no robustness sweep")
        table = _table(table, gwhere, source)
        _check_keys(table, ROBUSTNESS_KEYS, gwhere, source)
        vals: dict[str, Any] = {}
        if "sweep" in table:
            sweep = _table(table["sweep"], f"{gwhere}.sweep", source)
            if not sweep:
                raise GridError(source, f"{gwhere}.sweep", "must name at least one parameter")
            vals["sweep"] = tuple(
                (name, _coerce(v, tuple[float, ...], f"{gwhere}.sweep.{name}", source))
                for name, v in sweep.items()
            )
        if "grid2d" in table:
            vals["grid2d"] = _coerce(table["grid2d"], tuple[str, ...], f"{gwhere}.grid2d", source)
        for key, hint in (("episodes", int), ("seed", int), ("claim_eps", float)):
            if key in table:
                vals[key] = _coerce(table[key], hint, f"{gwhere}.{key}", source)
        out[gname] = vals
    return out


def _parse_grid(name: str, raw: Any, source: str) -> Grid:
    where = f"grids.{name}"
    raw = _table(raw, where, source)
    _check_keys(raw, GRID_KEYS, where, source)
    if "env" not in raw:
        raise GridError(source, f"{where}.env", "missing (one of " + ", ".join(USER_ENVS) + ")")
    env = raw["env"]
    if env not in CONFIG_CLASSES:
        raise GridError(source, f"{where}.env", _unknown("env", env, USER_ENVS))
    lists = _parse_lists(raw, where, source, env)
    if "seeds" not in lists:
        raise GridError(source, f"{where}.seeds", "missing")
    return Grid(
        name=name,
        env=env,
        eps=lists.get("eps", ()),
        baselines=lists.get("baselines", ()),
        seeds=lists["seeds"],
        params=lists.get("params", {}),
        sweep=lists.get("sweep", ()),
        sweep_mode=lists.get("sweep_mode", "product"),
    )


def _parse_lists(raw: dict[str, Any], where: str, source: str, env: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if "eps" in raw:
        out["eps"] = parse_eps_list(raw["eps"], f"{where}.eps", source)
    if "baselines" in raw:
        vals = raw["baselines"]
        if not isinstance(vals, list) or not all(isinstance(v, str) for v in vals):
            raise GridError(source, f"{where}.baselines", "must be a list of strings")
        for i, v in enumerate(vals):
            if v not in BASELINES:
                raise GridError(
                    source, f"{where}.baselines[{i}]", _unknown("baseline", v, BASELINES)
                )
        out["baselines"] = tuple(vals)
    if "seeds" in raw:
        out["seeds"] = parse_seeds(raw["seeds"], f"{where}.seeds", source)
    if "params" in raw:
        out["params"] = _parse_params(raw["params"], f"{where}.params", source, CONFIG_CLASSES[env])
    if "sweep" in raw:
        out["sweep"] = _parse_sweep(raw["sweep"], f"{where}.sweep", source, CONFIG_CLASSES[env])
    if "sweep_mode" in raw:
        mode = raw["sweep_mode"]
        if mode not in SWEEP_MODES:
            raise GridError(
                source, f"{where}.sweep_mode", _unknown("sweep mode", str(mode), SWEEP_MODES)
            )
        out["sweep_mode"] = mode
    if not out.get("eps", (0,)) and not out.get("baselines", ("mean",)):
        raise GridError(source, f"{where}.eps", "must not be empty when there are no baselines")
    return out


def parse_eps_list(value: Any, where: str, source: str = "") -> tuple[float, ...]:
    if isinstance(value, str):  # CLI form "0,0.3"
        parts = [p.strip() for p in value.split(",") if p.strip()]
        try:
            value = [float(p) for p in parts]
        except ValueError:
            raise GridError(
                source, where, f"not a comma-separated list of numbers: {value!r}"
            ) from None
    if not isinstance(value, list):
        raise GridError(source, where, f"must be a list of numbers, got {_tname(value)}")
    if not value:
        raise GridError(source, where, "must not be empty")
    out = []
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise GridError(source, f"{where}[{i}]", f"must be a number, got {_tname(v)}")
        if not math.isfinite(v):
            raise GridError(source, f"{where}[{i}]", f"must be finite, got {v}")
        if not 0.0 <= v <= 1.0:
            raise GridError(source, f"{where}[{i}]", f"must be in [0, 1], got {v}")
        out.append(float(v))
    for i, v in enumerate(out):
        if v in out[:i]:
            raise GridError(source, f"{where}[{i}]", f"duplicate value {v}")
    return tuple(out)


_RANGE = re.compile(r"^\s*(\d+)\s*-\s*(\d+)\s*$")


def parse_seeds(value: Any, where: str, source: str = "") -> tuple[int, ...]:
    """Seeds as a list of ints, a range "0-9", or a comma list "0,3,5" (mixes allowed)."""
    items: list[int] = []
    if isinstance(value, str):
        for part in value.split(","):
            if not part.strip():
                continue
            m = _RANGE.match(part)
            if m:
                lo, hi = int(m.group(1)), int(m.group(2))
                if hi < lo:
                    raise GridError(source, where, f"empty range {part.strip()!r}")
                items.extend(range(lo, hi + 1))
            elif part.strip().isdigit():
                items.append(int(part))
            else:
                raise GridError(source, where, f"not a seed, range or list: {part.strip()!r}")
    elif isinstance(value, list):
        for i, v in enumerate(value):
            if isinstance(v, bool) or not isinstance(v, int):
                raise GridError(source, f"{where}[{i}]", f"must be an integer, got {_tname(v)}")
            if v < 0:
                raise GridError(source, f"{where}[{i}]", f"must be >= 0, got {v}")
            items.append(v)
    else:
        raise GridError(
            source, where, f'must be a list of integers or a range like "0-9", got {_tname(value)}'
        )
    if not items:
        raise GridError(source, where, "must not be empty")
    dup = [s for i, s in enumerate(items) if s in items[:i]]
    if dup:
        raise GridError(source, where, f"duplicate seed {dup[0]}")
    return tuple(items)


def _parse_params(raw: Any, where: str, source: str, cls: type) -> dict[str, Any]:
    raw = _table(raw, where, source)
    hints = typing.get_type_hints(cls)
    allowed = [f.name for f in dataclasses.fields(cls) if f.name not in CELL_FIELDS]
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if key in CELL_FIELDS:
            raise GridError(
                source, f"{where}.{key}", "is set per cell by the grid (eps list, baselines)"
            )
        if key not in allowed:
            raise GridError(source, f"{where}.{key}", _unknown("key", key, allowed))
        out[key] = _coerce(value, hints[key], f"{where}.{key}", source)
    return out


def _parse_sweep(
    raw: Any, where: str, source: str, cls: type
) -> tuple[tuple[str, tuple[Any, ...]], ...]:
    """[sweep]: field = [value, ...] for any config field but the per-cell ones (and env)."""
    raw = _table(raw, where, source)
    if not raw:
        raise GridError(source, where, "must list at least one field")
    hints = typing.get_type_hints(cls)
    allowed = [f.name for f in dataclasses.fields(cls) if f.name not in (*CELL_FIELDS, "env")]
    out = []
    for key, values in raw.items():
        if key in (*CELL_FIELDS, "env"):
            raise GridError(
                source, f"{where}.{key}", "is set per cell by the grid (eps list, baselines, env)"
            )
        if key not in allowed:
            raise GridError(source, f"{where}.{key}", _unknown("key", key, allowed))
        if not isinstance(values, list) or not values:
            raise GridError(source, f"{where}.{key}", "must be a non-empty list of values")
        vals = tuple(
            _coerce(v, hints[key], f"{where}.{key}[{i}]", source) for i, v in enumerate(values)
        )
        for i, v in enumerate(vals):
            if v in vals[:i]:
                raise GridError(source, f"{where}.{key}[{i}]", f"duplicate value {format_value(v)}")
        out.append((key, vals))
    return tuple(out)


def _coerce(value: Any, hint: Any, where: str, source: str) -> Any:
    """Check a TOML value against a dataclass field's type; lists become tuples."""
    origin = typing.get_origin(hint)
    if origin is typing.Literal:
        options = typing.get_args(hint)
        if value not in options:
            raise GridError(
                source, where, f"must be one of {', '.join(map(repr, options))}, got {value!r}"
            )
        return value
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(hint):
            try:
                return _coerce(value, arg, where, source)
            except GridError:
                continue
        raise GridError(source, where, f"has the wrong type ({_tname(value)})")
    if origin is tuple:
        (item,) = typing.get_args(hint)[:1]
        if not isinstance(value, list):
            raise GridError(source, where, f"must be a list, got {_tname(value)}")
        return tuple(_coerce(v, item, f"{where}[{i}]", source) for i, v in enumerate(value))
    if hint is bool:
        if not isinstance(value, bool):
            raise GridError(source, where, f"must be true or false, got {_tname(value)}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise GridError(source, where, f"must be an integer, got {_tname(value)}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise GridError(source, where, f"must be a number, got {_tname(value)}")
        if not math.isfinite(value):
            raise GridError(source, where, f"must be finite, got {value}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise GridError(source, where, f"must be a string, got {_tname(value)}")
        return value
    return value


def _table(value: Any, where: str, source: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise GridError(source, where, f"must be a table, got {_tname(value)}")
    return value


def _check_keys(
    raw: dict[str, Any], allowed: typing.Iterable[str], where: str, source: str, what: str = "key"
) -> None:
    allowed = list(allowed)
    for key in raw:
        if key not in allowed:
            path = f"{where}.{key}" if where else key
            raise GridError(source, path, _unknown(what, key, allowed))


def _unknown(what: str, name: str, valid: typing.Iterable[str]) -> str:
    valid = list(valid)
    close = difflib.get_close_matches(str(name), valid, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return f"unknown {what} {name!r}{hint} (valid: {', '.join(valid)})"


def _tname(value: Any) -> str:
    return {
        bool: "boolean",
        int: "integer",
        float: "number",
        str: "string",
        list: "list",
        dict: "table",
    }.get(type(value), type(value).__name__)


def _jsonable(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    return value
