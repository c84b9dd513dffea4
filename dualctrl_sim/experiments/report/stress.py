"""The report's section on a stress test (a spec of kind ``stress``, ``experiments/stress.py``): one
degradation figure per knob and a ranking of the planners by how little each knob costs
them, in place of a sweep's reward-against-condition section.

Each condition is read along its knob's severity axis (nominal, mild, moderate, severe).
The worlds are shared (trial ``k`` is the same world in every condition), so a knob's cost
to a planner is the change of each trial's outcome from nominal, paired by trial. Unstable
episodes (the MuJoCo integration blew up; no reward) are counted, count as failures in the
success rate, and as the worst possible change in the ranking.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from dualctrl_sim.experiments.claims import mean_sem
from dualctrl_sim.experiments.report.base import (
    Sweep,
    markdown_table,
    median_interval,
    planner_colour,
    save_png,
)
from dualctrl_sim.experiments.stress import COMBINED, NOMINAL, SEVERITIES, split_condition
from dualctrl_sim.scenario import Scenario
from dualctrl_sim.truth.knobs import KNOBS

Z95 = 1.96  # the normal quantile of a two-sided 95% interval
PANELS = (
    ("median", "total reward: median, 95% interval"),
    ("mean", "total reward: mean ± SEM"),
    ("success", "success rate, 95% Wilson interval"),
    ("param_error", "mean |parameter error| ± SEM"),
    ("out_of_bound", "out-of-bound fraction ± SEM"),
    ("unstable", "unstable episodes"),
)
FIELD_KNOBS = {knob.field: name for name, knob in KNOBS.items()}


@dataclass(frozen=True)
class KnobAxis:
    """One knob's (or the combination's) conditions along its severity axis: ``codes``
    index the sweep's conditions, nominal first; ``values`` says what each sets, ``labels``
    are the x ticks; ``what`` is the knob; ``also`` the other fields its conditions set
    (plain text) and ``note`` the same for the Markdown."""

    group: str
    codes: list[int]
    values: list[str]
    labels: list[str]
    title: str
    what: str
    also: str = ""
    note: str = ""


@dataclass(frozen=True)
class Outcomes:
    """A stress sweep's episodes as (condition, planner, trial) arrays, NaN where no
    episode is stored: ``reward``, ``param_error`` and ``out_of_bound`` of the finished
    episodes (NaN for unstable ones), ``success`` (an unstable episode as 0) and
    ``unstable`` (1 or 0)."""

    reward: np.ndarray
    success: np.ndarray
    unstable: np.ndarray
    param_error: np.ndarray
    out_of_bound: np.ndarray

    @classmethod
    def of(cls, sweep: Sweep) -> Outcomes:
        """The arrays of one sweep."""
        trials = max(int(sweep.trial.max()) + 1, int(sweep.spec["trials"]))
        shape = (len(sweep.conditions), len(sweep.planners), trials)
        where = (sweep.condition_code, sweep.planner_code, sweep.trial)

        def place(values: np.ndarray) -> np.ndarray:
            out = np.full(shape, np.nan)
            out[where] = values
            return out

        return cls(
            reward=place(sweep.cols["total_reward"]),
            success=place(np.where(sweep.ok, sweep.cols["success"], 0.0)),
            unstable=place((~sweep.ok).astype(float)),
            param_error=place(sweep.cols["param_abs_error_mean"]),
            out_of_bound=place(sweep.cols["out_of_bound_fraction"]),
        )

    def worst_reward(self) -> np.ndarray:
        """Rewards with an unstable episode's as -inf (below every finished episode's)."""
        return np.where(self.unstable == 1, -np.inf, self.reward)


# -- the knobs' axes --------------------------------------------------------------------------


def knob_axes(sweep: Sweep) -> list[KnobAxis]:
    """Every knob of the stress sweep (and the combination) in the spec's order."""
    conditions = sweep.spec["conditions"]
    nominal = sweep.conditions.index(NOMINAL)
    groups: dict[str, list[tuple[int, str]]] = {}
    for code, condition in enumerate(conditions):
        parts = split_condition(condition["name"])
        if parts:
            groups.setdefault(parts[0], []).append((code, parts[1]))
    axes = []
    for group, members in groups.items():
        members.sort(key=lambda m: SEVERITIES.index(m[1]))
        codes = [nominal] + [code for code, _ in members]
        severities = [NOMINAL] + [severity for _, severity in members]
        axes.append(_axis(group, codes, severities, sweep))
    return axes


def _axis(group: str, codes: list[int], severities: list[str], sweep: Sweep) -> KnobAxis:
    conditions = sweep.spec["conditions"]
    overrides = [conditions[c]["overrides"] for c in codes[1:]]
    if group == COMBINED:
        values = ["every knob off"] + [
            ", ".join(f"{FIELD_KNOBS.get(k, k)} {v:g}" for k, v in o.items()) for o in overrides
        ]
        knobs = dict.fromkeys(FIELD_KNOBS.get(k, k) for o in overrides for k in o)
        what = f"{', '.join(knobs)} together, each at the same severity"
        title = f"combined: {', '.join(knobs)}"
        return KnobAxis(group, codes, values, severities, title, what)
    knob = KNOBS[group]
    numbers = [conditions[codes[0]]["scenario"][knob.field]] + [o[knob.field] for o in overrides]
    values = [f"{v:g}" for v in numbers]
    labels = [f"{s}\n{v}" for s, v in zip(severities, values, strict=True)]
    title = f"{group}: {knob.field} ({knob.unit})"
    extra = {k: v for o in overrides for k, v in o.items() if k != knob.field}
    also = ", ".join(f"{k} = {v:g}" for k, v in extra.items())
    return KnobAxis(group, codes, values, labels, title, knob.what, also, _note(extra, sweep))


def _note(extra: dict[str, Any], sweep: Sweep) -> str:
    """What a knob's conditions set besides the knob (``grip_timeconst``: the pusher's
    mass), and the condition that has that alone, if the spec has it."""
    if not extra:
        return ""
    fields = ", ".join(f"`{k} = {v:g}`" for k, v in extra.items())
    alone = []
    for field, value in extra.items():
        knob = FIELD_KNOBS.get(field)
        if knob and value in KNOBS[knob].severity:
            name = f"{knob}={SEVERITIES[KNOBS[knob].severity.index(value)]}"
            if name in sweep.conditions:
                alone.append(f"`{name}`")
    text = (
        f"Its conditions (all but nominal) also set {fields}, which this knob needs, so "
        "their change from nominal includes that setting's effect"
    )
    return text + (f"; {' and '.join(alone)} has that setting alone." if alone else ".")


# -- statistics -------------------------------------------------------------------------------


def wilson_interval(successes: int, n: int) -> tuple[float, float]:
    """The 95% Wilson score interval of a binomial proportion (NaN for n = 0): unlike the
    normal approximation, it stays inside [0, 1] and is not empty at 0 or n successes."""
    if n == 0:
        return np.nan, np.nan
    p = successes / n
    scale = 1 + Z95**2 / n
    centre = (p + Z95**2 / (2 * n)) / scale
    half = Z95 * np.sqrt(p * (1 - p) / n + Z95**2 / (4 * n**2)) / scale
    return max(0.0, centre - half), min(1.0, centre + half)


def _curves(outcomes: Outcomes, axis: KnobAxis, planner: int) -> dict[str, np.ndarray]:
    """Each panel's value and its interval (low, high) along the axis, for one planner."""
    out: dict[str, list[tuple[float, float, float]]] = {name: [] for name, _ in PANELS}
    for code in axis.codes:
        reward = outcomes.reward[code, planner]
        median = np.median(reward[np.isfinite(reward)]) if np.isfinite(reward).any() else np.nan
        out["median"].append((median, *median_interval(reward[np.isfinite(reward)])))
        for name in ("mean", "param_error", "out_of_bound"):
            values = reward if name == "mean" else getattr(outcomes, name)[code, planner]
            mean, sem, _ = mean_sem(values)
            sem = sem if np.isfinite(sem) else 0.0
            out[name].append((mean, mean - sem, mean + sem))
        success = outcomes.success[code, planner]
        n = int(np.isfinite(success).sum())
        k = int(np.nansum(success))
        out["success"].append((k / n if n else np.nan, *wilson_interval(k, n)))
        unstable = float(np.nansum(outcomes.unstable[code, planner]))
        out["unstable"].append((unstable, unstable, unstable))
    return {name: np.array(values).T for name, values in out.items()}


@dataclass(frozen=True)
class Change:
    """One planner's change from nominal to a knob's most severe setting: the median of
    the paired reward changes (over ``pairs`` trials) and the change in success rate."""

    reward: float
    success: float
    pairs: int

    def key(self) -> tuple[bool, float, float]:
        """Sort key, least degraded first (no pairs: last)."""
        return (np.isnan(self.reward), -np.nan_to_num(self.reward), -np.nan_to_num(self.success))

    def cell(self) -> str:
        """The ranking table's cell: median reward change / success-rate change."""
        if np.isnan(self.reward):
            return "-"
        reward = "-inf" if self.reward == -np.inf else f"{self.reward:+.0f}"
        success = "-" if np.isnan(self.success) else f"{100 * self.success:+.0f} pp"
        return f"{reward} / {success}"


def severe_change(outcomes: Outcomes, axis: KnobAxis, planner: int) -> Change:
    """The change of one planner from nominal to ``axis``'s last (most severe) condition,
    paired by trial (the success rate too); an unstable episode's reward counts as -inf."""
    rewards = outcomes.worst_reward()
    nominal, severe = rewards[axis.codes[0], planner], rewards[axis.codes[-1], planner]
    with np.errstate(invalid="ignore"):
        diff = severe - nominal  # -inf - -inf is NaN: no information, left out
    diff = diff[~np.isnan(diff)]
    success = outcomes.success[[axis.codes[0], axis.codes[-1]], planner]
    both = np.isfinite(success).all(axis=0)  # the trials stored in both conditions
    rate = float(np.mean(success[1, both] - success[0, both])) if both.any() else np.nan
    return Change(float(np.median(diff)) if diff.size else np.nan, rate, diff.size)


def ranks(changes: list[Change]) -> np.ndarray:
    """Each planner's rank (1: least degraded), equal changes sharing their mean rank."""
    keys = [c.key() for c in changes]
    order = sorted(range(len(keys)), key=keys.__getitem__)
    out = np.empty(len(keys))
    i = 0
    while i < len(order):
        j = i
        while j + 1 < len(order) and keys[order[j + 1]] == keys[order[i]]:
            j += 1
        out[order[i : j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return out


# -- figures ----------------------------------------------------------------------------------


def write_stress_figures(sweep: Sweep, out: Path) -> dict[str, Path]:
    """One degradation figure per knob, ``stress_<sweep>_<knob>.png``; returns them by name."""
    outcomes = Outcomes.of(sweep)
    paths = {}
    for axis in knob_axes(sweep):
        name = f"stress_{sweep.slug}_{axis.group}"
        paths[name] = save_png(_degradation_figure(sweep, outcomes, axis), out / f"{name}.png")
    return paths


def _degradation_figure(sweep: Sweep, outcomes: Outcomes, axis: KnobAxis) -> Figure:
    """Six panels against severity, one line per planner (finished episodes, but for the
    success rate and the unstable count)."""
    width, height = 15.0, 8.6
    fig = Figure(figsize=(width, height))
    fig.subplots_adjust(
        left=0.8 / width, right=1 - 0.2 / width, bottom=1.0 / height, top=1 - 1.0 / height,
        wspace=0.3, hspace=0.45,
    )  # fmt: skip
    panels: list[Axes] = list(fig.subplots(2, 3).ravel())
    x = np.arange(len(axis.codes), dtype=float)
    for pi, planner in enumerate(sweep.planners):
        curves = _curves(outcomes, axis, pi)
        shift = (pi - (len(sweep.planners) - 1) / 2) * 0.05
        colour = planner_colour(planner, pi)
        style = {"color": colour, "marker": "o", "markersize": 4, "label": planner}
        for ax, (name, _) in zip(panels, PANELS, strict=True):
            value, low, high = curves[name]
            if name == "unstable":
                ax.plot(x + shift, value, **style)
                continue
            bars = np.vstack([value - low, high - value])
            ax.errorbar(x + shift, value, np.nan_to_num(bars), capsize=3, **style)
    for ax, (_, title) in zip(panels, PANELS, strict=True):
        ax.set_title(title, fontsize=10)
        ax.set_xticks(x, axis.labels, fontsize=8)
        ax.grid(alpha=0.3)
    panels[2].set_ylim(-0.05, 1.05)
    most = max((np.nanmax(line.get_ydata(), initial=0) for line in panels[5].lines), default=0)
    panels[5].set_ylim(-0.05, max(1.0, most) * 1.1)
    panels[5].yaxis.get_major_locator().set_params(integer=True)
    if any(np.nanmax(line.get_ydata(), initial=0) > 0 for line in panels[3].lines):
        panels[3].set_yscale("log")
    for ax in panels[3:]:
        ax.set_xlabel(axis.title, fontsize=9)
    handles, labels = panels[0].get_legend_handles_labels()
    fig.legend(
        handles, labels, loc="upper center", bbox_to_anchor=(0.5, 1 - 0.4 / height),
        ncol=len(labels), fontsize=9, frameon=False,
    )  # fmt: skip
    trials = outcomes.reward.shape[2]
    also = f"; all but nominal also set {axis.also}" if axis.also else ""
    fig.suptitle(
        f"{sweep.spec['name']}: {axis.title}, {trials} shared worlds per condition{also}",
        y=1 - 0.15 / height,
    )
    return fig


# -- Markdown ---------------------------------------------------------------------------------


def stress_section(sweep: Sweep) -> list[str]:
    """The report's parts on one stress sweep: how to read it, the ranking, the unstable
    episodes, then per knob its figure and table."""
    outcomes = Outcomes.of(sweep)
    axes = knob_axes(sweep)
    name = sweep.spec["name"]
    parts = [
        f"## Stress test `{name}`",
        sweep.spec["description"] or "(no description)",
        _introduction(sweep, axes, outcomes),
        "### Which planner degrades least",
        RANKING_NOTE,
        _ranking_table(sweep, outcomes, axes),
        "Overall, over the knobs above that have pairs (mean rank: 1 is the least degraded; "
        "ties share their mean rank). The nominal columns give the level each planner starts "
        "from:",
        _overall_table(sweep, outcomes, axes),
        "### Unstable episodes",
        _unstable_part(sweep, outcomes, axes),
        "### Knob by knob",
        "Each figure: one line per planner against the knob's severity (its value under each "
        "tick; nominal is every knob off). Reward, parameter error and out-of-bound fraction "
        "are over the finished episodes; the success rate counts unstable episodes as "
        "failures. The tables give the median total reward of the finished episodes and the "
        "successes out of the episodes stored.",
    ]
    for axis in axes:
        heading = f"#### `{axis.group}`" + (f": {axis.what}" if axis.what else "")
        parts.append(heading)
        if axis.note:
            parts.append(axis.note)
        parts.append(
            f"![{axis.group}, {name}](stress_{sweep.slug}_{axis.group}.png)\n\n"
            + _knob_table(sweep, outcomes, axis)
        )
    return parts


RANKING_NOTE = (
    "*Degrades least* means the largest paired change in total reward from nominal to the "
    "knob's most severe setting in this spec: trial k is the same world (the same seed: "
    "initial draws and truth noise) in both conditions, so each trial gives one change, "
    "reward(severe, k) - reward(nominal, k), and a planner's score is the median of its "
    "changes (robust to the heavy tails of the totals). An unstable episode counts as a "
    "reward of -inf, below every finished one, so a blow-up is the worst change (a trial "
    "unstable in both is left out). Equal medians are split by the change in success rate "
    "(pp: percentage points; unstable episodes count as failures). Cells: median reward "
    "change / success-rate change; the order lists the planners least degraded first. A "
    "change says nothing of the level: a planner that never succeeds cannot lose successes "
    "(the knob tables below give the levels)."
)


def _introduction(sweep: Sweep, axes: list[KnobAxis], outcomes: Outcomes) -> str:
    nominal = next(c for c in sweep.spec["conditions"] if c["name"] == NOMINAL)
    scenario = nominal["scenario"]
    defaults = Scenario().to_dict()
    base = ", ".join(
        f"`{k} = {v}`" for k, v in scenario.items() if k != "seed" and v != defaults[k]
    )
    knobs = [a.group for a in axes if a.group != COMBINED]
    combined = next((a for a in axes if a.group == COMBINED), None)
    text = (
        f"{len(sweep.conditions)} conditions: *nominal* (the base scenario, every mismatch "
        f"knob off: the matched MuJoCo world), then each of {len(knobs)} knobs alone at its "
        "severities (`truth/knobs.py`; docs/FIDELITY.md says what each one breaks in the "
        "model)"
    )
    if combined:
        text += f", and {combined.what}"
    trials = outcomes.reward.shape[2]
    text += (
        f". {trials} trials per condition and planner, on shared worlds: trial k has the same "
        "seed in every condition and for every planner. Base scenario: "
        f"{base or 'the defaults'}. Success: the true position within `goal_radius` = "
        f"{scenario['goal_radius']} m of the goal after each of the last `goal_hold_steps` = "
        f"{scenario['goal_hold_steps']} steps; an unstable episode (the MuJoCo integration "
        "blew up, so it has no reward) counts as a failure."
    )
    return text


def _ranking_table(sweep: Sweep, outcomes: Outcomes, axes: list[KnobAxis]) -> str:
    rows = []
    for axis in axes:
        changes = [severe_change(outcomes, axis, pi) for pi in range(len(sweep.planners))]
        rank = ranks(changes)
        order = sorted(
            (pi for pi, c in enumerate(changes) if not np.isnan(c.reward)), key=rank.__getitem__
        )
        counts = sorted({c.pairs for c in changes})
        pairs = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
        label = f"`{sweep.conditions[axis.codes[-1]]}` ({axis.values[-1]})"
        rows.append(
            [label, *(c.cell() for c in changes), pairs,
             " > ".join(sweep.planners[pi] for pi in order) or "-"]
        )  # fmt: skip
    return markdown_table(["knob, most severe", *sweep.planners, "pairs", "order"], rows)


def _overall_table(sweep: Sweep, outcomes: Outcomes, axes: list[KnobAxis]) -> str:
    changes = [[severe_change(outcomes, a, pi) for pi in range(len(sweep.planners))] for a in axes]
    ranked = [c for c in changes if any(change.pairs for change in c)]  # knobs run so far
    if not ranked:
        return "(no knob has both its nominal and its most severe episodes stored yet)"
    table = np.array([ranks(c) for c in ranked])  # (knobs, planners)
    nominal = sweep.conditions.index(NOMINAL)
    rows = []
    for pi in np.argsort(table.mean(axis=0), kind="stable"):
        rewards = outcomes.reward[nominal, pi]
        success = outcomes.success[nominal, pi]
        finite = rewards[np.isfinite(rewards)]
        rows.append(
            [sweep.planners[pi], f"{table[:, pi].mean():.2f}", int(np.sum(table[:, pi] == 1)),
             f"{np.median(finite):.0f}" if finite.size else "-",
             f"{int(np.nansum(success))}/{int(np.isfinite(success).sum())}"]
        )  # fmt: skip
    header = ["planner", "mean rank", "knobs ranked first", "nominal median reward"]
    return markdown_table([*header, "nominal successes"], rows)


def _unstable_part(sweep: Sweep, outcomes: Outcomes, axes: list[KnobAxis]) -> str:
    total = int(np.nansum(outcomes.unstable))
    stored = int(np.isfinite(outcomes.unstable).sum())
    if total == 0:
        return f"None of the {stored} episodes went unstable."
    rows = []
    for axis in axes:
        cells = []
        for pi in range(len(sweep.planners)):
            per = outcomes.unstable[axis.codes[1:], pi]
            cells.append(f"{int(np.nansum(per))} of {int(np.isfinite(per).sum())}")
        rows.append([f"`{axis.group}`", *cells])
    nominal = outcomes.unstable[sweep.conditions.index(NOMINAL)]
    rows.insert(
        0,
        ["nominal", *(f"{int(np.nansum(u))} of {int(np.isfinite(u).sum())}" for u in nominal)],
    )
    return (
        f"{total} of {stored} episodes went unstable (the MuJoCo integration blew up; the "
        "episode stops with no reward). They are left out of the reward, parameter-error and "
        "out-of-bound figures, count as failures in the success rate and as a reward of -inf in "
        "the ranking. Per planner, of the nominal episodes and of each knob's other "
        "conditions together:\n\n" + markdown_table(["knob", *sweep.planners], rows)
    )


def _knob_table(sweep: Sweep, outcomes: Outcomes, axis: KnobAxis) -> str:
    rows = []
    for code, value in zip(axis.codes, axis.values, strict=True):
        cells = [f"`{sweep.conditions[code]}` ({value})"]
        for pi in range(len(sweep.planners)):
            reward = outcomes.reward[code, pi]
            success = outcomes.success[code, pi]
            n = int(np.isfinite(success).sum())
            if n == 0:
                cells.append("-")
                continue
            finite = reward[np.isfinite(reward)]
            cell = f"{np.median(finite):.0f}" if finite.size else "-"
            cell += f" ({int(np.nansum(success))}/{n})"
            unstable = int(np.nansum(outcomes.unstable[code, pi]))
            cells.append(cell + (f", {unstable} unstable" if unstable else ""))
        rows.append(cells)
    return markdown_table(["condition (value)", *sweep.planners], rows)
