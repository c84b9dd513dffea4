"""MCTS-DPW on the belief MDP: the paper's method.

Every transition in the tree is the problem's belief-MDP generative model ``G(b, u)``
(sample a state from the belief, step it, observe it, update the belief), so the search
sees how each action changes what will be known, and can prefer actions that pay off by
teaching it the parameters.
"""

from __future__ import annotations

import numpy as np

from planners.base import BeliefMDP, GaussianBelief
from planners.tree_search import (
    ActionGenerator,
    SearchSettings,
    TreeSearch,
    TreeSearchPlanner,
    ValueEstimator,
)


class BeliefTransition:
    """Every step is a draw from the belief MDP: ``problem.generate(b, u, rng)``."""

    def __init__(self, problem: BeliefMDP) -> None:
        self.problem = problem

    def step(
        self, belief: GaussianBelief, u: np.ndarray, depth: int, rng: np.random.Generator
    ) -> tuple[GaussianBelief, float]:
        """A successor belief and the reward, at any depth."""
        return self.problem.generate(belief, u, rng)

    def deterministic(self, depth: int) -> bool:
        """Belief transitions are random (the observation is)."""
        return False


class MCTSPlanner(TreeSearchPlanner):
    """MCTS with double progressive widening over beliefs, proposing actions with
    ``next_action`` and valuing new leaves with ``estimate_value``."""

    def __init__(
        self,
        problem: BeliefMDP,
        next_action: ActionGenerator,
        estimate_value: ValueEstimator,
        settings: SearchSettings | None = None,
    ) -> None:
        transition = BeliefTransition(problem)
        super().__init__(TreeSearch(problem, transition, next_action, estimate_value, settings))
