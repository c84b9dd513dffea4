"""MCTS-DPW on the belief MDP: the paper's method.

Every transition in the tree is the problem's belief-MDP generative model ``G(b, u)``
(sample a state from the belief, step it, observe it, update the belief), so the search
sees how each action changes what will be known, and can prefer actions that pay off by
teaching it the parameters.
"""

from __future__ import annotations

from planners.tree_search import TreeSearchPlanner


class MCTSPlanner(TreeSearchPlanner):
    """MCTS with double progressive widening over beliefs, proposing actions with
    ``next_action`` and valuing new leaves with ``estimate_value``: the DPW core of
    :mod:`planners.tree_search` with belief updates at every level (the core's default)."""
