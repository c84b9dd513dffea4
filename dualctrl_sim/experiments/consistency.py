"""Estimator consistency: every estimator filters the same recorded episodes, and its
beliefs are scored against the truth (``dualctrl estimators``; docs/estimators.md).

A consistency spec (TOML) names the estimators, the conditions and how many episodes each
condition records. Episode ``k`` of a condition is recorded once, with the spec's fixed
``policy`` (by default ``mpc-oracle``, which acts on the true state, so the inputs depend
on no estimator): its true hyperstates, inputs and observations. Each estimator then starts
from that episode's prior and filters those inputs and observations; nothing an estimator
does changes what another sees. Trial ``k`` is the same world draw in every condition.

::

    [estimators]
    name = "estimators"
    seed = 31
    episodes = 40
    estimators = ["ukf", "iukf", "ekf", "pf", "pf-10k"]
    policy = "mpc-oracle"          # optional
    convergence_band = 0.25        # optional: |parameter error| (2-norm) that counts as converged

    [variants.pf-10k]              # an estimator with settings of its own (filter fields only)
    estimator = "pf"
    pf_particles = 10000

    [scenario]                     # the base scenario, as in a sweep spec
    [[conditions]]                 # or [grid]; as in a sweep spec
    name = "paper"
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dualctrl_sim.domains import Real
from dualctrl_sim.episode import episode_streams, run_episode
from dualctrl_sim.episode_log import interrupted
from dualctrl_sim.estimators.base import (
    DIVERGENCE_SIGMAS,
    PD_REPAIR_ABSOLUTE_FLOOR,
    divergence_statistic,
)
from dualctrl_sim.estimators.factory import make_estimator
from dualctrl_sim.experiments.spec import (
    Condition,
    base_scenario,
    build_conditions,
    check_tables,
    episode_seed,
    load_spec_file,
    read_integer,
    read_string,
    read_table,
)
from dualctrl_sim.model import N_HYPER, N_STATE, explosive
from dualctrl_sim.policies import POLICIES, build_policy
from dualctrl_sim.scenario import ESTIMATORS, ConfigError, Scenario
from planners.base import GaussianBelief

SECTION = "estimators"
TABLES = {SECTION, "scenario", "grid", "conditions", "variants"}
SECTION_KEYS = {
    "name", "description", "seed", "episodes", "estimators", "policy", "convergence_band",
}  # fmt: skip
# What a variant may set: the estimator and its own settings, never the world.
ESTIMATOR_FIELDS = (
    "estimator", "iukf_iterations", "iukf_line_search", "iukf_project_bounds", "pf_particles",
    "pf_shrinkage", "pf_resample_threshold", "pf_proposal", "filter_meas_noise", "ukf_alpha",
    "ukf_beta", "ukf_kappa", "ukf_backend", "ukf_truncate_sigma_points",
)  # fmt: skip
# The errors a failing estimator raises; an episode where one is raised counts as failed.
ESTIMATOR_FAILURES = (FloatingPointError, ValueError, ZeroDivisionError, np.linalg.LinAlgError)


@dataclass(frozen=True)
class EstimatorEntry:
    """One estimator of a spec: its name and the filter fields it sets over a condition's
    scenario (a built-in name sets just ``estimator``)."""

    name: str
    overrides: dict[str, Any]


@dataclass(frozen=True)
class ConsistencySpec:
    """A validated consistency spec."""

    name: str
    seed: int
    episodes: int
    estimators: tuple[EstimatorEntry, ...]
    conditions: tuple[Condition, ...]
    policy: str = "mpc-oracle"
    convergence_band: float = 0.25
    description: str = ""


def load_consistency_spec(path: str | Path) -> ConsistencySpec:
    """Read and validate a consistency spec; every error is one ConfigError line naming
    the file."""
    return load_spec_file(path, "estimators spec", _parse)


def _parse(data: dict[str, Any], path: Path) -> ConsistencySpec:
    check_tables(data, TABLES)
    table = read_table(data, SECTION)
    extra = sorted(set(table) - SECTION_KEYS)
    if extra:
        raise ConfigError(f"[{SECTION}]: unknown key {extra[0]!r} (known: {sorted(SECTION_KEYS)})")
    variants = _read_variants(read_table(data, "variants"))
    names = table.get("estimators", list(ESTIMATORS))
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise ConfigError(f"[{SECTION}] estimators: expected a non-empty list of names")
    if len(set(names)) != len(names):
        raise ConfigError(f"[{SECTION}] estimators: a name is listed twice")
    entries = []
    for name in names:
        if name in variants:
            entries.append(EstimatorEntry(name, variants[name]))
        elif name in ESTIMATORS:
            entries.append(EstimatorEntry(name, {"estimator": name}))
        else:
            raise ConfigError(
                f"[{SECTION}] estimators: unknown estimator {name!r} (built in: "
                f"{', '.join(ESTIMATORS)}; or define [variants.{name}])"
            )
    policy = read_string(table, "policy", section=SECTION) or "mpc-oracle"
    if policy not in POLICIES:
        raise ConfigError(
            f"[{SECTION}] policy: expected a built-in planner ({', '.join(POLICIES)}), "
            f"got {policy!r}"
        )
    band = Real(0.0, low_open=True).convert(
        f"[{SECTION}] convergence_band", table.get("convergence_band", 0.25)
    )
    Real(0.0, low_open=True).check(f"[{SECTION}] convergence_band", band)
    base = base_scenario(read_table(data, "scenario"), path, SECTION)
    conditions = build_conditions(base, read_table(data, "grid"), data.get("conditions", []))
    for condition in conditions:
        for entry in entries:
            try:
                condition.scenario.replace(**entry.overrides)
            except ConfigError as exc:
                raise ConfigError(f"condition {condition.name!r}, {entry.name}: {exc}") from None
    return ConsistencySpec(
        name=read_string(table, "name", required=True, section=SECTION),
        seed=read_integer(table, "seed", minimum=0, section=SECTION),
        episodes=read_integer(table, "episodes", minimum=2, section=SECTION),
        estimators=tuple(entries),
        conditions=tuple(conditions),
        policy=policy,
        convergence_band=float(band),
        description=read_string(table, "description", section=SECTION),
    )


def _read_variants(table: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """``[variants.NAME]`` tables: an ``estimator`` and filter fields over it."""
    out = {}
    for name, fields in table.items():
        if not isinstance(fields, dict):
            raise ConfigError(f"[variants.{name}] must be a table")
        if name in ESTIMATORS:
            raise ConfigError(f"[variants.{name}]: the name of a built-in estimator")
        if "estimator" not in fields:
            raise ConfigError(f"[variants.{name}]: estimator: missing")
        wrong = sorted(set(fields) - set(ESTIMATOR_FIELDS))
        if wrong:
            raise ConfigError(
                f"[variants.{name}]: {wrong[0]!r} is not an estimator's setting (a variant may "
                f"set {', '.join(ESTIMATOR_FIELDS)}; the world is the condition's)"
            )
        out[name] = dict(fields)
    return out


# -- recording and filtering ------------------------------------------------------------------


@dataclass(frozen=True)
class RecordedEpisode:
    """What every estimator filters: the prior, the inputs, the observations, the truth
    after each step, and the generator seed of the estimators' stream."""

    scenario: Scenario
    prior: GaussianBelief
    inputs: np.ndarray
    observations: np.ndarray
    truth: np.ndarray  # (steps + 1, 11), the truth before the first step first


def record_episode(scenario: Scenario, policy: str) -> RecordedEpisode:
    """One episode of ``scenario`` under ``policy``, kept for the estimators."""
    result = run_episode(scenario, build_policy(policy, scenario))
    prior = GaussianBelief(result.belief_mean[0].copy(), result.belief_cov[0].copy())
    return RecordedEpisode(
        scenario, prior, result.action, result.observation, result.true_hyperstate
    )


@dataclass
class FilterTrace:
    """One estimator's run through a recorded episode: per step (after each update) the
    NEES, the NIS, the paper's divergence statistic, the parameter errors, the seconds the
    step took, its repairs and effective sample size; NaN from a failure on."""

    nees: np.ndarray
    nis: np.ndarray
    divergence: np.ndarray
    param_error: np.ndarray  # (steps, 5): estimate minus truth
    seconds: np.ndarray
    repairs: np.ndarray
    ess: np.ndarray
    failed: bool = False

    @classmethod
    def empty(cls, steps: int) -> FilterTrace:
        """A trace of ``steps`` steps, all NaN until filled in."""
        return cls(*(np.full(steps, np.nan) for _ in range(3)), np.full((steps, 5), np.nan),
                   *(np.full(steps, np.nan) for _ in range(3)))  # fmt: skip


def world_is_explosive(episode: RecordedEpisode) -> bool:
    """Whether the episode's true parameters make its step explosive at any step."""
    scenario = episode.scenario
    return explosive(episode.truth[:, N_STATE:], scenario.dt, scenario.discretisation)


def filter_episode(episode: RecordedEpisode, entry: EstimatorEntry) -> FilterTrace:
    """Run ``entry``'s estimator through ``episode`` from its prior."""
    scenario = episode.scenario.replace(**entry.overrides)
    estimator = make_estimator(scenario)
    steps = episode.inputs.shape[0]
    trace = FilterTrace.empty(steps)
    estimator.start(episode.prior, episode_streams(scenario.seed, 0)["estimator"])
    belief = episode.prior
    for t in range(steps):
        start = time.perf_counter()
        try:
            step = estimator.step(belief, episode.inputs[t], episode.observations[t])
        except ESTIMATOR_FAILURES:
            trace.failed = True
            return trace
        except SystemError as exc:  # Ctrl-C while a kernel called back into Python
            if interrupted(exc):
                raise KeyboardInterrupt from exc
            raise
        trace.seconds[t] = time.perf_counter() - start
        belief = step.belief
        error = episode.truth[t + 1] - belief.mean
        trace.nees[t] = nees(error, belief.cov)
        trace.nis[t] = step.nis
        trace.divergence[t] = divergence_statistic(error, belief.cov)
        trace.param_error[t] = -error[N_STATE:]
        trace.repairs[t] = step.repairs
        trace.ess[t] = step.ess
    return trace


def nees(error: np.ndarray, cov: np.ndarray) -> float:
    """The normalised estimation error squared ``e' P^-1 e``, through the eigenvalues of
    ``P`` (floored as a repaired covariance's are, so a collapsed belief scores huge, not
    infinite); infinite when either is not finite."""
    if not (np.all(np.isfinite(error)) and np.all(np.isfinite(cov))):
        return math.inf
    values, vectors = np.linalg.eigh(cov)
    projected = vectors.T @ error
    return float(np.sum(projected**2 / np.maximum(values, PD_REPAIR_ABSOLUTE_FLOOR)))


# -- summaries --------------------------------------------------------------------------------


def chi2_band(dof: int, samples: int, confidence: float = 0.95) -> tuple[float, float]:
    """The two-sided ``confidence`` band of the average of ``samples`` chi-square variables
    of ``dof`` degrees of freedom, divided by ``dof`` (so a consistent filter's normalised
    average lies in it, around 1)."""
    from scipy.special import gammaincinv

    total = dof * samples
    low = 2.0 * gammaincinv(total / 2.0, (1.0 - confidence) / 2.0)
    high = 2.0 * gammaincinv(total / 2.0, (1.0 + confidence) / 2.0)
    return low / total, high / total


# NEES beyond these many sigmas: the chi-square quantile (11 degrees of freedom) with the
# two-sided Gaussian tail of that many sigmas above it (0.27% and 5.7e-7).
TAIL_SIGMAS = (3, 5)
NEES_QUANTILES = (0.5, 0.9, 0.99)
WORLDS = ("all", "stable", "explosive")


@dataclass(frozen=True)
class Tails:
    """The tail of one estimator's NEES over a set of worlds of one condition (see
    ``tails``)."""

    worlds: str
    episodes: int
    anees: float
    quantiles: tuple[float, ...]  # NEES / 11 at NEES_QUANTILES
    beyond: tuple[float, ...]  # the share of steps beyond each of TAIL_SIGMAS


def nees_tail_threshold(sigmas: float, dof: int = N_HYPER) -> float:
    """The NEES a consistent filter exceeds as rarely as a Gaussian exceeds ``sigmas``
    standard deviations either way."""
    from scipy.stats import chi2, norm

    return float(chi2.isf(2.0 * norm.sf(sigmas), dof))


def tails(worlds: str, traces: list[FilterTrace]) -> Tails:
    """``traces``' NEES pooled over their episodes and steps: ANEES, the quantiles of NEES
    / 11 and the share of steps beyond each tail threshold. A step whose NEES is infinite
    (a filter that blew up) counts beyond every threshold; steps after a failure count
    nowhere."""
    pooled = np.concatenate([t.nees for t in traces]) if traces else np.empty(0)
    pooled = pooled[~np.isnan(pooled)]
    finite = pooled[np.isfinite(pooled)]
    if pooled.size == 0:  # no world, or every step after a failure
        nothing = math.nan
        return Tails(worlds, len(traces), nothing, (nothing,) * len(NEES_QUANTILES),
                     (nothing,) * len(TAIL_SIGMAS))  # fmt: skip
    return Tails(
        worlds=worlds,
        episodes=len(traces),
        anees=float(np.mean(finite) / N_HYPER) if finite.size else math.inf,
        quantiles=tuple(
            float(q) / N_HYPER for q in np.quantile(pooled, NEES_QUANTILES, method="inverted_cdf")
        ),
        beyond=tuple(float(np.mean(pooled > nees_tail_threshold(k))) for k in TAIL_SIGMAS),
    )


@dataclass(frozen=True)
class Summary:
    """One estimator in one condition, over its episodes (see ``summarise``); ``tails`` its
    NEES tails over all worlds, the stable ones and the explosive ones (``WORLDS``)."""

    condition: str
    estimator: str
    episodes: int
    failed: int
    anees: float
    anees_band: tuple[float, float]
    anees_steps_in_band: float
    median_nees: float
    anis: float
    anis_band: tuple[float, float]
    diverged_episodes: float
    diverged_steps: float
    final_error: tuple[float, ...]
    converged: float
    median_steps_to_converge: float
    us_per_step: float
    repairs_per_step: float
    median_ess: float
    anees_series: np.ndarray
    step_band: tuple[float, float]
    param_error_series: np.ndarray  # (steps,)
    tails: tuple[Tails, ...] = ()


def summarise(
    condition: str,
    estimator: str,
    traces: list[FilterTrace],
    channels: int,
    band: float,
    explosive: list[bool] | None = None,
) -> Summary:
    """Pool one estimator's traces of one condition.

    ANEES and ANIS are normalised by the dimension (11; the measured channels), so a
    consistent filter scores about 1: ``anees`` is the average over every episode and
    step, ``anees_series`` the average over episodes at each step, and
    ``anees_steps_in_band`` the share of steps where that lies in its 95% chi-square band.
    The parameter errors are medians over the episodes (a Gaussian filter's estimate can
    run far off in a few, which would swamp a mean): ``final_error`` of each parameter's
    absolute error after the last step, ``param_error_series`` of the error's 2-norm at
    each step.
    ``diverged_*`` applies the paper's criterion (a statistic beyond 5 sigma) to episodes
    (at any step) and to steps. ``converged``: the share of episodes whose parameter error
    (2-norm) falls to ``band`` at some step; ``median_steps_to_converge`` the median step
    among them. A failed episode counts in ``failed`` and, from its failure on, nowhere
    else. ``explosive`` marks each trace's world as explosive or not (``model.explosive``)
    for the tails; none is where it is not given."""
    stack = {name: np.array([getattr(t, name) for t in traces]) for name in (
        "nees", "nis", "divergence", "seconds", "repairs", "ess")}  # fmt: skip
    errors = np.array([t.param_error for t in traces])
    valid = np.isfinite(stack["nees"])
    n_valid = max(int(valid.sum()), 1)
    per_step = np.where(valid, stack["nees"], np.nan) / N_HYPER
    counts = valid.sum(axis=0)
    anees_series = np.nanmean(per_step, axis=0) if valid.any() else per_step[0]
    step_band = chi2_band(N_HYPER, max(int(counts.max()), 1))
    in_band = (anees_series >= step_band[0]) & (anees_series <= step_band[1])
    nis_valid = np.isfinite(stack["nis"])
    norm = np.linalg.norm(errors, axis=2)
    hits = norm <= band
    reached = hits.any(axis=1)
    first = np.argmax(hits, axis=1) + 1
    worst = np.where(np.isfinite(stack["divergence"]), stack["divergence"], np.inf)
    return Summary(
        condition=condition,
        estimator=estimator,
        episodes=len(traces),
        failed=sum(t.failed for t in traces),
        anees=float(np.sum(stack["nees"][valid]) / n_valid / N_HYPER),
        anees_band=chi2_band(N_HYPER, n_valid),
        anees_steps_in_band=float(np.mean(in_band)),
        median_nees=float(np.median(stack["nees"][valid]) / N_HYPER) if valid.any() else np.nan,
        anis=float(np.mean(stack["nis"][nis_valid]) / channels) if nis_valid.any() else np.nan,
        anis_band=chi2_band(channels, max(int(nis_valid.sum()), 1)),
        diverged_episodes=float(np.mean(np.max(worst, axis=1) > DIVERGENCE_SIGMAS)),
        diverged_steps=float(np.mean(worst[valid] > DIVERGENCE_SIGMAS)),
        final_error=tuple(float(v) for v in np.nanmedian(np.abs(errors[:, -1]), axis=0)),
        converged=float(np.mean(reached)),
        median_steps_to_converge=float(np.median(first[reached])) if reached.any() else np.nan,
        us_per_step=float(np.nanmedian(stack["seconds"]) * 1e6),
        repairs_per_step=float(np.nanmean(stack["repairs"])),
        median_ess=float(np.nanmedian(stack["ess"])) if np.isfinite(stack["ess"]).any() else np.nan,
        anees_series=anees_series,
        step_band=step_band,
        param_error_series=np.nanmedian(norm, axis=0),
        tails=_tails_by_worlds(traces, explosive or [False] * len(traces)),
    )


def _tails_by_worlds(traces: list[FilterTrace], explosive: list[bool]) -> tuple[Tails, ...]:
    """The tails over all worlds, the stable ones and the explosive ones."""
    members = {
        "all": traces,
        "stable": [t for t, x in zip(traces, explosive, strict=True) if not x],
        "explosive": [t for t, x in zip(traces, explosive, strict=True) if x],
    }
    return tuple(tails(worlds, members[worlds]) for worlds in WORLDS)


def run_consistency(
    spec: ConsistencySpec, progress: Callable[[int], object] | None = None
) -> list[Summary]:
    """Record every condition's episodes, filter each with every estimator and summarise;
    ``progress(1)`` after each (episode, estimator)."""
    summaries = []
    for condition in spec.conditions:
        traces: dict[str, list[FilterTrace]] = {e.name: [] for e in spec.estimators}
        explosive_worlds = []
        for trial in range(spec.episodes):
            seed = episode_seed(spec.seed, "", trial)
            episode = record_episode(condition.scenario.replace(seed=seed), spec.policy)
            explosive_worlds.append(world_is_explosive(episode))
            for entry in spec.estimators:
                traces[entry.name].append(filter_episode(episode, entry))
                if progress is not None:
                    progress(1)
        channels = len(condition.scenario.channels)
        band = spec.convergence_band
        summaries += [
            summarise(condition.name, name, found, channels, band, explosive_worlds)
            for name, found in traces.items()
        ]
    return summaries
