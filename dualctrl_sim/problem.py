"""The box-pushing problem behind the planner protocols of ``planners/base.py``.

It is the belief MDP of the paper (states are UKF beliefs over the hyperstate; the generative
model samples a hyperstate, propagates it with process noise, observes it and runs the UKF)
and, for MPC, the linear model with L1 cost at an estimate.
"""

from __future__ import annotations

import numpy as np

from dualctrl_sim.model import (
    N_OBS,
    N_STATE,
    clip_parameters_into,
    f_compiled,
    h_compiled,
    linear_dynamics,
    reward_compiled,
)
from dualctrl_sim.noise import HyperstateNoise
from dualctrl_sim.scenario import Scenario
from dualctrl_sim.ukf import UKF
from planners.base import GaussianBelief, LinearL1Model


class BoxPushProblem:
    """The planar push of the paper as a belief MDP and a linearisable problem."""

    def __init__(self, scenario: Scenario, ukf: UKF | None = None) -> None:
        self.scenario = scenario
        self.ukf = ukf or scenario.make_ukf()
        self.u_low = -scenario.u_bound
        self.u_high = scenario.u_bound
        self._state_w = scenario.reward_weights.state_vector()
        self._input_w = scenario.reward_weights.input_vector()
        self._noise = HyperstateNoise(np.diag(self.ukf.q), self.ukf.lower, self.ukf.upper)
        self._meas_std = np.sqrt(np.diag(self.ukf.r))

    def reward(self, belief: GaussianBelief, u: np.ndarray) -> float:
        """The paper's reward on the belief mean: R(x_hat, u)."""
        u = np.asarray(u, dtype=float)
        return reward_compiled(belief.mean, u, self._state_w, self._input_w)

    def is_terminal(self, belief: GaussianBelief) -> bool:
        """A belief whose covariance trace exceeds the scenario's threshold is terminal."""
        return float(np.trace(belief.cov)) > self.scenario.terminal_cov_trace

    def generate(
        self, belief: GaussianBelief, u: np.ndarray, rng: np.random.Generator
    ) -> tuple[GaussianBelief, float]:
        """G(b, u): sample a hyperstate from b, step it with process noise, observe it with the
        filter's measurement noise, and update b with the UKF; the reward is R(b.mean, u)."""
        u = np.asarray(u, dtype=float)
        xi = belief.mean + np.linalg.cholesky(belief.cov) @ rng.standard_normal(belief.mean.size)
        clip_parameters_into(xi, self.ukf.lower, self.ukf.upper)
        nxt = self._noise.perturb(f_compiled(xi, u, self.scenario.dt), rng)
        z = h_compiled(nxt, u) + self._meas_std * rng.standard_normal(N_OBS)
        return self.ukf.step(belief, u, z).belief, self.reward(belief, u)

    def linear_model(self, estimate: np.ndarray) -> LinearL1Model:
        """Certainty-equivalent linear model at a hyperstate estimate (parameters frozen)."""
        a, b = linear_dynamics(estimate, self.scenario.dt)
        return LinearL1Model(
            a=a,
            b=b,
            x0=np.array(estimate[:N_STATE], dtype=float),
            state_weights=self._state_w,
            input_weights=self._input_w,
            u_max=self.scenario.u_bound,
        )
