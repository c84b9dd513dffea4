"""The paper's planar-manipulation model over the 11-d hyperstate.

Hyperstate ``xi = [px, py, ptheta, vx, vy, omega, m, mu_v, J, rbx, rby]`` (world frame for
pose and velocity; the contact offset ``(rbx, rby)`` is in the box's body frame), input
``u = [Fx, Fy, T]`` (world-frame force applied at the contact point, plus a torque).

Sign convention of the offset, kept everywhere (the MuJoCo truth is held to it): ``r_b`` is
the vector *from the box's centre of mass to the contact point*, expressed in the body frame.
Its world-frame image is ``r = R(ptheta) r_b`` and the applied force makes the torque
``r x F = r_x F_y - r_y F_x`` about the centre of mass, so the net torque is ``T + r x F``.

Continuous-time physics (paper, force and torque equations; viscous friction acts on the
centre of mass only): ``m a = F - mu_v v`` and ``J alpha = T + r x F``. The discrete step is
the paper's explicit Euler step: ``p' = p + v dt``, ``v' = v + a dt`` (same for the angle).

Every function exists twice: a plain-Python reference (``*_reference``) that reads like the
equations, and a numba-compiled version used on the hot paths; the tests hold them equal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

# Hyperstate indices.
PX, PY, TH, VX, VY, OM, M, MU, J, RBX, RBY = range(11)
N_HYPER = 11
N_STATE = 6
N_PARAM = 5
N_OBS = 9
N_INPUT = 3

HYPERSTATE_NAMES = ("px", "py", "ptheta", "vx", "vy", "omega", "m", "mu_v", "J", "rbx", "rby")
PARAM_NAMES = HYPERSTATE_NAMES[N_STATE:]
OBS_NAMES = ("cx", "cy", "ptheta", "cvx", "cvy", "omega", "cax", "cay", "alpha")

# Reward weights (positive numbers; the reward is minus the weighted L1 norm).
REWARD_PRESETS: dict[str, tuple[float, float, float]] = {
    # (position incl. angle, velocity incl. angular velocity, input)
    "code": (50.0, 0.3, 2.5),  # the authors' code (Setup.jl): the default, see docs/FIDELITY.md
    "paper": (2.5, 50.0, 0.3),  # as printed in the paper
}


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the negative weighted L1 reward on position, velocity and input."""

    position: float = REWARD_PRESETS["code"][0]
    velocity: float = REWARD_PRESETS["code"][1]
    input: float = REWARD_PRESETS["code"][2]

    @classmethod
    def preset(cls, name: str) -> RewardWeights:
        """The named weight set (``code`` or ``paper``)."""
        if name not in REWARD_PRESETS:
            raise ValueError(
                f"unknown reward preset {name!r}; choose from {sorted(REWARD_PRESETS)}"
            )
        return cls(*REWARD_PRESETS[name])

    def state_vector(self) -> np.ndarray:
        """Per-component weights on the 6 physical states ``[p, p, theta, v, v, omega]``."""
        return np.array([self.position] * 3 + [self.velocity] * 3)

    def input_vector(self) -> np.ndarray:
        """Per-component weights on the 3 inputs."""
        return np.full(N_INPUT, self.input)


# ----------------------------------------------------------------------------------------
# Plain-Python reference (reads like the paper's equations; used by tests and as the spec).
# ----------------------------------------------------------------------------------------


def accelerations_reference(xi: np.ndarray, u: np.ndarray) -> tuple[float, float, float]:
    """Centre-of-mass accelerations ``(ax, ay, alpha)`` from the force and torque equations."""
    c, s = math.cos(xi[TH]), math.sin(xi[TH])
    rx = c * xi[RBX] - s * xi[RBY]
    ry = s * xi[RBX] + c * xi[RBY]
    ax = (u[0] - xi[MU] * xi[VX]) / xi[M]
    ay = (u[1] - xi[MU] * xi[VY]) / xi[M]
    alpha = (u[2] + rx * u[1] - ry * u[0]) / xi[J]
    return ax, ay, alpha


def f_reference(xi: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """One explicit-Euler step of the hyperstate (parameters unchanged; drift is noise)."""
    ax, ay, alpha = accelerations_reference(xi, u)
    out = np.array(xi, dtype=float)
    out[PX] = xi[PX] + dt * xi[VX]
    out[PY] = xi[PY] + dt * xi[VY]
    out[TH] = xi[TH] + dt * xi[OM]
    out[VX] = xi[VX] + dt * ax
    out[VY] = xi[VY] + dt * ay
    out[OM] = xi[OM] + dt * alpha
    return out


def h_reference(xi: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The paper's 9-d measurement: contact-point position, velocity and acceleration,
    with the angle, angular velocity and angular acceleration."""
    ax, ay, alpha = accelerations_reference(xi, u)
    c, s = math.cos(xi[TH]), math.sin(xi[TH])
    rx = c * xi[RBX] - s * xi[RBY]
    ry = s * xi[RBX] + c * xi[RBY]
    w = xi[OM]
    return np.array(
        [
            xi[PX] + rx,
            xi[PY] + ry,
            xi[TH],
            xi[VX] - w * ry,  # v + omega x r
            xi[VY] + w * rx,
            w,
            ax - alpha * ry - w * w * rx,  # a + alpha x r + omega x (omega x r)
            ay + alpha * rx - w * w * ry,
            alpha,
        ]
    )


def reward_reference(xi: np.ndarray, u: np.ndarray, weights: RewardWeights) -> float:
    """Minus the weighted L1 norm of the physical state and the input."""
    return -float(
        weights.state_vector() @ np.abs(xi[:N_STATE]) + weights.input_vector() @ np.abs(u)
    )


# ----------------------------------------------------------------------------------------
# Compiled versions (hot paths: UKF sigma points, truths, tree search).
# ----------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def _kinematics(
    xi: np.ndarray, u: np.ndarray, c: float, s: float
) -> tuple[float, float, float, float, float]:
    """World-frame offset ``(rx, ry)`` and centre-of-mass accelerations ``(ax, ay, alpha)``."""
    rx = c * xi[9] - s * xi[10]
    ry = s * xi[9] + c * xi[10]
    inv_m = 1.0 / xi[6]
    ax = (u[0] - xi[7] * xi[3]) * inv_m
    ay = (u[1] - xi[7] * xi[4]) * inv_m
    alpha = (u[2] + rx * u[1] - ry * u[0]) / xi[8]
    return rx, ry, ax, ay, alpha


@njit(cache=True, error_model="numpy")
def f_trig_into(
    xi: np.ndarray, u: np.ndarray, dt: float, c: float, s: float, out: np.ndarray
) -> None:
    """Compiled ``f_reference`` with ``cos``/``sin`` of the angle given (sigma points share
    most angles, so the UKF computes them once); writes into ``out`` (not aliasing ``xi``)."""
    _, _, ax, ay, alpha = _kinematics(xi, u, c, s)
    out[0] = xi[0] + dt * xi[3]
    out[1] = xi[1] + dt * xi[4]
    out[2] = xi[2] + dt * xi[5]
    out[3] = xi[3] + dt * ax
    out[4] = xi[4] + dt * ay
    out[5] = xi[5] + dt * alpha
    for i in range(6, 11):
        out[i] = xi[i]


@njit(cache=True, error_model="numpy")
def h_trig_into(xi: np.ndarray, u: np.ndarray, c: float, s: float, out: np.ndarray) -> None:
    """Compiled ``h_reference`` with ``cos``/``sin`` of the angle given; writes into ``out``."""
    rx, ry, ax, ay, alpha = _kinematics(xi, u, c, s)
    w = xi[5]
    out[0] = xi[0] + rx
    out[1] = xi[1] + ry
    out[2] = xi[2]
    out[3] = xi[3] - w * ry
    out[4] = xi[4] + w * rx
    out[5] = w
    out[6] = ax - alpha * ry - w * w * rx
    out[7] = ay + alpha * rx - w * w * ry
    out[8] = alpha


@njit(cache=True, error_model="numpy")
def f_into(xi: np.ndarray, u: np.ndarray, dt: float, out: np.ndarray) -> None:
    """Compiled ``f_reference`` writing into ``out`` (which may not alias ``xi``)."""
    f_trig_into(xi, u, dt, math.cos(xi[2]), math.sin(xi[2]), out)


@njit(cache=True, error_model="numpy")
def h_into(xi: np.ndarray, u: np.ndarray, out: np.ndarray) -> None:
    """Compiled ``h_reference`` writing into ``out``."""
    h_trig_into(xi, u, math.cos(xi[2]), math.sin(xi[2]), out)


@njit(cache=True, error_model="numpy")
def f_compiled(xi: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """Compiled ``f_reference`` returning a new array."""
    out = np.empty(11)
    f_into(xi, u, dt, out)
    return out


@njit(cache=True, error_model="numpy")
def h_compiled(xi: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Compiled ``h_reference`` returning a new array."""
    out = np.empty(9)
    h_into(xi, u, out)
    return out


@njit(cache=True, error_model="numpy")
def reward_compiled(
    xi: np.ndarray, u: np.ndarray, state_w: np.ndarray, input_w: np.ndarray
) -> float:
    """Compiled ``reward_reference`` with the weights as per-component vectors."""
    total = 0.0
    for i in range(6):
        total += state_w[i] * abs(xi[i])
    for i in range(3):
        total += input_w[i] * abs(u[i])
    return -total


@njit(cache=True, error_model="numpy")
def clip_parameters_into(xi: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
    """Truncate the 5 parameters of a hyperstate (in place) to ``[lower, upper]``."""
    for i in range(5):
        v = xi[6 + i]
        if v < lower[i]:
            v = lower[i]
        elif v > upper[i]:
            v = upper[i]
        xi[6 + i] = v


# ----------------------------------------------------------------------------------------
# Linearisation for MPC: x' = A(theta) x + B(theta, ptheta) u on the 6 physical states.
# ----------------------------------------------------------------------------------------


@njit(cache=True)
def linear_dynamics(xi_hat: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of the Euler step at the estimate ``xi_hat`` (parameters and angle frozen).

    ``f`` is exactly linear in the state and input once the parameters and the angle in the
    torque coupling are fixed, so this is the paper's A(theta) and B(theta, ptheta) (with the
    friction term the paper's printed A omits; see docs/FIDELITY.md).
    """
    m, mu, inertia = xi_hat[M], xi_hat[MU], xi_hat[J]
    c, s = math.cos(xi_hat[TH]), math.sin(xi_hat[TH])
    rx = c * xi_hat[RBX] - s * xi_hat[RBY]
    ry = s * xi_hat[RBX] + c * xi_hat[RBY]
    a = np.eye(N_STATE)
    a[0, 3] = a[1, 4] = a[2, 5] = dt
    a[3, 3] = a[4, 4] = 1.0 - dt * mu / m
    b = np.zeros((N_STATE, N_INPUT))
    b[3, 0] = b[4, 1] = dt / m
    b[5, 0] = -dt * ry / inertia
    b[5, 1] = dt * rx / inertia
    b[5, 2] = dt / inertia
    return a, b
