"""The probabilistic bounding heuristic (the paper's Algorithm 2) as an action proposal.

It filters the candidates of another proposal: a candidate action is accepted when the
norm of the next state stays within the desired bound ``beta_des`` with the given
confidence, as judged by a conservative bound ``beta_b + beta_w``:

- ``beta_w``, the process noise's share: the longest semi-axis of the noise's confidence
  ellipsoid (the noise is additive, so its share is separate);
- ``beta_b``, the belief's share: the largest norm of the next state over points drawn
  uniformly inside the belief's confidence ellipsoid, points outside the problem's bounds
  dropped (the truncated belief), each stepped by the problem's deterministic model with
  the candidate.

Up to ``max_actions`` candidates are tried; the first accepted one is returned, else the
last one (the paper: "until the desired bound is met, or a specified number of iterations
have occurred") or, as an option, the one of smallest bound.

The confidence ellipsoid of ``N(mean, cov)`` at confidence ``1 - alpha`` in ``p``
dimensions is ``{x : (x - mean)' cov^-1 (x - mean) <= chi2_p(1 - alpha)}``: its semi-axes
are ``sqrt(lambda_i chi2_p(1 - alpha))`` for the eigenvalues ``lambda_i`` of ``cov``
(docs/FIDELITY.md on the paper's printed scaling).

Planners know nothing of boxes: the problem says which components are bounded, where the
bounds of the others lie, and what the noise on the bounded ones is.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy.special import gammaincinv  # not scipy.stats: a second of import time

from planners.actions import psd_cholesky
from planners.base import Plugin
from planners.specialise import template

PAPER_MAX_ACTIONS = 50  # n_u in the paper
CODE_SAMPLES = 1000  # n_b: the paper gives none; the authors' code drew 1000


def confidence_scale(confidence: float, dimension: int) -> float:
    """``sqrt(chi2_p(confidence))``: the Mahalanobis radius of a Gaussian's confidence
    region of ``dimension`` p, so that a draw lies inside it with probability
    ``confidence``."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if dimension < 1:
        raise ValueError(f"dimension must be at least 1, got {dimension}")
    return math.sqrt(2.0 * gammaincinv(0.5 * dimension, confidence))  # chi2.ppf's formula


def noise_bound(noise_cov: np.ndarray, confidence: float) -> float:
    """``beta_w``: the largest norm of a noise vector inside the confidence region of
    ``N(0, noise_cov)``, i.e. the region's longest semi-axis."""
    noise_cov = np.atleast_2d(np.asarray(noise_cov, dtype=float))
    largest = max(float(np.linalg.eigvalsh(noise_cov).max()), 0.0)
    return math.sqrt(largest) * confidence_scale(confidence, noise_cov.shape[0])


@njit(cache=True)
def _ball_point_into(out, rng):
    """A point drawn uniformly from the unit ball (a normal direction and a radius
    ``U^(1/p)``), written into ``out``."""
    p = out.size
    norm = 0.0
    while norm == 0.0:
        for j in range(p):
            out[j] = rng.standard_normal()
        norm = np.sqrt(np.sum(out * out))
    out *= rng.random() ** (1.0 / p) / norm


@njit(cache=True)
def _ellipsoid_point_into(out, mean, root, ball, rng):
    """A point drawn uniformly inside the ellipsoid ``mean + root . ball``: the unit ball
    mapped by ``root``, which keeps uniformity."""
    _ball_point_into(ball, rng)
    for i in range(mean.size):
        total = mean[i]
        for j in range(i + 1):  # root is lower triangular
            total += root[i, j] * ball[j]
        out[i] = total


@njit(cache=True)
def ellipsoid_samples(mean, cov, scale, count, rng):
    """``count`` points drawn uniformly inside ``{x : (x - mean)' cov^-1 (x - mean) <=
    scale^2}``, one per row (a singular ``cov`` gives its flat ellipsoid)."""
    root = psd_cholesky(cov) * scale
    out = np.empty((count, mean.size))
    ball = np.empty(mean.size)
    for i in range(count):
        _ellipsoid_point_into(out[i], mean, root, ball, rng)
    return out


@njit(cache=True)
def _inside(point, lower, upper):
    return np.all(point >= lower) and np.all(point <= upper)


@template
def _worst_norm(model, points, filled, mean, root, ball, cov, u, params, rng, stop):
    """The largest norm of the bounded components of the next state over the belief's
    truncated ellipsoid points, each stepped by the model's deterministic step with ``u``;
    stops as soon as it exceeds ``stop``. Points are drawn only when first needed and kept
    for the next candidate (``filled[0]`` drawn, ``filled[1]`` inside the bounds), so a
    candidate that fails early costs few draws."""
    bounded, lower, upper, samples = params
    worst = 0.0
    i = 0
    while True:
        while i >= filled[1] and filled[0] < samples:  # draw until a point is kept
            filled[0] += 1
            _ellipsoid_point_into(points[filled[1]], mean, root, ball, rng)
            if _inside(points[filled[1]], lower, upper):
                filled[1] += 1
        if i >= filled[1]:
            return worst
        nxt, _ = model.propagate(model.data, points[i], cov, u)
        total = 0.0
        for j in bounded:
            total += nxt[j] * nxt[j]
        worst = max(worst, np.sqrt(total))
        if worst > stop:
            return worst
        i += 1


@template
def bounded_action(params, model, mean, cov, rng, *, candidates):
    """The first of up to ``max_actions`` candidates whose next-state bound
    ``beta_b + beta_w`` is within the desired bound; if none is, the last candidate
    (``fallback`` 0, the paper) or the one of smallest bound (1). A belief with no
    ellipsoid point inside the bounds accepts none. ``params[-1]`` counts calls, accepted
    candidates and exhausted calls."""
    candidate_params, check, limit, scale, max_actions, fallback, counts = params
    samples = check[3]
    counts[0] += 1
    root = psd_cholesky(cov) * scale
    points = np.empty((samples, mean.size))
    ball = np.empty(mean.size)
    filled = np.zeros(2, np.int64)
    u = candidates(candidate_params, model, mean, cov, rng)
    best, best_bound = u, np.inf
    for attempt in range(max_actions):
        if attempt > 0:
            u = candidates(candidate_params, model, mean, cov, rng)
        # Stop a candidate's check once it is out: beyond the bound, or (when the smallest
        # bound is the fallback) no better than the best so far, whose bound is then exact.
        stop = limit if fallback == 0 else max(limit, best_bound)
        worst = _worst_norm(model, points, filled, mean, root, ball, cov, u, check, rng, stop)
        if filled[1] == 0:
            break
        if worst <= limit:
            counts[1] += 1
            return u
        if worst < best_bound:
            best, best_bound = u, worst
    counts[2] += 1
    return best if fallback == 1 else u


FALLBACKS = {"last": 0, "smallest": 1}


def bounded_actions(
    candidates: Plugin,
    bounded: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    noise_cov: np.ndarray,
    bound: float,
    confidence: float = 0.95,
    max_actions: int = PAPER_MAX_ACTIONS,
    samples: int = CODE_SAMPLES,
    fallback: str = "last",
) -> Plugin:
    """The bounding heuristic on ``candidates``' proposals: ``bounded`` indexes the state
    components whose norm is bounded by ``bound``; ``lower``/``upper`` bound every
    component (``-inf``/``inf`` where there is none) and truncate the belief's samples;
    ``noise_cov`` is the covariance of the additive noise on the bounded components.
    ``samples`` points of the belief's confidence ellipsoid are drawn per proposal (at
    most: lazily). When no candidate is accepted, ``fallback`` picks the ``"last"`` one
    (the paper's Algorithm 2) or the one of ``"smallest"`` bound. Its
    ``params[-1]`` is the array ``[calls, accepted, exhausted]``, counted over the
    plug-in's life."""
    bounded = np.asarray(bounded, dtype=np.int64)
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    if lower.shape != upper.shape or lower.ndim != 1:
        raise ValueError("lower and upper must be vectors of the state's dimension")
    if bounded.size == 0 or bounded.min() < 0 or bounded.max() >= lower.size:
        raise ValueError(f"bounded must index the state's {lower.size} components")
    if np.shape(noise_cov) != (bounded.size, bounded.size):
        raise ValueError(f"noise_cov must be {bounded.size} x {bounded.size}")
    if not bound > 0:
        raise ValueError(f"bound must be positive, got {bound}")
    if max_actions < 1 or samples < 1:
        raise ValueError("max_actions and samples must be at least 1")
    if fallback not in FALLBACKS:
        raise ValueError(f"fallback must be one of {list(FALLBACKS)}, got {fallback!r}")
    limit = float(bound) - noise_bound(noise_cov, confidence)
    scale = confidence_scale(confidence, lower.size)
    check = (bounded, lower, upper, int(samples))
    params = (candidates.params, check, limit, scale, int(max_actions), FALLBACKS[fallback],
              np.zeros(3, np.int64))  # fmt: skip
    return Plugin(bounded_action, params, (("candidates", candidates),))
