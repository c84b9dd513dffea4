"""The box-pushing problem behind the planner protocols of ``planners/base.py``.

It is the belief MDP of the paper (states are UKF beliefs over the hyperstate; the generative
model samples a hyperstate, propagates it with process noise, observes it and runs the UKF)
and, for MPC, the linear model with L1 cost at an estimate.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dualctrl_sim.model import (
    N_HYPER,
    N_OBS,
    N_STATE,
    clip_parameters_into,
    f_compiled,
    h_compiled,
    linear_dynamics,
    reward_compiled,
)
from dualctrl_sim.scenario import Scenario
from dualctrl_sim.ukf import UKF, cholesky_lower_into, factor_or_repair
from planners.base import GaussianBelief, LinearL1Model

_DRAWS = 2 * N_HYPER + N_OBS  # normals per generative step: sample, process noise, sensor


@njit(cache=True, error_model="numpy")
def _simulated_observation(
    mean: np.ndarray,
    cov: np.ndarray,
    u: np.ndarray,
    normals: np.ndarray,
    dt: float,
    noise_std: np.ndarray,
    meas_std: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
) -> np.ndarray:
    """The observation of one simulated step from ``N(mean, cov)``: a hyperstate drawn from
    the belief (parameters truncated), stepped by ``f``, perturbed by the process noise
    (parameters truncated again) and observed by ``h`` with sensor noise; ``normals`` holds
    the standard normal draws in that order. A covariance that is not positive definite is
    sampled through its repaired copy."""
    n = mean.shape[0]
    chol = np.empty((n, n))
    if not cholesky_lower_into(cov, chol):
        factor_or_repair(cov.copy(), chol)
    xi = mean.copy()
    for i in range(n):
        for j in range(i + 1):
            xi[i] += chol[i, j] * normals[j]
    clip_parameters_into(xi, lower, upper)
    nxt = f_compiled(xi, u, dt)
    for i in range(n):
        nxt[i] += noise_std[i] * normals[n + i]
    clip_parameters_into(nxt, lower, upper)
    z = h_compiled(nxt, u)
    for k in range(z.shape[0]):
        z[k] += meas_std[k] * normals[2 * n + k]
    return z


class BoxPushProblem:
    """The planar push of the paper as a belief MDP and a linearisable problem."""

    def __init__(self, scenario: Scenario, ukf: UKF | None = None) -> None:
        self.scenario = scenario
        self.ukf = ukf or scenario.make_ukf()
        self.u_low = -scenario.u_bound
        self.u_high = scenario.u_bound
        self._state_w = scenario.reward_weights.state_vector()
        self._input_w = scenario.reward_weights.input_vector()
        self._noise_std = np.sqrt(np.diag(self.ukf.q))
        self._meas_std = np.sqrt(np.diag(self.ukf.r))

    def reward(self, belief: GaussianBelief, u: np.ndarray) -> float:
        """The paper's reward on the belief mean: R(x_hat, u)."""
        u = np.asarray(u, dtype=float)
        return reward_compiled(belief.mean, u, self._state_w, self._input_w)

    def is_terminal(self, belief: GaussianBelief) -> bool:
        """A belief whose covariance trace exceeds the scenario's threshold is terminal."""
        return belief.cov.trace() > self.scenario.terminal_cov_trace

    def generate(
        self, belief: GaussianBelief, u: np.ndarray, rng: np.random.Generator
    ) -> tuple[GaussianBelief, float]:
        """G(b, u): sample a hyperstate from b, step it with process noise, observe it with the
        filter's measurement noise, and update b with the UKF; the reward is R(b.mean, u)."""
        u = np.asarray(u, dtype=float)
        z = _simulated_observation(
            belief.mean, belief.cov, u, rng.standard_normal(_DRAWS), self.scenario.dt,
            self._noise_std, self._meas_std, self.ukf.lower, self.ukf.upper,
        )  # fmt: skip
        return self.ukf.step(belief, u, z).belief, self.reward(belief, u)

    def propagate_mean(self, belief: GaussianBelief, u: np.ndarray) -> GaussianBelief:
        """QMDP's step below the root: the mean stepped by ``f`` without noise (the
        parameters stay as they are), the covariance unchanged."""
        return GaussianBelief(
            f_compiled(belief.mean, np.asarray(u, dtype=float), self.scenario.dt), belief.cov
        )

    def linear_model(self, estimate: np.ndarray) -> LinearL1Model:
        """Certainty-equivalent linear model at a hyperstate estimate (parameters frozen,
        truncated to their bounds first, as a sample from a belief may lie outside them)."""
        estimate = np.array(estimate, dtype=float)
        clip_parameters_into(estimate, self.ukf.lower, self.ukf.upper)
        a, b = linear_dynamics(estimate, self.scenario.dt)
        return LinearL1Model(
            a=a,
            b=b,
            x0=np.array(estimate[:N_STATE], dtype=float),
            state_weights=self._state_w,
            input_weights=self._input_w,
            u_max=self.scenario.u_bound,
        )
