"""QMDP tree search: the paper's baseline that plans as if one belief update revealed
everything.

Only the first transition below the root is a belief update (the problem's generative
model); below it, the mean hyperstate is taken as the true state and stepped with the
deterministic model (``TreeModel.propagate``), the covariance kept as it was. The search
therefore values what one observation teaches, but never plans to learn more later.
"""

from __future__ import annotations

import dataclasses

from planners.tree_search import SearchSettings

QMDP_BELIEF_LEVELS = 1


def qmdp_settings(settings: SearchSettings) -> SearchSettings:
    """``settings`` as QMDP tree search: one level of belief updates below the root."""
    return dataclasses.replace(settings, belief_levels=QMDP_BELIEF_LEVELS)
