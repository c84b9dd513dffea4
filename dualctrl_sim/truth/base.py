"""The ground-truth interface every world implements, and the drift model they share."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from dualctrl_sim.model import clip_parameters_into
from dualctrl_sim.scenario import Scenario


class Truth(Protocol):
    """A world the robot acts in. ``state()`` is for the oracle and for scoring only."""

    def reset(self, rng: np.random.Generator, initial: np.ndarray) -> None:
        """Start from the true hyperstate ``initial``; ``rng`` drives all later noise."""
        ...

    def step(self, u: np.ndarray) -> np.ndarray:
        """Apply ``u`` for one control period; the 9-d observation of the new state."""
        ...

    def state(self) -> np.ndarray:
        """The true 11-d hyperstate, in the model's conventions."""
        ...


class HyperstateNoise:
    """Additive Gaussian process noise on the hyperstate (parameters drift by the scenario's
    process noise times its drift factor), then truncation of the parameters to their bounds.
    One implementation for every truth, so all worlds drift alike."""

    def __init__(self, scenario: Scenario) -> None:
        self._std = np.sqrt(np.diag(scenario.process_cov()))
        self._lower = scenario.param_lower
        self._upper = scenario.param_upper
        self._meas_std = np.sqrt(scenario.meas_noise)

    def perturb(self, hyperstate: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """``hyperstate + w`` with its parameters truncated (a new array)."""
        out = hyperstate + self._std * rng.standard_normal(hyperstate.size)
        clip_parameters_into(out, self._lower, self._upper)
        return out

    def observe(self, clean: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A measurement with the scenario's sensor noise added (none by default)."""
        if self._meas_std == 0.0:
            return clean
        return clean + self._meas_std * rng.standard_normal(clean.size)
