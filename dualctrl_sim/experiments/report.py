"""The report of a results store: ``report.md`` with its figures (PNG) and tables (CSV).

For every sweep it draws total reward against the swept field (the paper's values beside,
on their own axis, where the sweep reproduces a paper figure) and the time-domain figure
(parameter error and reward per step); across sweeps the planners' decision times, the UKF
divergence counts and the paper's claims tested on the stored episodes (``claims.py``).

A store of 10,000 episodes must report in seconds, so each sweep's episodes are read once,
only the columns needed, into numpy arrays; groups are integer codes, not per-row loops.
Every file is written atomically; ``report.md`` last.
"""

from __future__ import annotations

import csv
import io
import re
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import UTC, datetime
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from dualctrl_sim.experiments import claims
from dualctrl_sim.experiments.claims import ClaimResult, SweepRewards, mean_sem
from dualctrl_sim.experiments.report_bounding import bounding_section, write_bounding_figure
from dualctrl_sim.experiments.report_tuning import tuning_sections
from dualctrl_sim.experiments.store import ResultsStore
from dualctrl_sim.results import write_atomic
from dualctrl_sim.scenario import ConfigError, Scenario

PAPER_VALUES = Path(__file__).with_name("paper_values.toml")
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
AXIS_LABELS = {
    "process_noise": "process noise variance per step",
    "param_lower_bound": "parameter lower bound",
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
STORED = (*EPISODE_CSV[2:], "rewards", "param_abs_error", "decision_ms")
NUMERIC = (
    "total_reward", "ukf_diverged", "ukf_param_diverged", "out_of_bound_fraction",
    "param_abs_error_mean", "success",
)  # fmt: skip
COMPILE_NOTE = (
    "Each worker's first tree-search decision (mcts, qmdp) includes about 10 s of Numba "
    "compilation, which is the top of those planners' ranges."
)
PAPER_SCALE_NOTE = (
    "The paper's values are drawn on their own axis: its totals come from the authors' "
    "setup and are on another scale than this store's (reward weights and initial "
    "conditions shape the totals; docs/FIDELITY.md), so compare the curves' shapes and the "
    "planners' order, not the numbers."
)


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


def write_report(db_path: str | Path, out_dir: str | Path) -> dict[str, Path]:
    """Write the report of every sweep in the store at ``db_path`` into ``out_dir``; returns
    the files written by name (``report`` is the Markdown file)."""
    from dualctrl_sim.experiments.report_stress import write_stress_figures  # it imports us

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"report folder is a file: {out}")
    with ResultsStore(db_path, create=False) as store:
        if store.count() == 0:
            raise ConfigError(f"{db_path}: no episodes stored yet; run `dualctrl sweep` first")
        sweeps = _load(store)
    tunings = [s for s in sweeps if s.spec["kind"] == "tuning"]  # one section per tuning run
    sweeps = [s for s in sweeps if s.spec["kind"] != "tuning"]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create the report folder {out}: {exc.strerror}") from None
    paper = tomllib.loads(PAPER_VALUES.read_text())
    paths: dict[str, Path] = {}
    if sweeps:  # tunings have a CSV of their own
        paths["episodes"] = _write_csv(out / "episodes.csv", EPISODE_CSV, _episode_rows(sweeps))
        paths["summary"] = _write_csv(out / "summary.csv", SUMMARY_CSV, _summary_rows(sweeps))
    for sweep in sweeps:
        if sweep.spec["kind"] == "stress":  # its own figures (report_stress.py)
            paths |= write_stress_figures(sweep, out)
            continue
        figure = paper["figures"].get(sweep.spec["paper_figure"])
        paths[f"reward_{sweep.slug}"] = _save(
            _reward_figure(sweep, figure), out / f"reward_{sweep.slug}.png"
        )
        paths[f"time_domain_{sweep.slug}"] = _save(
            _time_domain_figure(sweep), out / f"time_domain_{sweep.slug}.png"
        )
        if sweep.spec["paper_figure"] == "bounding":
            table = paper["tables"]["bounding"]
            paths[f"bounding_{sweep.slug}"] = write_bounding_figure(sweep, table, out)
    tuning_paths, tuning_parts = tuning_sections(tunings, out)
    paths |= tuning_paths
    decisions = _decision_times(sweeps)
    if sweeps:
        paths["decision_time"] = _save(_decision_figure(decisions), out / "decision_time.png")
    text = _markdown(Path(db_path), sweeps, paper, decisions, paths, tuning_parts)
    paths["report"] = out / "report.md"
    write_atomic(paths["report"], lambda fh: fh.write(text.encode()))
    return paths


# -- reading ----------------------------------------------------------------------------------


def _load(store: ResultsStore) -> list[Sweep]:
    """Every spec with stored episodes, as a Sweep."""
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


# -- tables -----------------------------------------------------------------------------------


def _write_csv(path: Path, header: tuple[str, ...], rows: list[list[Any]]) -> Path:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    text = buffer.getvalue().encode()
    write_atomic(path, lambda fh: fh.write(text))
    return path


def _episode_rows(sweeps: list[Sweep]) -> list[list[Any]]:
    """One CSV row per stored episode (NULLs of unstable episodes as empty cells)."""
    return [
        [s.spec["name"], s.spec["spec_hash"], *(row[c] for c in EPISODE_CSV[2:])]
        for s in sweeps
        for row in s.rows
    ]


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


def _summary_rows(sweeps: list[Sweep]) -> list[list[Any]]:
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


# -- figures ----------------------------------------------------------------------------------


def _figure(width: float, columns: int, long_x_labels: bool = False) -> tuple[Figure, list[Axes]]:
    """A figure of ``columns`` panels side by side, with margins fixed in inches
    (constrained layout would double the time it takes to draw)."""
    fig = Figure(figsize=(width, FIGURE_HEIGHT))
    left, right, gap, top = 0.95, 0.2, 0.95, 0.45
    bottom = 1.2 if long_x_labels else 0.55
    panel = (width - left - right - gap * (columns - 1)) / columns
    fig.subplots_adjust(
        left=left / width,
        right=1 - right / width,
        bottom=bottom / FIGURE_HEIGHT,
        top=1 - top / FIGURE_HEIGHT,
        wspace=gap / panel,
    )
    return fig, list(fig.subplots(1, columns, squeeze=False)[0])


def _save(fig: Figure, path: Path) -> Path:
    write_atomic(path, lambda fh: fig.savefig(fh, format="png", dpi=DPI))
    return path


def _planner_order(planners: Iterable[str]) -> list[str]:
    """Planners in the paper's order (the known ones first), the rest as they come."""
    names = list(dict.fromkeys(planners))
    known = [p for p in COLOURS if p in names]
    return known + [p for p in names if p not in COLOURS]


def _colour(planner: str, index: int) -> str:
    return COLOURS.get(planner, f"C{index % 10}")


def _positions(sweep: Sweep) -> np.ndarray:
    """Each condition's place on the x axis: its swept value, or its index."""
    return np.asarray(sweep.x, dtype=float) if sweep.axis else np.arange(len(sweep.x), dtype=float)


def _reward_figure(sweep: Sweep, paper_figure: dict[str, Any] | None) -> Figure:
    """Total reward per condition and planner, as mean ± SEM and as median with its 95%
    interval (a few runaway episodes can dominate a mean); the paper's beside them."""
    columns = 3 if paper_figure else 2
    fig, axes = _figure(5.2 * columns + 0.8, columns, sweep.axis is None)
    x = _positions(sweep)
    order = np.argsort(x)
    width = np.ptp(x) if x.size > 1 else 1.0
    groups = sweep.groups
    for i, planner in enumerate(sweep.planners):
        stats = [groups.get((c, planner)) for c in sweep.conditions]
        mean, sem, median = (
            np.array([getattr(g, name) if g else np.nan for g in stats])
            for name in ("mean", "sem", "median")
        )
        low, high = np.array(
            [
                _median_interval(sweep.cols["total_reward"][sweep.group(ci, i) & sweep.ok])
                for ci in range(len(sweep.conditions))
            ]
        ).T
        shift = (i - (len(sweep.planners) - 1) / 2) * 0.008 * width  # error bars apart
        style = {"label": planner, "color": _colour(planner, i), "marker": "o", "markersize": 3}
        axes[0].errorbar(x[order] + shift, mean[order], sem[order], capsize=3, **style)
        spread = np.vstack([median - low, high - median])[:, order]
        axes[1].errorbar(x[order] + shift, median[order], spread, capsize=3, **style)
    axes[0].set_ylabel("total reward (mean ± SEM)")
    axes[0].set_title(f"{sweep.spec['name']}: means")
    axes[1].set_ylabel("total reward (median, 95% interval)")
    axes[1].set_title(f"{sweep.spec['name']}: medians")
    for ax in axes[:2]:
        _label_x(ax, sweep)
        ax.legend(fontsize=8)
    if paper_figure:
        _paper_panel(axes[2], paper_figure, sweep.planners)
        if sweep.axis == paper_figure["axis"]:
            axes[0].sharex(axes[2])
            axes[1].sharex(axes[2])
    return fig


def _median_interval(values: np.ndarray) -> tuple[float, float]:
    """A distribution-free 95% interval of the median: the order statistics at ranks
    n/2 -+ 0.98 sqrt(n) (the binomial's normal approximation)."""
    if values.size == 0:
        return np.nan, np.nan
    ordered = np.sort(values)
    half = 0.98 * np.sqrt(values.size)
    low = int(np.clip(np.floor(values.size / 2 - half), 0, values.size - 1))
    high = int(np.clip(np.ceil(values.size / 2 + half), 0, values.size - 1))
    return float(ordered[low]), float(ordered[high])


def _label_x(ax: Axes, sweep: Sweep) -> None:
    if sweep.axis:
        ax.set_xlabel(AXIS_LABELS.get(sweep.axis, sweep.axis))
    else:
        ax.set_xticks(range(len(sweep.x)), sweep.x, rotation=20, ha="right", fontsize=8)
        ax.set_xlabel("condition")
    ax.grid(alpha=0.3)


def _paper_panel(ax: Axes, figure: dict[str, Any], planners: list[str]) -> None:
    """The paper's values of one figure, in our planners' colours."""
    names = list(figure["planners"])
    width = max(np.ptp(v["x"]) for v in figure["planners"].values())
    for i, name in enumerate(names):
        values = figure["planners"][name]
        index = planners.index(name) if name in planners else len(planners) + i
        shift = (i - (len(names) - 1) / 2) * 0.008 * width
        ax.errorbar(
            np.asarray(values["x"]) + shift, values["mean"], values["sem"], label=name,
            color=_colour(name, index), marker="o", markersize=3, capsize=3, linestyle="--",
        )  # fmt: skip
    ax.set_xlabel(AXIS_LABELS.get(figure["axis"], figure["axis"]))
    ax.set_ylabel("total reward in the paper (mean ± SEM)")
    ax.set_title(f"the paper's Fig. {figure['label']} (own scale)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)


def time_domain_condition(spec: dict[str, Any]) -> str:
    """The condition of a spec's time-domain figure: its ``time_domain``, else its first."""
    return spec["time_domain"] or spec["conditions"][0]["name"]


def _time_domain_figure(sweep: Sweep) -> Figure:
    """Mean absolute parameter error and mean reward per step, per planner (± SEM)."""
    condition = time_domain_condition(sweep.spec)
    ci = sweep.conditions.index(condition)
    fig, (err_ax, reward_ax) = _figure(11, 2)
    for pi, planner in enumerate(sweep.planners):
        mask = sweep.group(ci, pi)
        errors = sweep.arrays("param_abs_error", mask)
        if not errors:
            continue
        colour = _colour(planner, pi)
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


def _decision_times(sweeps: list[Sweep]) -> dict[str, np.ndarray]:
    """Every per-step decision time (ms) of every finished episode, per planner."""
    parts: dict[str, list[np.ndarray]] = {}
    for sweep in sweeps:
        for pi, planner in enumerate(sweep.planners):
            parts.setdefault(planner, []).extend(
                sweep.arrays("decision_ms", sweep.planner_code == pi)
            )
    return {p: np.concatenate(parts[p]).astype(float) for p in _planner_order(parts) if parts[p]}


def _decision_figure(decisions: dict[str, np.ndarray]) -> Figure:
    """A box per planner (quartiles, whiskers at the 5th and 95th percentiles, the slowest
    decision as a dot) on a log axis; drawn from percentiles, not from every point."""
    fig, (ax,) = _figure(max(6.0, 1.3 * len(decisions) + 2), 1)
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


# -- claims -----------------------------------------------------------------------------------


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


# -- Markdown ---------------------------------------------------------------------------------


def _table(header: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(v).replace("|", "\\|") for v in row) + " |" for row in rows]
    return "\n".join(lines)


def _pm(mean: float, sem: float) -> str:
    if np.isnan(mean):
        return "-"
    return f"{mean:.1f} ± {sem:.1f}" if np.isfinite(sem) else f"{mean:.1f}"


def _markdown(
    db: Path,
    sweeps: list[Sweep],
    paper: dict[str, Any],
    decisions: dict[str, np.ndarray],
    paths: dict[str, Path],
    tuning_parts: list[str],
) -> str:
    from dualctrl_sim.experiments.report_stress import stress_section  # it imports us

    total = sum(len(s.rows) for s in sweeps)
    unstable = sum(int(np.sum(~s.ok)) for s in sweeps)
    now = datetime.now(UTC).isoformat(timespec="seconds")
    parts = ["# Dual-control benchmark report"]
    if sweeps:  # a store of tunings alone has only their sections
        parts += [
            f"Store `{db}`: {total} episodes ({unstable} unstable) in {len(sweeps)} sweep(s); "
            f"written {now}. Tables: [episodes.csv]({paths['episodes'].name}) (one row per "
            f"episode), [summary.csv]({paths['summary'].name}) (per sweep, condition and "
            "planner). Unstable episodes (the simulation blew up) are counted, not averaged.",
            _counts_table(sweeps),
        ]
    for sweep in sweeps:
        if sweep.spec["kind"] == "stress":
            parts += stress_section(sweep)
        else:
            parts += _sweep_section(sweep, paper["figures"].get(sweep.spec["paper_figure"]))
        if sweep.spec["paper_figure"] == "bounding":
            parts += bounding_section(sweep, paper["tables"]["bounding"])
    parts += tuning_parts
    if sweeps:
        parts += _decision_section(decisions, paths["decision_time"].name)
        parts += _divergence_section(sweeps)
        parts += _claims_section(sweeps, paper)
        parts += _reproduce_section(sweeps)
    return "\n\n".join(parts) + "\n"


def _counts_table(sweeps: list[Sweep]) -> str:
    rows = []
    for s in sweeps:
        expected = len(s.conditions) * len(s.spec["planners"]) * s.spec["trials"]
        rows.append(
            [f"`{s.spec['name']}`", s.spec["paper_figure"] or "-", len(s.conditions),
             ", ".join(s.spec["planners"]), s.spec["trials"], f"{len(s.rows)} / {expected}",
             int(s.ok.sum()), int(np.sum(~s.ok))]
        )  # fmt: skip
    header = ["sweep", "paper figure", "conditions", "planners", "trials", "stored / planned"]
    return _table([*header, "ok", "unstable"], rows)


def _sweep_section(sweep: Sweep, figure: dict[str, Any] | None) -> list[str]:
    name = sweep.spec["name"]
    parts = [f"## Sweep `{name}`", sweep.spec["description"] or "(no description)"]
    if figure:
        parts.append(
            f'This sweep reproduces the paper\'s Fig. `{figure["label"]}` ("{figure["caption"]}"). '
            + PAPER_SCALE_NOTE
            + _setting_check(sweep, figure)
        )
    parts.append(f"![total reward, {name}](reward_{sweep.slug}.png)")
    parts.append(_reward_table(sweep, figure))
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


def _reward_table(sweep: Sweep, figure: dict[str, Any] | None) -> str:
    """Mean ± SEM (n) per condition and planner, the paper's values and both orderings."""
    groups = sweep.groups
    paper_planners = [p for p in sweep.planners if figure and p in figure["planners"]]
    header = ["condition", *sweep.planners, *(f"{p} (paper)" for p in paper_planners)]
    if figure:
        header += ["order (ours)", "order (paper)"]
    rows = []
    for condition, x in zip(sweep.conditions, sweep.x, strict=True):
        ours = {p: groups.get((condition, p)) for p in sweep.planners}
        cells = [f"`{condition}`"]
        for g in ours.values():
            cells.append(_group_cell(g))
        theirs = _paper_at(figure, sweep.axis, x)
        cells += [_pm(*theirs[p]) if p in theirs else "-" for p in paper_planners]
        if figure:
            shared = [p for p in paper_planners if p in theirs and ours[p] and ours[p].n]
            cells.append(_ranking({p: ours[p].mean for p in shared}) or "-")
            cells.append(_ranking({p: theirs[p][0] for p in shared}) or "-")
        rows.append(cells)
    return _table(header, rows)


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
    return _table(["condition", *sweep.planners, "order (medians)"], rows)


def _group_cell(g: Group | None) -> str:
    if g is None:
        return "-"
    cell = f"{_pm(g.mean, g.sem)} (n={g.n})"
    return cell + (f", {g.unstable} unstable" if g.unstable else "")


def _decision_section(decisions: dict[str, np.ndarray], figure: str) -> list[str]:
    rows = [
        [p, ms.size, f"{np.median(ms):.1f}", f"{np.percentile(ms, 95):.1f}", f"{ms.max():.0f}"]
        for p, ms in decisions.items()
    ]
    return [
        "## Decision time",
        f"Every decision of every finished episode, all sweeps together. {COMPILE_NOTE}",
        f"![decision time]({figure})",
        _table(["planner", "decisions", "median ms", "p95 ms", "max ms"], rows),
    ]


def _divergence_section(sweeps: list[Sweep]) -> list[str]:
    planners = _planner_order(p for s in sweeps for p in s.planners)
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
        _table(["sweep", *planners], rows),
    ]


def _claims_section(sweeps: list[Sweep], paper: dict[str, Any]) -> list[str]:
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
        "a number. A claim whose sweep or planners are missing is not testable.",
        _table(["claim", "test", "result", "numbers"], rows),
        f"Notes on the paper's own values (`{PAPER_VALUES.name}`):\n\n{notes}",
    ]


def _reproduce_section(sweeps: list[Sweep]) -> list[str]:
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
    from dualctrl_sim.scenario import SCENARIO_OPTIONS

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
