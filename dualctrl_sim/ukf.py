"""The unscented Kalman filter over the hyperstate, with two interchangeable backends.

``fast`` (default) is one allocation-light numba kernel for predict + update; ``filterpy``
runs ``filterpy.kalman.UnscentedKalmanFilter`` on the same model and is the reference the
fast path is tested against. Both use Merwe's scaled sigma points and filterpy's order of
operations (sigma points redrawn from the predicted mean and covariance before the
measurement update), and both

- evaluate ``f`` and ``h`` on each sigma point with its parameters truncated to their bounds
  (the model is only defined there),
- truncate the parameter means after the update (the paper's lower bound),
- symmetrise the covariance and repair it to the nearest symmetric positive definite matrix
  (eigenvalues floored) when its Cholesky factorisation fails; repairs are counted.

The last two steps are one compiled function shared by the backends.

The measurement's timing (``MEASUREMENT_TIMINGS``) is the filter model's: ``after`` (the
paper's Algorithm 1) observes the stepped state, ``h(xi_{t+1}, u_t)``, so the update redraws
sigma points from the prediction; ``before`` (the authors' ``Sim.jl``) observes the state the
input acted on, ``h(xi_t, u_t)``, so ``h`` is applied to the prior's sigma points and the
gain comes from their joint spread with ``f`` of the same points (the authors' ``UKF.jl``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from dualctrl_sim.model import (
    AUTHORS,
    EULER,
    N_HYPER,
    N_OBS,
    ZOH,
    clip_parameters_into,
    discretisation_flag,
    f_authors_trig_into,
    f_trig_into,
    f_zoh_trig_into,
    h_compiled,
    h_trig_into,
    step_compiled,
)
from planners.base import GaussianBelief

# Eigenvalue floor of a repaired covariance, relative to its largest eigenvalue.
PD_REPAIR_RELATIVE_FLOOR = 1e-10
PD_REPAIR_ABSOLUTE_FLOOR = 1e-12
# The paper's divergence criterion: an eigen-rotated error beyond this many sigmas.
DIVERGENCE_SIGMAS = 5.0
BACKENDS = ("fast", "filterpy")
# When the measurement is taken: of the state after the step (the paper) or before it (the
# authors' code); a name's index is the flag the kernels take.
MEASUREMENT_TIMINGS = ("after", "before")
AFTER, BEFORE = range(2)


def timing_flag(name: str) -> int:
    """The kernels' flag (``AFTER`` or ``BEFORE``) of a timing in ``MEASUREMENT_TIMINGS``."""
    if name not in MEASUREMENT_TIMINGS:
        raise ValueError(
            f"unknown measurement timing {name!r}; choose from {list(MEASUREMENT_TIMINGS)}"
        )
    return MEASUREMENT_TIMINGS.index(name)


@dataclass(frozen=True)
class UKFSettings:
    """Merwe scaled sigma point parameters (the authors' values: alpha 0.9, beta 2, kappa 0)."""

    alpha: float = 0.9
    beta: float = 2.0
    kappa: float = 0.0

    def weights(self, n: int) -> tuple[np.ndarray, np.ndarray, float]:
        """Mean weights, covariance weights and the sigma-point scale sqrt(n + lambda)."""
        lam = self.alpha**2 * (n + self.kappa) - n
        wm = np.full(2 * n + 1, 0.5 / (n + lam))
        wc = wm.copy()
        wm[0] = lam / (n + lam)
        wc[0] = lam / (n + lam) + (1.0 - self.alpha**2 + self.beta)
        return wm, wc, math.sqrt(n + lam)


@dataclass(frozen=True, eq=False)
class FilterModel:
    """What a filter of the hyperstate assumes, explicitly: the step ``dt`` and the model's
    ``discretisation`` (one of ``model.DISCRETISATIONS``), the additive process and
    measurement noise covariances (``meas_cov`` over the measured channels), the
    parameters' truncation bounds, the sigma points, which ``channels`` of ``h`` (indices
    into ``model.OBS_NAMES``) are measured and when (``measurement_timing``, one of
    ``MEASUREMENT_TIMINGS``), and whether ``f`` and ``h`` see the sigma points with their
    parameters truncated to the bounds (``truncate_sigma_points``). The episode's filter
    and the belief MDP's generative model are built from the same one."""

    dt: float
    process_cov: np.ndarray
    meas_cov: np.ndarray
    param_lower: np.ndarray
    param_upper: np.ndarray
    sigma_points: UKFSettings = UKFSettings()
    discretisation: str = "euler"
    channels: tuple[int, ...] = tuple(range(9))
    measurement_timing: str = "after"
    truncate_sigma_points: bool = True


class FilterStep(NamedTuple):
    """One filter step's result: the new belief, the covariance repairs it needed, the
    normalised innovation squared of its measurement (``nu' S^-1 nu``; NaN where the filter
    has no Gaussian innovation) and, for a particle filter, the effective sample size
    before resampling (NaN otherwise)."""

    belief: GaussianBelief
    repairs: int
    nis: float = math.nan
    ess: float = math.nan


# ----------------------------------------------------------------------------------------
# Compiled linear-algebra helpers (11x11 and 9x9: hand loops beat LAPACK call overhead).
# ----------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def cholesky_lower_into(a: np.ndarray, out: np.ndarray) -> bool:
    """Lower Cholesky factor of ``a`` into ``out``; False when ``a`` is not positive definite."""
    n = a.shape[0]
    for j in range(n):
        d = a[j, j]
        for k in range(j):
            d -= out[j, k] * out[j, k]
        if not d > 0.0:  # also catches NaN
            return False
        d = math.sqrt(d)
        out[j, j] = d
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= out[i, k] * out[j, k]
            out[i, j] = s / d
        for i in range(j):
            out[i, j] = 0.0
    return True


@njit(cache=True, error_model="numpy")
def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` by hand loops (for these sizes faster than numba's BLAS call)."""
    out = np.zeros((a.shape[0], b.shape[1]))
    for i in range(a.shape[0]):
        for k in range(a.shape[1]):
            v = a[i, k]
            if v != 0.0:
                for j in range(b.shape[1]):
                    out[i, j] += v * b[k, j]
    return out


@njit(cache=True, error_model="numpy")
def matmul_transposed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b.T`` by hand loops."""
    out = np.empty((a.shape[0], b.shape[0]))
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            s = 0.0
            for k in range(a.shape[1]):
                s += a[i, k] * b[j, k]
            out[i, j] = s
    return out


@njit(cache=True)
def repair_to_spd(a: np.ndarray) -> None:
    """Replace symmetric ``a`` (in place) by the nearest SPD matrix with floored eigenvalues."""
    n = a.shape[0]
    for i in range(n):
        for j in range(n):
            if not np.isfinite(a[i, j]):
                a[i, j] = 0.0
    w, v = np.linalg.eigh(0.5 * (a + a.T))
    top = max(w.max(), 0.0)
    floor = max(PD_REPAIR_RELATIVE_FLOOR * top, PD_REPAIR_ABSOLUTE_FLOOR)
    for k in range(n):
        if w[k] < floor:
            w[k] = floor
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += v[i, k] * w[k] * v[j, k]
            a[i, j] = s
    for i in range(n):
        for j in range(i + 1, n):
            s = 0.5 * (a[i, j] + a[j, i])
            a[i, j] = s
            a[j, i] = s


@njit(cache=True, error_model="numpy")
def factor_or_repair(cov: np.ndarray, chol: np.ndarray) -> int:
    """Cholesky-factor ``cov`` into ``chol``, repairing ``cov`` first if needed; the repair
    count (0 or 1)."""
    if cholesky_lower_into(cov, chol):
        return 0
    repair_to_spd(cov)
    if not cholesky_lower_into(cov, chol):  # floored eigenvalues can still round below zero
        for i in range(cov.shape[0]):
            cov[i, i] += PD_REPAIR_ABSOLUTE_FLOOR * 10.0
        cholesky_lower_into(cov, chol)
    return 1


@njit(cache=True, error_model="numpy")
def finalise_belief(mean: np.ndarray, cov: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> int:
    """Truncate the parameter means, symmetrise and, if needed, repair ``cov`` (in place);
    returns the number of repairs (0 or 1)."""
    clip_parameters_into(mean, lower, upper)
    symmetrise_into(cov)
    chol = np.empty(cov.shape)
    return factor_or_repair(cov, chol)


@njit(cache=True, error_model="numpy")
def symmetrise_into(a: np.ndarray) -> None:
    """Replace square ``a`` (in place) by ``(a + a^T) / 2``."""
    n = a.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            s = 0.5 * (a[i, j] + a[j, i])
            a[i, j] = s
            a[j, i] = s


@njit(cache=True, error_model="numpy")
def sigma_points_into(mean: np.ndarray, chol: np.ndarray, gamma: float, sigmas: np.ndarray) -> None:
    """Merwe's ``2n + 1`` sigma points ``mean``, ``mean +- gamma L e_i`` (``L = chol``)
    into the rows of ``sigmas``."""
    n = mean.shape[0]
    for k in range(n):
        sigmas[0, k] = mean[k]
    for i in range(n):
        for k in range(n):
            d = gamma * chol[k, i]
            sigmas[1 + i, k] = mean[k] + d
            sigmas[1 + n + i, k] = mean[k] - d


@njit(cache=True, error_model="numpy")
def weighted_mean(points: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``sum_i w_i points_i`` over the rows of ``points``."""
    out = np.zeros(points.shape[1])
    for i in range(points.shape[0]):
        for k in range(points.shape[1]):
            out[k] += w[i] * points[i, k]
    return out


@njit(cache=True, error_model="numpy")
def deviations_into(
    points: np.ndarray, centre: np.ndarray, w: np.ndarray, dev: np.ndarray, wdev: np.ndarray
) -> None:
    """Deviations from ``centre``, stored transposed (component-major) for fast reductions."""
    for i in range(points.shape[0]):
        for k in range(points.shape[1]):
            d = points[i, k] - centre[k]
            dev[k, i] = d
            wdev[k, i] = w[i] * d


@njit(cache=True, error_model="numpy")
def weighted_outer_into(
    wdev_a: np.ndarray, dev_b: np.ndarray, out: np.ndarray, symmetric: bool
) -> None:
    """``out[a, b] = sum_i wdev_a[a, i] dev_b[b, i]`` (a weighted covariance); when the
    result is known to be symmetric only one triangle is computed and mirrored."""
    for a in range(wdev_a.shape[0]):
        for b in range(a if symmetric else 0, dev_b.shape[0]):
            s = 0.0
            for i in range(wdev_a.shape[1]):
                s += wdev_a[a, i] * dev_b[b, i]
            out[a, b] = s
            if symmetric:
                out[b, a] = s


@njit(cache=True, error_model="numpy")
def map_sigma_points(
    sig: np.ndarray,
    u: np.ndarray,
    dt: float,
    lower: np.ndarray,
    upper: np.ndarray,
    observe: bool,
    discretisation: int,
    channels: np.ndarray,
    out: np.ndarray,
    truncate: bool = True,
) -> None:
    """``f`` (stepped by ``discretisation``; or, when ``observe``, the measured ``channels``
    of ``h``) on every sigma point, with its parameters truncated to their bounds when
    ``truncate``: the model is only defined there (a sigma point of the paper's prior
    variance 0.5 reaches negative masses); the authors' code did not truncate them. Only a
    few sigma points move the angle, so the central point's trigonometry is reused for the
    others. Callers pass ``observe`` and ``discretisation`` as constants: numba compiles a
    specialisation for each, with the branches folded away."""
    copy = np.empty(sig.shape[1])
    full = np.empty(N_OBS)
    th0 = sig[0, 2]
    c0, s0 = math.cos(th0), math.sin(th0)
    for i in range(sig.shape[0]):
        point = sig[i]
        inside = True
        for k in range(5):
            inside &= lower[k] <= point[6 + k] <= upper[k]
        if truncate and not inside:
            copy[:] = point
            clip_parameters_into(copy, lower, upper)
            point = copy
        th = point[2]
        c, s = (c0, s0) if th == th0 else (math.cos(th), math.sin(th))
        if observe:
            h_trig_into(point, u, c, s, full)
            for j in range(channels.shape[0]):
                out[i, j] = full[channels[j]]
        elif discretisation == ZOH:
            f_zoh_trig_into(point, u, dt, c, s, out[i])
        elif discretisation == AUTHORS:
            f_authors_trig_into(point, u, dt, c, s, out[i])
        else:
            f_trig_into(point, u, dt, c, s, out[i])


@njit(cache=True, error_model="numpy")
def predict_sigma_points(
    mean: np.ndarray, cov: np.ndarray, u: np.ndarray, dt: float, q: np.ndarray,
    wm: np.ndarray, wc: np.ndarray, gamma: float, lower: np.ndarray, upper: np.ndarray,
    discretisation: int, truncate: bool = True,
) -> tuple[np.ndarray, np.ndarray, int, np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """The UKF's prediction: sigma points of the prior propagated through ``f`` (the
    discretisation as a constant, so the Euler path compiles as it would without the
    choice). The predicted mean, covariance (with ``Q``), the repairs the prior's
    factorisation needed, the prior's sigma points, and the propagated points' deviations
    from the predicted mean, plain and weighted (component-major)."""
    n = mean.shape[0]
    ns = 2 * n + 1
    repairs = 0
    chol = np.empty((n, n))
    sig = np.empty((ns, n))
    sig_f = np.empty((ns, n))
    if not cholesky_lower_into(cov, chol):
        repairs += factor_or_repair(cov.copy(), chol)
    sigma_points_into(mean, chol, gamma, sig)
    unused = np.empty(0, dtype=np.int64)  # the channels, which f does not need
    if discretisation == EULER:
        map_sigma_points(sig, u, dt, lower, upper, False, EULER, unused, sig_f, truncate)
    else:  # the other steps share one call: the Euler path stays as it compiles alone
        map_sigma_points(sig, u, dt, lower, upper, False, discretisation, unused, sig_f, truncate)
    x_pred, dev, wdev, p_pred = spread(sig_f, wm, wc, q)
    return x_pred, p_pred, repairs, sig, dev, wdev


@njit(cache=True, error_model="numpy")
def spread(
    points: np.ndarray, wm: np.ndarray, wc: np.ndarray, noise: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The weighted mean of mapped sigma ``points``, their deviations from it (plain and
    weighted, component-major) and their weighted covariance plus the additive ``noise``."""
    dim, ns = points.shape[1], points.shape[0]
    mean = weighted_mean(points, wm)
    dev = np.empty((dim, ns))
    wdev = np.empty((dim, ns))
    deviations_into(points, mean, wc, dev, wdev)
    cov = np.empty((dim, dim))
    weighted_outer_into(wdev, dev, cov, True)
    for a in range(dim):
        for b in range(dim):
            cov[a, b] += noise[a, b]
    return mean, dev, wdev, cov


@njit(cache=True, error_model="numpy")
def ukf_step(
    mean: np.ndarray,
    cov: np.ndarray,
    u: np.ndarray,
    z: np.ndarray,
    dt: float,
    q: np.ndarray,
    r: np.ndarray,
    wm: np.ndarray,
    wc: np.ndarray,
    gamma: float,
    lower: np.ndarray,
    upper: np.ndarray,
    discretisation: int,
    channels: np.ndarray,
    timing: int,
    truncate: bool = True,
) -> tuple[np.ndarray, np.ndarray, int, float]:
    """One UKF predict + update, the model stepped by ``discretisation`` (``EULER``,
    ``ZOH`` or ``AUTHORS``), ``z`` the measured ``channels`` of ``h`` (indices into its 12)
    taken as ``timing`` says (``AFTER`` or ``BEFORE`` the step), the sigma points' parameters
    truncated to their bounds for ``f`` and ``h`` when ``truncate``: the new mean,
    covariance, the number of repairs and the normalised innovation squared. The inputs are
    not modified (a non-PD ``cov`` is repaired on a copy)."""
    n = mean.shape[0]
    nz = z.shape[0]
    ns = 2 * n + 1
    x_pred, p_pred, repairs, sig, dev_x, wdev_x = predict_sigma_points(
        mean, cov, u, dt, q, wm, wc, gamma, lower, upper, discretisation, truncate
    )
    chol = np.empty((n, n))
    sig_h = np.empty((ns, nz))

    # Update. After the step: redraw sigma points from the prediction and pass them through
    # h. Before it: h of the prior's own sigma points, whose images under f are the
    # deviations above (the process noise is independent of the measurement).
    if timing == AFTER:
        repairs += factor_or_repair(p_pred, chol)
        sigma_points_into(x_pred, chol, gamma, sig)
    map_sigma_points(sig, u, dt, lower, upper, True, EULER, channels, sig_h, truncate)  # h
    z_pred, dev_z, _, s_mat = spread(sig_h, wm, wc, r)
    if timing == AFTER:
        deviations_into(sig, x_pred, wc, dev_x, wdev_x)
    p_xz = np.empty((n, nz))
    weighted_outer_into(wdev_x, dev_z, p_xz, False)
    innov = np.empty(nz)
    for k in range(nz):
        innov[k] = z[k] - z_pred[k]
    out_mean, out_cov, gain_repairs, nis = kalman_gain_update(x_pred, p_pred, p_xz, s_mat, innov)
    repairs += gain_repairs + finalise_belief(out_mean, out_cov, lower, upper)
    return out_mean, out_cov, repairs, nis


@njit(cache=True, error_model="numpy")
def kalman_gain_update(
    x_pred: np.ndarray, p_pred: np.ndarray, p_xz: np.ndarray, s_mat: np.ndarray, innov: np.ndarray
) -> tuple[np.ndarray, np.ndarray, int, float]:
    """The Kalman update from a prediction, its cross-covariance with the measurement, the
    innovation covariance ``S`` (repaired in place if not positive definite) and the
    innovation: the new mean and covariance ``P - K S K^T``, the repairs (0 or 1) and the
    normalised innovation squared ``nu' S^-1 nu``."""
    n = x_pred.shape[0]
    nz = innov.shape[0]
    # Gain K = Pxz S^-1 through the Cholesky factor of S (solve S K^T = Pxz^T).
    s_chol = np.empty((nz, nz))
    repairs = factor_or_repair(s_mat, s_chol)
    gain = np.empty((n, nz))
    y = np.empty(nz)
    for a in range(n):
        for k in range(nz):  # forward substitution: L y = Pxz[a]
            s = p_xz[a, k]
            for j in range(k):
                s -= s_chol[k, j] * y[j]
            y[k] = s / s_chol[k, k]
        for k in range(nz - 1, -1, -1):  # back substitution: L^T g = y
            s = y[k]
            for j in range(k + 1, nz):
                s -= s_chol[j, k] * gain[a, j]
            gain[a, k] = s / s_chol[k, k]
    nis = 0.0
    for k in range(nz):  # |L^-1 nu|^2
        s = innov[k]
        for j in range(k):
            s -= s_chol[k, j] * y[j]
        y[k] = s / s_chol[k, k]
        nis += y[k] * y[k]

    out_mean = np.empty(n)
    out_cov = np.empty((n, n))
    for a in range(n):
        s = x_pred[a]
        for k in range(nz):
            s += gain[a, k] * innov[k]
        out_mean[a] = s
    # P = P_pred - K S K^T = P_pred - K Pxz^T (since K S = Pxz).
    for a in range(n):
        for b in range(a, n):  # symmetric: one triangle, mirrored
            s = p_pred[a, b]
            for k in range(nz):
                s -= gain[a, k] * p_xz[b, k]
            out_cov[a, b] = s
            out_cov[b, a] = s
    return out_mean, out_cov, repairs, nis


@njit(cache=True)
def divergence_statistic(error: np.ndarray, cov: np.ndarray) -> float:
    """The paper's divergence statistic: the largest component of the estimation error
    rotated into the covariance's eigenbasis, in units of sqrt(eigenvalue); infinite when
    the error or the covariance is not finite (a filter that has blown up)."""
    if not (np.all(np.isfinite(error)) and np.all(np.isfinite(cov))):
        return math.inf
    w, v = np.linalg.eigh(cov)
    worst = 0.0
    for k in range(w.shape[0]):
        proj = 0.0
        for i in range(error.shape[0]):
            proj += v[i, k] * error[i]
        ratio = abs(proj) / math.sqrt(max(w[k], PD_REPAIR_ABSOLUTE_FLOOR))
        if ratio > worst:
            worst = ratio
    return worst


# ----------------------------------------------------------------------------------------
# The filter object.
# ----------------------------------------------------------------------------------------


class CompiledFilter:
    """What every compiled estimator of the hyperstate takes from its ``FilterModel``, as
    its kernels take it: the step, the noise covariances, the bounds, the measured channels,
    the flags of the discretisation and the measurement's timing, and whether sigma points
    are truncated. Its belief is all of its state, so ``start`` has nothing to do (a
    particle filter's does)."""

    def __init__(self, model: FilterModel) -> None:
        self.model = model
        self.discretisation = model.discretisation
        self.discretisation_flag = discretisation_flag(model.discretisation)
        self.timing = timing_flag(model.measurement_timing)
        self.dt = float(model.dt)
        self.q = np.array(model.process_cov, dtype=float)
        self.r = np.array(model.meas_cov, dtype=float)
        self.lower = np.array(model.param_lower, dtype=float)
        self.upper = np.array(model.param_upper, dtype=float)
        self.channels = np.array(model.channels, dtype=np.int64)
        self.truncate = bool(model.truncate_sigma_points)
        if self.r.shape != (self.channels.size, self.channels.size):
            raise ValueError(
                f"meas_cov has shape {self.r.shape}, expected {(self.channels.size,) * 2} "
                "for the measured channels"
            )

    def start(self, belief: GaussianBelief, rng: np.random.Generator) -> None:
        """Nothing to set up: the filter's belief is all of its state."""


class UKF(CompiledFilter):
    """UKF over the hyperstate for the paper's model with additive noise, as ``model`` says,
    run by ``backend`` (one of ``BACKENDS``)."""

    def __init__(self, model: FilterModel, backend: str = "fast") -> None:
        if backend not in BACKENDS:
            raise ValueError(f"unknown UKF backend {backend!r}; choose from {list(BACKENDS)}")
        super().__init__(model)
        self.settings = model.sigma_points
        self.backend = backend
        if backend == "filterpy" and self.timing != AFTER:
            raise ValueError(
                "the filterpy UKF measures after the step only (measurement_timing 'after')"
            )
        if backend == "filterpy" and not self.truncate:
            raise ValueError("the filterpy UKF truncates its sigma points' parameters always")
        self.wm, self.wc, self.gamma = self.settings.weights(N_HYPER)
        self._filterpy = _make_filterpy_filter(self) if backend == "filterpy" else None

    def step(self, belief: GaussianBelief, u: np.ndarray, z: np.ndarray) -> FilterStep:
        """Predict with input ``u`` and update with the observation ``z`` it produced."""
        if self._filterpy is None:
            mean, cov, repairs, nis = ukf_step(
                belief.mean, belief.cov, u, z, self.dt, self.q, self.r, self.wm, self.wc,
                self.gamma, self.lower, self.upper, self.discretisation_flag, self.channels,
                self.timing, self.truncate,
            )  # fmt: skip
            return FilterStep(GaussianBelief(mean, cov), repairs, nis)
        return self._filterpy_step(
            np.array(belief.mean, dtype=float), np.array(belief.cov, dtype=float), u, z
        )

    def _filterpy_step(
        self, mean: np.ndarray, cov: np.ndarray, u: np.ndarray, z: np.ndarray
    ) -> FilterStep:
        repairs = factor_or_repair(cov, np.empty_like(cov))
        kf = self._filterpy
        kf.x = mean.copy()
        kf.P = cov
        kf.predict(u=u)
        kf.update(z, u=u)
        out_mean = np.array(kf.x, dtype=float)
        out_cov = np.array(kf.P, dtype=float)
        repairs += finalise_belief(out_mean, out_cov, self.lower, self.upper)
        innov = np.asarray(kf.y, dtype=float)
        nis = float(innov @ np.linalg.solve(np.asarray(kf.S, dtype=float), innov))
        return FilterStep(GaussianBelief(out_mean, out_cov), repairs, nis)


def _make_filterpy_filter(ukf: UKF):
    """A filterpy UKF on the compiled model, configured like the fast path."""
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    points = MerweScaledSigmaPoints(
        N_HYPER, alpha=ukf.settings.alpha, beta=ukf.settings.beta, kappa=ukf.settings.kappa
    )
    kf = UnscentedKalmanFilter(
        dim_x=N_HYPER,
        dim_z=ukf.channels.size,
        dt=ukf.dt,
        hx=lambda x, u: h_compiled(_truncated(x, ukf), u)[ukf.channels],
        fx=lambda x, dt, u: step_compiled(_truncated(x, ukf), u, dt, ukf.discretisation_flag),
        points=points,
    )
    kf.Q = ukf.q.copy()
    kf.R = ukf.r.copy()
    return kf


def _truncated(x: np.ndarray, ukf: UKF) -> np.ndarray:
    """A copy of hyperstate ``x`` with its parameters truncated to the filter's bounds."""
    out = np.array(x, dtype=float)
    clip_parameters_into(out, ukf.lower, ukf.upper)
    return out
