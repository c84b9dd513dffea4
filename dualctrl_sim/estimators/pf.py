"""A particle filter over the hyperstate, with Liu-West regularisation of the parameters:
bootstrap, or with an unscented proposal that uses the measurement.

Bootstrap (the default): each particle is propagated by the model with the filter's process
noise (parameters truncated, as the worlds do) and weighted by the Gaussian likelihood of
the measured channels under the filter's R. Unscented (measured after the step only): each
particle is drawn from the UKF's posterior of a step taken from that particle alone (its
prior a point, so the prediction's covariance is the process noise and the update is the
measurement's), the locally optimal proposal ``p(x_t | x_t-1, z_t)`` in its unscented
approximation, and weighted by likelihood times transition density over proposal density.
Where the measurement is precise beside the process noise, the bootstrap cloud falls
almost wholly outside the likelihood and its effective sample size collapses; the
proposal puts the particles where the measurement says. It cannot move a parameter
further than its process noise allows, so a posterior far narrower than the prior's
particles still starves it (docs/estimators.md).

When the effective sample size falls below a share of N the cloud is resampled
(systematic resampling) and, because static-ish parameters would otherwise collapse onto a
few values, the parameters are moved by Liu and West's kernel: ``theta_i <- a theta_i +
(1 - a) theta_bar + sqrt(1 - a^2) chol(V) eps`` with ``theta_bar`` and ``V`` the cloud's
weighted mean and covariance, which keeps both. Measured before the step (bootstrap only),
the particles are weighted by ``h`` of the state the input acted on and then propagated.

What the planners see is the cloud's Gaussian fit (weighted mean and covariance, the
parameter means truncated and the covariance repaired like the UKF's). The filter keeps
its cloud between steps; a step handed a belief other than the one it returned last (the
episode's prior) starts a new cloud drawn from that belief. The tree's generative model
steps its beliefs (Gaussian fits) with the UKF.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dualctrl_sim.estimators.base import (
    AFTER,
    PF_PROPOSALS,
    CompiledFilter,
    FilterModel,
    FilterStep,
)
from dualctrl_sim.estimators.sigma_points import (
    cholesky_lower_into,
    factor_or_repair,
    finalise_belief,
)
from dualctrl_sim.estimators.ukf import ukf_step
from dualctrl_sim.model import N_HYPER, clip_parameters_into, h_compiled, step_compiled
from dualctrl_sim.noise import drift_into
from planners.base import GaussianBelief

N_RANDOM = 11 + 5  # standard normals per particle and step: process noise, Liu-West kernel
# The unscented proposal's point prior, and the variance added to every component of the
# transition density (a static parameter's is otherwise 0, and no draw would have density).
POINT_VARIANCE = 1e-12


@njit(cache=True, error_model="numpy")
def _log_likelihoods(
    particles: np.ndarray, u: np.ndarray, z: np.ndarray, r_diag: np.ndarray,
    channels: np.ndarray, predicted: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """Each particle's Gaussian log likelihood of ``z``; its predicted measurement into
    ``predicted``."""
    n_p = particles.shape[0]
    out = np.empty(n_p)
    for i in range(n_p):
        full = h_compiled(particles[i], u)
        s = 0.0
        for k in range(channels.shape[0]):
            v = full[channels[k]]
            predicted[i, k] = v
            d = z[k] - v
            s += d * d / r_diag[k]
        out[i] = -0.5 * s
    return out


@njit(cache=True, error_model="numpy")
def _propagate(
    particles: np.ndarray, u: np.ndarray, dt: float, std: np.ndarray, normals: np.ndarray,
    lower: np.ndarray, upper: np.ndarray, discretisation: int,
) -> None:  # fmt: skip
    """Every particle stepped by ``f`` with process noise, its parameters truncated."""
    for i in range(particles.shape[0]):
        nxt = step_compiled(particles[i], u, dt, discretisation)
        drift_into(nxt, std, normals[i, :11], lower, upper)
        particles[i] = nxt


@njit(cache=True, error_model="numpy")
def _propose(
    particles: np.ndarray, u: np.ndarray, z: np.ndarray, dt: float, q: np.ndarray,
    r: np.ndarray, wm: np.ndarray, wc: np.ndarray, gamma: float, lower: np.ndarray,
    upper: np.ndarray, discretisation: int, channels: np.ndarray, normals: np.ndarray,
    predicted: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """Every particle replaced by a draw from its unscented proposal; the log of each draw's
    transition density over its proposal density (normalisations included), and the
    measurement predicted at each particle's transition mean into ``predicted``."""
    n_p, n = particles.shape
    point = np.eye(n) * POINT_VARIANCE
    trans_var = np.empty(n)
    log_norm = 0.0
    for k in range(n):
        trans_var[k] = q[k, k] + POINT_VARIANCE
        log_norm -= 0.5 * math.log(trans_var[k])
    chol = np.empty((n, n))
    out = np.empty(n_p)
    for i in range(n_p):
        mean, cov, _, _ = ukf_step(particles[i], point, u, z, dt, q, r, wm, wc, gamma, lower,
                                   upper, discretisation, channels, AFTER, True)  # fmt: skip
        factor_or_repair(cov, chol)
        draw = mean.copy()
        log_q = 0.0
        for a in range(n):
            for b in range(a + 1):
                draw[a] += chol[a, b] * normals[i, b]
            log_q -= 0.5 * normals[i, a] * normals[i, a] + math.log(chol[a, a])
        clip_parameters_into(draw, lower, upper)
        moved = step_compiled(particles[i], u, dt, discretisation)
        full = h_compiled(moved, u)
        for k in range(channels.shape[0]):
            predicted[i, k] = full[channels[k]]
        log_p = log_norm
        for a in range(n):
            d = draw[a] - moved[a]
            log_p -= 0.5 * d * d / trans_var[a]
        particles[i] = draw
        out[i] = log_p - log_q
    return out


@njit(cache=True, error_model="numpy")
def _innovation_nis(
    predicted: np.ndarray, weights: np.ndarray, z: np.ndarray, r_diag: np.ndarray
) -> float:
    """``nu' S^-1 nu`` of the cloud's predicted measurement (weighted mean and covariance
    plus R): the Gaussian view of the particle filter's innovation."""
    nz = z.shape[0]
    mean = np.zeros(nz)
    for i in range(predicted.shape[0]):
        for k in range(nz):
            mean[k] += weights[i] * predicted[i, k]
    s_mat = np.zeros((nz, nz))
    for i in range(predicted.shape[0]):
        for a in range(nz):
            da = predicted[i, a] - mean[a]
            for b in range(a, nz):
                s_mat[a, b] += weights[i] * da * (predicted[i, b] - mean[b])
    for a in range(nz):
        s_mat[a, a] += r_diag[a]
        for b in range(a + 1, nz):
            s_mat[b, a] = s_mat[a, b]
    chol = np.empty((nz, nz))
    factor_or_repair(s_mat, chol)
    nis = 0.0
    y = np.empty(nz)
    for k in range(nz):
        s = z[k] - mean[k]
        for j in range(k):
            s -= chol[k, j] * y[j]
        y[k] = s / chol[k, k]
        nis += y[k] * y[k]
    return nis


@njit(cache=True, error_model="numpy")
def _weighted_moments(particles: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cloud's weighted mean and covariance."""
    n_p, n = particles.shape
    mean = np.zeros(n)
    for i in range(n_p):
        for k in range(n):
            mean[k] += weights[i] * particles[i, k]
    cov = np.zeros((n, n))
    for i in range(n_p):
        for a in range(n):
            da = particles[i, a] - mean[a]
            for b in range(a, n):
                cov[a, b] += weights[i] * da * (particles[i, b] - mean[b])
    for a in range(n):
        for b in range(a + 1, n):
            cov[b, a] = cov[a, b]
    return mean, cov


@njit(cache=True, error_model="numpy")
def _resample_liu_west(
    particles: np.ndarray, weights: np.ndarray, offset: float, normals: np.ndarray,
    shrinkage: float, lower: np.ndarray, upper: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """Systematic resampling (``offset`` uniform in [0, 1)), then Liu-West's kernel on the
    parameters; the new cloud (equal weights)."""
    n_p = particles.shape[0]
    mean, cov = _weighted_moments(particles, weights)
    par_cov = cov[6:, 6:].copy()
    chol = np.empty((5, 5))
    if not cholesky_lower_into(par_cov, chol):
        factor_or_repair(par_cov, chol)
    out = np.empty_like(particles)
    spread = math.sqrt(1.0 - shrinkage * shrinkage)
    cumulative = 0.0
    j = 0
    for i in range(n_p):
        target = (i + offset) / n_p
        while j < n_p - 1 and cumulative + weights[j] < target:
            cumulative += weights[j]
            j += 1
        out[i] = particles[j]
        for a in range(5):
            jitter = 0.0
            for b in range(a + 1):
                jitter += chol[a, b] * normals[i, 11 + b]
            out[i, 6 + a] = (
                shrinkage * particles[j, 6 + a] + (1.0 - shrinkage) * mean[6 + a] + spread * jitter
            )
        clip_parameters_into(out[i], lower, upper)
    return out


@njit(cache=True, error_model="numpy")
def _weigh(
    particles: np.ndarray, logw: np.ndarray, normals: np.ndarray, offset: float,
    shrinkage: float, threshold: float, lower: np.ndarray, upper: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:  # fmt: skip
    """The cloud's normalised weights from their logs, its Gaussian fit and effective sample
    size before any resampling, and the cloud and weights after resampling where the ESS
    fell below ``threshold`` times N."""
    n_p = particles.shape[0]
    weights = np.exp(logw - logw.max())
    weights /= weights.sum()
    ess = 1.0 / np.sum(weights * weights)
    fit_mean, fit_cov = _weighted_moments(particles, weights)
    if ess < threshold * n_p:
        particles = _resample_liu_west(particles, weights, offset, normals, shrinkage, lower, upper)
        weights = np.full(n_p, 1.0 / n_p)
    return particles, weights, fit_mean, fit_cov, ess


@njit(cache=True, error_model="numpy")
def upf_step(
    particles: np.ndarray, log_weights: np.ndarray, u: np.ndarray, z: np.ndarray, dt: float,
    q: np.ndarray, r: np.ndarray, r_diag: np.ndarray, wm: np.ndarray, wc: np.ndarray,
    gamma: float, lower: np.ndarray, upper: np.ndarray, discretisation: int,
    channels: np.ndarray, normals: np.ndarray, offset: float, shrinkage: float,
    threshold: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, float, float]:  # fmt: skip
    """``pf_step`` with the unscented proposal (measured after the step): the same
    results."""
    predicted = np.empty((particles.shape[0], z.shape[0]))
    log_ratio = _propose(particles, u, z, dt, q, r, wm, wc, gamma, lower, upper,
                         discretisation, channels, normals, predicted)  # fmt: skip
    nis = _innovation_nis(predicted, np.exp(log_weights), z, r_diag)
    log_lik = _log_likelihoods(particles, u, z, r_diag, channels, np.empty_like(predicted))
    particles, weights, fit_mean, fit_cov, ess = _weigh(
        particles, log_weights + log_lik + log_ratio, normals, offset, shrinkage, threshold,
        lower, upper,
    )  # fmt: skip
    repairs = finalise_belief(fit_mean, fit_cov, lower, upper)
    return particles, np.log(weights), fit_mean, fit_cov, repairs, ess, nis


@njit(cache=True, error_model="numpy")
def pf_step(
    particles: np.ndarray, log_weights: np.ndarray, u: np.ndarray, z: np.ndarray, dt: float,
    std: np.ndarray, r_diag: np.ndarray, lower: np.ndarray, upper: np.ndarray,
    discretisation: int, channels: np.ndarray, timing: int, normals: np.ndarray,
    offset: float, shrinkage: float, threshold: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, float, float]:  # fmt: skip
    """One particle-filter step on the cloud (``particles``, normalised ``log_weights``;
    ``particles`` is changed in place): the new cloud and log weights, its Gaussian fit
    (taken from the weighted cloud before any resampling, which only adds noise to it; the
    parameter means truncated and the covariance repaired like the UKF's) and the fit's
    repairs, the effective sample size before any resampling and the normalised innovation
    squared."""
    predicted = np.empty((particles.shape[0], z.shape[0]))
    if timing == AFTER:
        _propagate(particles, u, dt, std, normals, lower, upper, discretisation)
    log_lik = _log_likelihoods(particles, u, z, r_diag, channels, predicted)
    nis = _innovation_nis(predicted, np.exp(log_weights), z, r_diag)
    particles, weights, fit_mean, fit_cov, ess = _weigh(
        particles, log_weights + log_lik, normals, offset, shrinkage, threshold, lower, upper
    )
    if timing != AFTER:
        _propagate(particles, u, dt, std, normals, lower, upper, discretisation)
        fit_mean, fit_cov = _weighted_moments(particles, weights)
    repairs = finalise_belief(fit_mean, fit_cov, lower, upper)
    return particles, np.log(weights), fit_mean, fit_cov, repairs, ess, nis


class ParticleFilter(CompiledFilter):
    """A particle filter of ``particles`` particles over the hyperstate, as ``model`` says,
    regularised by Liu-West's ``shrinkage`` and resampled below ``threshold`` times N
    effective particles, its particles drawn by ``proposal`` (one of ``PF_PROPOSALS``; the
    unscented one measures after the step only). Its randomness comes from the generator
    given to ``start``."""

    def __init__(
        self, model: FilterModel, particles: int, shrinkage: float, threshold: float,
        proposal: str = "bootstrap",
    ) -> None:  # fmt: skip
        super().__init__(model)
        if proposal not in PF_PROPOSALS:
            raise ValueError(f"unknown proposal {proposal!r}; choose from {list(PF_PROPOSALS)}")
        if proposal == "unscented" and self.timing != AFTER:
            raise ValueError("the unscented proposal measures after the step only")
        self.proposal = proposal
        self.wm, self.wc, self.gamma = model.sigma_points.weights(N_HYPER)
        self.n_particles = int(particles)
        self.shrinkage = float(shrinkage)
        self.threshold = float(threshold)
        self.std = np.sqrt(np.diag(self.q))
        self.r_diag = np.diag(self.r).copy()
        self._rng = np.random.default_rng(0)
        self._cloud: tuple[np.ndarray, np.ndarray] | None = None
        self._last: GaussianBelief | None = None

    def start(self, belief: GaussianBelief, rng: np.random.Generator) -> None:
        """A new cloud drawn from ``belief``; ``rng`` drives this and every later step."""
        self._rng = rng
        self._draw(belief)

    def _draw(self, belief: GaussianBelief) -> None:
        cov = np.array(belief.cov, dtype=float)
        chol = np.empty_like(cov)
        factor_or_repair(cov, chol)
        normals = self._rng.standard_normal((self.n_particles, cov.shape[0]))
        particles = np.asarray(belief.mean, dtype=float) + normals @ chol.T
        for p in particles:
            clip_parameters_into(p, self.lower, self.upper)
        self._cloud = (particles, np.full(self.n_particles, -math.log(self.n_particles)))
        self._last = belief

    def step(self, belief: GaussianBelief, u: np.ndarray, z: np.ndarray) -> FilterStep:
        """Propagate and weight the cloud (redrawn from ``belief`` if it is not the one this
        filter returned last) and return its Gaussian fit, with the effective sample size."""
        if self._cloud is None or belief is not self._last:
            self._draw(belief)
        particles, log_weights = self._cloud
        normals = self._rng.standard_normal((self.n_particles, N_RANDOM))
        u, z = np.asarray(u, dtype=float), np.asarray(z, dtype=float)
        offset = float(self._rng.random())
        if self.proposal == "unscented":
            particles, log_weights, mean, cov, repairs, ess, nis = upf_step(
                particles, log_weights, u, z, self.dt, self.q, self.r, self.r_diag, self.wm,
                self.wc, self.gamma, self.lower, self.upper, self.discretisation_flag,
                self.channels, normals, offset, self.shrinkage, self.threshold,
            )  # fmt: skip
        else:
            particles, log_weights, mean, cov, repairs, ess, nis = pf_step(
                particles, log_weights, u, z, self.dt, self.std, self.r_diag, self.lower,
                self.upper, self.discretisation_flag, self.channels, self.timing, normals,
                offset, self.shrinkage, self.threshold,
            )  # fmt: skip
        if not np.all(np.isfinite(particles)):
            raise FloatingPointError("the particle filter's cloud is no longer finite")
        self._cloud = (particles, log_weights)
        self._last = GaussianBelief(mean, cov)
        return FilterStep(self._last, repairs, nis, ess)
