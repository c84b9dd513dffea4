"""Analytic Jacobians of the paper's model: the explicit-Euler step ``f`` and the 9-d
measurement ``h`` with respect to the hyperstate, for the EKF (and tested against finite
differences of ``model.f_reference`` and ``model.h_reference``).

Both follow from the world-frame offset ``r = R(theta) r_b`` (so ``dr/dtheta = (-r_y, r_x)``),
the accelerations ``a = (F - mu_v v) / m`` and ``alpha = (T + r x F) / J``, and the chain rule;
the parameters do not move in ``f`` (their drift is noise).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dualctrl_sim.model import N_HYPER, N_OBS


@njit(cache=True, error_model="numpy")
def _partials(xi: np.ndarray, u: np.ndarray):
    """The offset, the accelerations and the partial derivatives of ``alpha`` that both
    Jacobians share."""
    c, s = math.cos(xi[2]), math.sin(xi[2])
    rx = c * xi[9] - s * xi[10]
    ry = s * xi[9] + c * xi[10]
    m, mu, inertia = xi[6], xi[7], xi[8]
    ax = (u[0] - mu * xi[3]) / m
    ay = (u[1] - mu * xi[4]) / m
    alpha = (u[2] + rx * u[1] - ry * u[0]) / inertia
    dal_th = (-ry * u[1] - rx * u[0]) / inertia
    dal_rbx = (c * u[1] - s * u[0]) / inertia
    dal_rby = (-s * u[1] - c * u[0]) / inertia
    dal_j = -alpha / inertia
    return c, s, rx, ry, ax, ay, alpha, dal_th, dal_rbx, dal_rby, dal_j


@njit(cache=True, error_model="numpy")
def f_jacobian(xi: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """``df/dxi`` of the Euler step at ``xi`` (11 x 11)."""
    _, _, _, _, ax, ay, _, dal_th, dal_rbx, dal_rby, dal_j = _partials(xi, u)
    m, mu = xi[6], xi[7]
    jac = np.eye(N_HYPER)
    jac[0, 3] = dt
    jac[1, 4] = dt
    jac[2, 5] = dt
    jac[3, 3] += -dt * mu / m
    jac[3, 6] = -dt * ax / m
    jac[3, 7] = -dt * xi[3] / m
    jac[4, 4] += -dt * mu / m
    jac[4, 6] = -dt * ay / m
    jac[4, 7] = -dt * xi[4] / m
    jac[5, 2] = dt * dal_th
    jac[5, 8] = dt * dal_j
    jac[5, 9] = dt * dal_rbx
    jac[5, 10] = dt * dal_rby
    return jac


@njit(cache=True, error_model="numpy")
def h_jacobian(xi: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``dh/dxi`` of all 16 channels of the measurement at ``xi`` (16 x 11)."""
    c, s, rx, ry, ax, ay, alpha, dal_th, dal_rbx, dal_rby, dal_j = _partials(xi, u)
    m, mu, w = xi[6], xi[7], xi[5]
    w2 = w * w
    jac = np.zeros((N_OBS, N_HYPER))
    # Contact point position: p + r.
    jac[0, 0] = 1.0
    jac[0, 2] = -ry
    jac[0, 9] = c
    jac[0, 10] = -s
    jac[1, 1] = 1.0
    jac[1, 2] = rx
    jac[1, 9] = s
    jac[1, 10] = c
    jac[2, 2] = 1.0
    # Its velocity: v + omega x r.
    jac[3, 3] = 1.0
    jac[3, 5] = -ry
    jac[3, 2] = -w * rx
    jac[3, 9] = -w * s
    jac[3, 10] = -w * c
    jac[4, 4] = 1.0
    jac[4, 5] = rx
    jac[4, 2] = -w * ry
    jac[4, 9] = w * c
    jac[4, 10] = -w * s
    jac[5, 5] = 1.0
    # Its acceleration: a + alpha x r + omega x (omega x r).
    jac[6, 3] = -mu / m
    jac[6, 6] = -ax / m
    jac[6, 7] = -xi[3] / m
    jac[6, 8] = -ry * dal_j
    jac[6, 5] = -2.0 * w * rx
    jac[6, 2] = -ry * dal_th - alpha * rx + w2 * ry
    jac[6, 9] = -ry * dal_rbx - alpha * s - w2 * c
    jac[6, 10] = -ry * dal_rby - alpha * c + w2 * s
    jac[7, 4] = -mu / m
    jac[7, 6] = -ay / m
    jac[7, 7] = -xi[4] / m
    jac[7, 8] = rx * dal_j
    jac[7, 5] = -2.0 * w * ry
    jac[7, 2] = rx * dal_th - alpha * ry - w2 * rx
    jac[7, 9] = rx * dal_rbx + alpha * c - w2 * s
    jac[7, 10] = rx * dal_rby - alpha * s - w2 * c
    jac[8, 2] = dal_th
    jac[8, 8] = dal_j
    jac[8, 9] = dal_rbx
    jac[8, 10] = dal_rby
    # The authors' code's: the centre of mass's accelerations, and alpha - mu_v omega / m.
    for row, v, a in ((9, 3, ax), (10, 4, ay)):
        jac[row, v] = -mu / m
        jac[row, 6] = -a / m
        jac[row, 7] = -xi[v] / m
    jac[11, :] = jac[8, :]
    jac[11, 5] = -mu / m
    jac[11, 6] = mu * w / (m * m)
    jac[11, 7] = -w / m
    # The centre of mass's position and velocity.
    for row, column in ((12, 0), (13, 1), (14, 3), (15, 4)):
        jac[row, column] = 1.0
    return jac
