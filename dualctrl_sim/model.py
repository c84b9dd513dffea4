"""The paper's planar-manipulation model over the 11-d hyperstate.

Hyperstate ``xi = [px, py, ptheta, vx, vy, omega, m, mu_v, J, rbx, rby]`` (world frame for
pose and velocity; the contact offset ``(rbx, rby)`` is in the box's body frame), input
``u = [Fx, Fy, T]`` (world-frame force applied at the contact point, plus a torque).

Sign convention of the offset, kept everywhere (the MuJoCo truth is held to it): ``r_b`` is
the vector *from the box's centre of mass to the contact point*, expressed in the body frame.
Its world-frame image is ``r = R(ptheta) r_b`` and the applied force makes the torque
``r x F = r_x F_y - r_y F_x`` about the centre of mass, so the net torque is ``T + r x F``.

Continuous-time physics (paper, force and torque equations; viscous friction acts on the
centre of mass only): ``m a = F - mu_v v`` and ``J alpha = T + r x F``. Two discrete steps of
these equations (``DISCRETISATIONS``; the scenario picks one):

- ``euler`` (default): the paper's explicit Euler step, ``p' = p + v dt``, ``v' = v + a dt``
  (same for the angle);
- ``zoh``: the step under an input held over ``dt``. The translation is exact; the torque
  coupling ``r(theta) x F`` is integrated along ``theta + omega t`` (the box turning at a
  constant rate) over each of ``ZOH_TURN_INTERVALS`` intervals, so what it still neglects is
  the angular acceleration's effect on the angle within an interval;
- ``authors``: the step of the authors' code (``SSM.jl`` ``f``), not a discretisation of
  these equations: friction slows the rotation too (by ``dt mu_v / m``), and the pose moves
  by ``(dt - (dt mu_v)^2 / m) v + dt^2 / 2 F / m`` (the angle likewise, over ``J``).

Every function exists twice: a plain-Python reference (``*_reference``) that reads like the
equations, and a numba-compiled version used on the hot paths; the tests hold them equal.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

# Hyperstate indices.
PX, PY, TH, VX, VY, OM, M, MU, J, RBX, RBY = range(11)
N_HYPER = 11
N_STATE = 6
N_PARAM = 5
N_OBS = 16  # the paper's 9 channels, the 3 the authors' measurement has instead, the centre's 4
N_INPUT = 3

HYPERSTATE_NAMES = ("px", "py", "ptheta", "vx", "vy", "omega", "m", "mu_v", "J", "rbx", "rby")
PARAM_NAMES = HYPERSTATE_NAMES[N_STATE:]
# h's channels: the paper's contact-point kinematics (the first 9), then the authors' code's
# three accelerations (``SSM.jl`` ``h``): the centre of mass's, without the offset's terms,
# and an angular acceleration slowed by friction as the authors' step slows the rotation;
# then the centre of mass's position and velocity (beyond the paper: sensors that see the
# box's centre, not the contact point, so that the pose says nothing of the offset).
OBS_NAMES = (
    "cx", "cy", "ptheta", "cvx", "cvy", "omega", "cax", "cay", "alpha", "ax", "ay", "alpha_f",
    "px", "py", "vx", "vy",
)  # fmt: skip
INPUT_NAMES = ("Fx", "Fy", "T")
# What each measurement model measures, by sensor set: channels of h (indices into
# OBS_NAMES). "contact" is the paper's: the contact point's position, velocity and
# acceleration with the angle and its rates; "authors" the authors' code's, which shares
# the first six and has the centre of mass's accelerations instead. In either, "full" is
# all nine, "no-accel" drops the accelerations and "pose" keeps the contact point's
# position and the angle. The "com" sets measure the centre of mass instead of the contact
# point: its position, velocity and acceleration, with the angle and its rates ("com"),
# without the accelerations ("com-no-accel"), or its position and the angle ("com-pose").
MEASUREMENTS = ("contact", "authors")
SENSOR_SETS: dict[str, tuple[int, ...]] = {
    "full": tuple(range(9)),
    "no-accel": tuple(range(6)),
    "pose": (0, 1, 2),
    "com": (12, 13, 2, 14, 15, 5, 9, 10, 8),
    "com-no-accel": (12, 13, 2, 14, 15, 5),
    "com-pose": (12, 13, 2),
}
_AUTHORS_ACCELERATIONS = {6: 9, 7: 10, 8: 11}


def measured_channels(sensors: str, measurement: str) -> tuple[int, ...]:
    """The channels of h that ``sensors`` measure under the ``measurement`` model."""
    channels = SENSOR_SETS[sensors]
    if measurement == "authors":
        return tuple(_AUTHORS_ACCELERATIONS.get(k, k) for k in channels)
    return channels


# Discretisations of the continuous physics; a name's index is the flag the kernels take.
DISCRETISATIONS = ("euler", "zoh", "authors")
EULER, ZOH, AUTHORS = range(3)
# The zoh step integrates the torque coupling along the turn at a constant rate over this
# many intervals of the step. Against a fine RK4, the error on omega's change over 300
# scenario-like cases (tests/test_discretisation.py) is, at the median / 95th percentile:
# 1 interval 0.59% / 8.1%, 2: 0.15% / 2.0%, 3: 0.07% / 0.85%, 4: 0.04% / 0.47%.
ZOH_TURN_INTERVALS = 4

# Reward weights (positive numbers; the reward is minus the weighted L1 norm).
REWARD_PRESETS: dict[str, tuple[float, float, float]] = {
    # (position incl. angle, velocity incl. angular velocity, input)
    "code": (50.0, 0.3, 2.5),  # the authors' code (Setup.jl): the default, see docs/FIDELITY.md
    "paper": (2.5, 50.0, 0.3),  # as printed in the paper
}


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the negative weighted L1 reward on position, velocity and input; the
    angle's and the angular velocity's are ``angle_factor`` times the position's and the
    velocity's (1: the paper's, one weight for both)."""

    position: float = REWARD_PRESETS["code"][0]
    velocity: float = REWARD_PRESETS["code"][1]
    input: float = REWARD_PRESETS["code"][2]
    angle_factor: float = 1.0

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
        position, velocity, factor = self.position, self.velocity, self.angle_factor
        return np.array([position, position, factor * position, velocity, velocity,
                         factor * velocity])  # fmt: skip

    def input_vector(self) -> np.ndarray:
        """Per-component weights on the 3 inputs."""
        return np.full(N_INPUT, self.input)


def explosive(params: np.ndarray, dt: float, discretisation: str) -> bool:
    """Whether true parameters (``[m, mu_v, J, rbx, rby]``, or rows of them: a world over
    its steps) make the model's step explosive anywhere: the explicit step's velocity factor
    ``1 - dt mu_v / m`` below -1, where velocities flip sign and grow (``euler`` and
    ``authors``; ``zoh``'s ``e^(-dt mu_v / m)`` never is). Known from the truth alone,
    before any filtering."""
    if discretisation == "zoh":
        return False
    rows = np.atleast_2d(params)
    return bool(np.any(1.0 - dt * rows[:, 1] / rows[:, 0] < -1.0))


def discretisation_flag(name: str) -> int:
    """The kernels' flag (``EULER`` or ``ZOH``) of a discretisation named in ``DISCRETISATIONS``."""
    if name not in DISCRETISATIONS:
        raise ValueError(f"unknown discretisation {name!r}; choose from {list(DISCRETISATIONS)}")
    return DISCRETISATIONS.index(name)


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


def f_authors_reference(xi: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """One step of the authors' code's model (``SSM.jl`` ``f``): every velocity, the angular
    one included, decays by ``1 - dt mu_v / m``; the pose moves by ``dt - (dt mu_v)^2 / m``
    times the velocity plus ``dt^2 / 2`` times the input over the mass (the inertia for the
    angle). Parameters unchanged."""
    m, mu, inertia = xi[M], xi[MU], xi[J]
    decay = 1.0 - dt * mu / m
    carry = dt - (dt * mu) ** 2 / m
    _, _, alpha = accelerations_reference(xi, u)
    torque = alpha * inertia
    out = np.array(xi, dtype=float)
    for p, v, push, mass in ((PX, VX, u[0], m), (PY, VY, u[1], m), (TH, OM, torque, inertia)):
        out[v] = decay * xi[v] + dt / mass * push
        out[p] = xi[p] + carry * xi[v] + dt**2 / (2.0 * mass) * push
    return out


def _held_input_integrals_reference(z: complex) -> tuple[complex, complex]:
    """``E1(z) = (e^z - 1) / z`` and ``E2(z) = (e^z - 1 - z) / z^2``: over a step ``dt``,
    ``int_0^dt e^(z t / dt) dt = dt E1(z)`` and its double integral is ``dt^2 E2(z)``. Near
    ``z = 0``, where the closed forms cancel, their Taylor series."""
    if abs(z) < 0.1:
        e1 = sum(z**n / math.factorial(n + 1) for n in range(12))
        e2 = sum(z**n / math.factorial(n + 2) for n in range(12))
        return e1, e2
    ez = cmath.exp(z)
    return (ez - 1.0) / z, (ez - 1.0 - z) / (z * z)


def f_zoh_reference(xi: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """One zero-order-hold step of the hyperstate: the continuous physics integrated over
    ``dt`` with ``u`` held (parameters unchanged; drift is noise), as ``ZOH_TURN_INTERVALS``
    intervals of ``_zoh_interval_reference`` (exact for the translation, so splitting it
    changes only the rotation: each interval follows the turn at that interval's rate)."""
    out = np.array(xi, dtype=float)
    for _ in range(ZOH_TURN_INTERVALS):
        out = _zoh_interval_reference(out, u, dt / ZOH_TURN_INTERVALS)
    return out


def _zoh_interval_reference(xi: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """The held-input step over one interval ``dt``.

    With ``k = mu_v / m`` the translation ``v(t) = v e^(-k t) + F / (m k) (1 - e^(-k t))`` is
    exact: ``v' = v e^(-k dt) + F/m dt phi1``, ``p' = p + v dt phi1 + F/m dt^2 phi2`` with
    ``phi1 = E1(-k dt)``, ``phi2 = E2(-k dt)``. The torque coupling is
    ``r(theta) x F = Re[(r_b x F + i r_b . F) e^(i theta)]``; it is integrated along
    ``theta + omega t``, the angle's path without the interval's own angular acceleration.
    """
    m, mu, inertia = xi[M], xi[MU], xi[J]
    out = np.array(xi, dtype=float)
    phi1, phi2 = (e.real for e in _held_input_integrals_reference(-mu / m * dt))
    for p, v, force in ((PX, VX, u[0]), (PY, VY, u[1])):
        out[p] = xi[p] + xi[v] * dt * phi1 + force / m * dt**2 * phi2
        out[v] = xi[v] * math.exp(-mu / m * dt) + force / m * dt * phi1
    coupling = complex(
        xi[RBX] * u[1] - xi[RBY] * u[0], xi[RBX] * u[0] + xi[RBY] * u[1]
    ) * cmath.exp(1j * xi[TH])
    e1, e2 = _held_input_integrals_reference(1j * xi[OM] * dt)
    out[OM] = xi[OM] + (u[2] * dt + (coupling * e1).real * dt) / inertia
    out[TH] = xi[TH] + xi[OM] * dt + (u[2] * dt**2 / 2 + (coupling * e2).real * dt**2) / inertia
    return out


def h_reference(xi: np.ndarray, u: np.ndarray) -> np.ndarray:
    """All 16 channels of h (``OBS_NAMES``): the paper's 9-d measurement (contact-point
    position, velocity and acceleration, with the angle, angular velocity and angular
    acceleration), the authors' code's accelerations, then the centre of mass's position
    and velocity."""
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
            ax,  # the authors' code's: the centre of mass's accelerations, and
            ay,
            alpha - xi[MU] / xi[M] * w,  # the rotation slowed as its step slows it
            xi[PX],  # the centre of mass's position and velocity
            xi[PY],
            xi[VX],
            xi[VY],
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
    out[9] = ax
    out[10] = ay
    out[11] = alpha - xi[7] / xi[6] * w
    out[12] = xi[0]
    out[13] = xi[1]
    out[14] = xi[3]
    out[15] = xi[4]


@njit(cache=True, error_model="numpy")
def f_authors_trig_into(
    xi: np.ndarray, u: np.ndarray, dt: float, c: float, s: float, out: np.ndarray
) -> None:
    """Compiled ``f_authors_reference`` with ``cos``/``sin`` of the angle given; writes into
    ``out`` (not aliasing ``xi``)."""
    rx = c * xi[9] - s * xi[10]
    ry = s * xi[9] + c * xi[10]
    inv_m = 1.0 / xi[6]
    inv_j = 1.0 / xi[8]
    decay = 1.0 - dt * xi[7] * inv_m
    carry = dt - (dt * xi[7]) ** 2 * inv_m
    torque = u[2] + rx * u[1] - ry * u[0]
    for p, v, push, inv_mass in ((0, 3, u[0], inv_m), (1, 4, u[1], inv_m), (2, 5, torque, inv_j)):
        out[v] = decay * xi[v] + dt * inv_mass * push
        out[p] = xi[p] + carry * xi[v] + 0.5 * dt * dt * inv_mass * push
    for i in range(6, 11):
        out[i] = xi[i]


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
    out = np.empty(N_OBS)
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
def expected_reward_compiled(
    mean: np.ndarray, cov: np.ndarray, u: np.ndarray, state_w: np.ndarray, input_w: np.ndarray
) -> float:
    """The reward's expectation over a Gaussian belief ``N(mean, cov)`` of the hyperstate:
    ``E|x_i| = sigma 2 phi(mu / sigma) + mu erf(mu / (sigma sqrt 2))`` per state component
    (``|mu|`` where the variance is zero), the input's term as it is."""
    total = 0.0
    for i in range(6):
        mu, var = mean[i], cov[i, i]
        if var > 0.0:
            sigma = math.sqrt(var)
            t = mu / sigma
            expected = sigma * math.sqrt(2.0 / math.pi) * math.exp(-0.5 * t * t)
            expected += mu * math.erf(t / math.sqrt(2.0))
        else:
            expected = abs(mu)
        total += state_w[i] * expected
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
# The zero-order-hold step, compiled (the same integrals as ``f_zoh_reference``, in reals).
# ----------------------------------------------------------------------------------------

# Below this |argument| the held-input integrals use their Taylor series (14 terms in x,
# 7 in x^2: truncated below 1e-16 relative), as their closed forms lose up to 1.5 digits to
# cancellation there.
_SERIES_BELOW = 0.5
_INV_FACTORIAL = np.array([1.0 / math.factorial(n) for n in range(16)])


@njit(cache=True, error_model="numpy")
def _series(z: float, first: int, stride: int, terms: int) -> float:
    """``sum_{n < terms} z^n / (stride n + first)!`` by Horner's rule."""
    acc = 0.0
    for n in range(terms - 1, -1, -1):
        acc = acc * z + _INV_FACTORIAL[stride * n + first]
    return acc


@njit(cache=True, error_model="numpy")
def _decay_factors(x: float) -> tuple[float, float, float]:
    """``e^-x``, ``phi1(x) = (1 - e^-x) / x`` and ``phi2(x) = (x - 1 + e^-x) / x^2`` for the
    friction decay ``x = dt mu_v / m`` (stable near 0 by expm1 and the series)."""
    if abs(x) < _SERIES_BELOW:
        phi1 = _series(-x, 1, 1, 14)
        return 1.0 - x * phi1, phi1, _series(-x, 2, 1, 14)
    em1 = math.expm1(-x)
    return 1.0 + em1, -em1 / x, (x + em1) / (x * x)


@njit(cache=True, error_model="numpy")
def _turn_factors(x: float) -> tuple[float, float, float, float]:
    """For the turn ``x = omega dt`` over the step: ``sin x / x``, ``(1 - cos x) / x`` (the
    mean of ``e^(i omega t)``, real and imaginary) and ``(1 - cos x) / x^2``,
    ``(x - sin x) / x^2`` (its double integral over ``dt^2``)."""
    if abs(x) < _SERIES_BELOW:
        y = -x * x
        c1 = _series(y, 1, 2, 7)
        c2 = _series(y, 2, 2, 7)
        s2 = x * _series(y, 3, 2, 7)
    else:
        half = math.sin(0.5 * x) / x
        c1 = math.sin(x) / x
        c2 = 2.0 * half * half
        s2 = (x - math.sin(x)) / (x * x)
    return c1, x * c2, c2, s2


@njit(cache=True, error_model="numpy")
def f_zoh_trig_into(
    xi: np.ndarray, u: np.ndarray, dt: float, c: float, s: float, out: np.ndarray
) -> None:
    """Compiled ``f_zoh_reference`` with ``cos``/``sin`` of the angle given; writes into
    ``out`` (not aliasing ``xi``)."""
    inv_m = 1.0 / xi[6]
    decay, phi1, phi2 = _decay_factors(xi[7] * inv_m * dt)
    for k in range(2):
        accel = u[k] * inv_m
        out[k] = xi[k] + xi[3 + k] * dt * phi1 + accel * dt * dt * phi2
        out[3 + k] = xi[3 + k] * decay + accel * dt * phi1
    # r(theta) x F = cross cos(theta) - dot sin(theta), integrated along theta + omega t in
    # each of ZOH_TURN_INTERVALS intervals (the translation above is exact in one).
    cross = xi[9] * u[1] - xi[10] * u[0]
    dot = xi[9] * u[0] + xi[10] * u[1]
    inv_j = 1.0 / xi[8]
    h = dt / ZOH_TURN_INTERVALS
    theta, omega = xi[2], xi[5]
    for k in range(ZOH_TURN_INTERVALS):
        if k > 0:
            c, s = math.cos(theta), math.sin(theta)
        c1, s1, c2, s2 = _turn_factors(omega * h)
        mean_torque = u[2] + cross * (c * c1 - s * s1) - dot * (s * c1 + c * s1)
        held_torque = 0.5 * u[2] + cross * (c * c2 - s * s2) - dot * (s * c2 + c * s2)
        theta += omega * h + held_torque * h * h * inv_j
        omega += mean_torque * h * inv_j
    out[2] = theta
    out[5] = omega
    for i in range(6, 11):
        out[i] = xi[i]


@njit(cache=True, error_model="numpy")
def f_zoh_compiled(xi: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """Compiled ``f_zoh_reference`` returning a new array."""
    out = np.empty(11)
    f_zoh_trig_into(xi, u, dt, math.cos(xi[2]), math.sin(xi[2]), out)
    return out


@njit(cache=True, error_model="numpy")
def step_compiled(xi: np.ndarray, u: np.ndarray, dt: float, discretisation: int) -> np.ndarray:
    """The model's step under ``discretisation`` (``EULER``: ``f_compiled``, ``ZOH``:
    ``f_zoh_compiled``, ``AUTHORS``: the authors' code's step), returning a new array."""
    if discretisation == ZOH:
        return f_zoh_compiled(xi, u, dt)
    if discretisation == AUTHORS:
        out = np.empty(11)
        f_authors_trig_into(xi, u, dt, math.cos(xi[2]), math.sin(xi[2]), out)
        return out
    return f_compiled(xi, u, dt)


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


@njit(cache=True, error_model="numpy")
def linear_dynamics_zoh(xi_hat: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of the zero-order-hold step at ``xi_hat`` (parameters and angle frozen).

    Exact for the translation. The rotation keeps the angle of the torque coupling frozen,
    as ``linear_dynamics`` does (the turn within the step would make it nonlinear), so the
    held torque drives ``omega`` by ``dt`` and the angle by ``dt^2 / 2`` over ``J``.
    """
    m, mu, inertia = xi_hat[M], xi_hat[MU], xi_hat[J]
    decay, phi1, phi2 = _decay_factors(dt * mu / m)
    c, s = math.cos(xi_hat[TH]), math.sin(xi_hat[TH])
    rx = c * xi_hat[RBX] - s * xi_hat[RBY]
    ry = s * xi_hat[RBX] + c * xi_hat[RBY]
    a = np.eye(N_STATE)
    a[0, 3] = a[1, 4] = dt * phi1
    a[2, 5] = dt
    a[3, 3] = a[4, 4] = decay
    b = np.zeros((N_STATE, N_INPUT))
    b[0, 0] = b[1, 1] = dt * dt * phi2 / m
    b[3, 0] = b[4, 1] = dt * phi1 / m
    coupling = (-ry / inertia, rx / inertia, 1.0 / inertia)
    for k in range(N_INPUT):
        b[5, k] = dt * coupling[k]
        b[2, k] = 0.5 * dt * dt * coupling[k]
    return a, b


@njit(cache=True, error_model="numpy")
def linear_dynamics_authors(xi_hat: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of the authors' code's step (``f_authors_reference``) at ``xi_hat``
    (parameters and the angle of the torque coupling frozen): exactly linear then, as
    ``linear_dynamics`` is for the Euler step."""
    m, mu, inertia = xi_hat[M], xi_hat[MU], xi_hat[J]
    c, s = math.cos(xi_hat[TH]), math.sin(xi_hat[TH])
    rx = c * xi_hat[RBX] - s * xi_hat[RBY]
    ry = s * xi_hat[RBX] + c * xi_hat[RBY]
    a = np.eye(N_STATE)
    a[0, 3] = a[1, 4] = a[2, 5] = dt - (dt * mu) ** 2 / m
    a[3, 3] = a[4, 4] = a[5, 5] = 1.0 - dt * mu / m
    b = np.zeros((N_STATE, N_INPUT))
    b[0, 0] = b[1, 1] = 0.5 * dt * dt / m
    b[3, 0] = b[4, 1] = dt / m
    coupling = (-ry / inertia, rx / inertia, 1.0 / inertia)
    for k in range(N_INPUT):
        b[5, k] = dt * coupling[k]
        b[2, k] = 0.5 * dt * dt * coupling[k]
    return a, b
