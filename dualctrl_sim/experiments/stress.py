"""Model-mismatch stress tests: every mismatch knob of the MuJoCo world at each of its
severities, with the planners facing the same worlds in every condition, so that what each
knob costs a planner is read off paired trials.

A stress spec (TOML) has two tables::

    [stress]      name, seed, trials, planners; optional knobs (default: every knob of
                  truth/knobs.py), severities (default: mild, moderate, severe), combined
                  (two or more knobs set together at each severity), description
    [scenario]    the base scenario, as in a sweep spec (``config = "file.toml"`` too); the
                  truth defaults to mujoco, and every knob must be off in it

It expands to a sweep spec of kind ``stress`` with shared worlds (trial ``k`` is the same
world in every condition) and these conditions, whose names key the results store:

    nominal               the base scenario: every knob off (the matched MuJoCo world)
    <knob>=<severity>     one knob at KNOBS[knob].severity[mild, moderate, severe]
    combined=<severity>   the ``combined`` knobs together, each at that severity

A compliant grip needs a pusher body, so ``grip_timeconst`` brings the moderate pusher mass
with it (in its own conditions and in a combination without ``pusher_mass``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from dualctrl_sim.experiments.spec import (
    SweepSpec,
    base_scenario,
    build_conditions,
    check_tables,
    load_spec_file,
    read_integer,
    read_planners,
    read_string,
    read_table,
)
from dualctrl_sim.scenario import ConfigError, Scenario, build_scenario
from dualctrl_sim.truth.knobs import KNOBS

STRESS_KEYS = {
    "name", "seed", "trials", "planners", "knobs", "severities", "combined", "description"
}  # fmt: skip
TABLES = {"stress", "scenario"}
SEVERITIES = ("mild", "moderate", "severe")
NOMINAL = "nominal"
COMBINED = "combined"
# A knob that acts only with another one on: the other's field and the severity it takes.
COMPANIONS = {"grip_timeconst": ("pusher_mass", "moderate")}


def load_stress_spec(path: str | Path) -> SweepSpec:
    """Read and validate a stress spec; every error is one ConfigError line naming the file."""
    return load_spec_file(path, "stress spec", _parse)


def knob_overrides(knobs: list[str] | tuple[str, ...], severity: str) -> dict[str, Any]:
    """The scenario fields that set ``knobs`` together at ``severity`` (with the companion
    a knob needs, at its own severity, unless it is one of the knobs)."""
    level = SEVERITIES.index(severity)
    fields: dict[str, Any] = {}
    for name in knobs:
        companion = COMPANIONS.get(name)
        if companion and companion[0] not in knobs:
            fields |= _knob_field(companion[0], SEVERITIES.index(companion[1]))
    for name in knobs:
        fields |= _knob_field(name, level)
    return fields


def stress_conditions(
    knobs: list[str], severities: list[str], combined: list[str]
) -> list[dict[str, Any]]:
    """The conditions of a stress test as ``[[conditions]]`` tables (a name and fields):
    nominal, each knob at each severity, then the combination at each severity."""
    tables: list[dict[str, Any]] = [{"name": NOMINAL}]
    for knob in knobs:
        tables += [{"name": f"{knob}={s}"} | knob_overrides([knob], s) for s in severities]
    if combined:
        tables += [{"name": f"{COMBINED}={s}"} | knob_overrides(combined, s) for s in severities]
    return tables


def split_condition(name: str) -> tuple[str, str] | None:
    """(knob or ``combined``, severity) of a stress condition's name; None for nominal."""
    group, sep, severity = name.partition("=")
    if not sep or severity not in SEVERITIES or (group not in KNOBS and group != COMBINED):
        return None
    return group, severity


def _knob_field(name: str, level: int) -> dict[str, Any]:
    knob = KNOBS[name]
    value = knob.severity[level]
    if isinstance(getattr(Scenario(), knob.field), int):  # substeps
        value = int(value)
    return {knob.field: value}


def _parse(data: dict[str, Any], path: Path) -> SweepSpec:
    if "sweep" in data and "stress" not in data:
        raise ConfigError("a sweep spec (its table is [sweep]): run it with `dualctrl sweep`")
    check_tables(data, TABLES)
    stress = read_table(data, "stress")
    extra = sorted(set(stress) - STRESS_KEYS)
    if extra:
        raise ConfigError(f"[stress]: unknown key {extra[0]!r} (known: {sorted(STRESS_KEYS)})")
    name = read_string(stress, "name", required=True, section="stress")
    seed = read_integer(stress, "seed", minimum=0, section="stress")
    trials = read_integer(stress, "trials", minimum=1, section="stress")
    planners = read_planners(stress.get("planners"), section="stress")
    knobs = _knob_list(stress.get("knobs", list(KNOBS)), "knobs")
    combined = _knob_list(stress.get("combined", []), "combined", allow_empty=True)
    if len(combined) == 1:
        raise ConfigError(
            f"[stress] combined: expected two or more knobs (one alone is its own condition), "
            f"got {combined}"
        )
    severities = _severities(stress.get("severities", list(SEVERITIES)))
    base = {"truth": "mujoco"} | base_scenario(read_table(data, "scenario"), path, "stress")
    _check_base(build_scenario(base), knobs + combined)
    conditions = build_conditions(base, {}, stress_conditions(knobs, severities, combined))
    return SweepSpec(
        name=name,
        seed=seed,
        trials=trials,
        planners=planners,
        conditions=tuple(conditions),
        source=path.read_text(),
        description=read_string(stress, "description", section="stress"),
        kind="stress",
        shared_worlds=True,
    )


def _knob_list(value: Any, key: str, allow_empty: bool = False) -> list[str]:
    if not isinstance(value, list) or not (value or allow_empty):
        raise ConfigError(f"[stress] {key}: expected a non-empty list of knob names, got {value!r}")
    for knob in value:
        if knob not in KNOBS:
            raise ConfigError(
                f"[stress] {key}: unknown knob {knob!r}; choose from {', '.join(KNOBS)}"
            )
    if len(set(value)) != len(value):
        raise ConfigError(f"[stress] {key}: a knob is listed twice in {value}")
    return list(value)


def _severities(value: Any) -> list[str]:
    """The severities to run, in the order mild, moderate, severe whatever the file's."""
    if not isinstance(value, list) or not value or any(s not in SEVERITIES for s in value):
        raise ConfigError(
            f"[stress] severities: expected a non-empty list of {list(SEVERITIES)}, got {value!r}"
        )
    if len(set(value)) != len(value):
        raise ConfigError(f"[stress] severities: listed twice in {value}")
    return [s for s in SEVERITIES if s in value]


def _check_base(scenario: Scenario, knobs: list[str]) -> None:
    """The base must be the nominal world (every knob off) and a world the knobs act on."""
    defaults = Scenario()
    for name, knob in KNOBS.items():
        value = getattr(scenario, knob.field)
        if value != getattr(defaults, knob.field):
            raise ConfigError(
                f"[scenario] {knob.field} = {value}: the base scenario is the nominal condition, "
                f"so every mismatch knob must be off in it (the stress conditions set {name})"
            )
    mujoco_only = [k for k in dict.fromkeys(knobs) if KNOBS[k].field.startswith("mujoco_")]
    if scenario.truth != "mujoco" and mujoco_only:
        either = [k for k in KNOBS if not KNOBS[k].field.startswith("mujoco_")]
        raise ConfigError(
            f"[scenario] truth = {scenario.truth!r}: the knobs {', '.join(mujoco_only)} act on "
            f'the MuJoCo world only; set truth = "mujoco" (the default) or list only '
            f"{', '.join(either)} in [stress] knobs and combined"
        )
