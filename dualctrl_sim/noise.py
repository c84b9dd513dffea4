"""The drift model shared by every world and by the belief MDP's generative model: additive
Gaussian noise on the hyperstate, then truncation of the parameters to their bounds
(:func:`drift_into`, the one kernel both use); and the worlds' scheduled change of the
parameters (:class:`ParameterSchedule`: a payload picked up, say), which the filter and the
planners are not told of."""

from __future__ import annotations

import numpy as np
from numba import njit

from dualctrl_sim.domains import components
from dualctrl_sim.model import N_PARAM, N_STATE, clip_parameters_into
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


class ParameterSchedule:
    """The true parameters multiplied by ``factors`` at the end of control step ``step``
    (1 is the first; 0: never), at once or, with ``ramp`` steps, by ``factors^(1/ramp)`` at
    the end of each of the ``ramp`` steps from ``step`` on; truncated to the bounds after.
    Both worlds apply it after their drift, alike."""

    def __init__(
        self, step: int, factors: np.ndarray, ramp: int, lower: np.ndarray, upper: np.ndarray
    ) -> None:
        self._first = step
        self._last = step + max(ramp, 1) - 1
        self._factors = np.asarray(factors, dtype=float) ** (1.0 / max(ramp, 1))
        self._lower, self._upper = lower, upper

    @classmethod
    def of_truth(cls, scenario: Scenario) -> ParameterSchedule:
        """The scenario's schedule (``param_change_step``, ``_factor``, ``_ramp``)."""
        factors = np.array(components(scenario.param_change_factor, N_PARAM))
        return cls(scenario.param_change_step, factors, scenario.param_change_ramp,
                   scenario.param_lower, scenario.param_upper)  # fmt: skip

    def apply(self, hyperstate: np.ndarray, step: int) -> np.ndarray:
        """``hyperstate`` after control step ``step`` (changed in place, and returned)."""
        if self._first > 0 and self._first <= step <= self._last:
            hyperstate[N_STATE:] *= self._factors
            clip_parameters_into(hyperstate, self._lower, self._upper)
        return hyperstate
