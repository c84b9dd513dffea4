"""The report's reproduction of the paper's Table II: a tree planner with and without the
probabilistic bounding heuristic at several desired state bounds, as percent of steps
outside the bound and reward (totals, and per step beside the paper's per-step values),
with the heuristic's cost in decision time."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dualctrl_sim.experiments.claims import mean_sem
from dualctrl_sim.experiments.report.base import (
    Group,
    Sweep,
    markdown_table,
    new_figure,
    planner_colour,
    save_png,
)


def write_bounding_figure(sweep: Sweep, table: dict[str, Any], out: Path) -> Path:
    """``bounding_<slug>.png``: percent of steps outside the bound and the reward per step
    (mean ± SEM) against the desired bound, without and with the heuristic, per planner;
    the paper's values on the same axes (its rewards are per-step means too)."""
    settings = {c["name"]: c["scenario"] for c in sweep.spec["conditions"]}
    bounds = sorted({s["state_bound"] for s in settings.values()})
    fig, (outside, reward) = new_figure(11.0, 2)
    for index, planner in enumerate(sweep.planners):
        colour = planner_colour(planner, index)
        for on, style, label in ((False, ":", "without"), (True, "-", "with heuristic")):
            percents, sems, rewards, reward_sems = [], [], [], []
            for bound in bounds:
                mask = _mask(sweep, settings, planner, bound, on)
                mean, sem, _ = mean_sem(sweep.cols["out_of_bound_fraction"][mask & sweep.ok])
                percents.append(mean * 100)
                sems.append(sem * 100)
                mean, sem, _ = mean_sem(sweep.per_step[mask & sweep.ok])
                rewards.append(mean)
                reward_sems.append(sem)
            name = f"{planner}, {label}"
            outside.errorbar(bounds, percents, yerr=sems, color=colour, ls=style, marker="o",
                             capsize=3, label=name)  # fmt: skip
            reward.errorbar(bounds, rewards, yerr=reward_sems, color=colour, ls=style,
                            marker="o", capsize=3, label=name)  # fmt: skip
    for key, label in (("percent_outside", "paper: MCTS"),
                       ("percent_outside_heuristic", "paper: MCTS heuristic")):  # fmt: skip
        style = "-" if "heuristic" in key else ":"
        outside.plot(table["bounds"], table[key], color="grey", ls=style, marker="s", label=label)
    reward.plot(table["bounds"], table["reward_heuristic"], color="grey", marker="s",
                label="paper: MCTS heuristic")  # fmt: skip
    outside.set(xlabel="desired state bound", ylabel="% of steps outside the bound",
                title="steps outside the bound (mean ± SEM)")  # fmt: skip
    reward.set(xlabel="desired state bound", ylabel="reward per step (mean ± SEM)",
               title="reward per step (mean over episodes)")  # fmt: skip
    for ax in (outside, reward):
        ax.set_xticks(bounds)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return save_png(fig, out / f"bounding_{sweep.slug}.png")


def _mask(
    sweep: Sweep, settings: dict[str, dict[str, Any]], planner: str, bound: float, on: bool
) -> np.ndarray:
    """The episodes of one (planner, bound, heuristic on or off); none if not in the store."""
    condition = _condition(settings, bound, on)
    if condition not in sweep.conditions or planner not in sweep.planners:
        return np.zeros(len(sweep.rows), dtype=bool)
    return sweep.group(sweep.conditions.index(condition), sweep.planners.index(planner))


def bounding_section(sweep: Sweep, table: dict[str, Any]) -> list[str]:
    """Markdown: per planner, one row per desired bound with the percent of steps outside
    it without and with the heuristic (ours and the paper's), the rewards, and the median
    decision times."""
    settings = {c["name"]: c["scenario"] for c in sweep.spec["conditions"]}
    paper = dict(zip(table["bounds"], range(len(table["bounds"])), strict=True))
    parts = [
        f'### The paper\'s Table II ("{table["caption"]}")',
        f"![steps outside the bound, {sweep.spec['name']}](bounding_{sweep.slug}.png)",
        "Percent of steps after which the true state's norm (positions and velocities) is "
        "beyond the desired bound, mean ± SEM over episodes; the heuristic's change in it, "
        "paired by trial where the two cells share their worlds (the same seed); total "
        "reward mean ± SEM (median in brackets), and its mean per step with the heuristic "
        "beside the paper's (the paper's rewards are per-step means: the authors' code "
        "averages the reward over the steps); median decision time.",
    ]
    for planner in sweep.planners:
        rows = []
        for bound in sorted({s["state_bound"] for s in settings.values()}, reverse=True):
            off = _group(sweep, settings, planner, bound, False)
            on = _group(sweep, settings, planner, bound, True)
            i = paper.get(bound)
            rows.append([
                f"{bound:g}",
                _percent(sweep, settings, planner, bound, False),
                _paper(table["percent_outside"], i, "%"),
                _percent(sweep, settings, planner, bound, True),
                _paper(table["percent_outside_heuristic"], i, "%"),
                _paired(sweep, settings, planner, bound),
                _reward(off), _reward(on), _per_step(sweep, settings, planner, bound, True),
                _paper(table["reward_heuristic"], i, ""),
                _milliseconds(off), _milliseconds(on),
            ])  # fmt: skip
        header = [
            "bound", "outside, without", "paper", "outside, with heuristic", "paper",
            "with - without, paired", "reward without", "reward with heuristic",
            "per step, with", "paper (with, per step)", "decision ms, without", "decision ms, with",
        ]  # fmt: skip
        parts.append(f"`{planner}`:\n\n" + markdown_table(header, rows))
    return parts


def _condition(settings: dict[str, dict[str, Any]], bound: float, on: bool) -> str | None:
    """The condition at this desired bound with the heuristic on or off."""
    for name, scenario in settings.items():
        if scenario["state_bound"] == bound and bool(scenario.get("tree_bounding")) == on:
            return name
    return None


def _group(
    sweep: Sweep, settings: dict[str, dict[str, Any]], planner: str, bound: float, on: bool
) -> Group | None:
    return sweep.groups.get((_condition(settings, bound, on), planner))


def _percent(
    sweep: Sweep, settings: dict[str, dict[str, Any]], planner: str, bound: float, on: bool
) -> str:
    """Mean ± SEM over the finished episodes of their percent of steps out of bound."""
    mask = _mask(sweep, settings, planner, bound, on)
    mean, sem, n = mean_sem(sweep.cols["out_of_bound_fraction"][mask & sweep.ok] * 100)
    return "-" if n == 0 else f"{mean:.1f}% ± {sem:.1f}"


def _per_step(
    sweep: Sweep, settings: dict[str, dict[str, Any]], planner: str, bound: float, on: bool
) -> str:
    """Mean ± SEM over the finished episodes of their reward per step."""
    mask = _mask(sweep, settings, planner, bound, on)
    mean, sem, n = mean_sem(sweep.per_step[mask & sweep.ok])
    return "-" if n == 0 else f"{mean:.1f} ± {sem:.1f}"


def _paired(sweep: Sweep, settings: dict[str, dict[str, Any]], planner: str, bound: float) -> str:
    """The change in percent of steps outside the bound that the heuristic makes, over the
    trials whose world is the same with and without it (the same seed: a spec with shared
    worlds), mean ± SE, and in how many of them it lowered the share; "-" when no trial
    is paired."""

    def by_trial(on: bool) -> dict[int, tuple[int, float]]:
        mask = _mask(sweep, settings, planner, bound, on) & sweep.ok
        return {
            int(sweep.trial[i]): (sweep.rows[i]["seed"], sweep.cols["out_of_bound_fraction"][i])
            for i in np.flatnonzero(mask)
        }

    off, on = by_trial(False), by_trial(True)
    pairs = [(off[t][1], on[t][1]) for t in off.keys() & on.keys() if off[t][0] == on[t][0]]
    if not pairs:
        return "-"
    change = np.array([b - a for a, b in pairs]) * 100
    mean, se, n = mean_sem(change)
    lower = int(np.sum(change < 0))
    return (
        f"{mean:+.1f} ± {se:.1f} pp (lower in {lower}, higher in {int(np.sum(change > 0))} of {n})"
    )


def _reward(g: Group | None) -> str:
    if g is None or g.n == 0:
        return "-"
    return f"{g.mean:.0f} ± {g.sem:.0f} ({g.median:.0f})"


def _milliseconds(g: Group | None) -> str:
    return "-" if g is None or np.isnan(g.decision_ms_median) else f"{g.decision_ms_median:.1f}"


def _paper(values: list[float], index: int | None, unit: str) -> str:
    return "-" if index is None else f"{values[index]:g}{unit}"
