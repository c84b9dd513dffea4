"""Ground truths behind one interface (``Truth`` in ``base.py``)."""

from __future__ import annotations

from dualctrl_sim.scenario import Scenario
from dualctrl_sim.truth.base import Truth


def make_truth(scenario: Scenario) -> Truth:
    """The world named by ``scenario.truth``."""
    if scenario.truth == "linear":
        from dualctrl_sim.truth.linear import LinearTruth

        return LinearTruth(scenario)
    if scenario.truth == "mujoco":
        from dualctrl_sim.truth.mujoco import MujocoTruth

        return MujocoTruth(scenario)
    raise ValueError(f"unknown truth {scenario.truth!r}")
