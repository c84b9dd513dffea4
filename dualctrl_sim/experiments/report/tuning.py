"""The report's sections on cross-entropy tunings (specs of kind ``tuning``,
``experiments/tune.py``): one section per tuning run, however many iteration specs it
stored, in place of a sweep section per iteration.

The iteration specs of a run are grouped by their name (``<name>.<run>.iter<NN>``). The
history is retraced from the store as ``dualctrl tune`` traced it: the initial distribution
and settings from the spec's ``[tune]`` table, each iteration's population redrawn from its
(seed, iteration) generator, scored from the stored episodes and refitted. An iteration
only partly stored (a run in progress or interrupted) shows its finished candidates and
ends the history there.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from dualctrl_sim.experiments.report.base import Sweep, markdown_table, save_png, write_csv
from dualctrl_sim.experiments.tune import (
    HYPERPARAMETERS,
    candidate_scores,
    condition_name,
    cross_entropy_setup,
    split_spec_name,
)
from planners.cem import CrossEntropyResult, CrossEntropySettings, elite_indices, search

PAPER_MCTS = (22, 5, 12, 27)  # the paper's tuned mean for MCTS
COLOURS = ("tab:red", "tab:blue", "tab:green", "tab:purple")
CSV_HEADER = ("iteration", "candidate", *HYPERPARAMETERS, "score", "elite")


@dataclass(frozen=True)
class TuningRun:
    """One tuning run's stored history: its iteration specs (by iteration), the retraced
    search, and the finished candidates of an iteration only partly stored."""

    name: str
    run: str
    slug: str
    sweeps: dict[int, Sweep]
    settings: CrossEntropySettings
    result: CrossEntropyResult
    partial: tuple[np.ndarray, np.ndarray] | None  # (candidates, scores) of finished ones

    @property
    def latest(self) -> Sweep:
        """The spec of the highest iteration stored (its [tune] table is the newest)."""
        return self.sweeps[max(self.sweeps)]


def tuning_sections(sweeps: list[Sweep], out: Path) -> tuple[dict[str, Path], list[str]]:
    """Write each tuning run's figure and CSV into ``out``; return the files by name and
    the runs' Markdown sections."""
    paths: dict[str, Path] = {}
    parts: list[str] = []
    for run in tuning_runs(sweeps):
        figure = save_png(_figure(run), out / f"tuning_{run.slug}.png")
        table = write_csv(out / f"tuning_{run.slug}.csv", CSV_HEADER, _csv_rows(run))
        paths[f"tuning_{run.slug}"] = figure
        paths[f"tuning_{run.slug}_csv"] = table
        parts += _section(run, figure.name, table.name)
    return paths, parts


def tuning_runs(sweeps: list[Sweep]) -> list[TuningRun]:
    """The tuning runs of the store's tuning specs, in the order they were first stored
    (specs whose names are not a tuning iteration's are left out)."""
    groups: dict[tuple[str, str], dict[int, Sweep]] = {}
    for sweep in sweeps:
        parsed = split_spec_name(sweep.spec["name"])
        if parsed is not None:
            name, run, iteration = parsed
            groups.setdefault((name, run), {})[iteration] = sweep
    names = [name for name, _ in groups]
    return [
        _retrace(name, run, f"{name}_{run}" if names.count(name) > 1 else name, specs)
        for (name, run), specs in groups.items()
    ]


def _retrace(name: str, run: str, slug: str, sweeps: dict[int, Sweep]) -> TuningRun:
    """Retrace a run's search on its stored scores, as ``dualctrl tune`` does."""
    latest = sweeps[max(sweeps)]
    setup = cross_entropy_setup(tomllib.loads(latest.spec["source"])["tune"])
    partial = []

    def evaluate(iteration: int, population: np.ndarray) -> np.ndarray | None:
        sweep = sweeps.get(iteration)
        if sweep is None:
            return None
        names = [c["name"] for c in sweep.spec["conditions"]]
        scores_by_name = candidate_scores(names, sweep.spec["trials"], sweep.rows)
        scored = dict(zip(names, scores_by_name, strict=True))
        scores = np.array([scored.get(condition_name(c), np.nan) for c in population])
        if np.isnan(scores).any():
            done = ~np.isnan(scores)
            partial.append((population[done], scores[done]))
            return None
        return scores

    result = search(evaluate, setup.initial, setup.settings, setup.seed)
    return TuningRun(
        name, run, slug, sweeps, setup.settings, result, partial[0] if partial else None
    )


# -- the figure -------------------------------------------------------------------------------


def _figure(run: TuningRun) -> Figure:
    """Scores per iteration; the distribution's mean ± sd of each hyperparameter; its
    largest eigenvalue against the stopping threshold."""
    fig = Figure(figsize=(15.0, 4.4))
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.13, top=0.9, wspace=0.3)
    scores_ax, mean_ax, eigen_ax = fig.subplots(1, 3)
    history = run.result.history
    for k, it in enumerate(history, start=1):
        elite = np.zeros(len(it.scores), dtype=bool)
        elite[elite_indices(it.scores, run.settings)] = True
        jitter = np.linspace(-0.15, 0.15, len(it.scores))
        shown = np.isfinite(it.scores)
        scores_ax.scatter(
            (k + jitter)[shown & ~elite], it.scores[shown & ~elite], s=12, color="0.6",
            label="population" if k == 1 else None,
        )  # fmt: skip
        scores_ax.scatter(
            (k + jitter)[shown & elite], it.scores[shown & elite], s=14, color="tab:red",
            label="elite" if k == 1 else None,
        )  # fmt: skip
    if run.partial is not None:
        _, scores = run.partial
        k = len(history) + 1
        scores_ax.scatter(
            np.full(len(scores), k), scores, s=12, color="0.6", marker="x",
            label="partly stored iteration",
        )  # fmt: skip
    if history:
        steps = np.arange(1, len(history) + 1)
        elite_means = [it.scores[elite_indices(it.scores, run.settings)].mean() for it in history]
        scores_ax.plot(steps, elite_means, color="tab:red", label="elite mean")
        scores_ax.plot(steps, [it.scores.max() for it in history], "k--", label="best")
    scores_ax.set_yscale("symlog", linthresh=1.0)  # total rewards are heavy-tailed
    scores_ax.set_xlabel("iteration")
    scores_ax.set_ylabel("score (mean total reward)")
    scores_ax.set_title("candidates' scores (each iteration its own worlds)")
    scores_ax.legend(fontsize=8)

    states = [it.state for it in history] + [run.result.state]
    after = np.arange(len(states))
    means = np.array([s.mean for s in states])
    sds = np.sqrt(np.array([np.diag(s.cov) for s in states]))
    for j, (label, colour) in enumerate(zip(HYPERPARAMETERS, COLOURS, strict=True)):
        mean_ax.plot(after, means[:, j], color=colour, marker="o", ms=3, label=label)
        mean_ax.fill_between(
            after, means[:, j] - sds[:, j], means[:, j] + sds[:, j], color=colour, alpha=0.15
        )
    mean_ax.set_xlabel("after iteration (0: the initial distribution)")
    mean_ax.set_ylabel("value")
    mean_ax.set_title("the distribution's mean ± sd")
    mean_ax.legend(fontsize=8)

    eigen_ax.semilogy(after, [s.largest_eigenvalue for s in states], "o-", color="tab:blue")
    eigen_ax.axhline(run.settings.stop_eigenvalue, color="k", ls="--", label="stop below")
    eigen_ax.set_xlabel("after iteration")
    eigen_ax.set_ylabel("largest eigenvalue of the covariance")
    eigen_ax.set_title("spread against the stopping rule")
    eigen_ax.legend(fontsize=8)
    for ax in (scores_ax, mean_ax, eigen_ax):
        ax.grid(alpha=0.3)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    return fig


# -- tables and text --------------------------------------------------------------------------


def _csv_rows(run: TuningRun) -> list[list[object]]:
    """One row per candidate of every retraced iteration."""
    rows: list[list[object]] = []
    for k, it in enumerate(run.result.history, start=1):
        elite = set(elite_indices(it.scores, run.settings).tolist())
        for j, (candidate, score) in enumerate(zip(it.population, it.scores, strict=True)):
            rows.append([k, j, *(f"{v:g}" for v in candidate), score, int(j in elite)])
    return rows


def _section(run: TuningRun, figure: str, table: str) -> list[str]:
    latest = run.latest.spec
    settings = run.settings
    history = run.result.history
    planner = latest["planners"][0]
    stored = sum(len(s.rows) for s in run.sweeps.values())
    unstable = sum(int(np.sum(~s.ok)) for s in run.sweeps.values())
    point = ", ".join(f"{v:g}" for v in run.result.point)
    if run.result.converged:
        status = f"converged after {len(history)} iterations"
    elif run.result.finished:
        status = f"stopped at the iteration limit ({settings.iterations})"
    else:
        status = f"in progress or interrupted after {len(history)} complete iterations"
    paper = f" (the paper's MCTS result: {list(PAPER_MCTS)})" if planner == "mcts" else ""
    parts = [
        f"## Tuning `{run.name}` ({planner})",
        latest["description"] or "(no description)",
        f"Cross-entropy tuning of [{', '.join(HYPERPARAMETERS)}], run `{run.run}`: population "
        f"{settings.population}, {settings.elite} elite, at most {settings.iterations} "
        f"iterations, stop when the covariance's largest eigenvalue is below "
        f"{settings.stop_eigenvalue:g}; {latest['trials']} trials per candidate, the worlds "
        f"shared within an iteration and new for each. {stored} episodes stored "
        f"({unstable} unstable, each scored as the iteration's worst finished episode). "
        f"Status: {status}. The distribution's mean, rounded: **[{point}]**{paper}. "
        f"Every candidate: [{table}]({table}).",
        f"![tuning {run.name}]({figure})",
    ]
    if history:
        parts.append(_iteration_table(run))
    return parts


def _iteration_table(run: TuningRun) -> str:
    states = [it.state for it in run.result.history[1:]] + [run.result.state]
    rows = []
    for k, (it, after) in enumerate(zip(run.result.history, states, strict=True), start=1):
        elite = it.scores[elite_indices(it.scores, run.settings)]
        sd = np.sqrt(np.diag(after.cov))
        rows.append(
            [k, len({condition_name(c) for c in it.population}), f"{it.scores.max():.1f}",
             f"{elite.mean():.1f}", ", ".join(f"{v:.1f}" for v in after.mean),
             ", ".join(f"{v:.1f}" for v in sd), f"{after.largest_eigenvalue:.2f}"]
        )  # fmt: skip
    header = ["iteration", "distinct candidates", "best", "elite mean", "mean after",
              "sd after", "largest eigenvalue after"]  # fmt: skip
    return markdown_table(header, rows)
