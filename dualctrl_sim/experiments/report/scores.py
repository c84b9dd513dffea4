"""The report's robust statistics of each sweep (``robust.py``): per condition and planner
the interquartile mean of the total reward with its bootstrap 95% interval, and the
probability that the planner beats CE-MPC (``mpc``) on the same trial, with its paired
bootstrap interval; the same pooled over the sweep's conditions (a bootstrap stratified by
condition); and the sweep's performance profiles, the share of episodes above each reward
per step. They stand beside the means, medians and paired tests of the other sections,
not in their place.

Unstable episodes have no reward and are left out, as in the means; a trial is paired
only where both planners finished it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure

from dualctrl_sim.experiments.report import robust
from dualctrl_sim.experiments.report.base import (
    Sweep,
    markdown_table,
    new_figure,
    planner_colour,
)

BASELINE = "mpc"
POOLED = "all conditions"
ROBUST_CSV = (
    "spec", "condition", "planner", "n", "iqm", "iqm_low", "iqm_high", "iqm_per_step",
    "iqm_per_step_low", "iqm_per_step_high", "paired_trials", "p_improve_vs_mpc",
    "p_improve_low", "p_improve_high",
)  # fmt: skip
THRESHOLDS = 100  # points of a performance profile's grid


@dataclass(frozen=True)
class Robust:
    """One (condition, planner)'s robust statistics; ``condition`` is ``POOLED`` for the
    sweep's conditions together. The IQM is of total rewards and of rewards per step; the
    probability of improvement is over CE-MPC, on ``paired`` trials (NaN for CE-MPC itself
    or a sweep without it)."""

    condition: str
    planner: str
    n: int
    iqm: float
    iqm_low: float
    iqm_high: float
    iqm_per_step: float
    iqm_per_step_low: float
    iqm_per_step_high: float
    paired: int = 0
    p_improve: float = np.nan
    p_low: float = np.nan
    p_high: float = np.nan


def has_robust(sweep: Sweep) -> bool:
    """Whether a sweep gets the section: a sweep of conditions (not a stress test or a
    tuning run, which have sections of their own) with finished episodes."""
    return sweep.spec["kind"] == "sweep" and bool(sweep.ok.any())


def _by_trial(sweep: Sweep, planner: int, values: np.ndarray) -> np.ndarray:
    """``values`` of one planner's episodes as a (conditions, trials) table; NaN where an
    episode is not stored or did not finish."""
    trials = int(sweep.trial.max()) + 1
    table = np.full((len(sweep.conditions), trials), np.nan)
    mask = (sweep.planner_code == planner) & sweep.ok
    table[sweep.condition_code[mask], sweep.trial[mask]] = values[mask]
    return table


def robust_rows(sweep: Sweep) -> list[Robust]:
    """Every (condition, planner) with finished episodes, in spec order, then the pooled
    row of each planner."""
    total = sweep.cols["total_reward"]
    baseline = sweep.planners.index(BASELINE) if BASELINE in sweep.planners else None
    base = _by_trial(sweep, baseline, total) if baseline is not None else None
    rows, pooled = [], []
    for pi, planner in enumerate(sweep.planners):
        ours = _by_trial(sweep, pi, total)
        steps = _by_trial(sweep, pi, sweep.cols["steps"])
        finished = np.isfinite(ours)
        if base is not None and pi != baseline:
            pairs = finished & np.isfinite(base)
        else:
            pairs = np.zeros_like(finished)
        for ci, condition in enumerate(sweep.conditions):
            if finished[ci].any():
                rows.append(_row(condition, planner, ours, steps, base, pairs, ci))
        if finished.any():
            pooled.append(_row(POOLED, planner, ours, steps, base, pairs, None))
    rows.sort(key=lambda r: sweep.conditions.index(r.condition))  # stable: planners stay in order
    return rows + pooled


def _row(
    condition: str,
    planner: str,
    total: np.ndarray,
    steps: np.ndarray,
    base: np.ndarray | None,
    pairs: np.ndarray,
    ci: int | None,
) -> Robust:
    """The statistics of row ``ci`` of the (conditions, trials) tables (all rows, each
    condition a stratum, when ``ci`` is None). Where every episode has the same steps,
    the per-step IQM and its interval are the totals' over the steps (a positive scale
    commutes with sorting, trimming and percentiles); else they are drawn on the same
    resamples."""
    rows = slice(None) if ci is None else slice(ci, ci + 1)
    total, steps, pairs = total[rows], steps[rows], pairs[rows]
    finished = np.isfinite(total)
    strata = np.broadcast_to(np.arange(total.shape[0])[:, None], total.shape)[finished]
    lengths = np.unique(steps[finished])
    if lengths.size == 1:
        value = robust.iqm_interval(total[finished], strata)
        step = tuple(v / lengths[0] for v in value)
    else:
        both = np.stack([total[finished], total[finished] / steps[finished]])
        value, step = robust.iqm_intervals(both, strata)
    row = Robust(condition, planner, int(finished.sum()), *value, *step)
    if base is None or not pairs.any():
        return row
    strata = np.broadcast_to(np.arange(total.shape[0])[:, None], total.shape)[pairs]
    p = robust.probability_of_improvement(total[pairs], base[rows][pairs], strata)
    return dataclasses.replace(
        row, paired=int(pairs.sum()), p_improve=p[0], p_low=p[1], p_high=p[2]
    )


def robust_csv_rows(sweep: Sweep, rows: list[Robust]) -> list[list[object]]:
    """The rows of ``robust.csv`` (``ROBUST_CSV``) for one sweep; empty cells for NaN."""
    out = []
    for r in rows:
        values = [r.n, r.iqm, r.iqm_low, r.iqm_high, r.iqm_per_step, r.iqm_per_step_low,
                  r.iqm_per_step_high, r.paired, r.p_improve, r.p_low, r.p_high]  # fmt: skip
        cells = ["" if isinstance(v, float) and np.isnan(v) else v for v in values]
        out.append([sweep.spec["name"], r.condition, r.planner, *cells])
    return out


def thresholds(sweep: Sweep) -> np.ndarray:
    """The performance profiles' grid of rewards per step: from the 1st percentile of the
    sweep's finished episodes (below it every planner is near 1, and the far tail would
    squeeze the rest) to their best."""
    values = sweep.per_step[sweep.ok]
    low, high = np.percentile(values, [1, 100])
    if high <= low:
        low, high = low - 1.0, high + 1.0
    return np.linspace(low, high, THRESHOLDS)


def profile_figure(sweep: Sweep) -> Figure:
    """Per planner, the share of the sweep's finished episodes (all conditions together)
    whose reward per step is above each threshold, with a pointwise 95% band from a
    bootstrap stratified by condition."""
    fig, (ax,) = new_figure(7.5, 1)
    grid = thresholds(sweep)
    for pi, planner in enumerate(sweep.planners):
        mask = (sweep.planner_code == pi) & sweep.ok
        if not mask.any():
            continue
        profile, low, high = robust.profile_band(
            sweep.per_step[mask], grid, sweep.condition_code[mask]
        )
        colour = planner_colour(planner, pi)
        ax.plot(grid, profile, color=colour, label=planner)
        ax.fill_between(grid, low, high, color=colour, alpha=0.15, linewidth=0)
    ax.set_xlabel("reward per step, τ")
    ax.set_ylabel("share of episodes with reward per step > τ")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{sweep.spec['name']}: performance profiles, all conditions")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def _interval(value: float, low: float, high: float, digits: int) -> str:
    return "-" if np.isnan(value) else f"{value:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def _improvement(r: Robust) -> str:
    if not r.paired:
        return "-"
    return f"{_interval(r.p_improve, r.p_low, r.p_high, 2)} (n={r.paired})"


def robust_section(sweep: Sweep, rows: list[Robust], figure: str) -> list[str]:
    """The section's Markdown: the IQM table, the probability-of-improvement table (where
    the sweep has CE-MPC) and the profile figure (file name ``figure``)."""
    planners = [p for p in sweep.planners if any(r.planner == p for r in rows)]
    conditions = [c for c in (*sweep.conditions, POOLED) if any(r.condition == c for r in rows)]
    cell = {(r.condition, r.planner): r for r in rows}

    def table(show, names: list[str]) -> str:
        body = [
            [f"`{c}`" if c != POOLED else f"**{c}**",
             *(show(cell[c, p]) if (c, p) in cell else "-" for p in names)]
            for c in conditions
        ]  # fmt: skip
        return markdown_table(["condition", *names], body)

    iqm = table(
        lambda r: f"{_interval(r.iqm, r.iqm_low, r.iqm_high, 1)}; {r.iqm_per_step:.2f}/step",
        planners,
    )
    parts = [
        f"### {sweep.spec['name']}: robust statistics",
        "Beside the means and the paired tests, the statistics of Agarwal et al. (2021, "
        "rliable's methods; `dualctrl_sim/experiments/report/robust.py`). The interquartile "
        "mean (IQM: the mean of the middle 50% of the episodes, robust to the runaway ones "
        f"that move a mean) of the total reward, with a bootstrap 95% interval "
        f"({robust.RESAMPLES} resamples), and the same per step; **{POOLED}** pools the "
        "sweep's episodes with a bootstrap stratified by condition (each resample redraws "
        "every condition's episodes from that condition). Unstable episodes are left out. "
        "Table: `robust.csv`.",
        iqm,
    ]
    others = [p for p in planners if p != BASELINE]
    if BASELINE in sweep.planners and any(r.paired for r in rows):
        parts += [
            f"The probability of improvement over CE-MPC, `P(J_p > J_{BASELINE})` on the same "
            "trial (a tie counts 1/2), with a paired bootstrap 95% interval (trials resampled "
            "whole); **all conditions** is the mean of the conditions' probabilities, the "
            "bootstrap stratified by condition. Above 0.5: the planner does better than "
            "CE-MPC on more trials than not, whatever the size of the differences.",
            table(_improvement, others),
        ]
    parts += [
        "Performance profiles: the share of the sweep's episodes (all conditions together) "
        "whose reward per step is above each threshold τ, with a pointwise 95% band from "
        "the stratified bootstrap; a curve above another is better across the whole "
        "distribution, not only on average.",
        f"![performance profiles, {sweep.spec['name']}]({figure})",
    ]
    return parts
