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

import numpy as np
from numba import njit

from dualctrl_sim.estimators.base import AFTER, BACKENDS, CompiledFilter, FilterModel, FilterStep
from dualctrl_sim.estimators.sigma_points import (
    deviations_into,
    factor_or_repair,
    finalise_belief,
    kalman_gain_update,
    map_sigma_points,
    predict_sigma_points,
    sigma_points_into,
    spread,
    weighted_outer_into,
)
from dualctrl_sim.model import EULER, N_HYPER, clip_parameters_into, h_compiled, step_compiled
from planners.base import GaussianBelief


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
