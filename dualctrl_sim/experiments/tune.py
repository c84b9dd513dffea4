"""Cross-entropy tuning of a tree planner's hyperparameters, as the paper's Section "Cross-
Entropy for Tuning Solver Parameters": [actions per belief, beliefs per action, depth,
exploration constant] from a multivariate normal, rounded to integers of at least 1, the
objective a candidate's mean total reward over a number of trials.

A tuning spec (TOML) has two tables::

    [tune]      name, planner (mcts | qmdp), seed, trials (per candidate); optional
                population (50), elite (10), iterations (25), stop_eigenvalue (3),
                mean ([20, 20, 10, 20]), cov (diag(64, 64, 16, 81): four variances or a
                4 x 4 matrix), description. The defaults are the paper's.
    [scenario]  the base scenario, as in a sweep spec (``config = "file.toml"`` too); it may
                not set the four tuned fields (a config file's are replaced)

A candidate sets ``tree_k_action`` and ``tree_k_state`` to the widening constants that allow
its counts after ``tree_iterations`` visits (alpha fixed, as the paper: only k is tuned),
``tree_depth`` and ``tree_exploration``. Each iteration's distinct candidates are the
conditions of an ordinary sweep spec of kind ``tuning``, run by the sweep's executors into
the results store: every evaluation is a stored episode, a rerun of the same command
recomputes nothing stored, and the distribution after each iteration follows from the
stored scores (the cross-entropy method draws iteration ``i``'s population from a generator
of (seed, i) alone). Within an iteration the worlds are shared (trial ``k`` is the same world
for every candidate: common random numbers); each iteration draws new ones, so the tuning
does not fit one set of worlds.

An iteration's spec is named ``<name>.<run>.iter<NN>``, where ``run`` is a hash of what
decides the search's path (seed, planner, trials, population, elite, initial distribution,
base scenario): changing ``iterations``, ``stop_eigenvalue`` or the description continues a
run, changing anything else starts another one beside it in the same store.
"""

from __future__ import annotations

import hashlib
import json
import re
import sys
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from dualctrl_sim.experiments.spec import (
    Condition,
    SweepSpec,
    base_scenario,
    changed_fields,
    check_tables,
    episode_seed,
    load_spec_file,
    read_integer,
    read_string,
    read_table,
)
from dualctrl_sim.experiments.store import ResultsStore
from dualctrl_sim.experiments.sweep import SweepOutcome, run_sweep
from dualctrl_sim.results import write_atomic
from dualctrl_sim.scenario import ConfigError, Scenario, build_scenario
from planners.cem import (
    CrossEntropyResult,
    CrossEntropySettings,
    CrossEntropyState,
    Iteration,
    elite_indices,
    initial_state,
    search,
)
from planners.tree_search import widening_constant

PLANNERS = ("mcts", "qmdp")
TUNE_KEYS = {
    "name", "description", "planner", "seed", "trials", "population", "elite", "iterations",
    "stop_eigenvalue", "mean", "cov",
}  # fmt: skip
TABLES = {"tune", "scenario"}
# The hyperparameters, in the paper's order, by their short names (condition names) and
# the scenario fields they set.
HYPERPARAMETERS = ("actions", "beliefs", "depth", "exploration")
TUNED_FIELDS = ("tree_k_action", "tree_k_state", "tree_depth", "tree_exploration")
PAPER_MEAN = (20.0, 20.0, 10.0, 20.0)
PAPER_COV = (64.0, 64.0, 16.0, 81.0)  # the diagonal
NAME = re.compile(r"[A-Za-z0-9_-]+")
SPEC_NAME = re.compile(r"(?P<name>[A-Za-z0-9_-]+)\.(?P<run>[0-9a-f]{8})\.iter(?P<iteration>\d+)")
SCORE_COLUMNS = ("condition", "trial", "status", "total_reward")


@dataclass(frozen=True)
class CrossEntropySetup:
    """The search of a ``[tune]`` table: its seed, settings and initial distribution (all a
    report needs to retrace a stored run)."""

    seed: int
    settings: CrossEntropySettings
    initial: CrossEntropyState


@dataclass(frozen=True)
class TuningSpec:
    """A validated tuning spec: the search, the planner and its trials, the base scenario's
    settings (``base``) and the file's text."""

    name: str
    planner: str
    trials: int
    setup: CrossEntropySetup
    base: dict[str, Any]
    source: str
    description: str = ""

    @cached_property
    def scenario(self) -> Scenario:
        """The base scenario (its tuned fields at their defaults)."""
        return build_scenario(self.base)

    @cached_property
    def run(self) -> str:
        """The hash of what decides the search's path (see the module's docstring)."""
        settings = self.setup.settings
        content = {
            "seed": self.setup.seed,
            "planner": self.planner,
            "trials": self.trials,
            "population": settings.population,
            "elite": settings.elite,
            "mean": self.setup.initial.mean.tolist(),
            "cov": self.setup.initial.cov.tolist(),
            "scenario": changed_fields(self.scenario),
        }
        text = json.dumps(content, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:8]

    def spec_name(self, iteration: int) -> str:
        """The name of iteration ``iteration``'s sweep spec."""
        return f"{self.name}.{self.run}.iter{iteration:02d}"

    def fields(self, candidate: np.ndarray) -> dict[str, Any]:
        """The scenario fields of a candidate [actions, beliefs, depth, exploration]."""
        scenario = self.scenario
        actions, beliefs, depth, exploration = (float(v) for v in candidate)
        return {
            "tree_k_action": widening_constant(
                actions, scenario.tree_iterations, scenario.tree_alpha_action
            ),
            "tree_k_state": widening_constant(
                beliefs, scenario.tree_iterations, scenario.tree_alpha_state
            ),
            "tree_depth": int(depth),
            "tree_exploration": exploration,
        }

    def iteration_spec(self, iteration: int, population: np.ndarray) -> SweepSpec:
        """Iteration ``iteration``'s sweep: one condition per distinct candidate (equal
        candidates face equal worlds, so one evaluation scores them all), worlds shared by
        the conditions and new for each iteration."""
        conditions = {}
        for candidate in population:
            name = condition_name(candidate)
            if name not in conditions:
                fields = self.fields(candidate)
                conditions[name] = Condition(name, fields, build_scenario(self.base | fields))
        return SweepSpec(
            name=self.spec_name(iteration),
            seed=episode_seed(self.setup.seed, f"{self.run} iteration {iteration}", 0),
            trials=self.trials,
            planners=(self.planner,),
            conditions=tuple(conditions.values()),
            source=self.source,
            description=self.description,
            kind="tuning",
            shared_worlds=True,
        )


def condition_name(candidate: np.ndarray) -> str:
    """A candidate's condition name, ``actions=22,beliefs=5,depth=12,exploration=27``: its
    values alone, so that a resumed run finds it."""
    return ",".join(f"{k}={float(v):g}" for k, v in zip(HYPERPARAMETERS, candidate, strict=True))


def split_spec_name(name: str) -> tuple[str, str, int] | None:
    """(tuning name, run, iteration) of an iteration spec's name; None for another name."""
    match = SPEC_NAME.fullmatch(name)
    if match is None:
        return None
    return match["name"], match["run"], int(match["iteration"])


# -- the spec file ----------------------------------------------------------------------------


def load_tuning(path: str | Path) -> TuningSpec:
    """Read and validate a tuning spec; every error is one ConfigError line naming the file."""
    return load_spec_file(path, "tuning spec", _parse)


def _parse(data: dict[str, Any], path: Path) -> TuningSpec:
    check_tables(data, TABLES)
    table = read_table(data, "tune")
    name = read_string(table, "name", required=True, section="tune")
    if not NAME.fullmatch(name):
        raise ConfigError(f"[tune] name: letters, digits, '_' and '-' only, got {name!r}")
    planner = table.get("planner")
    if planner not in PLANNERS:
        raise ConfigError(f"[tune] planner: expected one of {list(PLANNERS)}, got {planner!r}")
    scenario = read_table(data, "scenario")
    tuned = [k for k in TUNED_FIELDS if k in scenario]
    if tuned:
        raise ConfigError(f"[scenario] {tuned[0]}: set by each candidate; remove it")
    if "seed" in scenario:
        raise ConfigError("[scenario] seed: each episode's seed is derived; set [tune] seed")
    return TuningSpec(
        name=name,
        planner=planner,
        trials=read_integer(table, "trials", minimum=1, section="tune"),
        setup=cross_entropy_setup(table),
        base=_without(base_scenario(scenario, path, section="tune"), TUNED_FIELDS),
        source=path.read_text(),
        description=read_string(table, "description", section="tune"),
    )


def _without(values: dict[str, Any], keys: tuple[str, ...]) -> dict[str, Any]:
    """``values`` less ``keys`` (a config file's tuned fields, which candidates replace)."""
    return {k: v for k, v in values.items() if k not in keys}


def cross_entropy_setup(table: dict[str, Any]) -> CrossEntropySetup:
    """The search a ``[tune]`` table describes, validated (unknown keys too)."""
    extra = sorted(set(table) - TUNE_KEYS)
    if extra:
        raise ConfigError(f"[tune]: unknown key {extra[0]!r} (known: {sorted(TUNE_KEYS)})")
    defaults = CrossEntropySettings()
    counts = {}
    for key in ("population", "elite", "iterations"):
        if key in table:
            counts[key] = read_integer(table, key, minimum=1, section="tune")
    stop = table.get("stop_eigenvalue", defaults.stop_eigenvalue)
    if isinstance(stop, bool) or not isinstance(stop, int | float):
        raise ConfigError(f"[tune] stop_eigenvalue: expected a number, got {stop!r}")
    try:
        settings = CrossEntropySettings(**counts, stop_eigenvalue=float(stop))
    except ValueError as exc:
        raise ConfigError(f"[tune] {exc}") from None
    mean = _numbers(table.get("mean", list(PAPER_MEAN)), "mean")
    cov = table.get("cov", list(PAPER_COV))
    if isinstance(cov, list) and cov and all(isinstance(row, list) for row in cov):
        matrix = [_numbers(row, "cov") for row in cov]
        if len(matrix) != len(HYPERPARAMETERS):
            raise ConfigError(f"[tune] cov: expected 4 rows of 4 numbers, got {len(matrix)} rows")
        cov = matrix
    else:
        cov = _numbers(cov, "cov")
    try:
        initial = initial_state(mean, cov)
    except ValueError as exc:
        raise ConfigError(f"[tune] {exc}") from None
    seed = read_integer(table, "seed", minimum=0, section="tune")
    return CrossEntropySetup(seed, settings, initial)


def _numbers(value: Any, key: str) -> list[float]:
    """Four finite numbers (a distribution's mean, a row or the diagonal of its covariance)."""
    numbers = isinstance(value, list) and len(value) == len(HYPERPARAMETERS)
    numbers = numbers and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
    if numbers and all(np.isfinite(v) for v in value):
        return [float(v) for v in value]
    raise ConfigError(
        f"[tune] {key}: expected 4 finite numbers ({', '.join(HYPERPARAMETERS)}), got {value!r}"
    )


# -- the objective ----------------------------------------------------------------------------


def candidate_scores(conditions: list[str], trials: int, rows: list[dict[str, Any]]) -> np.ndarray:
    """Each condition's objective: the mean total reward of its trials ``0..trials-1``. An
    unstable episode (the simulation blew up: no reward), or one whose total is not a finite
    number, counts as the worst total reward of any other episode of the iteration (``-inf``
    if there is none), so a candidate that blows the world up ranks low but its score stays
    a number. NaN: a trial is missing."""
    index = {name: i for i, name in enumerate(conditions)}
    rewards = np.full((len(conditions), trials), np.nan)
    unstable = np.zeros_like(rewards, dtype=bool)
    for row in rows:
        if row["condition"] in index and row["trial"] < trials:
            at = index[row["condition"]], row["trial"]
            total = row["total_reward"] if row["status"] == "ok" else None
            if total is not None and np.isfinite(total):
                rewards[at] = total
            else:
                unstable[at] = True
    finished = rewards[np.isfinite(rewards)]
    rewards[unstable] = finished.min() if finished.size else -np.inf
    return rewards.mean(axis=1)


def population_scores(
    population: np.ndarray, spec: SweepSpec, rows: list[dict[str, Any]]
) -> np.ndarray:
    """The scores of a population's candidates, from the stored episodes of its spec."""
    names = [c.name for c in spec.conditions]
    by_name = dict(zip(names, candidate_scores(names, spec.trials, rows), strict=True))
    return np.array([by_name[condition_name(c)] for c in population])


# -- running ----------------------------------------------------------------------------------


@dataclass
class TuningOutcome:
    """What a tuning did: the search (``result``; unfinished if an iteration failed), the
    episodes of its iteration specs, how many were stored before and by it (unstable ones
    counted apart), and the episodes that failed with an error (not stored: a rerun retries
    them)."""

    result: CrossEntropyResult | None = None
    episodes: int = 0
    already: int = 0
    stored: int = 0
    unstable: int = 0
    failures: list[str] = field(default_factory=list)


def run_tuning(
    tuning: TuningSpec,
    store: ResultsStore,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    progress: bool = True,
) -> TuningOutcome:
    """Run the tuning's iterations into ``store``: each population a sweep of the missing
    episodes, then the refit; stops at the first iteration with failed episodes. With
    ``progress``, the sweep's progress bar and one line per iteration on stderr."""
    outcome = TuningOutcome()
    last: list[SweepOutcome] = []

    def evaluate(iteration: int, population: np.ndarray) -> np.ndarray | None:
        spec = tuning.iteration_spec(iteration, population)
        sweep = run_sweep(spec, store, workers, backend, address, progress)
        last[:] = [sweep]
        outcome.episodes += sweep.total
        outcome.already += sweep.already
        outcome.stored += sweep.stored
        outcome.unstable += sweep.unstable
        if sweep.failures:
            outcome.failures += sweep.failures
            return None
        rows = store.episodes(spec.spec_hash, columns=SCORE_COLUMNS)
        return population_scores(population, spec, rows)

    def show(done: Iteration, state: CrossEntropyState) -> None:
        stored = " (stored)" if last[0].already == last[0].total else ""
        print(
            f"{tuning.name} iteration {done.state.iteration + 1}/{tuning.setup.settings.iterations}"
            f"{stored}: {iteration_summary(done, state, tuning.setup.settings)}",
            file=sys.stderr,
            flush=True,
        )

    setup = tuning.setup
    outcome.result = search(
        evaluate, setup.initial, setup.settings, setup.seed, show if progress else None
    )
    return outcome


def iteration_summary(
    done: Iteration, state: CrossEntropyState, settings: CrossEntropySettings
) -> str:
    """One iteration in a line: its best and elite mean scores, then the refitted
    distribution's mean and largest eigenvalue against the stopping threshold."""
    elite = done.scores[elite_indices(done.scores, settings)]
    mean = ", ".join(f"{v:.1f}" for v in state.mean)
    return (
        f"best {done.scores.max():.1f}, elite mean {elite.mean():.1f}; "
        f"mean [{mean}], largest eigenvalue {state.largest_eigenvalue:.2f} "
        f"(stop below {settings.stop_eigenvalue:g})"
    )


# -- the tuned scenario fields ----------------------------------------------------------------


def tuned_toml(tuning: TuningSpec, result: CrossEntropyResult, spec_path: Path) -> str:
    """The tuned hyperparameters as a scenario file: the four fields of the final mean
    (discretised like a sample), with comments on how they were found."""
    scenario = tuning.scenario
    settings = tuning.setup.settings
    point = result.point
    fields = tuning.fields(point)
    last = result.history[-1] if result.history else None
    stop = "converged" if result.converged else "stopped at the iteration limit"
    lines = [
        f"# Tree-search hyperparameters tuned by `dualctrl tune {spec_path}`:",
        f'# tuning "{tuning.name}" (run {tuning.run}) of {tuning.planner}, '
        f"{len(result.history)} iterations of {settings.population} candidates "
        f"({settings.elite} elite);",
        f"# {stop} (largest eigenvalue {result.state.largest_eigenvalue:.2f}, stop below "
        f"{settings.stop_eigenvalue:g}).",
        f"# The final mean: {point[0]:g} actions per belief, {point[1]:g} beliefs per action, "
        f"depth {point[2]:g}, exploration {point[3]:g},",
        f"# at tree_iterations = {scenario.tree_iterations}, alpha_action = "
        f"{scenario.tree_alpha_action:.4g}, alpha_state = {scenario.tree_alpha_state:.4g} "
        "(k = count / tree_iterations^alpha):",
        f"# plan with tree_iterations = {scenario.tree_iterations} to use the budget they were "
        "tuned at.",
        f"# Objective: mean total reward over {tuning.trials} trials (the worlds shared within "
        "an iteration).",
    ]
    if last is not None:
        elite = last.scores[elite_indices(last.scores, settings)]
        best = last.population[int(np.argmax(last.scores))]
        lines.append(
            f"# Last iteration: elite mean {elite.mean():.1f}; best {last.scores.max():.1f} "
            f"({condition_name(best)})."
        )
    lines += [f"{key} = {_toml_value(fields[key])}" for key in TUNED_FIELDS]
    return "\n".join(lines) + "\n"


def _toml_value(value: float | int) -> str:
    return repr(value) if isinstance(value, int) else repr(float(value))


def write_tuned(path: Path, text: str) -> None:
    """Write the tuned fields atomically (creating the folder)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(path, lambda fh: fh.write(text.encode()))
    except OSError as exc:
        raise ConfigError(f"cannot write {path}: {exc.strerror or exc}") from None
