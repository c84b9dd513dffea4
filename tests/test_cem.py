"""The cross-entropy method on cheap objectives with known answers: it finds the optimum of
a noisy concave quadratic in four integer variables from the paper's initial distribution
and stops by the eigenvalue rule; samples are rounded integers of at least 1; the refit is
the elite's maximum-likelihood normal; a seed fixes every population; bad settings fail."""

import math

import numpy as np
import pytest

from planners.cem import (
    CrossEntropySettings,
    CrossEntropyState,
    elite_indices,
    finished,
    initial_state,
    maximise,
    population_rng,
    refit,
    sample_population,
    search,
)

OPTIMUM = np.array([22.0, 5.0, 12.0, 27.0])  # the paper's tuned MCTS mean
WEIGHTS = np.array([1.0, 2.0, 3.0, 0.5])  # unequal curvatures
PAPER_MEAN = [20, 20, 10, 20]
PAPER_COV = [64, 64, 16, 81]


def noisy_quadratic(seed: int):
    """A concave quadratic with its maximum at OPTIMUM, plus N(0, 1) noise per call."""
    noise = np.random.default_rng(seed)
    return lambda x: -float(WEIGHTS @ (x - OPTIMUM) ** 2) + noise.standard_normal()


@pytest.mark.parametrize("seed", range(8))
def test_finds_the_optimum_of_a_noisy_quadratic_and_stops_by_the_eigenvalue_rule(seed):
    # The paper's initial distribution, a larger population than the paper's (300, 60
    # elite) and a lower threshold (0.5): the paper's own settings stop before they have
    # closed in (the next test), these land within 1 of the optimum in 60 of 60 seeds.
    settings = CrossEntropySettings(population=300, elite=60, stop_eigenvalue=0.5)
    result = maximise(noisy_quadratic(seed), PAPER_MEAN, PAPER_COV, settings, seed=seed)
    assert result.converged and result.finished
    assert len(result.history) < settings.iterations  # stopped by the eigenvalue rule
    assert result.state.largest_eigenvalue < 0.5
    assert np.abs(result.point - OPTIMUM).max() <= 1


def test_the_papers_settings_stop_by_the_eigenvalue_rule_after_a_few_iterations():
    """With the paper's settings (population 50, 10 elite, stop below 3) the method stops
    after 3 to 6 iterations, well before the limit of 25, and has moved most of the way
    from [20, 20, 10, 20] (15 off in the second coordinate) to the optimum; but the
    covariance shrinks faster than the mean moves, so it misses by more than 1 in some
    coordinate in most runs: its result is good to a few units, not to one."""
    misses = []
    for seed in range(40):
        result = maximise(noisy_quadratic(seed), PAPER_MEAN, PAPER_COV, seed=seed)
        assert result.converged and 3 <= len(result.history) <= 6
        misses.append(np.abs(result.point - OPTIMUM).max())
    assert np.median(misses) <= 3
    assert np.mean(np.array(misses) <= 1) < 0.5


def test_samples_are_integers_of_at_least_one():
    settings = CrossEntropySettings()
    state = initial_state([0.5, 2.0, -3.0, 10.0], [25.0, 4.0, 9.0, 100.0])
    population = sample_population(state, population_rng(1, 0), settings)
    assert population.shape == (50, 4)
    assert np.array_equal(population, np.rint(population))
    assert population.min() == 1.0  # many draws fall below 1 and are raised to it
    assert len(np.unique(population[:, 3])) > 10  # the wide coordinate is not collapsed
    plain = CrossEntropySettings(integer=False, minimum=-math.inf)
    raw = sample_population(state, population_rng(1, 0), plain)
    assert raw.min() < 0 and not np.array_equal(raw, np.rint(raw))
    assert np.array_equal(population, np.maximum(np.rint(raw), 1.0))  # same draws, discretised


def test_samples_follow_the_distribution():
    cov = np.array([[4.0, 1.5], [1.5, 9.0]])
    state = CrossEntropyState(np.array([100.0, -50.0]), cov)
    settings = CrossEntropySettings(population=20000, integer=False, minimum=-math.inf)
    samples = sample_population(state, population_rng(3, 0), settings)
    assert np.allclose(samples.mean(axis=0), state.mean, atol=0.1)
    assert np.allclose(np.cov(samples.T), cov, rtol=0.05, atol=0.1)


def test_refit_is_the_maximum_likelihood_normal_of_the_elite():
    rng = np.random.default_rng(0)
    settings = CrossEntropySettings(population=12, elite=4)
    state = initial_state(PAPER_MEAN, PAPER_COV)
    population = rng.integers(1, 40, size=(12, 4)).astype(float)
    scores = rng.standard_normal(12)
    new = refit(state, population, scores, settings)
    elite = population[np.argsort(scores)[-4:]]
    assert new.iteration == 1
    assert np.allclose(new.mean, elite.mean(axis=0))
    assert np.allclose(new.cov, np.cov(elite.T, bias=True))  # divisor n, not n - 1
    assert sorted(elite_indices(scores, settings)) == sorted(np.argsort(scores)[-4:])


def test_elite_ties_and_the_worst_score():
    settings = CrossEntropySettings(population=5, elite=2)
    assert elite_indices(np.array([1.0, 3.0, 3.0, -np.inf, 3.0]), settings).tolist() == [1, 2]
    with pytest.raises(ValueError, match="NaN"):
        elite_indices(np.array([1.0, np.nan, 0.0, 0.0, 0.0]), settings)


def test_a_singular_covariance_still_samples():
    settings = CrossEntropySettings(population=6, elite=3)
    state = initial_state([5.0, 7.0, 9.0, 11.0], np.zeros(4))  # every elite sample equal
    assert np.array_equal(
        sample_population(state, population_rng(0, 0), settings), np.tile([5, 7, 9, 11.0], (6, 1))
    )
    assert finished(state, settings)


def test_same_seed_same_result_and_a_resumed_search_retraces_it():
    settings = CrossEntropySettings(population=20, elite=5)
    first = maximise(noisy_quadratic(4), PAPER_MEAN, PAPER_COV, settings, seed=9)
    again = maximise(noisy_quadratic(4), PAPER_MEAN, PAPER_COV, settings, seed=9)
    other = maximise(noisy_quadratic(4), PAPER_MEAN, PAPER_COV, settings, seed=10)
    assert np.array_equal(first.point, again.point)
    assert all(
        np.array_equal(a.population, b.population) and np.array_equal(a.scores, b.scores)
        for a, b in zip(first.history, again.history, strict=True)
    )
    assert not np.array_equal(first.history[0].population, other.history[0].population)

    # Stop after two iterations, then resume with the stored scores: the same path.
    stored = {k: it.scores for k, it in enumerate(first.history)}
    partial = search(
        lambda k, pop: stored[k] if k < 2 else None, first.history[0].state, settings, 9
    )
    assert len(partial.history) == 2 and not partial.finished
    resumed = search(lambda k, pop: stored[k], first.history[0].state, settings, 9)
    assert np.array_equal(resumed.point, first.point)
    assert np.array_equal(resumed.state.cov, first.state.cov)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"population": 1}, "population: must be an integer of at least 2"),
        ({"elite": 1}, "elite: must be an integer of at least 2"),
        ({"population": 10, "elite": 10}, "elite: must be fewer than the population"),
        ({"iterations": 0}, "iterations"),
        ({"stop_eigenvalue": -1.0}, "stop_eigenvalue"),
        ({"stop_eigenvalue": math.nan}, "stop_eigenvalue"),
        ({"minimum": math.nan}, "minimum"),
        ({"population": 2.5}, "population"),
    ],
)
def test_bad_settings_fail(kwargs, message):
    with pytest.raises(ValueError, match=message):
        CrossEntropySettings(**kwargs)


@pytest.mark.parametrize(
    ("mean", "cov", "message"),
    [
        ([1.0, np.nan], [1.0, 1.0], "mean"),
        ([1.0, 2.0], [1.0, -1.0], "variances must be non-negative"),
        ([1.0, 2.0], [[1.0, 0.5], [0.0, 1.0]], "symmetric"),
        ([1.0, 2.0], [[1.0, 2.0], [2.0, 1.0]], "positive semidefinite"),
        ([1.0, 2.0], [1.0, 2.0, 3.0], "2x2"),
    ],
)
def test_bad_distributions_fail(mean, cov, message):
    with pytest.raises(ValueError, match=message):
        initial_state(mean, cov)


def test_refit_checks_shapes():
    settings = CrossEntropySettings(population=4, elite=2)
    state = initial_state([1.0, 1.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="population: expected shape"):
        refit(state, np.ones((3, 2)), np.zeros(3), settings)
    with pytest.raises(ValueError, match="scores: expected 4"):
        refit(state, np.ones((4, 2)), np.zeros(5), settings)
