"""The scenario's estimator, chosen by its ``estimator`` field (docs/estimators.md), behind
the one interface of ``base.Estimator``.

An estimator is started on the episode's prior (``start(belief, rng)``; ``rng`` drives a
particle filter) and then stepped with each input and the observation it produced
(``step(belief, u, z) -> FilterStep``): the new Gaussian belief the planners act on, its
covariance repairs, its normalised innovation squared and, for the particle filter, the
effective sample size.
"""

from __future__ import annotations

from dualctrl_sim.estimators.base import Estimator
from dualctrl_sim.estimators.ekf import EKF
from dualctrl_sim.estimators.iukf import IteratedUKF
from dualctrl_sim.estimators.pf import ParticleFilter
from dualctrl_sim.estimators.ukf import UKF
from dualctrl_sim.scenario import ESTIMATORS, Scenario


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
            model, scenario.pf_particles, scenario.pf_shrinkage, scenario.pf_resample_threshold,
            scenario.pf_proposal,
        )  # fmt: skip
    raise ValueError(f"unknown estimator {kind!r}; choose from {list(ESTIMATORS)}")
