"""QMDP tree search: the paper's baseline that plans as if one belief update revealed
everything.

Only the first transition below the root is a belief update (the problem's generative
model); below it, the mean hyperstate is taken as the true state and stepped with the
deterministic model (``TreeModel.propagate``), the covariance kept as it was. The search
therefore values what one observation teaches, but never plans to learn more later.
"""

from __future__ import annotations

from planners.tree_search import SearchSettings, TreeSearchPlanner


class QMDPPlanner(TreeSearchPlanner):
    """QMDP tree search: the DPW core of :mod:`planners.tree_search` with one level of
    belief updates below the root and deterministic mean steps below that."""

    def belief_levels(self, settings: SearchSettings) -> int:
        """Only the first level below the root."""
        return 1
