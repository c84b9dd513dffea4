"""The extended Kalman filter over the hyperstate: the paper's model linearised at the
estimate by its analytic Jacobians (``dualctrl_sim.estimators.jacobians``; the Euler step only).

It keeps the UKF's conventions: ``f`` and ``h`` are evaluated with the parameters truncated
to their bounds, the update's covariance is ``P - K S K^T``, and the result goes through the
same truncation of the parameter means and repair of the covariance
(``sigma_points.finalise_belief``). Measured after the step it predicts and then updates; measured
before, it updates the prior with ``h`` at the prior's mean and then predicts.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dualctrl_sim.estimators.base import AFTER, CompiledFilter, FilterModel, FilterStep
from dualctrl_sim.estimators.jacobians import f_jacobian, h_jacobian
from dualctrl_sim.estimators.sigma_points import finalise_belief, kalman_gain_update, matmul
from dualctrl_sim.model import EULER, N_HYPER, clip_parameters_into, h_compiled, step_compiled
from planners.base import GaussianBelief


@njit(cache=True, error_model="numpy")
def _sandwich(a: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``A P A^T`` for symmetric ``P``, and ``A P`` (the Jacobians are sparse: ``matmul``
    skips their zeros)."""
    ap = matmul(a, p)
    out = np.empty((a.shape[0], a.shape[0]))
    for i in range(a.shape[0]):
        for j in range(i, a.shape[0]):
            s = 0.0
            for k in range(a.shape[1]):
                if a[j, k] != 0.0:
                    s += ap[i, k] * a[j, k]
            out[i, j] = s
            out[j, i] = s
    return out, ap


@njit(cache=True, error_model="numpy")
def _predict(
    mean: np.ndarray, cov: np.ndarray, u: np.ndarray, dt: float, q: np.ndarray,
    lower: np.ndarray, upper: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """``f`` at the (truncated) mean and ``F P F^T + Q``."""
    x = mean.copy()
    clip_parameters_into(x, lower, upper)
    jac = f_jacobian(x, u, dt)
    return step_compiled(x, u, dt, EULER), _sandwich(jac, cov)[0] + q


@njit(cache=True, error_model="numpy")
def _update(
    mean: np.ndarray, cov: np.ndarray, u: np.ndarray, z: np.ndarray, r: np.ndarray,
    lower: np.ndarray, upper: np.ndarray, channels: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, int, float]:  # fmt: skip
    """The Kalman update of ``N(mean, cov)`` by the measured ``channels`` of ``h``
    linearised at the (truncated) mean."""
    x = mean.copy()
    clip_parameters_into(x, lower, upper)
    full_jac = h_jacobian(x, u)
    full = h_compiled(x, u)
    nz = channels.shape[0]
    jac = np.empty((nz, N_HYPER))
    innov = np.empty(nz)
    for k in range(nz):
        jac[k] = full_jac[channels[k]]
        innov[k] = z[k] - full[channels[k]]
    s_mat, hp = _sandwich(jac, cov)
    s_mat += r
    p_xz = hp.T.copy()  # P H^T = (H P)^T, P symmetric
    return kalman_gain_update(mean, cov, p_xz, s_mat, innov)


@njit(cache=True, error_model="numpy")
def ekf_step(
    mean: np.ndarray, cov: np.ndarray, u: np.ndarray, z: np.ndarray, dt: float,
    q: np.ndarray, r: np.ndarray, lower: np.ndarray, upper: np.ndarray,
    channels: np.ndarray, timing: int,
) -> tuple[np.ndarray, np.ndarray, int, float]:  # fmt: skip
    """One EKF step on the Euler model, ``z`` the measured ``channels`` of ``h`` taken as
    ``timing`` says: the new mean, covariance, repairs and normalised innovation squared."""
    if timing == AFTER:
        x_pred, p_pred = _predict(mean, cov, u, dt, q, lower, upper)
        out_mean, out_cov, repairs, nis = _update(x_pred, p_pred, u, z, r, lower, upper, channels)
    else:
        post_mean, post_cov, repairs, nis = _update(mean, cov, u, z, r, lower, upper, channels)
        out_mean, out_cov = _predict(post_mean, post_cov, u, dt, q, lower, upper)
    repairs += finalise_belief(out_mean, out_cov, lower, upper)
    return out_mean, out_cov, repairs, nis


class EKF(CompiledFilter):
    """The EKF over the hyperstate for the paper's Euler model, as ``model`` says."""

    def __init__(self, model: FilterModel) -> None:
        if model.discretisation != "euler":
            raise ValueError("the EKF has the Jacobians of the Euler step only")
        super().__init__(model)

    def step(self, belief: GaussianBelief, u: np.ndarray, z: np.ndarray) -> FilterStep:
        """Predict with input ``u`` and update with the observation ``z`` it produced."""
        mean, cov, repairs, nis = ekf_step(
            belief.mean, belief.cov, np.asarray(u, dtype=float), np.asarray(z, dtype=float),
            self.dt, self.q, self.r, self.lower, self.upper, self.channels, self.timing,
        )  # fmt: skip
        return FilterStep(GaussianBelief(mean, cov), repairs, nis)
