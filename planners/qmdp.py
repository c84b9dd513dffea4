"""QMDP tree search: the paper's baseline that plans as if one belief update revealed
everything.

Only the first transition below the root is a belief update (the problem's generative
model); below it, the mean hyperstate is taken as the true state and stepped with the
deterministic model, the covariance kept as it was. The search therefore values what one
observation teaches, but never plans to learn more later.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from planners.base import BeliefMDP, GaussianBelief
from planners.tree_search import (
    ActionGenerator,
    SearchSettings,
    TreeSearch,
    TreeSearchPlanner,
    ValueEstimator,
)


class MeanPropagationMDP(BeliefMDP, Protocol):
    """A belief MDP that can also step a belief's mean with its deterministic model."""

    def propagate_mean(self, belief: GaussianBelief, u: np.ndarray) -> GaussianBelief:
        """The belief with its mean stepped without noise and its covariance unchanged."""
        ...


class QMDPTransition:
    """A belief update from the root, the deterministic mean step everywhere below."""

    def __init__(self, problem: MeanPropagationMDP) -> None:
        self.problem = problem

    def step(
        self, belief: GaussianBelief, u: np.ndarray, depth: int, rng: np.random.Generator
    ) -> tuple[GaussianBelief, float]:
        """``G(b, u)`` at the root, ``(propagate_mean(b, u), R(b, u))`` below it."""
        if depth == 0:
            return self.problem.generate(belief, u, rng)
        return self.problem.propagate_mean(belief, u), self.problem.reward(belief, u)

    def deterministic(self, depth: int) -> bool:
        """Every step below the root is deterministic."""
        return depth > 0


class QMDPPlanner(TreeSearchPlanner):
    """QMDP tree search: the DPW core of :mod:`planners.tree_search` with
    :class:`QMDPTransition`."""

    def __init__(
        self,
        problem: MeanPropagationMDP,
        next_action: ActionGenerator,
        estimate_value: ValueEstimator,
        settings: SearchSettings | None = None,
    ) -> None:
        transition = QMDPTransition(problem)
        super().__init__(TreeSearch(problem, transition, next_action, estimate_value, settings))
