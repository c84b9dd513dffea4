"""A planner's scorecard on the standard suite: per condition its normalized score against
the committed baselines, overall the interquartile mean of those scores, and its rank among
the baselines scored the same way.

The normalized score of a condition is the share of the oracle's margin over CE-MPC that
the planner recovers, on paired trials (the same world for every planner): with
``d_k = J_p,k - J_mpc,k`` and ``m_k = J_oracle,k - J_mpc,k``, ``median(d) / median(m)`` (0:
CE-MPC, 1: the oracle; the report's "share of the oracle margin"), with a paired bootstrap
95% interval. Overall: the IQM of the per-condition scores, with a stratified bootstrap
interval (trials resampled within each condition, then the IQM over conditions), as
rliable does for scores over tasks.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from dualctrl_sim.experiments.baselines import Baselines, Episode, code_version
from dualctrl_sim.experiments.report.base import markdown_table, save_png
from dualctrl_sim.experiments.report.margin import BASELINE, BOOTSTRAP, ORACLE, share_interval
from dualctrl_sim.experiments.report.robust import iqm
from dualctrl_sim.experiments.suite import Suite
from dualctrl_sim.results import strict_json, write_atomic

BOOTSTRAP_SEED = 0  # the intervals are part of the card: the same episodes, the same card


@dataclass(frozen=True)
class ConditionScore:
    """A planner's score in one condition (NaN where it has under two paired trials)."""

    condition: str
    paired: int
    score: float
    low: float
    high: float
    wins: int  # paired trials on which it beat CE-MPC
    decision_ms_median: float
    decision_ms_p95: float
    unfinished: int  # episodes stored unstable or runaway
    missing: int  # planned episodes not stored (failed with an error, or not applicable)
    not_applicable: str = ""  # why the planner does not run in this condition, if it doesn't


@dataclass(frozen=True)
class Overall:
    """The IQM of a planner's per-condition scores and its stratified bootstrap interval."""

    planner: str
    iqm: float
    low: float
    high: float
    conditions: int
    shares: dict[str, float]  # each condition's score


@dataclass(frozen=True)
class Scorecard:
    """Everything the card shows."""

    planner: str
    suite: str
    suite_version: int
    trials: int
    suite_trials: int
    code_version: str
    baselines_code_version: str
    conditions: list[ConditionScore]
    overall: Overall
    baselines: list[Overall]  # the baselines' own overall scores, best first

    @property
    def rank(self) -> int:
        """1 + the number of baselines (the planner itself aside) whose IQM is higher."""
        others = [b for b in self.baselines if b.planner != self.planner]
        return 1 + sum(b.iqm > self.overall.iqm for b in others if math.isfinite(b.iqm))


def _by_trial(episodes: Iterable[Episode], condition: str, planner: str) -> dict[int, float]:
    """Trial -> total reward of the finished episodes of one (condition, planner)."""
    return {
        e.trial: e.total_reward
        for e in episodes
        if e.condition == condition and e.planner == planner and e.total_reward is not None
    }


def _references(
    baselines: list[Episode], conditions: list[str]
) -> dict[str, tuple[dict[int, float], dict[int, float]]]:
    """Per condition, the oracle's and CE-MPC's totals by trial: what every score is
    measured against."""
    return {
        c: (_by_trial(baselines, c, ORACLE), _by_trial(baselines, c, BASELINE)) for c in conditions
    }


def _paired(
    rewards: dict[int, float], references: tuple[dict[int, float], dict[int, float]]
) -> tuple[np.ndarray, np.ndarray]:
    """The paired differences to CE-MPC and the oracle's margins on the common trials."""
    oracle, mpc = references
    trials = sorted(rewards.keys() & oracle.keys() & mpc.keys())
    base = np.array([mpc[k] for k in trials])
    own, best = (np.array([rewards[k] for k in trials]), np.array([oracle[k] for k in trials]))
    return own - base, best - base


def _overall(planner: str, pairs: dict[str, tuple[np.ndarray, np.ndarray]]) -> Overall:
    """The IQM over conditions of ``median(d) / median(m)``, with its stratified bootstrap
    interval; ``pairs`` holds each condition's (d, m), with at least two trials."""
    shares = {name: float(np.median(d) / np.median(m)) for name, (d, m) in pairs.items()}
    if not pairs:
        return Overall(planner, math.nan, math.nan, math.nan, 0, shares)
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    resampled = np.empty((BOOTSTRAP, len(pairs)))
    for c, (d, m) in enumerate(pairs.values()):
        picks = rng.integers(0, d.size, (BOOTSTRAP, d.size))
        with np.errstate(divide="ignore", invalid="ignore"):
            resampled[:, c] = np.median(d[picks], axis=1) / np.median(m[picks], axis=1)
    low, high = np.nanpercentile(iqm(resampled, axis=1), [2.5, 97.5])
    return Overall(planner, iqm(list(shares.values())), float(low), float(high), len(pairs), shares)


def score(
    suite: Suite,
    baselines: Baselines,
    planner: str,
    episodes: list[Episode],
    decision_ms: dict[str, np.ndarray],
    trials: int,
    not_applicable: dict[str, str] | None = None,
) -> Scorecard:
    """The scorecard of ``planner`` from its ``episodes`` on the suite's first ``trials``
    trials (``decision_ms``: every step's decision time, per condition; ``not_applicable``:
    the conditions it cannot run in, with why)."""
    not_applicable = not_applicable or {}
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    kept = [e for e in baselines.episodes if e.trial < trials]
    conditions = [c.name for c in suite.spec.conditions]
    references = _references(kept, conditions)
    rows, pairs = [], {}
    for condition in conditions:
        own = [e for e in episodes if e.condition == condition]
        d, m = _paired(_by_trial(own, condition, planner), references[condition])
        share, low, high = share_interval(d, m, rng) if d.size >= 2 else (math.nan,) * 3
        if d.size >= 2:
            pairs[condition] = (d, m)
        times = decision_ms.get(condition, np.empty(0))
        rows.append(
            ConditionScore(
                condition, int(d.size), share, low, high, int(np.sum(d > 0)),
                float(np.median(times)) if times.size else math.nan,
                float(np.percentile(times, 95)) if times.size else math.nan,
                sum(e.status != "ok" for e in own), trials - len(own),
                not_applicable.get(condition, ""),
            )
        )  # fmt: skip
    return Scorecard(
        planner=planner,
        suite=suite.spec.name,
        suite_version=suite.version,
        trials=trials,
        suite_trials=suite.spec.trials,
        code_version=code_version(),
        baselines_code_version=baselines.meta.get("code_version", "unknown"),
        conditions=rows,
        overall=_overall(planner, pairs),
        baselines=_baseline_scores(suite.spec.planners, kept, references),
    )


def _baseline_scores(
    planners: Iterable[str],
    kept: list[Episode],
    references: dict[str, tuple[dict[int, float], dict[int, float]]],
) -> list[Overall]:
    """Every baseline's overall score from its ``kept`` episodes, best first."""
    out = []
    for planner in planners:
        pairs = {}
        for condition, reference in references.items():
            d, m = _paired(_by_trial(kept, condition, planner), reference)
            if d.size >= 2:
                pairs[condition] = (d, m)
        out.append(_overall(planner, pairs))
    return sorted(out, key=lambda o: -o.iqm if math.isfinite(o.iqm) else math.inf)


# -- writing ----------------------------------------------------------------------------------


def write_scorecard(card: Scorecard, out: Path) -> dict[str, Path]:
    """Write ``scorecard.md``, ``scorecard.json`` and ``scorecard.png`` into ``out``, each
    atomically; returns them by name."""
    paths = {name: out / f"scorecard.{name}" for name in ("json", "png", "md")}
    data = strict_json(asdict(card) | {"rank": card.rank, "baselines_count": _others(card)})
    payload = json.dumps(data, indent=2, allow_nan=False).encode() + b"\n"
    write_atomic(paths["json"], lambda fh: fh.write(payload))
    save_png(_figure(card), paths["png"])
    text = markdown(card, paths["png"].name).encode()
    write_atomic(paths["md"], lambda fh: fh.write(text))
    return paths


def _others(card: Scorecard) -> int:
    return sum(b.planner != card.planner for b in card.baselines)


def _number(x: float, digits: int = 2) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.{digits}f}"


def _interval(low: float, high: float) -> str:
    return "n/a" if not (math.isfinite(low) and math.isfinite(high)) else f"[{low:.2f}, {high:.2f}]"


def markdown(card: Scorecard, figure: str) -> str:
    """The card as Markdown."""
    partial = (
        f" **Partial: the first {card.trials} of the suite's {card.suite_trials} trials.**"
        if card.trials < card.suite_trials
        else ""
    )
    o = card.overall
    lines = [
        f"# Scorecard: `{card.planner}`",
        "",
        f"Suite `{card.suite}` version {card.suite_version}, {card.trials} trials a condition "
        f"on shared worlds.{partial} Code {card.code_version}; baselines made by "
        f"{card.baselines_code_version}.",
        "",
        f"**Overall: {_number(o.iqm)} {_interval(o.low, o.high)}** (the interquartile mean of "
        f"the {o.conditions} per-condition scores, stratified bootstrap 95% interval); rank "
        f"**{card.rank} of {_others(card) + 1}** among the baselines.",
        "",
        "Normalized score: 0 is certainty-equivalent MPC, 1 the MPC oracle (the share of the "
        "oracle's margin over CE-MPC recovered, median over paired trials, with a paired "
        "bootstrap 95% interval); wins: paired trials better than CE-MPC.",
        "",
        markdown_table(
            [
                "condition",
                "score",
                "95% interval",
                "paired trials",
                "wins vs CE-MPC",
                "decision ms (median)",
                "decision ms (p95)",
                "unstable or runaway",
                "missing",
            ],
            [
                [
                    c.condition,
                    _number(c.score),
                    _interval(c.low, c.high),
                    c.paired,
                    c.wins,
                    _number(c.decision_ms_median, 3),
                    _number(c.decision_ms_p95, 3),
                    c.unfinished,
                    c.missing,
                ]
                for c in card.conditions
            ],
        ),
        "",
        *[
            f"- `{c.condition}`: not scored, the planner does not apply ({c.not_applicable})\n"
            for c in card.conditions
            if c.not_applicable
        ],
        f"![normalized score per condition]({figure})",
        "",
        "## The baselines, scored the same way",
        "",
        markdown_table(
            ["planner", "overall", "95% interval", "conditions"],
            [
                [f"`{b.planner}`", _number(b.iqm), _interval(b.low, b.high), b.conditions]
                for b in card.baselines
            ],
        ),
        "",
    ]
    return "\n".join(lines)


def _label(planner: str) -> str:
    """A planner's name short enough for the figure (a model file by its stem)."""
    if planner.startswith("sb3:"):
        return "sb3:" + Path(planner.removeprefix("sb3:")).stem
    return planner if len(planner) <= 20 else "..." + planner[-17:]


def _figure(card: Scorecard) -> Figure:
    """Per condition, the planner's score and interval (red) over the baselines' scores
    (grey, named)."""
    names = [c.condition for c in card.conditions]
    fig = Figure(figsize=(8.0, 1.4 + 1.1 * len(names)))
    ax = fig.add_axes((0.3, 0.12, 0.66, 0.78))
    for y, name in enumerate(names):
        for b in card.baselines:
            x = b.shares.get(name, math.nan)
            if math.isfinite(x) and b.planner != card.planner:
                ax.plot(x, y + 0.25, "|", color="grey", ms=10)
                ax.annotate(_label(b.planner), (x, y + 0.25), (0, 6), textcoords="offset points",
                            fontsize=6, rotation=60, color="dimgrey")  # fmt: skip
    for y, c in enumerate(card.conditions):
        if math.isfinite(c.score):
            ax.errorbar(
                c.score, y, xerr=[[max(c.score - c.low, 0.0)], [max(c.high - c.score, 0.0)]],
                fmt="o", color="tab:red", capsize=4, zorder=3,
            )  # fmt: skip
    ax.axvline(0.0, color="grey", lw=1, ls="--")
    ax.axvline(1.0, color="grey", lw=1, ls=":")
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.set_ylim(len(names) - 0.4, -0.6)
    ax.set_xlabel("normalized score (0: CE-MPC, 1: the MPC oracle)")
    ax.set_title(
        f"{card.planner}: overall {_number(card.overall.iqm)}, rank {card.rank} of "
        f"{_others(card) + 1}",
        fontsize=9,
    )
    return fig
