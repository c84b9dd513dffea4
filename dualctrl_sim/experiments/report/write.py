"""The report of a results store: ``report.md`` with its figures (PNG) and tables (CSV).

For every sweep it draws the reward per step against the swept field and the time-domain
figure (``paper.py``), a sweep of conditions its robust statistics and performance profiles
(``scores.py``), a stress test its degradation figures (``stress.py``), the paper's Table II
its own figure (``bounding.py``), a sweep with the oracle and CE-MPC the share of the
oracle's margin each other planner recovers (``margin.py``) and each tuning run its history
(``tuning.py``); across
sweeps the planners' decision times, the UKF divergence counts (``overview.py``) and the
paper's claims tested on the stored episodes (``paper.py``). Every file is written
atomically; ``report.md`` last.
"""

from __future__ import annotations

import tomllib
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from dualctrl_sim.experiments.report.base import (
    EPISODE_CSV,
    PAPER_VALUES,
    SUMMARY_CSV,
    Sweep,
    load_sweeps,
    save_png,
    write_csv,
)
from dualctrl_sim.experiments.report.bounding import bounding_section, write_bounding_figure
from dualctrl_sim.experiments.report.margin import (
    MARGIN_CSV,
    has_margin,
    margin_csv_rows,
    margin_figure,
    margin_section,
    recovered,
)
from dualctrl_sim.experiments.report.margin_axes import axes_figure
from dualctrl_sim.experiments.report.overview import (
    counts_table,
    decision_figure,
    decision_section,
    decision_times,
    divergence_section,
    episode_rows,
    reproduce_section,
    summary_rows,
    unfinished_lines,
)
from dualctrl_sim.experiments.report.paper import (
    claims_section,
    reward_figure,
    sweep_section,
    time_domain_figure,
)
from dualctrl_sim.experiments.report.scores import (
    ROBUST_CSV,
    has_robust,
    profile_figure,
    robust_csv_rows,
    robust_rows,
    robust_section,
)
from dualctrl_sim.experiments.report.stress import stress_section, write_stress_figures
from dualctrl_sim.experiments.report.tuning import tuning_sections
from dualctrl_sim.experiments.store import ResultsStore
from dualctrl_sim.results import write_atomic
from dualctrl_sim.scenario import ConfigError


def write_report(db_path: str | Path, out_dir: str | Path) -> dict[str, Path]:
    """Write the report of every sweep in the store at ``db_path`` into ``out_dir``; returns
    the files written by name (``report`` is the Markdown file)."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"report folder is a file: {out}")
    with ResultsStore(db_path, create=False) as store:
        if store.count() == 0:
            raise ConfigError(f"{db_path}: no episodes stored yet; run `dualctrl sweep` first")
        sweeps = load_sweeps(store)
    tunings = [s for s in sweeps if s.spec["kind"] == "tuning"]  # one section per tuning run
    sweeps = [s for s in sweeps if s.spec["kind"] != "tuning"]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create the report folder {out}: {exc.strerror}") from None
    paper = tomllib.loads(PAPER_VALUES.read_text())
    paths: dict[str, Path] = {}
    margins: dict[str, list] = {}
    robusts: dict[str, list] = {}
    if sweeps:  # tunings have a CSV of their own
        paths["episodes"] = write_csv(out / "episodes.csv", EPISODE_CSV, episode_rows(sweeps))
        paths["summary"] = write_csv(out / "summary.csv", SUMMARY_CSV, summary_rows(sweeps))
    for sweep in sweeps:
        if sweep.spec["kind"] == "stress":  # its own figures (stress.py)
            paths |= write_stress_figures(sweep, out)
            continue
        figure = paper["figures"].get(sweep.spec["paper_figure"])
        paths[f"reward_{sweep.slug}"] = save_png(
            reward_figure(sweep, figure), out / f"reward_{sweep.slug}.png"
        )
        paths[f"time_domain_{sweep.slug}"] = save_png(
            time_domain_figure(sweep), out / f"time_domain_{sweep.slug}.png"
        )
        if sweep.spec["paper_figure"] == "bounding":
            table = paper["tables"]["bounding"]
            paths[f"bounding_{sweep.slug}"] = write_bounding_figure(sweep, table, out)
        if has_robust(sweep):
            robusts[sweep.slug] = robust_rows(sweep)
            paths[f"profile_{sweep.slug}"] = save_png(
                profile_figure(sweep), out / f"profile_{sweep.slug}.png"
            )
        if has_margin(sweep):
            rows = margins[sweep.slug] = recovered(sweep)
            paths[f"margin_{sweep.slug}"] = save_png(
                margin_figure(sweep, rows), out / f"margin_{sweep.slug}.png"
            )
            along = axes_figure(sweep, rows)
            if along is not None:
                paths[f"margin_axes_{sweep.slug}"] = save_png(
                    along, out / f"margin_axes_{sweep.slug}.png"
                )
            paths[f"margin_csv_{sweep.slug}"] = write_csv(
                out / f"margin_{sweep.slug}.csv", MARGIN_CSV, margin_csv_rows(rows)
            )
    if robusts:
        rows = [r for s in sweeps if s.slug in robusts for r in robust_csv_rows(s, robusts[s.slug])]
        paths["robust"] = write_csv(out / "robust.csv", ROBUST_CSV, rows)
    tuning_paths, tuning_parts = tuning_sections(tunings, out)
    paths |= tuning_paths
    decisions = decision_times(sweeps)
    if sweeps:
        paths["decision_time"] = save_png(decision_figure(decisions), out / "decision_time.png")
    text = _markdown(Path(db_path), sweeps, paper, decisions, paths, tuning_parts, margins, robusts)
    paths["report"] = out / "report.md"
    write_atomic(paths["report"], lambda fh: fh.write(text.encode()))
    return paths


def _markdown(
    db: Path,
    sweeps: list[Sweep],
    paper: dict[str, Any],
    decisions: dict[str, np.ndarray],
    paths: dict[str, Path],
    tuning_parts: list[str],
    margins: dict[str, list],
    robusts: dict[str, list],
) -> str:
    total = sum(len(s.rows) for s in sweeps)
    unstable = sum(int(np.sum(~s.ok)) for s in sweeps)
    now = datetime.now(UTC).isoformat(timespec="seconds")
    parts = ["# Dual-control benchmark report"]
    if sweeps:  # a store of tunings alone has only their sections
        parts += [
            f"Store `{db}`: {total} episodes ({unstable} unstable) in {len(sweeps)} sweep(s); "
            f"written {now}. Tables: [episodes.csv]({paths['episodes'].name}) (one row per "
            f"episode), [summary.csv]({paths['summary'].name}) (per sweep, condition and "
            "planner)"
            + (
                f", [robust.csv]({paths['robust'].name}) (interquartile means and the "
                "probability of improvement over CE-MPC)"
                if "robust" in paths
                else ""
            )
            + ". Unstable episodes (the MuJoCo simulation blew up) and runaway ones (the "
            "truth or the belief stopped being finite) are counted, not averaged.",
            counts_table(sweeps),
        ]
        unfinished = unfinished_lines(sweeps)
        if unfinished:
            parts.append("Episodes that did not finish:\n\n" + "\n".join(unfinished))
    for sweep in sweeps:
        if sweep.spec["kind"] == "stress":
            parts += stress_section(sweep)
        else:
            parts += sweep_section(sweep, paper["figures"].get(sweep.spec["paper_figure"]))
        if sweep.slug in robusts:
            figure = paths[f"profile_{sweep.slug}"].name
            parts += robust_section(sweep, robusts[sweep.slug], figure)
        if sweep.spec["paper_figure"] == "bounding":
            parts += bounding_section(sweep, paper["tables"]["bounding"])
        if sweep.slug in margins:
            figure = paths[f"margin_{sweep.slug}"].name
            along = paths.get(f"margin_axes_{sweep.slug}")
            parts += margin_section(
                sweep, margins[sweep.slug], figure, along.name if along else None
            )
    parts += tuning_parts
    if sweeps:
        parts += decision_section(decisions, paths["decision_time"].name)
        parts += divergence_section(sweeps)
        parts += claims_section(sweeps, paper)
        parts += reproduce_section(sweeps)
    return "\n\n".join(parts) + "\n"
