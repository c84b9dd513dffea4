"""The box-pushing problem behind the planner protocols of ``planners/base.py``.

It is the belief MDP of the paper (states are Gaussian beliefs over the hyperstate; the
generative model samples a hyperstate, propagates it with process noise, observes it and
runs the filter: the UKF, or the scenario's Gaussian estimator)
and, for MPC, the linear model with L1 cost at an estimate.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from dualctrl_sim.estimators.base import BEFORE, FilterModel, timing_flag
from dualctrl_sim.estimators.ekf import ekf_step
from dualctrl_sim.estimators.iukf import iukf_step
from dualctrl_sim.estimators.sigma_points import cholesky_lower_into, factor_or_repair
from dualctrl_sim.estimators.ukf import ukf_step
from dualctrl_sim.model import (
    AUTHORS,
    N_HYPER,
    N_STATE,
    ZOH,
    clip_parameters_into,
    discretisation_flag,
    expected_reward_compiled,
    h_compiled,
    linear_dynamics,
    linear_dynamics_authors,
    linear_dynamics_zoh,
    reward_compiled,
    step_compiled,
)
from dualctrl_sim.noise import drift_into
from dualctrl_sim.scenario import Scenario
from planners.base import GaussianBelief, LinearL1Model, TreeModel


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
    discretisation: int,
    channels: np.ndarray,
    timing: int,
    authors: bool,
) -> np.ndarray:
    """The observation of one simulated step from ``N(mean, cov)``: a hyperstate drawn from
    the belief (parameters truncated), stepped by ``f`` (as ``discretisation`` says),
    perturbed by the process noise (parameters truncated again) and observed by the measured
    ``channels`` of ``h`` with sensor noise, after the step or before it as ``timing`` says;
    ``normals`` holds the standard normal draws in that order (``noise_size`` of them). A
    covariance that is not positive definite is sampled through its repaired copy.
    ``authors``: the authors' code's instead (``POMDP_2D.jl`` ``observation``), ``h`` of the
    drawn hyperstate stepped by ``f``, with neither process nor sensor noise, whatever the
    timing."""
    n = mean.shape[0]
    chol = np.empty((n, n))
    if not cholesky_lower_into(cov, chol):
        factor_or_repair(cov.copy(), chol)
    xi = mean.copy()
    for i in range(n):
        for j in range(i + 1):
            xi[i] += chol[i, j] * normals[j]
    clip_parameters_into(xi, lower, upper)
    if authors:
        full = h_compiled(step_compiled(xi, u, dt, discretisation), u)
        return full[channels]
    if timing == BEFORE:
        full = h_compiled(xi, u)
    else:
        nxt = step_compiled(xi, u, dt, discretisation)
        drift_into(nxt, noise_std, normals[n : 2 * n], lower, upper)
        full = h_compiled(nxt, u)
    z = np.empty(channels.shape[0])
    for k in range(z.shape[0]):
        z[k] = full[channels[k]] + meas_std[k] * normals[2 * n + k]
    return z


def noise_size(channels: int) -> int:
    """Standard normals per generative step: the belief sample, the process noise and the
    sensor noise of ``channels`` measured channels."""
    return 2 * N_HYPER + channels


class PushData(NamedTuple):
    """What the compiled kernels of the push need: the step, the noise standard
    deviations of the generative model, the parameter bounds, the UKF's noise and weights,
    the reward weights, the input bound, the terminal covariance trace, the model's
    discretisation (``EULER``, ``ZOH`` or ``AUTHORS``), the measured channels of ``h``, the
    measurement's timing (``AFTER`` or ``BEFORE`` the step), the iterated UKF's iterations,
    line search and projection, whether a belief's reward is the reward's expectation over
    the belief (else its value at the mean, the paper's), whether the UKF truncates its
    sigma points, whether the simulated observation is the authors' code's, and whether
    MPC's linear model has the offset's torque coupling."""

    dt: float
    noise_std: np.ndarray
    meas_std: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    q: np.ndarray
    r: np.ndarray
    wm: np.ndarray
    wc: np.ndarray
    gamma: float
    state_w: np.ndarray
    input_w: np.ndarray
    u_max: np.ndarray
    terminal_trace: float
    discretisation: int
    channels: np.ndarray
    timing: int
    iterations: int
    line_search: bool
    project: bool
    expected_reward: bool
    truncate: bool
    authors_observation: bool
    torque_coupling: bool


@njit(cache=True)
def _observe(d, mean, cov, u, normals):
    """The simulated observation of one generative step, with the push's settings."""
    return _simulated_observation(
        mean, cov, u, normals, d.dt, d.noise_std, d.meas_std, d.lower, d.upper,
        d.discretisation, d.channels, d.timing, d.authors_observation,
    )  # fmt: skip


@njit(cache=True)
def _generate(d, mean, cov, u, normals):
    """G(b, u) as a kernel: the UKF update on a simulated observation (its randomness the
    ``noise_size`` standard normals given), and R(b.mean, u)."""
    z = _observe(d, mean, cov, u, normals)
    new_mean, new_cov, _, _ = ukf_step(
        mean, cov, u, z, d.dt, d.q, d.r, d.wm, d.wc, d.gamma, d.lower, d.upper,
        d.discretisation, d.channels, d.timing, d.truncate,
    )  # fmt: skip
    return new_mean, new_cov, _reward(d, mean, cov, u)


@njit(cache=True)
def _generate_iukf(d, mean, cov, u, normals):
    """``_generate`` with the iterated UKF's update."""
    z = _observe(d, mean, cov, u, normals)
    new_mean, new_cov, _, _ = iukf_step(
        mean, cov, u, z, d.dt, d.q, d.r, d.wm, d.wc, d.gamma, d.lower, d.upper,
        d.discretisation, d.channels, d.timing, d.iterations, d.line_search, d.project,
    )  # fmt: skip
    return new_mean, new_cov, _reward(d, mean, cov, u)


@njit(cache=True)
def _generate_ekf(d, mean, cov, u, normals):
    """``_generate`` with the EKF's update."""
    z = _observe(d, mean, cov, u, normals)
    new_mean, new_cov, _, _ = ekf_step(
        mean, cov, u, z, d.dt, d.q, d.r, d.lower, d.upper, d.channels, d.timing
    )
    return new_mean, new_cov, _reward(d, mean, cov, u)


# The belief update of the generative model, by the scenario's estimator: the same filter
# where it is a Gaussian one, the UKF on the particle filter's Gaussian fits.
GENERATORS = {"ukf": _generate, "iukf": _generate_iukf, "ekf": _generate_ekf, "pf": _generate}


@njit(cache=True)
def _propagate(d, mean, cov, u):
    """QMDP's step: the mean hyperstate stepped by ``f`` without noise, and R(mean, u)."""
    nxt = step_compiled(mean, u, d.dt, d.discretisation)
    return nxt, _reward(d, mean, cov, u)


@njit(cache=True)
def _is_terminal(d, mean, cov):
    return np.trace(cov) > d.terminal_trace


@njit(cache=True)
def _reward(d, mean, cov, u):
    """A belief's reward: R at its mean (the paper), or R's expectation over it."""
    if d.expected_reward:
        return expected_reward_compiled(mean, cov, u, d.state_w, d.input_w)
    return reward_compiled(mean, u, d.state_w, d.input_w)


@njit(cache=True)
def _linearise(d, estimate):
    """The linear model of the discretised step at ``estimate``, its parameters truncated to
    their bounds; without the offset's torque coupling (the inputs' terms on the angle and
    its rate from the forces) unless ``torque_coupling``, as the authors' code's MPC."""
    xi = estimate.copy()
    clip_parameters_into(xi, d.lower, d.upper)
    if d.discretisation == ZOH:
        a, b = linear_dynamics_zoh(xi, d.dt)
    elif d.discretisation == AUTHORS:
        a, b = linear_dynamics_authors(xi, d.dt)
    else:
        a, b = linear_dynamics(xi, d.dt)
    if not d.torque_coupling:
        for row in (2, 5):
            b[row, 0] = 0.0
            b[row, 1] = 0.0
    return a, b, xi[:N_STATE].copy(), d.state_w, d.input_w, d.u_max


class BoxPushProblem:
    """The planar push of the paper as a belief MDP (compiled kernels for tree search, and
    the same kernels behind the Python methods) and a linearisable problem for MPC.

    Its generative model assumes what ``filter_model`` says (by default the scenario's own
    filter model): the same noise, bounds, sigma points and discretisation as the episode's
    filter. Tree search steps beliefs with the compiled kernel of the scenario's estimator
    (the UKF's for ``ukf``, whatever its ``ukf_backend``, and for ``pf``, whose tree holds
    Gaussian beliefs; the iterated UKF's for ``iukf``; the EKF's for ``ekf``).
    """

    def __init__(self, scenario: Scenario, filter_model: FilterModel | None = None) -> None:
        self.scenario = scenario
        self.filter_model = filter_model or scenario.filter_model()
        self.u_low = -scenario.u_bound
        self.u_high = scenario.u_bound
        f = self.filter_model
        q = np.array(f.process_cov, dtype=float)
        r = np.array(f.meas_cov, dtype=float)
        wm, wc, gamma = f.sigma_points.weights(N_HYPER)
        self._data = PushData(
            float(f.dt), np.sqrt(np.diag(q)), np.sqrt(np.diag(r)),
            np.array(f.param_lower, dtype=float), np.array(f.param_upper, dtype=float),
            q, r, wm, wc, float(gamma), scenario.reward_weights.state_vector(),
            scenario.reward_weights.input_vector(), scenario.u_bound,
            float(scenario.terminal_cov_trace), discretisation_flag(f.discretisation),
            np.array(f.channels, dtype=np.int64), timing_flag(f.measurement_timing),
            scenario.iukf_iterations, scenario.iukf_line_search, scenario.iukf_project_bounds,
            scenario.belief_reward == "expected", bool(f.truncate_sigma_points),
            scenario.tree_simulated_observation == "authors", scenario.mpc_torque_coupling,
        )  # fmt: skip
        self.noise_size = noise_size(len(f.channels))
        self._generator = GENERATORS[scenario.estimator]

    def tree_model(self) -> TreeModel:
        """The belief MDP as the compiled tree search takes it."""
        return TreeModel(
            self._data, self._generator, _propagate, _is_terminal, _reward, _linearise,
            self.u_low, self.u_high, self.noise_size,
        )  # fmt: skip

    def reward(self, belief: GaussianBelief, u: np.ndarray) -> float:
        """A belief's reward as the scenario's ``belief_reward`` says: the paper's R(x_hat, u)
        on the belief mean, or R's expectation over the belief."""
        return _reward(self._data, belief.mean, belief.cov, np.asarray(u, dtype=float))

    def is_terminal(self, belief: GaussianBelief) -> bool:
        """A belief whose covariance trace exceeds the scenario's threshold is terminal."""
        return _is_terminal(self._data, belief.mean, belief.cov)

    def generate(
        self, belief: GaussianBelief, u: np.ndarray, rng: np.random.Generator
    ) -> tuple[GaussianBelief, float]:
        """G(b, u): sample a hyperstate from b, step it with process noise, observe it with the
        filter's measurement noise, and update b with the UKF; the reward is R(b.mean, u)."""
        normals = rng.standard_normal(self.noise_size)
        mean, cov, r = self._generator(
            self._data, belief.mean, belief.cov, np.asarray(u, float), normals
        )
        return GaussianBelief(mean, cov), r

    def propagate_mean(self, belief: GaussianBelief, u: np.ndarray) -> GaussianBelief:
        """QMDP's step below the root: the mean stepped by ``f`` without noise (the
        parameters stay as they are), the covariance unchanged."""
        mean, _ = _propagate(self._data, belief.mean, belief.cov, np.asarray(u, dtype=float))
        return GaussianBelief(mean, belief.cov)

    def linear_model(self, estimate: np.ndarray) -> LinearL1Model:
        """Certainty-equivalent linear model at a hyperstate estimate (parameters frozen,
        truncated to their bounds first, as a sample from a belief may lie outside them)."""
        a, b, x0, state_w, input_w, u_max = _linearise(self._data, np.asarray(estimate, float))
        return LinearL1Model(a, b, x0, state_w, input_w, u_max)
