"""Robust statistics of episode scores, after Agarwal et al., "Deep Reinforcement Learning
at the Edge of the Statistical Precipice" (NeurIPS 2021; its library rliable is archived):
the interquartile mean with a stratified bootstrap interval, the probability that one
planner does better than another on the same trial, and performance profiles.

Why these: total rewards here are heavy-tailed (a few runaway episodes can move a mean by
more than the planners' differences), and a median throws most of the sample away. The
interquartile mean (IQM) averages the middle half: robust to the tails, yet far less noisy
than a median. The probability of improvement says how often one planner beats another,
whatever the size of the wins, so one huge loss cannot hide many small wins; paired by
trial, since every planner of a trial faces the same world. A performance profile draws
the whole distribution, the share of episodes above each score.

Every interval is a 95% percentile bootstrap drawn in one go: one matrix of resample
indices (resamples x values), no loop over resamples. Where several conditions are pooled
they are strata: each resample redraws every condition's values from that condition only,
so each keeps its size (with one condition it is the plain bootstrap). The generators are
seeded with ``SEED`` unless told otherwise, so the same store gives the same report, byte
for byte.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

RESAMPLES = 2000
SEED = 0  # part of the report: the same store, the same intervals
CONFIDENCE = 0.95


def iqm(values: np.ndarray, axis: int = -1) -> np.ndarray | float:
    """The interquartile mean: the mean of the middle 50% of ``values`` along ``axis``,
    ``int(n / 4)`` values cut from each end (``scipy.stats.trim_mean(values, 0.25)``,
    without the half second that importing scipy.stats adds to every report)."""
    ordered = np.sort(np.asarray(values, dtype=float), axis=axis)
    n = ordered.shape[axis]
    cut = int(0.25 * n)
    middle = np.take(ordered, np.arange(cut, n - cut), axis=axis)
    result = middle.mean(axis=axis)
    return float(result) if np.ndim(result) == 0 else result


def resample_indices(
    strata: np.ndarray, resamples: int = RESAMPLES, rng: np.random.Generator | int | None = None
) -> np.ndarray:
    """A (resamples, n) matrix of indices into ``n`` values whose stratum labels are
    ``strata``: column ``j`` of every row is drawn uniformly, with replacement, among the
    values of column ``j``'s stratum, so each resample keeps every stratum's size, and
    strata are drawn independently. Drawn stratum by stratum (a few), every resample at
    once.

    With a seed (or None: ``SEED``) rather than a generator, the draws of the ``s``-th
    stratum (in label order) of ``m`` values depend on (seed, s, m) alone, and are kept for
    the next call (read-only): a report's many groups of the same size share them instead
    of drawing them again, and a condition pooled with others keeps the resamples it has
    alone when it is the first stratum."""
    _, code = np.unique(np.asarray(strata), return_inverse=True)
    if isinstance(rng, np.random.Generator):
        draw = lambda s, m: rng.integers(0, m, (resamples, m))  # noqa: E731
    else:
        seed = SEED if rng is None else int(rng)
        draw = lambda s, m: _seeded_draws(seed, s, m, resamples)  # noqa: E731
    if code.max(initial=0) == 0:  # one stratum: the plain bootstrap
        return draw(0, code.size)
    out = np.empty((resamples, code.size), dtype=np.int64)
    for stratum in range(code.max() + 1):
        members = np.flatnonzero(code == stratum)
        draws = draw(stratum, members.size)
        first, last = members[0], members[-1] + 1
        if last - first == members.size:  # a contiguous stratum: no gather needed
            out[:, first:last] = draws + first
        else:
            out[:, members] = members[draws]
    return out


CACHED_DRAWS = 1 << 21  # the largest matrix kept (16 MiB); a larger one is drawn each time


def _seeded_draws(seed: int, stratum: int, size: int, resamples: int) -> np.ndarray:
    """(resamples, size) uniform draws from ``range(size)`` of stream (seed, stratum):
    the same matrix whether it was kept or is drawn again."""
    if size * resamples <= CACHED_DRAWS:
        return _kept_draws(seed, stratum, size, resamples)
    return _fresh_draws(seed, stratum, size, resamples)


def _fresh_draws(seed: int, stratum: int, size: int, resamples: int) -> np.ndarray:
    return np.random.default_rng([seed, stratum]).integers(0, size, (resamples, size))


@lru_cache(maxsize=32)
def _kept_draws(seed: int, stratum: int, size: int, resamples: int) -> np.ndarray:
    draws = _fresh_draws(seed, stratum, size, resamples)
    draws.flags.writeable = False
    return draws


def _resampled_iqms(values: np.ndarray, picks: np.ndarray) -> np.ndarray:
    """The IQM of each resample (a row of ``picks``), as ``iqm`` computes it. Each resample
    is sorted as the ranks of its values, small integers that numpy sorts by radix, several
    times faster than the values themselves."""
    n = picks.shape[1]
    cut = int(0.25 * n)
    order = np.argsort(values, kind="stable")
    rank = np.empty(n, dtype=np.int16 if n <= np.iinfo(np.int16).max else np.int64)
    rank[order] = np.arange(n)
    middle = np.sort(rank[picks], axis=1, kind="stable")[:, cut : n - cut]
    return values[order][middle].mean(axis=1)


def _interval(statistics: np.ndarray) -> tuple[float, float]:
    tail = (1 - CONFIDENCE) / 2 * 100
    low, high = np.percentile(statistics, [tail, 100 - tail])
    return float(low), float(high)


def iqm_interval(
    values: np.ndarray,
    strata: np.ndarray | None = None,
    resamples: int = RESAMPLES,
    rng: np.random.Generator | int | None = None,
) -> tuple[float, float, float]:
    """The IQM of ``values`` (finite; pooled over their ``strata``, if given) and its
    stratified bootstrap 95% percentile interval: (iqm, low, high); NaNs with no values."""
    return iqm_intervals(np.asarray(values, dtype=float)[None, :], strata, resamples, rng)[0]


def iqm_intervals(
    values: np.ndarray,
    strata: np.ndarray | None = None,
    resamples: int = RESAMPLES,
    rng: np.random.Generator | int | None = None,
) -> list[tuple[float, float, float]]:
    """``iqm_interval`` of each row of ``values`` (k measurements of the same n episodes,
    e.g. total reward and reward per step), all on the same resamples of the episodes."""
    values = np.atleast_2d(np.asarray(values, dtype=float))
    if values.shape[1] == 0:
        return [(np.nan, np.nan, np.nan)] * values.shape[0]
    n = values.shape[1]
    strata = np.zeros(n, dtype=int) if strata is None else np.asarray(strata)
    picks = resample_indices(strata, resamples, rng)
    out = []
    for row in values:
        low, high = _interval(_resampled_iqms(row, picks))
        out.append((float(iqm(row)), low, high))
    return out


def wins(better: np.ndarray, worse: np.ndarray) -> np.ndarray:
    """Per paired trial, 1 where ``better`` is above ``worse``, 1/2 where they tie, else 0."""
    return (better > worse) + 0.5 * (better == worse)


def probability_of_improvement(
    x: np.ndarray,
    y: np.ndarray,
    strata: np.ndarray | None = None,
    resamples: int = RESAMPLES,
    rng: np.random.Generator | int | None = None,
) -> tuple[float, float, float]:
    """``P(X > Y)`` over paired trials (``x[k]`` and ``y[k]`` from the same world; a tie
    counts 1/2), with a paired bootstrap 95% percentile interval (trials resampled whole,
    so the pairing is kept): (probability, low, high). With ``strata`` (the condition of
    each pair) it is the mean over conditions of each condition's probability, and the
    bootstrap is stratified by condition. NaNs with no pairs."""
    score = wins(np.asarray(x, dtype=float), np.asarray(y, dtype=float)).astype(float)
    if score.size == 0:
        return np.nan, np.nan, np.nan
    strata = np.zeros(score.size, dtype=int) if strata is None else np.asarray(strata)
    labels, code = np.unique(strata, return_inverse=True)
    picks = resample_indices(code, resamples, rng)
    if labels.size == 1:
        per_resample, point = score[picks].mean(axis=1), float(score.mean())
    else:  # each resample's mean per stratum: the columns of stratum s are its own draws
        member = (code[:, None] == np.arange(labels.size)[None, :]).astype(float)
        sizes = member.sum(axis=0)
        per_resample = (score[picks] @ member / sizes).mean(axis=1)
        point = float((score @ member / sizes).mean())
    low, high = _interval(per_resample)
    return point, low, high


def performance_profile(values: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """The share of ``values`` strictly above each of ``thresholds``."""
    ordered = np.sort(np.asarray(values, dtype=float))
    below = np.searchsorted(ordered, np.asarray(thresholds, dtype=float), side="right")
    return 1.0 - below / ordered.size


def profile_band(
    values: np.ndarray,
    thresholds: np.ndarray,
    strata: np.ndarray | None = None,
    resamples: int = RESAMPLES,
    rng: np.random.Generator | int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The performance profile of ``values`` at ``thresholds`` (ascending) and its
    pointwise stratified bootstrap 95% band: (profile, low, high), each of the thresholds'
    shape. Each value is binned by how many thresholds lie below it; a resample's share
    above threshold ``t`` is the share of its draws in the bins above ``t``: one count of
    bins for every resample at once (a ``bincount`` of the index matrix), no resample
    sorted and no (resamples, values, thresholds) array."""
    values = np.asarray(values, dtype=float)
    thresholds = np.asarray(thresholds, dtype=float)
    n, bins = values.size, thresholds.size + 1
    strata = np.zeros(n, dtype=int) if strata is None else np.asarray(strata)
    picks = resample_indices(strata, resamples, rng)
    below = np.searchsorted(thresholds, values, side="left")  # thresholds under each value
    drawn = below[picks] + (np.arange(resamples) * bins)[:, None]
    counts = np.bincount(drawn.ravel(), minlength=resamples * bins).reshape(resamples, bins)
    at_least = np.cumsum(counts[:, ::-1], axis=1)[:, ::-1]  # draws in bin k or above
    profiles = at_least[:, 1:] / n  # above threshold t: a bin above t
    tail = (1 - CONFIDENCE) / 2 * 100
    low, high = np.percentile(profiles, [tail, 100 - tail], axis=0)
    return performance_profile(values, thresholds), low, high
