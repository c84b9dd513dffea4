"""MCTS-DPW on the belief MDP: the paper's method.

Every transition in the tree is the problem's belief-MDP generative model ``G(b, u)``
(sample a state from the belief, step it, observe it, update the belief), so the search
sees how each action changes what will be known, and can prefer actions that pay off by
teaching it the parameters.
"""

from __future__ import annotations

import dataclasses

from planners.tree_search import SearchSettings


def mcts_settings(settings: SearchSettings) -> SearchSettings:
    """``settings`` as MCTS on the belief MDP: belief updates at every level of the tree."""
    return dataclasses.replace(settings, belief_levels=None)
