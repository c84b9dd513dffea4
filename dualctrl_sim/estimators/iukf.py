"""The iterated UKF: the UKF's prediction, then iterated posterior linearisation (IPLF,
García-Fernández, Svensson, Morelande and Särkkä 2015) for the update.

The UKF linearises ``h`` statistically over the *prior*'s sigma points. When the measurement
is far more precise than the prior (the default R = 1e-6 against a prior of 0.01 and more),
the posterior is a sliver of the prior, and ``h`` (rotated offsets, 1/m, 1/J) is not linear
across the prior's spread: the update's covariance shrinks by more than the information
justifies. The IPLF repeats the update, each time regressing ``h`` over sigma points of the
latest posterior and updating the *prior* with that linearisation; the first iteration is
the UKF's update exactly.

The regression over Merwe's points ``x ± gamma L e_i`` needs no inverse of the (often
ill-conditioned) covariance: ``A = D L^-1`` with ``D = (h(x + gamma L e_i) - h(x - gamma L
e_i)) / (2 gamma)``, and the regression's error covariance is ``Phi - D D^T``.

Measured before the step, the prior itself is updated (its own sigma points and ``h``), and
the posterior is then predicted through ``f``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dualctrl_sim.estimators.base import AFTER, CompiledFilter, FilterModel, FilterStep
from dualctrl_sim.estimators.sigma_points import (
    deviations_into,
    factor_or_repair,
    finalise_belief,
    kalman_gain_update,
    map_sigma_points,
    matmul,
    matmul_transposed,
    predict_sigma_points,
    sigma_points_into,
    symmetrise_into,
    weighted_mean,
    weighted_outer_into,
)
from dualctrl_sim.model import (
    EULER,
    N_HYPER,
    clip_parameters_into,
    h_compiled,
)
from planners.base import GaussianBelief

# Halvings of a damped iteration's step before it gives up (the step reaches 1/64).
LINE_SEARCH_HALVINGS = 6


@njit(cache=True, error_model="numpy")
def _map_cost(
    x: np.ndarray, prior_mean: np.ndarray, prior_chol: np.ndarray, u: np.ndarray,
    z: np.ndarray, r_chol: np.ndarray, lower: np.ndarray, upper: np.ndarray,
    channels: np.ndarray,
) -> float:  # fmt: skip
    """The negative log posterior (up to a constant) at ``x``: its prior's Mahalanobis
    distance squared plus the measurement's, ``h`` at ``x`` with its parameters truncated."""
    point = x.copy()
    clip_parameters_into(point, lower, upper)
    full = h_compiled(point, u)
    nz = z.shape[0]
    d = np.empty(nz)
    for k in range(nz):
        d[k] = z[k] - full[channels[k]]
    return _whitened_norm(x - prior_mean, prior_chol) + _whitened_norm(d, r_chol)


@njit(cache=True, error_model="numpy")
def _whitened_norm(v: np.ndarray, chol: np.ndarray) -> float:
    """``|L^-1 v|^2`` for a lower Cholesky factor ``L``."""
    y = np.empty(v.shape[0])
    total = 0.0
    for k in range(v.shape[0]):
        s = v[k]
        for j in range(k):
            s -= chol[k, j] * y[j]
        y[k] = s / chol[k, k]
        total += y[k] * y[k]
    return total


@njit(cache=True, error_model="numpy")
def iplf_update(
    prior_mean: np.ndarray, prior_cov: np.ndarray, u: np.ndarray, z: np.ndarray,
    r: np.ndarray, wm: np.ndarray, wc: np.ndarray, gamma: float, lower: np.ndarray,
    upper: np.ndarray, channels: np.ndarray, iterations: int, line_search: bool,
    project: bool,
) -> tuple[np.ndarray, np.ndarray, int, float]:  # fmt: skip
    """The iterated posterior linearisation update of ``N(prior_mean, prior_cov)`` by the
    measured ``channels`` of ``h``: the posterior mean, covariance, repairs and the last
    iteration's normalised innovation squared.

    With ``line_search`` it is damped (Raitoharju et al.'s damped posterior linearisation
    filter): each iteration moves the mean from the last linearisation point toward the
    update only as far as lowers the posterior cost (``_map_cost``), halving the step up to
    ``LINE_SEARCH_HALVINGS`` times, and the iterations end when no step does; the first
    step is measured against the prior mean; with ``project`` too, each step's parameters
    are truncated to their bounds before it is scored (the search stays where the model is
    defined). Without a line search, every iteration takes the full update (one iteration
    is the UKF's update)."""
    n = prior_mean.shape[0]
    nz = z.shape[0]
    ns = 2 * n + 1
    repairs = 0
    prior_chol = np.empty((n, n))
    repairs += factor_or_repair(prior_cov.copy(), prior_chol)
    r_chol = np.empty((nz, nz))
    factor_or_repair(r.copy(), r_chol)
    lin_mean = prior_mean.copy()
    lin_cov = prior_cov.copy()
    chol = np.empty((n, n))
    sig = np.empty((ns, n))
    sig_h = np.empty((ns, nz))
    dev_z = np.empty((nz, ns))
    wdev_z = np.empty((nz, ns))
    phi = np.empty((nz, nz))
    best_mean, best_cov, best_nis = prior_mean.copy(), prior_cov.copy(), np.nan
    best_cost = _map_cost(prior_mean, prior_mean, prior_chol, u, z, r_chol, lower, upper, channels)
    for _ in range(iterations):
        repairs += factor_or_repair(lin_cov, chol)
        sigma_points_into(lin_mean, chol, gamma, sig)
        map_sigma_points(sig, u, 0.0, lower, upper, True, EULER, channels, sig_h)
        z_bar = weighted_mean(sig_h, wm)
        deviations_into(sig_h, z_bar, wc, dev_z, wdev_z)
        weighted_outer_into(wdev_z, dev_z, phi, True)
        # The regression's slope A = D L^-1 (rows: L^T a = d) and its error Phi - D D^T.
        slope = np.empty((nz, n))
        d = np.empty((nz, n))
        for k in range(nz):
            for i in range(n):
                d[k, i] = (sig_h[1 + i, k] - sig_h[1 + n + i, k]) / (2.0 * gamma)
            for i in range(n - 1, -1, -1):
                s = d[k, i]
                for j in range(i + 1, n):
                    s -= chol[j, i] * slope[k, j]
                slope[k, i] = s / chol[i, i]
        p_xz = matmul_transposed(prior_cov, slope)
        s_mat = matmul(slope, p_xz) + phi - matmul_transposed(d, d) + r
        innov = np.empty(nz)
        for k in range(nz):
            s = z[k] - z_bar[k]
            for i in range(n):
                s -= slope[k, i] * (prior_mean[i] - lin_mean[i])
            innov[k] = s
        out_mean, out_cov, gain_repairs, nis = kalman_gain_update(
            prior_mean, prior_cov, p_xz, s_mat, innov
        )
        repairs += gain_repairs
        if line_search:  # the longest step toward the update that lowers the cost
            step, accepted = 1.0, False
            for _ in range(LINE_SEARCH_HALVINGS + 1):
                trial = lin_mean + step * (out_mean - lin_mean)
                if project:
                    clip_parameters_into(trial, lower, upper)
                cost = _map_cost(trial, prior_mean, prior_chol, u, z, r_chol, lower, upper,
                                 channels)  # fmt: skip
                if cost < best_cost:
                    accepted = True
                    break
                step *= 0.5
            if not accepted:
                break
            out_mean = trial
            best_cost = cost
        best_mean, best_cov, best_nis = out_mean, out_cov, nis
        lin_mean = out_mean.copy()
        lin_cov = out_cov.copy()
        symmetrise_into(lin_cov)  # for the next factorisation
    return best_mean, best_cov, repairs, best_nis


@njit(cache=True, error_model="numpy")
def iukf_step(
    mean: np.ndarray, cov: np.ndarray, u: np.ndarray, z: np.ndarray, dt: float,
    q: np.ndarray, r: np.ndarray, wm: np.ndarray, wc: np.ndarray, gamma: float,
    lower: np.ndarray, upper: np.ndarray, discretisation: int, channels: np.ndarray,
    timing: int, iterations: int, line_search: bool, project: bool,
) -> tuple[np.ndarray, np.ndarray, int, float]:  # fmt: skip
    """One iterated-UKF step, ``z`` the measured ``channels`` of ``h`` taken as ``timing``
    says: the new mean, covariance, repairs and normalised innovation squared."""
    if timing == AFTER:
        x_pred, p_pred, repairs, _, _, _ = predict_sigma_points(
            mean, cov, u, dt, q, wm, wc, gamma, lower, upper, discretisation
        )
        out_mean, out_cov, more, nis = iplf_update(
            x_pred,
            p_pred,
            u,
            z,
            r,
            wm,
            wc,
            gamma,
            lower,
            upper,
            channels,
            iterations,
            line_search,
            project,
        )
    else:
        post_mean, post_cov, repairs, nis = iplf_update(
            mean,
            cov,
            u,
            z,
            r,
            wm,
            wc,
            gamma,
            lower,
            upper,
            channels,
            iterations,
            line_search,
            project,
        )
        symmetrise_into(post_cov)
        out_mean, out_cov, more, _, _, _ = predict_sigma_points(
            post_mean, post_cov, u, dt, q, wm, wc, gamma, lower, upper, discretisation
        )
    repairs += more + finalise_belief(out_mean, out_cov, lower, upper)
    return out_mean, out_cov, repairs, nis


class IteratedUKF(CompiledFilter):
    """The iterated UKF over the hyperstate, as ``model`` says, with ``iterations``
    linearisations per update, damped by a line search or not (undamped, 1 iteration is
    the UKF), the search's steps projected onto the parameters' bounds or not."""

    def __init__(
        self, model: FilterModel, iterations: int, line_search: bool = True,
        project: bool = False,
    ) -> None:  # fmt: skip
        if iterations < 1:
            raise ValueError(f"iterations: need at least 1, got {iterations}")
        super().__init__(model)
        self.iterations = int(iterations)
        self.line_search = bool(line_search)
        self.project = bool(project)
        self.wm, self.wc, self.gamma = model.sigma_points.weights(N_HYPER)

    def step(self, belief: GaussianBelief, u: np.ndarray, z: np.ndarray) -> FilterStep:
        """Predict with input ``u`` and update with the observation ``z`` it produced."""
        mean, cov, repairs, nis = iukf_step(
            belief.mean, belief.cov, np.asarray(u, dtype=float), np.asarray(z, dtype=float),
            self.dt, self.q, self.r, self.wm, self.wc, self.gamma, self.lower, self.upper,
            self.discretisation_flag, self.channels, self.timing, self.iterations,
            self.line_search,
            self.project,
        )  # fmt: skip
        return FilterStep(GaussianBelief(mean, cov), repairs, nis)
