"""The text written over each frame of a video, as plain strings (drawn by ``draw``).

Two blocks of lines, each line a (title, value) pair, as MuJoCo's ``mjr_overlay`` draws
them: titles in grey, values in white, over a translucent dark box.

- The header (top left): the planner's name ("?" when the episode does not say), the step
  ``k/n``, the reward of step ``k`` (the step that led to frame ``k``; frame 0, before any
  step, has none: "-") and the running sum of the rewards so far (0 at frame 0). An episode
  that holds no rewards gets no reward lines.
- The parameter table (bottom left): each unknown parameter's belief, mean +- 2 standard
  deviations (from the covariance's diagonal), against its true value.

Every number is formatted so that a line never outgrows the frame: fixed decimals, in
e-notation from 1e5 up, and non-finite values as Python writes them (nan, inf, -inf).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from dualctrl_sim.model import N_STATE, PARAM_NAMES

Lines = tuple[tuple[str, str], ...]  # (title, value) per line

PARAM_DECIMALS = 3
REWARD_DECIMALS = 2
LARGE = 1e5  # from here up, numbers are written in e-notation
MAX_NAME = 40  # characters of the planner's name shown (a longer one keeps its end)
UNKNOWN = "?"
NO_REWARD = "-"


class FrameText(NamedTuple):
    """The overlay of one frame: the header and the parameter table."""

    header: Lines
    table: Lines


def number(value: float, decimals: int) -> str:
    """``value`` with ``decimals`` decimals (e-notation from ``LARGE`` up); nan, inf, -inf
    as such."""
    kind = "e" if abs(value) >= LARGE else "f"
    return f"{value:.{decimals}{kind}}"


def planner_label(name: str | None) -> str:
    """The planner's name as drawn: "?" if unknown; characters the overlay's font lacks
    (outside printable ASCII, newlines included) as "?"; a name longer than ``MAX_NAME``
    cut to its end, which tells planners apart (a model's file, a function's name)."""
    if not name:
        return UNKNOWN
    text = "".join(c if " " <= c <= "~" else UNKNOWN for c in name)
    return text if len(text) <= MAX_NAME else "..." + text[3 - MAX_NAME :]


def header_lines(
    planner: str | None, step: int, steps: int, reward: float | None, cumulative: float | None
) -> Lines:
    """The header of frame ``step`` of ``steps``: ``reward`` is the step's reward (None at
    frame 0), ``cumulative`` the sum so far (None: the episode holds no rewards)."""
    lines = [("planner", planner_label(planner)), ("step", f"{step}/{steps}")]
    if cumulative is not None:
        shown = NO_REWARD if reward is None else number(reward, REWARD_DECIMALS)
        lines += [("reward", shown), ("cumulative", number(cumulative, REWARD_DECIMALS))]
    return tuple(lines)


def table_lines(true: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> Lines:
    """The parameter table of one row of the true hyperstate, the belief mean and the
    belief covariance: a heading, then ``mean +- 2 sd | true`` per parameter (a negative
    or non-finite variance gives an sd of nan)."""
    lines = [("belief", "mean +- 2 sd | true")]
    for i, name in enumerate(PARAM_NAMES, start=N_STATE):
        var = float(cov[i, i])
        sd = math.sqrt(var) if var >= 0 else math.nan
        estimate = f"{number(float(mean[i]), PARAM_DECIMALS)} +- {number(2 * sd, PARAM_DECIMALS)}"
        lines.append((name, f"{estimate} | {number(float(true[i]), PARAM_DECIMALS)}"))
    return tuple(lines)
