"""The paper's claims about its two sweeps, each a statistical test on per-episode rewards.

Every claim is a small pure function of ``SweepRewards`` (one paper sweep's total rewards,
aligned by trial) that returns a ``ClaimResult``: the claim, the test in words with its
numbers, the verdict and the key numbers. All planners of a (condition, trial) share one
seed (common random numbers), so comparisons of planners within a condition are paired by
trial; comparisons across conditions are unpaired. A claim whose sweep, planners or
episodes are missing is "not testable", never silently true or false.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

HOLDS = "holds"
FAILS = "does not hold"
UNTESTABLE = "not testable with this store"

ORACLE = "mpc-oracle"
Z = 2.0  # the tests' threshold, in standard errors
# "About flat": a change within this share of the level. The paper's own MPC oracle, which
# it calls "relatively constant", moves by 8% across the bounds.
FLAT_MARGIN = 0.2


@dataclass(frozen=True)
class ClaimResult:
    """One claim's outcome: what the paper says, how it was tested, and what came out."""

    claim: str
    test: str
    verdict: str
    detail: str


@dataclass(frozen=True)
class SweepRewards:
    """One paper sweep's total rewards: ``levels`` are the swept field's values (ascending)
    and ``rewards[planner]`` is an array (levels, trials), NaN where an episode is missing
    or unstable, so that column ``t`` of every planner is the same world."""

    levels: np.ndarray
    rewards: Mapping[str, np.ndarray]


@dataclass(frozen=True)
class Estimate:
    """A mean difference, its standard error and the number of values behind it."""

    mean: float
    se: float
    n: int

    @property
    def z(self) -> float:
        """The difference in standard errors (NaN without an SE; a zero SE makes any
        nonzero difference infinitely many)."""
        if not self.se > 0:
            return np.nan if np.isnan(self.se) else float(np.sign(self.mean)) * np.inf
        return self.mean / self.se

    def __str__(self) -> str:
        return f"{self.mean:+.1f} ± {self.se:.1f} (n={self.n})"


def mean_sem(values: np.ndarray) -> tuple[float, float, int]:
    """Mean, standard error (std with ddof=1 over sqrt(n)) and count of the finite values."""
    finite = values[np.isfinite(values)]
    n = finite.size
    mean = float(finite.mean()) if n else np.nan
    sem = float(finite.std(ddof=1) / np.sqrt(n)) if n > 1 else np.nan
    return mean, sem, n


def paired_difference(a: np.ndarray, b: np.ndarray) -> Estimate:
    """Mean of ``a - b`` over the trials both have, with the SE of those differences."""
    mean, se, n = mean_sem(np.ravel(a - b))
    return Estimate(mean, se, n)


def row_means(rewards: np.ndarray) -> np.ndarray:
    """The mean of each level's finite rewards (NaN for a level without any)."""
    return np.array([mean_sem(row)[0] for row in rewards])


def unpaired_difference(a: np.ndarray, b: np.ndarray) -> Estimate:
    """Difference of the means of ``a`` and ``b`` with SE sqrt(sem_a² + sem_b²)."""
    mean_a, sem_a, n_a = mean_sem(a)
    mean_b, sem_b, n_b = mean_sem(b)
    return Estimate(mean_a - mean_b, float(np.hypot(sem_a, sem_b)), min(n_a, n_b))


def _testable(estimates: list[Estimate]) -> bool:
    return bool(estimates) and all(np.isfinite(e.se) for e in estimates)


def _missing(sweep: SweepRewards | None, what: str, planners: tuple[str, ...]) -> str:
    """Why a claim cannot be tested on ``sweep`` ("" when it can)."""
    if sweep is None:
        return f"no {what} sweep in this store"
    absent = [p for p in planners if p not in sweep.rewards]
    return f"{', '.join(absent)} not in the {what} sweep" if absent else ""


def _untestable(claim: str, test: str, reason: str) -> ClaimResult:
    return ClaimResult(claim, test, UNTESTABLE, reason)


def _level(value: float) -> str:
    return f"{value:g}"


def _top_two(sweep: SweepRewards) -> str:
    return f"{_level(sweep.levels[-2])} and {_level(sweep.levels[-1])}"


def _ends(sweep: SweepRewards) -> str:
    return f"{_level(sweep.levels[0])} or {_level(sweep.levels[-1])}"


def oracle_is_best(sweeps: Mapping[str, SweepRewards | None]) -> ClaimResult:
    """The MPC oracle's mean exceeds every other planner's mean in every condition."""
    claim = "MPC oracle is best"
    test = "in every condition of the paper sweeps, the oracle's mean exceeds every other mean"
    present = {name: s for name, s in sweeps.items() if s is not None}
    if not present or any(ORACLE not in s.rewards or len(s.rewards) < 2 for s in present.values()):
        return _untestable(claim, test, "needs the oracle and another planner in a paper sweep")
    wins, total, losses = 0, 0, []
    for name, sweep in present.items():
        oracle = row_means(sweep.rewards[ORACLE])
        others = np.vstack([row_means(r) for p, r in sweep.rewards.items() if p != ORACLE])
        run = np.isfinite(oracle) & np.any(np.isfinite(others), axis=0)
        best = run & np.all(~(others >= oracle), axis=0)  # a planner not yet run loses nothing
        wins += int(best.sum())
        total += int(run.sum())
        losses += [f"{name} {_level(x)}" for x in sweep.levels[run & ~best]]
    if not total:
        return _untestable(claim, test, "no condition with the oracle and another planner")
    detail = f"holds in {wins} of {total} conditions"
    detail += f"; not in: {', '.join(losses)}" if losses else ""
    return ClaimResult(
        claim, f"{test} ({', '.join(present)})", HOLDS if wins == total else FAILS, detail
    )


def similar_at_lowest_noise(noise: SweepRewards | None) -> ClaimResult:
    """Every pair of non-oracle planners differs by less than 2 paired SE at the lowest
    process noise."""
    claim = "All non-oracle planners are similar at the lowest process noise"
    test = f"at the lowest noise, every pair's paired mean difference is within {Z:g} paired SE"
    reason = _missing(noise, "noise", ())
    planners = [p for p in noise.rewards if p != ORACLE] if noise else []
    if reason or len(planners) < 2:
        return _untestable(claim, test, reason or "needs two non-oracle planners")
    pairs = list(itertools.combinations(planners, 2))
    estimates = [paired_difference(noise.rewards[a][0], noise.rewards[b][0]) for a, b in pairs]
    if not _testable(estimates):
        return _untestable(
            claim, test, f"fewer than two paired trials at noise {_level(noise.levels[0])}"
        )
    similar = [abs(e.z) <= Z for e in estimates]
    detail = "; ".join(
        f"{a} - {b}: {e} = {e.z:+.1f} SE" for (a, b), e in zip(pairs, estimates, strict=True)
    )
    verdict = HOLDS if all(similar) else FAILS
    return ClaimResult(claim, f"{test} (noise {_level(noise.levels[0])})", verdict, detail)


def beat_mpc_at_high_noise(noise: SweepRewards | None) -> ClaimResult:
    """MCTS and QMDP each beat MPC by more than 2 paired SE at the two highest noise levels."""
    claim = "MCTS and QMDP beat MPC at high process noise"
    test = f"for mcts and qmdp, paired mean difference vs mpc > {Z:g} paired SE at both highest"
    test += " noise levels"
    reason = _missing(noise, "noise", ("mpc", "qmdp", "mcts"))
    if reason or noise.levels.size < 2:
        return _untestable(claim, test, reason or "needs two noise levels")
    rows = [
        (p, i, paired_difference(noise.rewards[p][i], noise.rewards["mpc"][i]))
        for p in ("mcts", "qmdp")
        for i in (-2, -1)
    ]
    if not _testable([e for _, _, e in rows]):
        return _untestable(claim, test, f"fewer than two paired trials at {_top_two(noise)}")
    verdict = HOLDS if all(e.z > Z for _, _, e in rows) else FAILS
    detail = "; ".join(
        f"{p} - mpc at {_level(noise.levels[i])}: {e} = {e.z:+.1f} SE" for p, i, e in rows
    )
    return ClaimResult(claim, test, verdict, detail)


def mcts_beats_qmdp_at_high_noise(noise: SweepRewards | None) -> ClaimResult:
    """MCTS's mean is at least QMDP's at the two highest noise levels (the paper adds: often
    within one SEM, which the detail reports)."""
    claim = "MCTS beats QMDP at high noise, often within one SEM"
    test = "mcts mean ≥ qmdp mean at both highest noise levels; paired difference and SE shown"
    reason = _missing(noise, "noise", ("qmdp", "mcts"))
    if reason or noise.levels.size < 2:
        return _untestable(claim, test, reason or "needs two noise levels")
    mcts, qmdp = noise.rewards["mcts"], noise.rewards["qmdp"]
    estimates = [paired_difference(mcts[i], qmdp[i]) for i in (-2, -1)]
    if not _testable(estimates):
        return _untestable(claim, test, f"fewer than two paired trials at {_top_two(noise)}")
    ahead = [mean_sem(mcts[i])[0] >= mean_sem(qmdp[i])[0] for i in (-2, -1)]
    detail = "; ".join(
        f"mcts - qmdp at {_level(noise.levels[i])}: {e} = {e.z:+.1f} SE"
        + (" (within one SE)" if abs(e.z) <= 1 else "")
        for i, e in zip((-2, -1), estimates, strict=True)
    )
    return ClaimResult(claim, test, HOLDS if all(ahead) else FAILS, detail)


def _across_bounds(
    lower_bound: SweepRewards | None, planner: str, claim: str, test: str, holds
) -> ClaimResult:
    """A claim on ``planner``'s mean at the highest bound minus its mean at the lowest
    (unpaired: different conditions), decided by ``holds(difference, mean at the highest)``."""
    reason = _missing(lower_bound, "lower-bound", (planner,))
    if reason or lower_bound.levels.size < 2:
        return _untestable(claim, test, reason or "needs two bounds")
    rewards = lower_bound.rewards[planner]
    e = unpaired_difference(rewards[-1], rewards[0])
    if not _testable([e]):
        return _untestable(claim, test, f"fewer than two episodes at {_ends(lower_bound)}")
    highest = mean_sem(rewards[-1])[0]
    levels = f"{_level(lower_bound.levels[-1])} - {_level(lower_bound.levels[0])}"
    detail = f"{planner} {levels}: {e} = {e.z:+.1f} SE; mean at {_level(lower_bound.levels[-1])}"
    detail += f": {highest:.1f}"
    return ClaimResult(claim, test, HOLDS if holds(e, highest) else FAILS, detail)


def mpc_degrades_with_lower_bound(lower_bound: SweepRewards | None) -> ClaimResult:
    """MPC's mean at the highest bound exceeds its mean at the lowest by more than 2
    combined SE."""
    test = f"mpc mean at the highest bound - at the lowest > {Z:g} x sqrt(sem_hi² + sem_lo²)"
    return _across_bounds(
        lower_bound, "mpc", "MPC degrades as the lower bound falls", test, lambda e, _: e.z > Z
    )


def mcts_flat_across_bounds(lower_bound: SweepRewards | None) -> ClaimResult:
    """MCTS's means at the highest and lowest bound are equivalent: the difference, widened
    by 2 combined SE either way, stays within ``FLAT_MARGIN`` of the mean at the highest
    bound. An equivalence test, so that a spread too wide to tell does not count as flat."""
    test = (
        f"equivalence: |mcts mean at the highest bound - at the lowest| + {Z:g} x combined SE "
        f"<= {FLAT_MARGIN:.0%} of |mean at the highest bound|"
    )
    return _across_bounds(
        lower_bound,
        "mcts",
        "MCTS stays about flat across lower bounds",
        test,
        lambda e, highest: abs(e.mean) + Z * e.se <= FLAT_MARGIN * abs(highest),
    )


def cautious_beats_mpc(lower_bound: SweepRewards | None) -> ClaimResult:
    """Cautious MPC beats MPC by more than 2 paired SE, pooled over every bound."""
    claim = "Cautious MPC beats MPC"
    test = f"pooled over all bounds, paired mean difference (mpc-cautious - mpc) > {Z:g} paired SE"
    reason = _missing(lower_bound, "lower-bound", ("mpc", "mpc-cautious"))
    if reason:
        return _untestable(claim, test, reason)
    cautious, mpc = lower_bound.rewards["mpc-cautious"], lower_bound.rewards["mpc"]
    e = paired_difference(cautious, mpc)
    if not _testable([e]):
        return _untestable(claim, test, "fewer than two paired trials")
    cautious_means, mpc_means = row_means(cautious), row_means(mpc)
    both = np.isfinite(cautious_means) & np.isfinite(mpc_means)
    higher = int(np.sum(cautious_means[both] > mpc_means[both]))
    detail = f"{e} = {e.z:+.1f} SE; cautious's mean higher in {higher} of {both.sum()} bounds"
    return ClaimResult(claim, test, HOLDS if e.z > Z else FAILS, detail)


def ukf_never_diverges(
    diverged: Mapping[str, np.ndarray], param_diverged: Mapping[str, np.ndarray]
) -> ClaimResult:
    """No episode of the paper sweeps meets the paper's divergence criterion (on the whole
    hyperstate); the parameters-alone criterion is reported beside it. Arrays hold one 0/1
    flag per episode, NaN for unstable ones."""
    claim = "The UKF never diverges (paper's criterion)"
    test = "count of episodes with ukf_diverged across the paper sweeps, per planner"
    if not diverged:
        return _untestable(claim, test, "no paper sweep in this store")
    counts = {p: (int(np.nansum(f)), int(np.isfinite(f).sum())) for p, f in diverged.items()}
    if not any(n for _, n in counts.values()):
        return _untestable(claim, test, "no finished episodes in the paper sweeps")
    detail = "; ".join(
        f"{p}: {k} of {n} (parameters alone: {int(np.nansum(param_diverged[p]))})"
        for p, (k, n) in counts.items()
    )
    verdict = HOLDS if all(k == 0 for k, _ in counts.values()) else FAILS
    return ClaimResult(claim, test, verdict, detail)


def paper_claims(
    noise: SweepRewards | None,
    lower_bound: SweepRewards | None,
    diverged: Mapping[str, np.ndarray],
    param_diverged: Mapping[str, np.ndarray],
) -> list[ClaimResult]:
    """Every claim, in the order the paper makes them."""
    return [
        oracle_is_best({"noise": noise, "lower bound": lower_bound}),
        similar_at_lowest_noise(noise),
        beat_mpc_at_high_noise(noise),
        mcts_beats_qmdp_at_high_noise(noise),
        mpc_degrades_with_lower_bound(lower_bound),
        mcts_flat_across_bounds(lower_bound),
        cautious_beats_mpc(lower_bound),
        ukf_never_diverges(diverged, param_diverged),
    ]
