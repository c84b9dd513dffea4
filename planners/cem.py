"""The cross-entropy method: maximise a noisy objective over a few variables by sampling a
multivariate normal, keeping the best samples (the elite) and refitting the normal to them
by maximum likelihood, until the distribution has shrunk (the largest eigenvalue of its
covariance below a threshold) or an iteration limit is reached.

It is written ask/tell, so that the caller evaluates each population however it likes (in
parallel, on a cluster, resumably): :func:`sample_population` asks, :func:`refit` tells.
Each iteration's samples come from a generator of (seed, iteration) alone
(:func:`population_rng`), so a run resumed at iteration ``i`` draws the population it drew
before, and the distribution after each iteration follows from the scores alone.
:func:`maximise` is the whole loop for a plain Python objective.

The refit is the plain maximum-likelihood fit to the elite (the mean and the covariance with
divisor ``elite``, not ``elite - 1``), with no floor on the covariance: the paper fits the
elite by maximum likelihood and names no regularisation, and the stopping rule is the very
shrinking a floor would prevent. A covariance that has become singular (every elite sample
equal in some coordinate, common once samples are rounded) still samples: the factor is
taken of the covariance plus a jitter of ``1e-9`` times its largest variance, which moves
no sample by more than a rounding error.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

JITTER = 1e-9  # relative to the largest variance; makes a singular covariance factorable


@dataclass(frozen=True)
class CrossEntropySettings:
    """How the method runs. The defaults are the paper's: population 50, 10 elite, at most
    25 iterations, stop once the largest eigenvalue of the covariance is below 3, samples
    rounded to the nearest integer and raised to at least 1 (``integer``, ``minimum``;
    ``integer=False`` and ``minimum=-inf`` sample the plain normal)."""

    population: int = 50
    elite: int = 10
    iterations: int = 25
    stop_eigenvalue: float = 3.0
    integer: bool = True
    minimum: float = 1.0

    def __post_init__(self) -> None:
        for name, low in (("population", 2), ("elite", 2), ("iterations", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name}: must be an integer of at least {low}, got {value!r}")
        if self.elite >= self.population:
            raise ValueError(
                f"elite: must be fewer than the population ({self.population}), got {self.elite}"
            )
        if not (math.isfinite(self.stop_eigenvalue) and self.stop_eigenvalue >= 0):
            raise ValueError(
                f"stop_eigenvalue: must be a non-negative number, got {self.stop_eigenvalue}"
            )
        if math.isnan(self.minimum) or self.minimum == math.inf:
            raise ValueError(f"minimum: must be a number or -inf, got {self.minimum}")

    def discretise(self, points: np.ndarray) -> np.ndarray:
        """``points`` as the method samples them: rounded (if ``integer``), then raised to
        ``minimum``."""
        points = np.asarray(points, dtype=float)
        if self.integer:
            points = np.rint(points)
        return np.maximum(points, self.minimum)


@dataclass(frozen=True)
class CrossEntropyState:
    """The sampling distribution ``N(mean, cov)`` of iteration ``iteration`` (the number of
    refits behind it). Its arrays are read-only copies."""

    mean: np.ndarray
    cov: np.ndarray
    iteration: int = 0

    def __post_init__(self) -> None:
        mean = np.array(self.mean, dtype=float)
        cov = np.array(self.cov, dtype=float)
        if mean.ndim != 1 or mean.size == 0 or not np.all(np.isfinite(mean)):
            raise ValueError(f"mean: expected a non-empty list of finite numbers, got {mean}")
        if cov.shape != (mean.size, mean.size) or not np.all(np.isfinite(cov)):
            raise ValueError(
                f"cov: expected a finite {mean.size}x{mean.size} matrix, got shape {cov.shape}"
            )
        scale = max(float(np.abs(cov).max()), 1.0)
        if not np.allclose(cov, cov.T, rtol=0, atol=1e-9 * scale):
            raise ValueError("cov: must be symmetric")
        if np.linalg.eigvalsh(cov).min() < -1e-9 * scale:
            raise ValueError("cov: must be positive semidefinite")
        if self.iteration < 0:
            raise ValueError(f"iteration: must be non-negative, got {self.iteration}")
        for name, value in (("mean", mean), ("cov", (cov + cov.T) / 2)):
            value.flags.writeable = False
            object.__setattr__(self, name, value)

    @property
    def largest_eigenvalue(self) -> float:
        """The largest eigenvalue of the covariance: the spread the stopping rule watches."""
        return float(np.linalg.eigvalsh(self.cov).max())


def initial_state(mean: np.ndarray | list[float], cov: np.ndarray | list) -> CrossEntropyState:
    """The distribution of iteration 0; ``cov`` is a matrix, or its diagonal as a vector."""
    cov = np.asarray(cov, dtype=float)
    if cov.ndim == 1:
        if np.any(cov < 0):
            raise ValueError(f"cov: variances must be non-negative, got {cov}")
        cov = np.diag(cov)
    return CrossEntropyState(np.asarray(mean, dtype=float), cov)


def population_rng(seed: int, iteration: int) -> np.random.Generator:
    """The generator of iteration ``iteration``'s samples: a function of the seed and the
    iteration alone, so that a resumed run draws the same population."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(iteration,)))


def sample_population(
    state: CrossEntropyState, rng: np.random.Generator, settings: CrossEntropySettings
) -> np.ndarray:
    """``settings.population`` samples of ``N(state.mean, state.cov)``, discretised as the
    settings say; shape (population, dimension)."""
    cov = state.cov + JITTER * max(float(np.diag(state.cov).max()), 1.0) * np.eye(state.mean.size)
    factor = np.linalg.cholesky(cov)
    normal = rng.standard_normal((settings.population, state.mean.size))
    return settings.discretise(state.mean + normal @ factor.T)


def elite_indices(scores: np.ndarray, settings: CrossEntropySettings) -> np.ndarray:
    """The indices of the ``settings.elite`` highest scores, best first (ties: the earlier
    sample first, so the choice is deterministic)."""
    scores = np.asarray(scores, dtype=float)
    if np.any(np.isnan(scores)):
        raise ValueError("scores: NaN is not a score (use -inf for the worst)")
    return np.argsort(-scores, kind="stable")[: settings.elite]


def refit(
    state: CrossEntropyState,
    population: np.ndarray,
    scores: np.ndarray,
    settings: CrossEntropySettings,
) -> CrossEntropyState:
    """The next iteration's distribution: the maximum-likelihood normal of the elite of
    ``population`` under ``scores`` (higher is better)."""
    population = np.asarray(population, dtype=float)
    scores = np.asarray(scores, dtype=float)
    if population.shape != (settings.population, state.mean.size):
        raise ValueError(
            f"population: expected shape {(settings.population, state.mean.size)}, "
            f"got {population.shape}"
        )
    if scores.shape != (settings.population,):
        raise ValueError(f"scores: expected {settings.population} scores, got {scores.shape}")
    elite = population[elite_indices(scores, settings)]
    mean = elite.mean(axis=0)
    deviation = elite - mean
    return CrossEntropyState(mean, deviation.T @ deviation / len(elite), state.iteration + 1)


def converged(state: CrossEntropyState, settings: CrossEntropySettings) -> bool:
    """Whether the distribution has shrunk below the stopping threshold."""
    return state.largest_eigenvalue < settings.stop_eigenvalue


def finished(state: CrossEntropyState, settings: CrossEntropySettings) -> bool:
    """Whether the method stops at ``state``: converged, or the iteration limit reached."""
    return converged(state, settings) or state.iteration >= settings.iterations


@dataclass(frozen=True)
class Iteration:
    """One evaluated population: the distribution it was drawn from, the samples, their
    scores."""

    state: CrossEntropyState
    population: np.ndarray
    scores: np.ndarray


@dataclass(frozen=True)
class CrossEntropyResult:
    """A run: the last distribution, every evaluated iteration, and the answer ``point``
    (the last mean, discretised like a sample); ``finished``: the method stopped by its own
    rules (``converged``: by the eigenvalue rule) rather than because the evaluation
    stopped."""

    state: CrossEntropyState
    history: tuple[Iteration, ...]
    point: np.ndarray
    finished: bool
    converged: bool


def search(
    evaluate: Callable[[int, np.ndarray], np.ndarray | None],
    initial: CrossEntropyState,
    settings: CrossEntropySettings,
    seed: int,
    on_iteration: Callable[[Iteration, CrossEntropyState], None] | None = None,
) -> CrossEntropyResult:
    """The method's loop from ``initial``: ``evaluate(iteration, population)`` returns the
    population's scores (higher is better), or None to stop there; ``on_iteration(done,
    next_state)`` hears of each refit. Iteration ``i`` always draws the same population, so
    a search stopped and started again with the same seed retraces its steps: an
    ``evaluate`` that remembers its scores resumes it."""
    state = initial
    history = []
    while not finished(state, settings):
        population = sample_population(state, population_rng(seed, state.iteration), settings)
        scores = evaluate(state.iteration, population)
        if scores is None:
            break
        history.append(Iteration(state, population, np.asarray(scores, dtype=float)))
        state = refit(state, population, scores, settings)
        if on_iteration is not None:
            on_iteration(history[-1], state)
    return CrossEntropyResult(
        state,
        tuple(history),
        settings.discretise(state.mean),
        finished(state, settings),
        converged(state, settings),
    )


def maximise(
    objective: Callable[[np.ndarray], float],
    mean: np.ndarray | list[float],
    cov: np.ndarray | list,
    settings: CrossEntropySettings | None = None,
    seed: int = 0,
) -> CrossEntropyResult:
    """Maximise a plain Python ``objective`` (one sample -> its score) from
    ``N(mean, cov)`` (``cov`` a matrix or its diagonal), one sample at a time."""
    settings = settings or CrossEntropySettings()

    def evaluate(iteration: int, population: np.ndarray) -> np.ndarray:
        return np.array([objective(x) for x in population], dtype=float)

    return search(evaluate, initial_state(mean, cov), settings, seed)
