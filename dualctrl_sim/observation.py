"""What an agent observes of the box push, built in one place for the Gymnasium env, its
belief wrapper and the planners that run outside policies, so that a policy sees the same
numbers in training (through the env) and in the benchmark (as a planner).

Two views, each a flat float64 vector:

- ``measurement``: the scenario's measured channels of ``h`` (``Scenario.channels``,
  indices into ``model.OBS_NAMES``), as the world returned them after the last step. Before
  the first step there is no measurement (Algorithm 1 measures after acting): the view is
  then all zeros (``no_measurement``).
- ``belief``: the measurement, then the belief's mean over the 11-d hyperstate, then the
  standard deviation of each component (the square roots of the covariance's diagonal):
  ``m + 22`` numbers for ``m`` channels. The diagonal, not the Cholesky factor: 11 numbers
  instead of 66, each in the component's own units; the correlations are left out.

Bounds: the measurement and the mean are unbounded (the true state random-walks under the
process noise; no finite box holds it), the standard deviations are non-negative.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from dualctrl_sim.model import HYPERSTATE_NAMES, N_HYPER, OBS_NAMES
from dualctrl_sim.scenario import Scenario
from planners.base import GaussianBelief

VIEWS = ("measurement", "belief")
BELIEF_SIZE = 2 * N_HYPER  # mean and standard deviations


def channel_names(scenario: Scenario) -> tuple[str, ...]:
    """The names of the measured channels, in the observation's order."""
    return tuple(OBS_NAMES[c] for c in scenario.channels)


def view_names(scenario: Scenario, view: str) -> tuple[str, ...]:
    """The name of every entry of ``view``'s vector (``mean_px``, ``std_m`` for the belief)."""
    names = channel_names(scenario)
    if view == "belief":
        names += tuple(f"mean_{n}" for n in HYPERSTATE_NAMES)
        names += tuple(f"std_{n}" for n in HYPERSTATE_NAMES)
    return names


def no_measurement(scenario: Scenario) -> np.ndarray:
    """The measurement part of the view before the first step: zeros (none has been taken)."""
    return np.zeros(len(scenario.channels))


def measurement_view(measurement: np.ndarray) -> np.ndarray:
    """The ``measurement`` view: the measured channels (a new array)."""
    return np.array(measurement, dtype=np.float64)


def belief_view(measurement: np.ndarray, belief: GaussianBelief) -> np.ndarray:
    """The ``belief`` view: the measured channels, the belief's mean and its standard
    deviations (a new array)."""
    std = np.sqrt(np.maximum(np.diagonal(belief.cov), 0.0))
    return np.concatenate([measurement, belief.mean, std]).astype(np.float64)


def view_space(scenario: Scenario, view: str) -> spaces.Box:
    """The observation space of ``view`` (float64): unbounded but for the standard
    deviations, which are non-negative."""
    size = len(scenario.channels) + (BELIEF_SIZE if view == "belief" else 0)
    low = np.full(size, -np.inf)
    if view == "belief":
        low[size - N_HYPER :] = 0.0
    return spaces.Box(low, np.full(size, np.inf), dtype=np.float64)
