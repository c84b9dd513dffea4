"""Sweep specifications: planners x conditions x trials, read from TOML and validated
before any work, and the tasks (one per episode) they expand to.

A spec file has four tables::

    [sweep]       name, seed, trials, planners; optional description, paper_figure,
                  time_domain (the condition of the time-domain plot), shared_worlds
    [scenario]    the base scenario: any scenario field, and ``config = "file.toml"``
                  (relative to the spec) to start from a scenario file
    [grid]        scenario field -> list of values; every combination is a condition
    [[conditions]] explicit conditions: an optional ``name`` and any scenario fields
    [variants.NAME] a planner variant: ``planner`` (a planner name) and the scenario fields
                  it sets over every condition's (e.g. ``tree_leaf_value = "mpc"``); NAME
                  is then a planner of the sweep like any other

Each episode's seed derives from (sweep seed, condition name, trial) only, so a result does
not depend on the planner, on the worker that ran it or on the order of the tasks, and every
planner of a condition faces the same worlds (common random numbers). A variant's fields
change its planner's settings, never the world: they are kept out of the spec's hash, and
the store refuses a variant whose fields changed since its episodes were stored. A spec built with
``shared_worlds`` (stress tests, tuning) leaves the condition out, so that trial ``k`` is
the same world in every condition as well.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from dualctrl_sim.scenario import ConfigError, Scenario, build_scenario, load_toml, read_toml

SWEEP_KEYS = {
    "name", "seed", "trials", "planners", "description", "paper_figure", "time_domain",
    "shared_worlds",
}  # fmt: skip
TABLES = {"sweep", "scenario", "grid", "conditions", "variants"}
SpecT = TypeVar("SpecT")
PAPER_FIGURES = ("noise", "lower_bound", "bounding")  # two figures and Table II


@dataclass(frozen=True)
class Condition:
    """One setting of the world and planners: its name, the fields it sets over the base
    scenario, and the resulting scenario (whose ``seed`` each task replaces)."""

    name: str
    overrides: dict[str, Any]
    scenario: Scenario


@dataclass(frozen=True)
class Variant:
    """A planner variant of a spec: its name, the planner it runs and the scenario fields it
    sets over every condition's."""

    name: str
    planner: str
    overrides: dict[str, Any]


@dataclass(frozen=True)
class EpisodeTask:
    """One episode of a sweep, picklable so that any executor can run it: ``planner`` is
    the name it is stored under (a variant's name), ``policy`` the planner that runs it."""

    spec_hash: str
    planner: str
    condition: str
    trial: int
    seed: int
    scenario: Scenario
    policy: str

    @property
    def key(self) -> tuple[str, str, str, int]:
        """The identity of the episode in the results store."""
        return (self.spec_hash, self.planner, self.condition, self.trial)


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep. ``spec_hash`` identifies what decides each episode's result (the
    seed and every condition's scenario), not the planners or the trial count: adding
    planners or trials to a spec extends its sweep and keeps what was run."""

    name: str
    seed: int
    trials: int
    planners: tuple[str, ...]
    conditions: tuple[Condition, ...]
    source: str
    description: str = ""
    paper_figure: str = ""
    time_domain: str = ""
    kind: str = "sweep"  # sweep | stress | tuning: how the report shows it
    # True: trial k is the same world in every condition (its seed ignores the condition's
    # name), so conditions are compared on common random numbers too.
    shared_worlds: bool = False
    variants: tuple[Variant, ...] = ()

    @property
    def spec_hash(self) -> str:
        """A short hash of the seed and of every condition's scenario, given by the fields
        that differ from the defaults (so a scenario field added later, at a default that
        keeps the old behaviour, leaves existing stores valid)."""
        content: dict[str, Any] = {
            "seed": self.seed,
            "conditions": [[c.name, changed_fields(c.scenario)] for c in self.conditions],
        }
        if self.shared_worlds:  # only when set, so the hashes of older stores stay valid
            content["shared_worlds"] = True
        text = json.dumps(content, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def trial_seed(self, condition: Condition, trial: int) -> int:
        """The scenario seed of one (condition, trial): the condition's name is left out with
        ``shared_worlds``."""
        return episode_seed(self.seed, "" if self.shared_worlds else condition.name, trial)

    def tasks(self) -> list[EpisodeTask]:
        """Every episode of the sweep, condition by condition, trial by trial."""
        digest = self.spec_hash
        variants = {v.name: v for v in self.variants}
        out = []
        for condition in self.conditions:
            for trial in range(self.trials):
                seed = self.trial_seed(condition, trial)
                scenario = condition.scenario.replace(seed=seed)
                for planner in self.planners:
                    variant = variants.get(planner)
                    if variant is None:
                        task_scenario, policy = scenario, planner
                    else:
                        task_scenario = scenario.replace(**variant.overrides)
                        policy = variant.planner
                    out.append(EpisodeTask(digest, planner, condition.name, trial, seed,
                                           task_scenario, policy))  # fmt: skip
        return out


# Fields added at a default that changed what an episode does: a hash compares them with
# the behaviour the stores written before had, so those stores are not taken for the new
# behaviour's (the MPC baselines solved their LP with OSQP until the simplex became the
# default; docs/FIDELITY.md).
HASHED_FROM = {"mpc_solver": "osqp"}


def changed_fields(scenario: Scenario) -> dict[str, Any]:
    """The fields of ``scenario`` that differ from the defaults (from ``HASHED_FROM`` for
    those in it): what a hash of it covers, so that a field added later at a default that
    keeps the old behaviour changes no hash, and one whose default changed it does."""
    defaults = Scenario().to_dict() | HASHED_FROM
    return {k: v for k, v in scenario.to_dict().items() if v != defaults[k]}


def episode_seed(sweep_seed: int, condition: str, trial: int) -> int:
    """The scenario seed of one (condition, trial): a 63-bit integer drawn from a
    ``SeedSequence`` of the sweep seed, a hash of the condition's name and the trial."""
    name_key = int.from_bytes(hashlib.sha256(condition.encode()).digest()[:8], "little")
    state = np.random.SeedSequence([sweep_seed, name_key, trial]).generate_state(1, np.uint64)
    return int(state[0] >> np.uint64(1))


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep spec; every error is one ConfigError line naming the file."""
    return load_spec_file(path, "sweep spec", parse_sweep)


def load_spec_file(
    path: str | Path, what: str, parse: Callable[[dict[str, Any], Path], SpecT]
) -> SpecT:
    """Read the TOML spec file at ``path`` (a ``what``) and ``parse`` it; every error is one
    ConfigError line naming the file."""
    path = Path(path)
    data = read_toml(path, what)
    try:
        return parse(data, path)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def check_tables(data: dict[str, Any], tables: set[str]) -> None:
    """Refuse a top-level table or key of a spec file that is not one of ``tables``."""
    unknown = sorted(set(data) - tables)
    if unknown:
        raise ConfigError(f"unknown table or key {unknown[0]!r} (expected {sorted(tables)})")


def parse_sweep(data: dict[str, Any], path: Path) -> SweepSpec:
    """A validated SweepSpec from the tables of a spec file at ``path``."""
    check_tables(data, TABLES)
    sweep = read_table(data, "sweep")
    extra = sorted(set(sweep) - SWEEP_KEYS)
    if extra:
        raise ConfigError(f"[sweep]: unknown key {extra[0]!r} (known: {sorted(SWEEP_KEYS)})")
    name = read_string(sweep, "name", required=True)
    seed = read_integer(sweep, "seed", minimum=0)
    trials = read_integer(sweep, "trials", minimum=1)
    variants = read_variants(read_table(data, "variants"))
    planners = read_planners(sweep.get("planners"), variants=variants)
    paper_figure = read_string(sweep, "paper_figure")
    if paper_figure and paper_figure not in PAPER_FIGURES:
        raise ConfigError(
            f"[sweep] paper_figure: expected one of {list(PAPER_FIGURES)}, got {paper_figure!r}"
        )
    base = base_scenario(read_table(data, "scenario"), path)
    conditions = build_conditions(base, read_table(data, "grid"), data.get("conditions", []))
    time_domain = read_string(sweep, "time_domain")
    shared_worlds = sweep.get("shared_worlds", False)
    if not isinstance(shared_worlds, bool):
        raise ConfigError(f"[sweep] shared_worlds: expected true or false, got {shared_worlds!r}")
    check_variants(variants, conditions)
    names = [c.name for c in conditions]
    if time_domain and time_domain not in names:
        raise ConfigError(f"[sweep] time_domain: no condition named {time_domain!r} in {names}")
    return SweepSpec(
        name=name,
        seed=seed,
        trials=trials,
        planners=planners,
        conditions=tuple(conditions),
        source=path.read_text(),
        description=read_string(sweep, "description"),
        paper_figure=paper_figure,
        time_domain=time_domain,
        shared_worlds=shared_worlds,
        variants=variants,
    )


def read_table(data: dict[str, Any], name: str) -> dict[str, Any]:
    """The table ``[name]`` of a spec file (empty if absent)."""
    value = data.get(name, {})
    if not isinstance(value, dict):
        raise ConfigError(f"[{name}] must be a table")
    return value


def read_string(
    table: dict[str, Any], key: str, required: bool = False, section: str = "sweep"
) -> str:
    """A string of the spec's ``[section]`` table ("" if absent and not required)."""
    value = table.get(key, "")
    if not isinstance(value, str) or (required and not value):
        raise ConfigError(f"[{section}] {key}: expected a non-empty string, got {value!r}")
    return value


def read_integer(table: dict[str, Any], key: str, minimum: int, section: str = "sweep") -> int:
    """A required integer of the spec's ``[section]`` table, at least ``minimum``."""
    if key not in table:
        raise ConfigError(f"[{section}] {key}: missing")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"[{section}] {key}: expected an integer >= {minimum}, got {value!r}")
    return value


def read_planners(
    value: Any, section: str = "sweep", variants: tuple[Variant, ...] = ()
) -> tuple[str, ...]:
    """The planner names of ``[section] planners``: known names, package.module:Class (whose
    class must import now), outside policies (``external_policies``: loaded now) or the
    names of the spec's ``variants``, each of which must be listed."""
    from dualctrl_sim.external_policies import is_outside_policy
    from dualctrl_sim.policies import POLICIES, user_planner_class

    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise ConfigError(
            f"[{section}] planners: expected a non-empty list of names, got {value!r}"
        )
    if len(set(value)) != len(value):
        raise ConfigError(f"[{section}] planners: listed twice in {value}")
    unlisted = [v.name for v in variants if v.name not in value]
    if unlisted:
        raise ConfigError(f"[variants.{unlisted[0]}] is not among [{section}] planners {value}")
    named = {v.name for v in variants}
    for name in value:
        if name not in POLICIES and name not in named:
            try:
                if not is_outside_policy(name):
                    user_planner_class(name)
            except ConfigError as exc:
                raise ConfigError(f"[{section}] planners: {exc}") from None
    return tuple(value)


def read_variants(table: dict[str, Any]) -> tuple[Variant, ...]:
    """The planner variants of a ``[variants]`` table: each ``[variants.NAME]`` names the
    ``planner`` it runs (a built-in one or package.module:Class) and scenario fields."""
    from dualctrl_sim.policies import POLICIES, user_planner_class

    out = []
    for name, fields in table.items():
        where = f"[variants.{name}]"
        if not isinstance(fields, dict):
            raise ConfigError(f"{where} must be a table")
        if name in POLICIES or ":" in name or not name:
            raise ConfigError(f"{where}: a variant needs a name of its own, not a planner's")
        fields = dict(fields)
        planner = fields.pop("planner", None)
        if not isinstance(planner, str):
            raise ConfigError(f"{where} planner: expected the name of a planner, got {planner!r}")
        if planner not in POLICIES:
            try:
                user_planner_class(planner)
            except ConfigError as exc:
                raise ConfigError(f"{where} planner: {exc}") from None
        if "seed" in fields:
            raise ConfigError(f"{where} seed: a variant changes the planner, not the world")
        out.append(Variant(name, planner, fields))
    return tuple(out)


def check_variants(variants: tuple[Variant, ...], conditions: list[Condition]) -> None:
    """Validate every variant's fields over every condition's scenario."""
    for variant in variants:
        for condition in conditions:
            try:
                condition.scenario.replace(**variant.overrides)
            except ConfigError as exc:
                where = f"[variants.{variant.name}] in condition {condition.name!r}"
                raise ConfigError(f"{where}: {exc}") from None


def base_scenario(table: dict[str, Any], path: Path, section: str = "sweep") -> dict[str, Any]:
    """The ``[scenario]`` table's settings, over those of its ``config`` file (relative to
    the spec at ``path``), validated as a scenario."""
    values = dict(table)
    if "seed" in values:
        raise ConfigError(f"[scenario] seed: each episode's seed is derived; set [{section}] seed")
    config = values.pop("config", None)
    if config is not None:
        if not isinstance(config, str):
            raise ConfigError(f"[scenario] config: expected a file name, got {config!r}")
        values = load_toml(path.parent / config) | values
    build_scenario(values)  # validates the base on its own, so its errors name no condition
    return values


def build_conditions(base: dict[str, Any], grid: dict[str, Any], explicit: Any) -> list[Condition]:
    """The conditions of a ``[grid]`` (every combination) and of explicit ``[[conditions]]``
    tables over the ``base`` settings, each validated as a scenario."""
    overrides: list[tuple[str, dict[str, Any]]] = []
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"[grid] {key}: expected a non-empty list of values")
    if grid:
        keys = list(grid)
        for combo in itertools.product(*(grid[k] for k in keys)):
            fields = dict(zip(keys, combo, strict=True))
            overrides.append((_condition_name(fields), fields))
    if not isinstance(explicit, list) or not all(isinstance(c, dict) for c in explicit):
        raise ConfigError("[[conditions]] must be an array of tables")
    for index, entry in enumerate(explicit):
        fields = dict(entry)
        name = fields.pop("name", None)
        if name is None:
            name = _condition_name(fields) or f"condition{index}"
        if not isinstance(name, str) or not name:
            raise ConfigError(f"[[conditions]] #{index + 1}: name must be a non-empty string")
        overrides.append((name, fields))
    if not overrides:
        overrides.append(("base", {}))
    names = [name for name, _ in overrides]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ConfigError(f"condition {repeated[0]!r} is defined twice")
    conditions = []
    for name, fields in overrides:
        if "seed" in fields:
            raise ConfigError(f"condition {name!r}: seed is derived per episode; remove it")
        try:
            scenario = build_scenario(base | fields)
        except ConfigError as exc:
            raise ConfigError(f"condition {name!r}: {exc}") from None
        conditions.append(Condition(name, fields, scenario))
    return conditions


def _condition_name(fields: dict[str, Any]) -> str:
    """The name of a condition that has none: the fields it sets, as ``key=value,...``."""
    return ",".join(f"{k}={v}" for k, v in fields.items())
