"""The ground-truth interface every world implements."""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Truth(Protocol):
    """A world the robot acts in. ``state()`` is for the oracle and for scoring only."""

    def reset(self, rng: np.random.Generator, initial: np.ndarray) -> None:
        """Start from the true hyperstate ``initial``; ``rng`` drives all later noise."""
        ...

    def step(self, u: np.ndarray) -> np.ndarray:
        """Apply ``u`` for one control period; the observation of the new state (the
        scenario's measured channels of the model's 12, in ``model.OBS_NAMES`` order)."""
        ...

    def state(self) -> np.ndarray:
        """The true 11-d hyperstate, in the model's conventions."""
        ...
