"""The drift model shared by every world and by the belief MDP's generative model: additive
Gaussian noise on the hyperstate, then truncation of the parameters to their bounds
(:func:`drift_into`, the one kernel both use)."""

from __future__ import annotations

import numpy as np
from numba import njit

from dualctrl_sim.model import N_STATE, clip_parameters_into
from dualctrl_sim.scenario import Scenario


@njit(cache=True, error_model="numpy")
def drift_into(
    xi: np.ndarray, std: np.ndarray, normals: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> None:
    """``xi += std * normals`` (in place), then the parameters truncated to their bounds."""
    for i in range(xi.shape[0]):
        xi[i] += std[i] * normals[i]
    clip_parameters_into(xi, lower, upper)


class HyperstateNoise:
    """``xi + w``, ``w ~ N(0, diag(variances))``, with the parameters truncated afterwards."""

    def __init__(self, variances: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
        self._std = np.sqrt(np.asarray(variances, dtype=float))
        self._lower = np.asarray(lower, dtype=float)
        self._upper = np.asarray(upper, dtype=float)

    @classmethod
    def of_truth(cls, scenario: Scenario) -> HyperstateNoise:
        """The noise a world applies: the scenario's, with the parameters' drift variance
        times ``truth_drift_multiplier`` (the filter keeps assuming the scenario's)."""
        variances = np.diag(scenario.process_cov()).copy()
        variances[N_STATE:] *= scenario.truth_drift_multiplier
        return cls(variances, scenario.param_lower, scenario.param_upper)

    def perturb(self, hyperstate: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """``hyperstate + w`` with its parameters truncated (a new array)."""
        out = np.array(hyperstate, dtype=float)
        drift_into(out, self._std, rng.standard_normal(out.size), self._lower, self._upper)
        return out
