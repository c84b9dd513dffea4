"""The report's section on one sweep of the benchmark, and on the paper's claims: the mean
reward per step against the swept field (the paper's values, also per-step means, on the
same axis where the sweep reproduces a paper figure), its tables of total rewards' means
(with the per-step means beside the paper's) and medians, the time-domain figure
(parameter error and reward per step), and the paper's claims tested on the stored
episodes of the sweeps that reproduce its figures (``claims.py``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from dualctrl_sim.experiments import claims
from dualctrl_sim.experiments.claims import ClaimResult, SweepRewards, mean_sem
from dualctrl_sim.experiments.report.base import (
    PAPER_VALUES,
    Group,
    Sweep,
    markdown_table,
    median_interval,
    new_figure,
    planner_colour,
)

AXIS_LABELS = {
    "process_noise": "process noise variance per step",
    "param_lower_bound": "parameter lower bound",
}
PAPER_SCALE_NOTE = (
    "The paper's values are means of the reward per step (the authors' code averages each "
    "episode's reward over its 50 steps), so the figure draws ours as the same per-step "
    "means, {where}; the tables give totals (sums over the steps), with the per-step means "
    "beside the paper's. The levels still differ where the setups do (docs/FIDELITY.md)."
)
SAME_AXIS = "on the same axis"
OWN_PANEL = "the paper's on a panel of their own with the same y axis (it sweeps another field)"


# -- figures ----------------------------------------------------------------------------------


def _positions(sweep: Sweep) -> np.ndarray:
    """Each condition's place on the x axis: its swept value, or its index."""
    return np.asarray(sweep.x, dtype=float) if sweep.axis else np.arange(len(sweep.x), dtype=float)


def per_step_stats(sweep: Sweep, condition: int, planner: int) -> tuple[float, float, float]:
    """Mean, SEM and median of the per-step mean reward of one (condition, planner)'s
    finished episodes (NaNs with none)."""
    values = sweep.per_step[sweep.group(condition, planner) & sweep.ok]
    mean, sem, n = mean_sem(values)
    return mean, sem, float(np.median(values)) if n else np.nan


def reward_figure(sweep: Sweep, paper_figure: dict[str, Any] | None) -> Figure:
    """The mean reward per step per condition and planner, as mean ± SEM and as median with
    its 95% interval (a few runaway episodes can dominate a mean). The paper's values are
    per-step means too, so they are drawn on the means' axis (dashed); on a panel of their
    own, with the same y axis, only where the paper's figure sweeps another field."""
    overlay = bool(paper_figure) and sweep.axis == paper_figure["axis"]
    columns = 3 if paper_figure and not overlay else 2
    fig, axes = new_figure(5.2 * columns + 0.8, columns, sweep.axis is None)
    x = _positions(sweep)
    order = np.argsort(x)
    width = np.ptp(x) if x.size > 1 else 1.0
    for i, planner in enumerate(sweep.planners):
        mean, sem, median = np.array(
            [per_step_stats(sweep, ci, i) for ci in range(len(sweep.conditions))]
        ).T
        low, high = np.array(
            [
                median_interval(sweep.per_step[sweep.group(ci, i) & sweep.ok])
                for ci in range(len(sweep.conditions))
            ]
        ).T
        shift = (i - (len(sweep.planners) - 1) / 2) * 0.008 * width  # error bars apart
        colour = planner_colour(planner, i)
        style = {"label": planner, "color": colour, "marker": "o", "markersize": 3}
        axes[0].errorbar(x[order] + shift, mean[order], sem[order], capsize=3, **style)
        spread = np.vstack([median - low, high - median])[:, order]
        axes[1].errorbar(x[order] + shift, median[order], spread, capsize=3, **style)
    axes[0].set_ylabel("reward per step (mean over episodes ± SEM)")
    axes[0].set_title(f"{sweep.spec['name']}: means" + (", the paper's dashed" if overlay else ""))
    axes[1].set_ylabel("reward per step (median, 95% interval)")
    axes[1].set_title(f"{sweep.spec['name']}: medians")
    for ax in axes[:2]:
        _label_x(ax, sweep)
    if paper_figure:
        _paper_curves(axes[0] if overlay else axes[2], paper_figure, sweep.planners, overlay)
        if not overlay:
            axes[2].sharey(axes[0])
            axes[2].set_xlabel(AXIS_LABELS.get(paper_figure["axis"], paper_figure["axis"]))
            axes[2].set_ylabel("reward per step in the paper (mean ± SEM)")
            axes[2].set_title(f"the paper's Fig. {paper_figure['label']}")
            axes[2].grid(alpha=0.3)
            axes[2].legend(fontsize=8)
    for ax in axes[:2]:
        ax.legend(fontsize=7 if overlay else 8)
    return fig


def _label_x(ax: Axes, sweep: Sweep) -> None:
    if sweep.axis:
        ax.set_xlabel(AXIS_LABELS.get(sweep.axis, sweep.axis))
    else:
        ax.set_xticks(range(len(sweep.x)), sweep.x, rotation=20, ha="right", fontsize=8)
        ax.set_xlabel("condition")
    ax.grid(alpha=0.3)


def _paper_curves(ax: Axes, figure: dict[str, Any], planners: list[str], overlay: bool) -> None:
    """The paper's values of one figure (per-step means ± SEM), dashed, in our planners'
    colours; labelled as the paper's where they share the axes with ours."""
    names = list(figure["planners"])
    width = max(np.ptp(v["x"]) for v in figure["planners"].values())
    for i, name in enumerate(names):
        values = figure["planners"][name]
        index = planners.index(name) if name in planners else len(planners) + i
        shift = (i - (len(names) - 1) / 2) * 0.008 * width
        ax.errorbar(
            np.asarray(values["x"]) + shift, values["mean"], values["sem"],
            label=f"{name} (paper)" if overlay else name, color=planner_colour(name, index),
            marker="s", markersize=3, capsize=3, linestyle="--", alpha=0.8,
        )  # fmt: skip


def time_domain_condition(spec: dict[str, Any]) -> str:
    """The condition of a spec's time-domain figure: its ``time_domain``, else its first."""
    return spec["time_domain"] or spec["conditions"][0]["name"]


def time_domain_figure(sweep: Sweep) -> Figure:
    """Mean absolute parameter error and mean reward per step, per planner (± SEM)."""
    condition = time_domain_condition(sweep.spec)
    ci = sweep.conditions.index(condition)
    fig, (err_ax, reward_ax) = new_figure(11, 2)
    for pi, planner in enumerate(sweep.planners):
        mask = sweep.group(ci, pi)
        errors = sweep.arrays("param_abs_error", mask)
        if not errors:
            continue
        colour = planner_colour(planner, pi)
        per_episode = np.stack(errors).mean(axis=2)  # (episodes, steps + 1)
        _band(err_ax, np.arange(per_episode.shape[1]), per_episode, planner, colour)
        rewards = np.stack(sweep.arrays("rewards", mask))  # (episodes, steps)
        _band(reward_ax, np.arange(1, rewards.shape[1] + 1), rewards, planner, colour)
    if err_ax.lines:
        err_ax.legend(fontsize=8)
    else:
        err_ax.text(0.5, 0.5, "no finished episodes yet", ha="center", transform=err_ax.transAxes)
    err_ax.set_ylabel("mean |true - estimated| parameter")
    reward_ax.set_ylabel("mean reward of the step")
    for ax in (err_ax, reward_ax):
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    fig.suptitle(f"{sweep.spec['name']}, {condition}: mean over episodes (± SEM)")
    return fig


def _band(ax: Axes, steps: np.ndarray, values: np.ndarray, label: str, colour: str) -> None:
    """A mean curve over episodes (rows) with a ± SEM band."""
    mean = values.mean(axis=0)
    sem = values.std(axis=0, ddof=1) / np.sqrt(len(values)) if len(values) > 1 else 0 * mean
    ax.plot(steps, mean, label=label, color=colour)
    ax.fill_between(steps, mean - sem, mean + sem, color=colour, alpha=0.15, linewidth=0)


# -- Markdown ---------------------------------------------------------------------------------


def sweep_section(sweep: Sweep, figure: dict[str, Any] | None) -> list[str]:
    """The report's parts on one sweep: what it is (and how it compares with the paper's
    figure it reproduces), its reward figure and tables, and its time-domain figure."""
    name = sweep.spec["name"]
    parts = [f"## Sweep `{name}`", sweep.spec["description"] or "(no description)"]
    if figure:
        parts.append(
            f'This sweep reproduces the paper\'s Fig. `{figure["label"]}` ("{figure["caption"]}"). '
            + PAPER_SCALE_NOTE.format(
                where=SAME_AXIS if sweep.axis == figure["axis"] else OWN_PANEL
            )
            + _setting_check(sweep, figure)
        )
    parts.append(f"![reward per step, {name}](reward_{sweep.slug}.png)")
    parts.append(
        "Total reward (the sum over the episode's steps), mean ± SEM over the finished "
        "episodes"
        + (", and the mean per step beside the paper's:" if figure else ":")
        + "\n\n"
        + _reward_table(sweep, figure)
    )
    if figure:
        parts.append(
            "Our per-step means against the paper's, `(ours - paper) / |paper|` (negative: "
            "ours lower), and whether they are within 25% of it:\n\n" + _level_table(sweep, figure)
        )
    parts.append(
        "Medians of the same episodes (total rewards are heavy-tailed: a few runaway "
        "episodes can move a mean by more than the planners' differences):\n\n"
        + _median_table(sweep)
    )
    condition = time_domain_condition(sweep.spec)
    parts.append(
        f"### Time domain: `{condition}`\n\nMean absolute error of the five parameters (mass, "
        "friction, inertia, offset x, offset y) and mean reward at each step, over the "
        "condition's finished episodes (the paper's Fig. `param_varying_plot`). mpc-oracle "
        "plans on the true parameters; its error is that of the filter running beside it, "
        "which its decisions do not use.\n\n"
        f"![time domain, {name}](time_domain_{sweep.slug}.png)"
    )
    return parts


def _setting_check(sweep: Sweep, figure: dict[str, Any]) -> str:
    """A sentence on whether the sweep holds the fields the paper's figure fixes (and
    sweeps the paper's field) at the paper's values."""
    differ = [
        f"`{field}` = {sorted({c['scenario'].get(field) for c in sweep.spec['conditions']})}"
        f" (the paper: {value})"
        for field, value in figure["fixed"].items()
        if any(c["scenario"].get(field) != value for c in sweep.spec["conditions"])
    ]
    if sweep.axis != figure["axis"]:
        differ.append(f"it sweeps `{sweep.axis}`, the paper `{figure['axis']}`")
    if differ:
        return " Unlike the paper's figure: " + "; ".join(differ) + "."
    fixed = ", ".join(f"`{k}` = {v}" for k, v in figure["fixed"].items())
    return f" Like the paper's figure, it sweeps `{figure['axis']}` at {fixed}."


def _paper_at(figure: dict[str, Any] | None, axis: str | None, x: Any) -> dict[str, tuple]:
    """The paper's (mean, sem) per planner at ``x`` of ``axis``, if its figure has it."""
    if not figure or axis != figure["axis"]:
        return {}
    out = {}
    for planner, values in figure["planners"].items():
        hits = np.flatnonzero(np.isclose(values["x"], x, rtol=1e-9, atol=0))
        if hits.size:
            out[planner] = (values["mean"][hits[0]], values["sem"][hits[0]])
    return out


def _ranking(means: dict[str, float]) -> str:
    return " > ".join(sorted(means, key=means.__getitem__, reverse=True))


def _pm(mean: float, sem: float) -> str:
    if np.isnan(mean):
        return "-"
    return f"{mean:.1f} ± {sem:.1f}" if np.isfinite(sem) else f"{mean:.1f}"


def _reward_table(sweep: Sweep, figure: dict[str, Any] | None) -> str:
    """Total reward, mean ± SEM (n), per condition and planner; where the sweep reproduces a
    paper figure, the per-step means of the planners the paper has beside its values (the
    paper's scale), and both orderings."""
    groups = sweep.groups
    paper_planners = [p for p in sweep.planners if figure and p in figure["planners"]]
    header = ["condition", *sweep.planners, *(f"{p} per step" for p in paper_planners)]
    header += [f"{p} (paper, per step)" for p in paper_planners]
    if figure:
        header += ["order (ours)", "order (paper)"]
    rows = []
    for ci, (condition, x) in enumerate(zip(sweep.conditions, sweep.x, strict=True)):
        ours = {p: groups.get((condition, p)) for p in sweep.planners}
        cells = [f"`{condition}`"]
        for g in ours.values():
            cells.append(_group_cell(g))
        for p in paper_planners:
            mean, sem, _ = per_step_stats(sweep, ci, sweep.planners.index(p))
            cells.append(_pm(mean, sem))
        theirs = _paper_at(figure, sweep.axis, x)
        cells += [_pm(*theirs[p]) if p in theirs else "-" for p in paper_planners]
        if figure:
            shared = [p for p in paper_planners if p in theirs and ours[p] and ours[p].n]
            cells.append(_ranking({p: ours[p].mean for p in shared}) or "-")
            cells.append(_ranking({p: theirs[p][0] for p in shared}) or "-")
        rows.append(cells)
    return markdown_table(header, rows)


LEVEL_TOLERANCE = 0.25  # a per-step mean within this share of the paper's is at its level


def _level_table(sweep: Sweep, figure: dict[str, Any]) -> str:
    """Per condition and planner the paper has, our per-step mean's relative difference from
    the paper's value, and whether it is within ``LEVEL_TOLERANCE``."""
    paper_planners = [p for p in sweep.planners if p in figure["planners"]]
    rows = []
    for ci, (condition, x) in enumerate(zip(sweep.conditions, sweep.x, strict=True)):
        theirs = _paper_at(figure, sweep.axis, x)
        cells = [f"`{condition}`"]
        for p in paper_planners:
            mean = per_step_stats(sweep, ci, sweep.planners.index(p))[0]
            if p not in theirs or not np.isfinite(mean):
                cells.append("-")
                continue
            level = (mean - theirs[p][0]) / abs(theirs[p][0])
            word = "within" if abs(level) <= LEVEL_TOLERANCE else "outside"
            cells.append(f"{level:+.0%} ({word})")
        rows.append(cells)
    return markdown_table(["condition", *paper_planners], rows)


def _median_table(sweep: Sweep) -> str:
    """The median total reward per condition and planner, and the planners' order by it."""
    groups = sweep.groups
    rows = []
    for condition in sweep.conditions:
        medians = {
            p: groups[condition, p].median
            for p in sweep.planners
            if (condition, p) in groups and groups[condition, p].n
        }
        cells = [f"{medians[p]:.1f}" if p in medians else "-" for p in sweep.planners]
        rows.append([f"`{condition}`", *cells, _ranking(medians) or "-"])
    return markdown_table(["condition", *sweep.planners, "order (medians)"], rows)


def _group_cell(g: Group | None) -> str:
    if g is None:
        return "-"
    cell = f"{_pm(g.mean, g.sem)} (n={g.n})"
    return cell + (f", {g.unstable} unstable" if g.unstable else "")


# -- the paper's claims -----------------------------------------------------------------------


def paper_sweeps(sweeps: list[Sweep]) -> dict[str, Sweep]:
    """The first sweep of each paper figure, by the figure's key."""
    out: dict[str, Sweep] = {}
    for sweep in sweeps:
        if sweep.spec["paper_figure"]:
            out.setdefault(sweep.spec["paper_figure"], sweep)
    return out


def sweep_rewards(sweep: Sweep, axis: str) -> SweepRewards:
    """A sweep's total rewards as (levels of ``axis`` ascending, trials) per planner."""
    levels = np.array([c["scenario"][axis] for c in sweep.spec["conditions"]], dtype=float)
    order = np.argsort(levels)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    trials = max(int(sweep.trial.max()) + 1, int(sweep.spec["trials"]))
    rewards = {}
    for pi, planner in enumerate(sweep.planners):
        mask = sweep.planner_code == pi
        table = np.full((levels.size, trials), np.nan)
        table[rank[sweep.condition_code[mask]], sweep.trial[mask]] = sweep.cols["total_reward"][
            mask
        ]
        rewards[planner] = table
    return SweepRewards(levels[order], rewards)


def _claims(sweeps: list[Sweep], paper: dict[str, Any]) -> list[ClaimResult]:
    found = paper_sweeps(sweeps)
    rewards = {
        key: sweep_rewards(found[key], paper["figures"][key]["axis"]) if key in found else None
        for key in ("noise", "lower_bound")
    }
    flags: dict[str, dict[str, list[np.ndarray]]] = {"ukf_diverged": {}, "ukf_param_diverged": {}}
    for sweep in found.values():
        for pi, planner in enumerate(sweep.planners):
            for name, per_planner in flags.items():
                per_planner.setdefault(planner, []).append(
                    sweep.cols[name][sweep.planner_code == pi]
                )
    diverged, param_diverged = (
        {p: np.concatenate(v) for p, v in flags[name].items()} for name in flags
    )
    return claims.paper_claims(rewards["noise"], rewards["lower_bound"], diverged, param_diverged)


def claims_section(sweeps: list[Sweep], paper: dict[str, Any]) -> list[str]:
    """The report's parts on the paper's claims: each one's test, verdict and numbers, and
    the notes on the paper's own values."""
    found = paper_sweeps(sweeps)
    used = ", ".join(f"`{s.spec['name']}` ({key})" for key, s in found.items()) or "none"
    rows = [[c.claim, c.test, f"**{c.verdict}**", c.detail] for c in _claims(sweeps, paper)]
    notes = "\n".join(f"- {note}" for note in paper["notes"])
    return [
        "## The paper's claims",
        f"Tested on the sweeps that reproduce the paper's figures: {used}. Differences between "
        "planners in one condition are paired by trial (every planner of a trial faces the "
        "same seed), with the standard error of the per-trial differences; differences "
        "between conditions are unpaired. SE: standard error; n: trials or episodes behind "
        "a number. A claim whose sweep or planners are missing is not testable. Beside "
        "these tests, each sweep's section gives the robust statistics of the same "
        "episodes: interquartile means and the probability of improvement over CE-MPC, "
        "paired by trial, with bootstrap intervals (`robust.csv`).",
        markdown_table(["claim", "test", "result", "numbers"], rows),
        f"Notes on the paper's own values (`{PAPER_VALUES.name}`):\n\n{notes}",
    ]
