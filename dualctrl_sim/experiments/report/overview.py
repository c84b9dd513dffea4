"""The report's parts on every sweep of a store together: the count of episodes per sweep,
the rows of the episode and summary CSVs, the planners' decision times, the UKF divergence
counts and one ``dualctrl run`` command per sweep that reproduces a stored episode."""

from __future__ import annotations

from typing import Any

import numpy as np
from matplotlib.figure import Figure

from dualctrl_sim.experiments.report.base import (
    EPISODE_CSV,
    Sweep,
    markdown_table,
    new_figure,
    planner_order,
)
from dualctrl_sim.scenario import SCENARIO_OPTIONS, Scenario

COMPILE_NOTE = (
    "Each worker's first decision of a planner includes loading its compiled kernels from "
    "numba's cache (a fraction of a second), or compiling them where the cache was cold "
    "(10-20 s for a tree search), which is the top of the planners' ranges."
)


# -- tables -----------------------------------------------------------------------------------


def episode_rows(sweeps: list[Sweep]) -> list[list[Any]]:
    """One CSV row per stored episode (NULLs of unstable episodes as empty cells)."""
    return [
        [s.spec["name"], s.spec["spec_hash"], *(row[c] for c in EPISODE_CSV[2:])]
        for s in sweeps
        for row in s.rows
    ]


def summary_rows(sweeps: list[Sweep]) -> list[list[Any]]:
    """One CSV row per (sweep, condition, planner) with stored episodes: its statistics."""
    rows = []
    for sweep in sweeps:
        for (condition, planner), g in sweep.groups.items():
            stats = [g.n, g.unstable, g.mean, g.sem, g.median, g.ukf_diverged]
            stats += [g.ukf_param_diverged, g.out_of_bound_fraction, g.decision_ms_median]
            stats.append(g.success_rate)
            rows.append([sweep.spec["name"], condition, planner, *_blank_nan(stats)])
    return rows


def _blank_nan(values: list[Any]) -> list[Any]:
    return ["" if isinstance(v, float) and np.isnan(v) else v for v in values]


def counts_table(sweeps: list[Sweep]) -> str:
    """Markdown: per sweep, its paper figure, conditions, planners, and the episodes stored
    against those planned, finished, unstable (the MuJoCo simulation blew up) and run away
    (the truth or the belief stopped being finite)."""
    rows = []
    for s in sweeps:
        expected = len(s.conditions) * len(s.spec["planners"]) * s.spec["trials"]
        status = [r["status"] for r in s.rows]
        rows.append(
            [f"`{s.spec['name']}`", s.spec["paper_figure"] or "-", len(s.conditions),
             ", ".join(s.spec["planners"]), s.spec["trials"], f"{len(s.rows)} / {expected}",
             int(s.ok.sum()), status.count("unstable"), status.count("runaway")]
        )  # fmt: skip
    header = ["sweep", "paper figure", "conditions", "planners", "trials", "stored / planned"]
    return markdown_table([*header, "ok", "unstable", "runaway"], rows)


def unfinished_lines(sweeps: list[Sweep], limit: int = 10) -> list[str]:
    """Markdown list items of the first ``limit`` episodes that did not finish (unstable or
    run away), each with its stored reason, and how many more there are."""
    unfinished = [(s, r) for s in sweeps for r in s.rows if r["status"] != "ok"]
    lines = [
        f"- `{s.spec['name']}` / {r['condition']} / `{r['planner']}` / trial {r['trial']}: "
        f"{r['status']} ({r['error']})"
        for s, r in unfinished[:limit]
    ]
    if len(unfinished) > limit:
        lines.append(f"- and {len(unfinished) - limit} more (episodes.csv has their status)")
    return lines


# -- decision times ---------------------------------------------------------------------------


def decision_times(sweeps: list[Sweep]) -> dict[str, np.ndarray]:
    """Every per-step decision time (ms) of every finished episode, per planner."""
    parts: dict[str, list[np.ndarray]] = {}
    for sweep in sweeps:
        for pi, planner in enumerate(sweep.planners):
            parts.setdefault(planner, []).extend(
                sweep.arrays("decision_ms", sweep.planner_code == pi)
            )
    return {p: np.concatenate(parts[p]).astype(float) for p in planner_order(parts) if parts[p]}


def decision_figure(decisions: dict[str, np.ndarray]) -> Figure:
    """A box per planner (quartiles, whiskers at the 5th and 95th percentiles, the slowest
    decision as a dot) on a log axis; drawn from percentiles, not from every point."""
    fig, (ax,) = new_figure(max(6.0, 1.3 * len(decisions) + 2), 1)
    stats = []
    for planner, ms in decisions.items():
        p5, q1, med, q3, p95 = np.percentile(ms, [5, 25, 50, 75, 95])
        stats.append(
            {"label": planner, "whislo": p5, "q1": q1, "med": med, "q3": q3, "whishi": p95,
             "fliers": [ms.max()]}
        )  # fmt: skip
    ax.bxp(stats, showfliers=True)
    ax.set_yscale("log")
    ax.set_ylabel("decision time per step (ms)")
    ax.set_title("decision times: box 25-75 %, whiskers 5-95 %, dot the slowest")
    ax.grid(alpha=0.3, axis="y")
    return fig


def decision_section(decisions: dict[str, np.ndarray], figure: str) -> list[str]:
    """The report's parts on decision times: the figure (file name ``figure``) and a table."""
    rows = [
        [p, ms.size, f"{np.median(ms):.1f}", f"{np.percentile(ms, 95):.1f}", f"{ms.max():.0f}"]
        for p, ms in decisions.items()
    ]
    return [
        "## Decision time",
        f"Every decision of every finished episode, all sweeps together. {COMPILE_NOTE}",
        f"![decision time]({figure})",
        markdown_table(["planner", "decisions", "median ms", "p95 ms", "max ms"], rows),
    ]


# -- the filter -------------------------------------------------------------------------------


def divergence_section(sweeps: list[Sweep]) -> list[str]:
    """The report's parts on UKF divergence: per sweep and planner, the finished episodes
    whose filter diverged, on the whole hyperstate and on the parameters alone."""
    planners = planner_order(p for s in sweeps for p in s.planners)
    rows = []
    for s in sweeps:
        cells = [f"`{s.spec['name']}`"]
        for planner in planners:
            if planner not in s.planners:
                cells.append("-")
                continue
            mask = (s.planner_code == s.planners.index(planner)) & s.ok
            whole = int(np.nansum(s.cols["ukf_diverged"][mask]))
            params = int(np.nansum(s.cols["ukf_param_diverged"][mask]))
            cells.append(f"{whole} / {params} of {int(mask.sum())}")
        rows.append(cells)
    return [
        "## UKF divergence",
        "Episodes whose filter diverged, as *whole hyperstate / parameters alone* of the "
        "finished episodes: the paper's criterion (some component of the estimation error, "
        "rotated into the covariance's eigenvectors, beyond 5 square roots of its eigenvalue) "
        "on the whole hyperstate (`ukf_diverged`), and the same on the parameters' marginal "
        "belief alone (`ukf_param_diverged`; the whole-hyperstate one is dominated by the "
        "near-noiselessly observed directions).",
        markdown_table(["sweep", *planners], rows),
    ]


# -- reproducing an episode -------------------------------------------------------------------


def reproduce_section(sweeps: list[Sweep]) -> list[str]:
    """The report's parts on re-running a stored episode: one example command per sweep."""
    lines = []
    for s in sweeps:
        row = min(s.rows, key=lambda r: (s.planners.index(r["planner"]), r["trial"]))
        condition = next(c for c in s.spec["conditions"] if c["name"] == row["condition"])
        command = reproduce_command(row["planner"], row["seed"], condition)
        lines.append(f"- `{s.spec['name']}`, `{row['condition']}`, trial {row['trial']}: {command}")
    return [
        "## Reproducing one episode",
        "Each episode is `dualctrl run` with the row's planner and seed (episode index 0, the "
        "default) and its condition's scenario; every row's seed is in episodes.csv. For "
        "example:",
        "\n".join(lines),
    ]


def reproduce_command(planner: str, seed: int, condition: dict[str, Any]) -> str:
    """The ``dualctrl run`` command of one stored episode of ``condition`` (a store's
    condition: its overrides and scenario): the fields the condition sets and every other
    difference from the defaults, as options where the CLI has them, the rest named for a
    ``--config`` file."""
    options = {field: option for option, field in SCENARIO_OPTIONS.items()}
    defaults = Scenario().to_dict()
    scenario = condition["scenario"]
    changed = {k: v for k, v in scenario.items() if k != "seed" and v != defaults.get(k)}
    changed |= {k: scenario.get(k, v) for k, v in condition["overrides"].items()}
    words = ["dualctrl", "run", "--planner", planner, "--seed", str(seed)]
    for field, value in changed.items():
        if field in options:
            words += [f"--{options[field].replace('_', '-')}", str(value)]
    command = f"`{' '.join(words)}`"
    rest = [f"`{k} = {v!r}`" for k, v in changed.items() if k not in options]
    if rest:
        command += f" with the condition's fields {', '.join(rest)} in a `--config` file"
    return command
