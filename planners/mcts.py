"""MCTS-DPW on the belief MDP: the paper's method.

Every transition in the tree is the problem's belief-MDP generative model ``G(b, u)``
(sample a state from the belief, step it, observe it, update the belief), so the search
sees how each action changes what will be known, and can prefer actions that pay off by
teaching it the parameters.
"""

from __future__ import annotations

from planners.base import TreeModel
from planners.tree_search import Plugin, SearchSettings, TreeSearch, TreeSearchPlanner


class MCTSPlanner(TreeSearchPlanner):
    """MCTS with double progressive widening over beliefs, proposing actions with
    ``next_action`` and valuing new leaves with ``estimate_value``: the DPW core of
    :mod:`planners.tree_search` with belief updates at every level."""

    def __init__(
        self,
        model: TreeModel,
        next_action: Plugin,
        estimate_value: Plugin,
        settings: SearchSettings | None = None,
    ) -> None:
        settings = settings or SearchSettings()
        search = TreeSearch(model, next_action, estimate_value, settings, settings.depth)
        super().__init__(search)
