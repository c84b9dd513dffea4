"""What every section of the report is built from: a results store's sweeps read as
columns (``Sweep``, ``Group``, ``load_sweeps``) and the helpers that draw, save and tabulate
them (figures of side-by-side panels, PNG and CSV files written atomically, Markdown tables,
the planners' colours, a median's interval).

A store of 10,000 episodes must report in seconds, so each sweep's episodes are read once,
only the columns needed, into numpy arrays; groups are integer codes, not per-row loops.
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from dualctrl_sim.experiments.claims import mean_sem
from dualctrl_sim.experiments.store import ResultsStore
from dualctrl_sim.results import write_atomic

PAPER_VALUES = Path(__file__).parents[1] / "paper_values.toml"
DPI = 110
FIGURE_HEIGHT = 4.2  # inches
# The paper's colours, so that our curves and the paper's read alike.
COLOURS = {
    "mpc-oracle": "tab:green",
    "mpc": "tab:orange",
    "mpc-cautious": "black",
    "qmdp": "tab:blue",
    "mcts": "tab:red",
}
EPISODE_CSV = (
    "spec", "spec_hash", "planner", "condition", "trial", "seed", "status", "total_reward",
    "param_abs_error_mean", "ukf_diverged", "ukf_param_diverged", "out_of_bound_fraction",
    "final_position_error", "planner_fallbacks", "decision_ms_median", "decision_ms_max",
    "success", "wall_s",
)  # fmt: skip
SUMMARY_CSV = (
    "spec", "condition", "planner", "n", "unstable", "mean", "sem", "median", "ukf_diverged",
    "ukf_param_diverged", "out_of_bound_fraction", "decision_ms_median", "success_rate",
)  # fmt: skip
STORED = (*EPISODE_CSV[2:], "error", "steps", "rewards", "param_abs_error", "decision_ms")
NUMERIC = (
    "total_reward", "ukf_diverged", "ukf_param_diverged", "out_of_bound_fraction",
    "param_abs_error_mean", "success", "steps",
)  # fmt: skip


@dataclass
class Sweep:
    """One spec's episodes as columns: ``rows`` the store's rows (for the CSV), ``cols``
    the numeric columns as float arrays (NaN where NULL), planners and conditions as
    integer codes into ``planners`` and ``conditions`` (the spec's order), each row's
    ``trial`` and whether it finished (``ok``; else unstable), and ``x`` each condition's
    value of the swept field (``axis``; None: conditions are categories)."""

    spec: dict[str, Any]
    slug: str
    rows: list[dict[str, Any]]
    planners: list[str]
    conditions: list[str]
    planner_code: np.ndarray
    condition_code: np.ndarray
    trial: np.ndarray
    ok: np.ndarray
    cols: dict[str, np.ndarray]
    axis: str | None
    x: list[Any]

    @cached_property
    def per_step(self) -> np.ndarray:
        """Each episode's mean reward per step: its total over the steps of its scenario (as
        stored with it). The paper's figures and Table II give this mean (the authors' code
        averages the reward over the 50 steps); the tables here give totals."""
        return self.cols["total_reward"] / self.cols["steps"]

    def group(self, condition: int, planner: int) -> np.ndarray:
        """Mask of one (condition, planner)'s episodes."""
        return (self.condition_code == condition) & (self.planner_code == planner)

    def arrays(self, name: str, mask: np.ndarray) -> list[np.ndarray]:
        """The per-step arrays ``name`` of the finished episodes in ``mask``."""
        return [self.rows[i][name] for i in np.flatnonzero(mask & self.ok)]

    @cached_property
    def groups(self) -> dict[tuple[str, str], Group]:
        """Statistics of every (condition, planner) with stored episodes, in spec order."""
        out = {}
        for ci, condition in enumerate(self.conditions):
            for pi, planner in enumerate(self.planners):
                mask = self.group(ci, pi)
                if mask.any():
                    out[condition, planner] = _group(self, mask)
        return out


@dataclass(frozen=True)
class Group:
    """The statistics of one (condition, planner) of a sweep."""

    n: int
    unstable: int
    mean: float
    sem: float
    median: float
    ukf_diverged: int
    ukf_param_diverged: int
    out_of_bound_fraction: float
    decision_ms_median: float
    success_rate: float  # over every episode, an unstable one as a failure


def _group(sweep: Sweep, mask: np.ndarray) -> Group:
    rewards = sweep.cols["total_reward"][mask & sweep.ok]
    mean, sem, n = mean_sem(rewards)
    decisions = sweep.arrays("decision_ms", mask)
    out_of_bound = sweep.cols["out_of_bound_fraction"][mask & sweep.ok]
    finished = sweep.cols["success"][mask & sweep.ok]  # NaN: a store older than success
    success_rate = np.nan if np.isnan(finished).any() else float(finished.sum() / mask.sum())
    return Group(
        n=n,
        unstable=int(np.sum(mask & ~sweep.ok)),
        mean=mean,
        sem=sem,
        median=float(np.median(rewards)) if n else np.nan,
        ukf_diverged=int(np.nansum(sweep.cols["ukf_diverged"][mask])),
        ukf_param_diverged=int(np.nansum(sweep.cols["ukf_param_diverged"][mask])),
        out_of_bound_fraction=float(out_of_bound.mean()) if n else np.nan,
        decision_ms_median=float(np.median(np.concatenate(decisions))) if decisions else np.nan,
        success_rate=success_rate,
    )


# -- reading ----------------------------------------------------------------------------------


def load_sweeps(store: ResultsStore) -> list[Sweep]:
    """Every spec with stored episodes, as a Sweep (in the store's order; a name that
    several specs share gets each one's hash in its slug)."""
    specs = store.specs()
    names = [s["name"] for s in specs]
    sweeps = []
    for spec in specs:
        rows = store.episodes(spec["spec_hash"], columns=STORED)
        if not rows:
            continue
        slug = re.sub(r"[^A-Za-z0-9_.-]+", "_", spec["name"])
        if names.count(spec["name"]) > 1:
            slug += f"_{spec['spec_hash'][:8]}"
        sweeps.append(_sweep(spec, slug, rows))
    return sweeps


def _sweep(spec: dict[str, Any], slug: str, rows: list[dict[str, Any]]) -> Sweep:
    conditions = [c["name"] for c in spec["conditions"]]
    stored = dict.fromkeys(r["planner"] for r in rows)
    planners = [p for p in spec["planners"] if p in stored] + [
        p for p in stored if p not in spec["planners"]
    ]
    planner_index = {p: i for i, p in enumerate(planners)}
    condition_index = {c: i for i, c in enumerate(conditions)}
    axis, x = _axis(spec["conditions"])
    return Sweep(
        spec=spec,
        slug=slug,
        rows=rows,
        planners=planners,
        conditions=conditions,
        planner_code=np.array([planner_index[r["planner"]] for r in rows]),
        condition_code=np.array([condition_index[r["condition"]] for r in rows]),
        trial=np.array([r["trial"] for r in rows]),
        ok=np.array([r["status"] == "ok" for r in rows]),
        cols={c: np.array([r[c] for r in rows], dtype=float) for c in NUMERIC},
        axis=axis,
        x=x,
    )


def _axis(conditions: list[dict[str, Any]]) -> tuple[str | None, list[Any]]:
    """The one numeric scenario field the conditions vary, and its value per condition; or
    (None, the conditions' names) when none or several vary."""
    fields = dict.fromkeys(k for c in conditions for k in c["overrides"])
    values = {f: [_field(c, f) for c in conditions] for f in fields}
    varying = [f for f, v in values.items() if len({_hashable(x) for x in v}) > 1]
    if len(varying) == 1 and all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in values[varying[0]]
    ):
        return varying[0], values[varying[0]]
    return None, [c["name"] for c in conditions]


def _field(condition: dict[str, Any], name: str) -> Any:
    """A condition's value of a field it sets, or of its scenario (``reward_preset`` and
    other shorthands exist only in the overrides)."""
    return condition["overrides"].get(name, condition["scenario"].get(name))


def _hashable(value: Any) -> Any:
    """A hashable stand-in for a scenario value (lists become tuples)."""
    return tuple(value) if isinstance(value, list) else value


# -- files and tables -------------------------------------------------------------------------


def write_csv(path: Path, header: tuple[str, ...], rows: list[list[Any]]) -> Path:
    """Write a CSV table (``\\n`` line ends) atomically; returns ``path``."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    text = buffer.getvalue().encode()
    write_atomic(path, lambda fh: fh.write(text))
    return path


def markdown_table(header: list[str], rows: list[list[Any]]) -> str:
    """A Markdown table; a ``|`` inside a cell is escaped."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(v).replace("|", "\\|") for v in row) + " |" for row in rows]
    return "\n".join(lines)


# -- figures ----------------------------------------------------------------------------------


def new_figure(
    width: float, columns: int, long_x_labels: bool = False, label_inches: float = 1.2
) -> tuple[Figure, list[Axes]]:
    """A figure of ``columns`` panels side by side, with margins fixed in inches
    (constrained layout would double the time it takes to draw); with ``long_x_labels``
    the bottom margin is ``label_inches`` tall, and the figure grows by what it takes
    beyond the default so that the panels keep their height."""
    bottom = label_inches if long_x_labels else 0.55
    height = FIGURE_HEIGHT + max(0.0, bottom - 1.2)
    fig = Figure(figsize=(width, height))
    left, right, gap, top = 0.95, 0.2, 0.95, 0.45
    panel = (width - left - right - gap * (columns - 1)) / columns
    fig.subplots_adjust(
        left=left / width,
        right=1 - right / width,
        bottom=bottom / height,
        top=1 - top / height,
        wspace=gap / panel,
    )
    return fig, list(fig.subplots(1, columns, squeeze=False)[0])


def save_png(fig: Figure, path: Path) -> Path:
    """Write ``fig`` as a PNG atomically; returns ``path``."""
    write_atomic(path, lambda fh: fig.savefig(fh, format="png", dpi=DPI))
    return path


def planner_order(planners: Iterable[str]) -> list[str]:
    """Planners in the paper's order (the known ones first), the rest as they come."""
    names = list(dict.fromkeys(planners))
    known = [p for p in COLOURS if p in names]
    return known + [p for p in names if p not in COLOURS]


def planner_colour(planner: str, index: int) -> str:
    """A planner's colour: the paper's for its planners, else the ``index``-th of the cycle."""
    return COLOURS.get(planner, f"C{index % 10}")


# -- statistics -------------------------------------------------------------------------------


def median_interval(values: np.ndarray) -> tuple[float, float]:
    """A distribution-free 95% interval of the median: the order statistics at ranks
    n/2 -+ 0.98 sqrt(n) (the binomial's normal approximation)."""
    if values.size == 0:
        return np.nan, np.nan
    ordered = np.sort(values)
    half = 0.98 * np.sqrt(values.size)
    low = int(np.clip(np.floor(values.size / 2 - half), 0, values.size - 1))
    high = int(np.clip(np.ceil(values.size / 2 + half), 0, values.size - 1))
    return float(ordered[low]), float(ordered[high])
