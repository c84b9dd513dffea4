"""The share of the oracle's margin along each graded axis of a sweep: one panel per axis,
each planner's share (with its 95% interval) against the axis's grades.

A sweep grades a condition along an axis by naming: a condition called ``BASE,AXIS=VALUE``
is the condition ``BASE`` with one thing changed, ``AXIS`` set to ``VALUE`` (for example
``reorient,torque=1``). The grades of one axis are drawn beside their base, which comes
first, in the order the sweep lists them; a condition whose base is not in the sweep, or
whose name says nothing of an axis, is on no axis.
"""

from __future__ import annotations

from matplotlib.figure import Figure

from dualctrl_sim.experiments.report.base import Sweep, new_figure, planner_colour
from dualctrl_sim.experiments.report.margin import BASELINE, ORACLE, Recovered

PANEL_INCHES = 2.3


def graded_axes(conditions: list[str]) -> dict[str, list[tuple[str, str]]]:
    """Per axis ``BASE,AXIS``: its points as ``(tick label, condition)``, the base first
    (labelled by its name), then each grade (labelled by its value)."""
    axes: dict[str, list[tuple[str, str]]] = {}
    for name in conditions:
        base, comma, grade = name.rpartition(",")
        axis, equals, value = grade.partition("=")
        if not (comma and equals and axis and value) or base not in conditions:
            continue
        key = f"{base},{axis}"
        axes.setdefault(key, [(base, base)]).append((value, name))
    return axes


def axes_figure(sweep: Sweep, rows: list[Recovered]) -> Figure | None:
    """Each planner's share of the oracle's margin along each graded axis (``None`` where
    the sweep grades nothing); 0 is CE-MPC, 1 the oracle."""
    axes = graded_axes(list(sweep.conditions))
    if not axes:
        return None
    fig, panels = new_figure(PANEL_INCHES * len(axes) + 1.2, len(axes))
    share = {(r.condition, r.planner): r for r in rows}
    planners = [p for p in sweep.planners if p not in (ORACLE, BASELINE)]
    for ax, (axis, points) in zip(panels, axes.items(), strict=True):
        for planner in planners:
            found = [(i, share[(c, planner)]) for i, (_, c) in enumerate(points)
                     if (c, planner) in share]  # fmt: skip
            if not found:
                continue
            at = [i for i, _ in found]
            value = [r.share for _, r in found]
            spread = [[r.share - r.low for _, r in found], [r.high - r.share for _, r in found]]
            colour = planner_colour(planner, sweep.planners.index(planner))
            ax.errorbar(at, value, yerr=spread, fmt="o-", ms=3, lw=1, capsize=2,
                        color=colour, label=planner)  # fmt: skip
        ax.axhline(0.0, color="tab:orange", lw=1, ls="--")
        ax.axhline(1.0, color="tab:green", lw=1, ls="--")
        ax.set_xticks(range(len(points)), [label for label, _ in points], fontsize=7)
        ax.set_xlim(-0.4, len(points) - 0.6)
        ax.set_title(axis.rpartition(",")[2], fontsize=9)
    panels[0].set_ylabel("share of the oracle's margin")
    panels[-1].legend(fontsize=6, loc="best")
    fig.suptitle(f"{sweep.spec['name']}: the share along each graded axis", fontsize=9)
    return fig
