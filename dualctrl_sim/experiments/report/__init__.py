"""The report of a results store (``write_report``): ``report.md`` with its figures and
tables. ``base`` holds the sweeps read as columns and the drawing and table helpers every
section uses; ``paper``, ``stress``, ``bounding``, ``tuning``, ``margin`` and ``scores`` one
kind of section each (``robust`` the statistics ``scores`` shows), ``overview`` the parts
across sweeps, and ``write`` puts them together."""

from dualctrl_sim.experiments.report.base import EPISODE_CSV, PAPER_VALUES
from dualctrl_sim.experiments.report.stress import (
    KnobAxis,
    Outcomes,
    ranks,
    severe_change,
    wilson_interval,
)
from dualctrl_sim.experiments.report.write import write_report

__all__ = [
    "EPISODE_CSV",
    "PAPER_VALUES",
    "KnobAxis",
    "Outcomes",
    "ranks",
    "severe_change",
    "wilson_interval",
    "write_report",
]
