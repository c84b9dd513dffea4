"""The report's section on what planning for information is worth: for every planner of a
sweep beside certainty-equivalent MPC (``mpc``) and the oracle (``mpc-oracle``), the share
of the oracle's margin over CE-MPC that it recovers, per condition; where the sweep also
holds the parameter oracle (``mpc-param-oracle``: MPC told the true parameters, the state
still estimated), the share of its margin too: what knowing the parameters, and so any
probing for them, can win at most.

On paired trials ``k`` (the same world for every planner), with ``d_k = J_p,k - J_mpc,k``
and the oracle's margin ``m_k = J_oracle,k - J_mpc,k``, the share is
``median(d) / median(m)``, with a 95% interval from a paired bootstrap (trials resampled
whole, so the pairing is kept); paired wins count ``d_k > 0``. A planner whose interval
lies above zero beats CE-MPC in that condition; one whose interval lies below zero is
behind it. The oracle also sees the true state, so its margin holds more than what
information about the parameters is worth, and a share of 1 is out of reach where the
state itself is poorly observed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure

from dualctrl_sim.experiments.report.base import (
    Sweep,
    markdown_table,
    new_figure,
    planner_colour,
)

ORACLE, BASELINE, PARAM_ORACLE = "mpc-oracle", "mpc", "mpc-param-oracle"
MARGIN_CSV = (
    "condition", "planner", "paired_trials", "share", "share_low", "share_high",
    "paired_median", "oracle_margin_median", "wins", "verdict", "param_share",
    "param_share_low", "param_share_high", "param_margin_median",
)  # fmt: skip
BOOTSTRAP = 2000
BOOTSTRAP_SEED = 0  # the interval is part of the report: the same store, the same report


@dataclass(frozen=True)
class Recovered:
    """One planner's share of the oracle margin in one condition, on ``n`` paired trials."""

    condition: str
    planner: str
    n: int
    share: float
    low: float
    high: float
    paired_median: float
    oracle_margin: float
    wins: int
    param_share: float = np.nan  # the same against the parameter oracle's margin
    param_low: float = np.nan
    param_high: float = np.nan
    param_margin: float = np.nan

    @property
    def verdict(self) -> str:
        """Whether the planner beats CE-MPC here (the interval above zero), is behind it
        (below zero), or cannot be told apart from it."""
        if self.low > 0:
            return "beats CE-MPC"
        if self.high < 0:
            return "behind CE-MPC"
        return "level"


def has_margin(sweep: Sweep) -> bool:
    """Whether the sweep holds the oracle, CE-MPC and at least one other planner."""
    others = set(sweep.planners) - {ORACLE, BASELINE}
    return ORACLE in sweep.planners and BASELINE in sweep.planners and bool(others)


def share_interval(
    differences: np.ndarray, margins: np.ndarray, rng: np.random.Generator
) -> tuple[float, float, float]:
    """``median(d) / median(m)`` and its paired-bootstrap 95% interval."""
    share = float(np.median(differences) / np.median(margins))
    picks = rng.integers(0, differences.size, (BOOTSTRAP, differences.size))
    with np.errstate(divide="ignore", invalid="ignore"):
        shares = np.median(differences[picks], axis=1) / np.median(margins[picks], axis=1)
    low, high = np.nanpercentile(shares, [2.5, 97.5])
    return share, float(low), float(high)


def _paired(sweep: Sweep, condition: int, planner: str) -> dict[int, float]:
    """Trial -> total reward of one (condition, planner)'s finished episodes."""
    mask = sweep.group(condition, sweep.planners.index(planner)) & sweep.ok
    return dict(zip(sweep.trial[mask].tolist(), sweep.cols["total_reward"][mask], strict=True))


def recovered(sweep: Sweep) -> list[Recovered]:
    """Every (condition, planner)'s share of the oracle margin, in spec order."""
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    out = []
    for ci, condition in enumerate(sweep.conditions):
        oracle, baseline = _paired(sweep, ci, ORACLE), _paired(sweep, ci, BASELINE)
        params = _paired(sweep, ci, PARAM_ORACLE) if PARAM_ORACLE in sweep.planners else {}
        for planner in sweep.planners:
            if planner in (ORACLE, BASELINE):
                continue
            rewards = _paired(sweep, ci, planner)
            trials = sorted(rewards.keys() & oracle.keys() & baseline.keys())
            if len(trials) < 2:
                continue
            base = np.array([baseline[k] for k in trials])
            d = np.array([rewards[k] for k in trials]) - base
            m = np.array([oracle[k] for k in trials]) - base
            share, low, high = share_interval(d, m, rng)
            row = Recovered(
                condition, planner, len(trials), share, low, high,
                float(np.median(d)), float(np.median(m)), int(np.sum(d > 0)),
            )  # fmt: skip
            with_params = [k for k in trials if k in params]
            if planner != PARAM_ORACLE and len(with_params) >= 2:
                base = np.array([baseline[k] for k in with_params])
                d = np.array([rewards[k] for k in with_params]) - base
                m = np.array([params[k] for k in with_params]) - base
                p_share, p_low, p_high = share_interval(d, m, rng)
                row = dataclasses.replace(
                    row, param_share=p_share, param_low=p_low, param_high=p_high,
                    param_margin=float(np.median(m)),
                )  # fmt: skip
            out.append(row)
    return out


def margin_csv_rows(rows: list[Recovered]) -> list[list[object]]:
    """The rows of the section's CSV (``MARGIN_CSV``)."""
    return [
        [r.condition, r.planner, r.n, r.share, r.low, r.high, r.paired_median,
         r.oracle_margin, r.wins, r.verdict, r.param_share, r.param_low, r.param_high,
         r.param_margin]
        for r in rows
    ]  # fmt: skip


def margin_figure(sweep: Sweep, rows: list[Recovered]) -> Figure:
    """The share of the oracle margin each planner recovers, per condition, with its 95%
    interval; 0 is CE-MPC, 1 the oracle."""
    longest = max(len(name) for name in sweep.conditions)  # rotated 60 degrees, 7 points
    width = max(6.0, 0.55 * len(sweep.conditions) + 3.0)
    fig, (ax,) = new_figure(width, 1, True, label_inches=max(1.2, 0.065 * longest + 0.3))
    x = np.arange(len(sweep.conditions), dtype=float)
    planners = [p for p in sweep.planners if p not in (ORACLE, BASELINE)]
    offsets = np.linspace(-0.25, 0.25, len(planners)) if len(planners) > 1 else [0.0]
    for offset, planner in zip(offsets, planners, strict=True):
        mine = [r for r in rows if r.planner == planner]
        at = np.array([sweep.conditions.index(r.condition) for r in mine], dtype=float)
        share = np.array([r.share for r in mine])
        below = share - np.array([r.low for r in mine])
        above = np.array([r.high for r in mine]) - share
        index = sweep.planners.index(planner)
        ax.errorbar(at + offset, share, yerr=[below, above], fmt="o", capsize=3,
                    label=planner, color=planner_colour(planner, index))  # fmt: skip
    ax.axhline(0.0, color="tab:orange", lw=1, ls="--", label="CE-MPC (0)")
    ax.axhline(1.0, color="tab:green", lw=1, ls="--", label="oracle (1)")
    ax.set_xticks(x, sweep.conditions, rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("share of the oracle's margin recovered")
    ax.set_title(f"{sweep.spec['name']}: what planning for information recovers")
    ax.legend(fontsize=7)
    return fig


def _interval(share: float, low: float, high: float) -> str:
    return "" if np.isnan(share) else f"{share:.2f} [{low:.2f}, {high:.2f}]"


def margin_section(
    sweep: Sweep, rows: list[Recovered], figure: str, along: str | None = None
) -> list[str]:
    """The section's Markdown: the figure, the figure ``along`` the graded axes where the
    sweep grades any, and a table of every (condition, planner)."""
    beats = sorted({f"{r.planner} ({r.condition})" for r in rows if r.verdict == "beats CE-MPC"})
    summary = (
        "No planner beats CE-MPC in any condition (no interval lies above zero)."
        if not beats
        else f"Beats CE-MPC (interval above zero): {', '.join(beats)}."
    )
    with_params = any(np.isfinite(r.param_share) for r in rows)
    header = ["condition", "planner", "paired trials", "share recovered (95% CI)",
              "paired median vs mpc", "oracle margin (median)", "wins", "verdict"]  # fmt: skip
    if with_params:
        header += ["share of the parameter oracle's margin (95% CI)", "its margin (median)"]
    table_rows = []
    for r in rows:
        cells = [r.condition, r.planner, r.n, _interval(r.share, r.low, r.high),
                 f"{r.paired_median:+.0f}", f"{r.oracle_margin:+.0f}", f"{r.wins}/{r.n}",
                 r.verdict]  # fmt: skip
        if with_params:
            cells += [_interval(r.param_share, r.param_low, r.param_high),
                      "" if np.isnan(r.param_margin) else f"{r.param_margin:+.0f}"]  # fmt: skip
        table_rows.append(cells)
    table = markdown_table(header, table_rows)
    graded = [] if along is None else [
        "Along each graded axis (a condition `BASE,AXIS=VALUE` is `BASE` with one thing "
        "changed), the base first:",
        f"![share along each graded axis]({along})",
    ]  # fmt: skip
    return [
        f"### {sweep.spec['name']}: the share of the oracle's margin recovered",
        "Per condition, on paired trials: `median(J_p - J_mpc) / median(J_oracle - J_mpc)` "
        f"with a paired-bootstrap 95% interval ({BOOTSTRAP} resamples of the trials); 0 is "
        "certainty-equivalent MPC, 1 the oracle (which also sees the true state). " + summary,
        f"![share of the oracle margin]({figure})",
        *graded,
        table,
    ]
