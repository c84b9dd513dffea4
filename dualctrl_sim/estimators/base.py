"""What every estimator of the hyperstate shares: the filter model it is built from (what
it assumes), the interface the episode steps it through, the result of a step, the
sigma-point settings, the measurement's timing and the paper's divergence statistic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np
from numba import njit

from dualctrl_sim.model import discretisation_flag
from planners.base import GaussianBelief

# Eigenvalue floor of a repaired covariance, relative to its largest eigenvalue.
PD_REPAIR_RELATIVE_FLOOR = 1e-10
PD_REPAIR_ABSOLUTE_FLOOR = 1e-12
# The paper's divergence criterion: an eigen-rotated error beyond this many sigmas.
DIVERGENCE_SIGMAS = 5.0
BACKENDS = ("fast", "filterpy")
# How the particle filter draws its particles (``pf.ParticleFilter``).
PF_PROPOSALS = ("bootstrap", "unscented")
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


class Estimator(Protocol):
    """What the episode loop needs of an estimator."""

    def start(self, belief: GaussianBelief, rng: np.random.Generator) -> None:
        """Begin an episode at the prior ``belief``."""
        ...

    def step(self, belief: GaussianBelief, u: np.ndarray, z: np.ndarray) -> FilterStep:
        """The belief after input ``u`` and the observation ``z`` it produced."""
        ...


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
