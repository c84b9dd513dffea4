"""The compiled kernels the sigma-point filters share: small dense linear algebra (hand
loops beat LAPACK's call overhead at 11x11 and 9x9), the covariance's repair, the belief's
truncation, the sigma points and their images under ``f`` and ``h``, their spread and the
Kalman update.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dualctrl_sim.estimators.base import PD_REPAIR_ABSOLUTE_FLOOR, PD_REPAIR_RELATIVE_FLOOR
from dualctrl_sim.model import (
    AUTHORS,
    EULER,
    N_OBS,
    ZOH,
    clip_parameters_into,
    f_authors_trig_into,
    f_trig_into,
    f_zoh_trig_into,
    h_trig_into,
)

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
