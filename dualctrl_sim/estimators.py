"""The estimators of the hyperstate behind one interface, chosen by the scenario's
``estimator`` field (docs/estimators.md).

An estimator is started on the episode's prior (``start(belief, rng)``; ``rng`` drives a
particle filter) and then stepped with each input and the observation it produced
(``step(belief, u, z) -> FilterStep``): the new Gaussian belief the planners act on, its
covariance repairs, its normalised innovation squared and, for the particle filter, the
effective sample size.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from dualctrl_sim.ekf import EKF
from dualctrl_sim.iukf import IteratedUKF
from dualctrl_sim.pf import ParticleFilter
from dualctrl_sim.scenario import ESTIMATORS, Scenario
from dualctrl_sim.ukf import UKF, FilterStep
from planners.base import GaussianBelief


class Estimator(Protocol):
    """What the episode loop needs of an estimator."""

    def start(self, belief: GaussianBelief, rng: np.random.Generator) -> None:
        """Begin an episode at the prior ``belief``."""
        ...

    def step(self, belief: GaussianBelief, u: np.ndarray, z: np.ndarray) -> FilterStep:
        """The belief after input ``u`` and the observation ``z`` it produced."""
        ...


def make_estimator(
    scenario: Scenario, noise_factor: float = 1.0, kind: str | None = None
) -> Estimator:
    """The scenario's estimator (``kind`` overrides its ``estimator`` field) on its filter
    model, the process noise inflated by ``noise_factor`` (cautious MPC)."""
    kind = scenario.estimator if kind is None else kind
    model = scenario.filter_model(noise_factor)
    if kind == "ukf":
        return UKF(model, scenario.ukf_backend)
    if kind == "iukf":
        return IteratedUKF(
            model, scenario.iukf_iterations, scenario.iukf_line_search,
            scenario.iukf_project_bounds,
        )  # fmt: skip
    if kind == "ekf":
        return EKF(model)
    if kind == "pf":
        return ParticleFilter(
            model, scenario.pf_particles, scenario.pf_shrinkage, scenario.pf_resample_threshold
        )
    raise ValueError(f"unknown estimator {kind!r}; choose from {list(ESTIMATORS)}")
