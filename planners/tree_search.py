"""Monte Carlo tree search with double progressive widening (DPW) on a belief MDP.

One search core serves both tree planners of the paper: MCTS-DPW (every transition is a
belief update, :mod:`planners.mcts`) and QMDP tree search (only the first one is,
:mod:`planners.qmdp`). They differ only in the :class:`Transition` they plug in. The
algorithm is that of MCTS.jl's DPW solver (``src/dpw.jl``): UCB action selection, action
widening ``k_a N^alpha_a``, state widening ``k_s N^alpha_s``, a depth limit, a discount,
an iteration count and an optional wall-clock budget, and the root action of highest Q.
Behaviour is varied by plugging functions in, as there: ``next_action`` proposes a new
action at a belief node (:mod:`planners.actions`), ``estimate_value`` values a new leaf
(:mod:`planners.leaf_values`).

The tree lives in flat Python lists indexed by node number (belief nodes and action nodes
numbered separately), which keeps the inner loop free of per-node objects.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from planners.base import BeliefMDP, GaussianBelief, TreeArrays, TreeStatistics

ActionGenerator = Callable[[GaussianBelief, np.random.Generator], np.ndarray]
"""``next_action(belief, rng) -> u``: a new action to try at a belief node."""

ValueEstimator = Callable[[GaussianBelief, int, np.random.Generator], float]
"""``estimate_value(belief, remaining_depth, rng) -> value`` of a new leaf."""


def widening_constant(count: float, iterations: int, alpha: float) -> float:
    """The widening constant ``k`` that allows about ``count`` children after
    ``iterations`` visits: ``k = count / iterations^alpha`` (how the paper's tuned counts of
    actions per belief and beliefs per action become DPW's ``k``)."""
    return count / iterations**alpha


PAPER_ITERATIONS = 3000
PAPER_ALPHA = 1.0 / 30.0
PAPER_K_ACTION = widening_constant(22, PAPER_ITERATIONS, PAPER_ALPHA)
PAPER_K_STATE = widening_constant(5, PAPER_ITERATIONS, PAPER_ALPHA)


@dataclass(frozen=True)
class SearchSettings:
    """The DPW solver's settings; the defaults are the paper's tuned values (Section
    "Implementation Details": 3000 iterations, 22 actions per belief, 5 beliefs per action,
    depth 12, exploration constant 27, discount 0.99, alpha 1/30 for both widenings).
    ``time_budget_ms`` stops the search early once that much wall time has passed (``inf``:
    never); at least one iteration always runs."""

    iterations: int = PAPER_ITERATIONS
    depth: int = 12
    exploration: float = 27.0
    k_action: float = PAPER_K_ACTION
    alpha_action: float = PAPER_ALPHA
    k_state: float = PAPER_K_STATE
    alpha_state: float = PAPER_ALPHA
    discount: float = 0.99
    time_budget_ms: float = math.inf

    def __post_init__(self) -> None:
        if self.iterations < 1:
            raise ValueError(f"iterations must be at least 1, got {self.iterations}")
        if self.depth < 1:
            raise ValueError(f"depth must be at least 1, got {self.depth}")
        checks = {
            "exploration": self.exploration >= 0,
            "k_action": self.k_action > 0,
            "k_state": self.k_state > 0,
            "alpha_action": 0 <= self.alpha_action <= 1,
            "alpha_state": 0 <= self.alpha_state <= 1,
            "discount": 0 < self.discount < 1,
            "time_budget_ms": self.time_budget_ms > 0,
        }
        for name, ok in checks.items():
            value = getattr(self, name)
            if not ok or math.isnan(value):
                raise ValueError(f"{name} out of range: {value}")


class Transition(Protocol):
    """How the search steps from a belief node: a generative model ``(b', r)`` for the node
    at ``depth`` below the root, and whether that step is deterministic there (then every
    action node keeps a single child, as DPW with repeated-state detection would)."""

    def step(
        self, belief: GaussianBelief, u: np.ndarray, depth: int, rng: np.random.Generator
    ) -> tuple[GaussianBelief, float]:
        """The successor of ``belief`` under ``u`` and the reward of the step."""
        ...

    def deterministic(self, depth: int) -> bool:
        """Whether ``step`` from a node at ``depth`` always gives the same successor."""
        ...


class _Tree:
    """The search tree as parallel lists. Belief node ``i``: ``belief[i]``, visits
    ``b_n[i]``, action children ``b_children[i]``, depth, parent action node (-1 at the
    root) and the keys of its actions (for repeat detection). Action node ``j``: input
    ``action[j]``, ``a_n[j]``, ``a_q[j]``, distinct belief children, transitions
    ``(child, reward)`` in the order they were drawn, parent belief node."""

    def __init__(self, root: GaussianBelief) -> None:
        self.belief: list[GaussianBelief] = []
        self.b_n: list[int] = []
        self.b_children: list[list[int]] = []
        self.b_depth: list[int] = []
        self.b_parent: list[int] = []
        self.b_keys: list[set[bytes]] = []
        self.action: list[np.ndarray] = []
        self.a_n: list[int] = []
        self.a_q: list[float] = []
        self.a_children: list[list[int]] = []
        self.a_transitions: list[list[tuple[int, float]]] = []
        self.a_parent: list[int] = []
        self.max_depth = 0
        self.add_belief(root, -1, 0)

    def add_belief(self, belief: GaussianBelief, parent: int, depth: int) -> int:
        self.belief.append(belief)
        self.b_n.append(0)
        self.b_children.append([])
        self.b_depth.append(depth)
        self.b_parent.append(parent)
        self.b_keys.append(set())
        self.max_depth = max(self.max_depth, depth)
        return len(self.belief) - 1

    def add_action(self, node: int, u: np.ndarray) -> None:
        """Add ``u`` below belief ``node`` unless it is already there (DPW's repeat check)."""
        key = u.tobytes()
        if key in self.b_keys[node]:
            return
        self.b_keys[node].add(key)
        self.action.append(u)
        self.a_n.append(0)
        self.a_q.append(0.0)
        self.a_children.append([])
        self.a_transitions.append([])
        self.a_parent.append(node)
        self.b_children[node].append(len(self.action) - 1)

    def arrays(self, states: int, inputs: int) -> TreeArrays:
        """The tree as :class:`TreeArrays`: belief nodes first (in creation order, so node 0
        is the root), then action nodes. ``depth`` counts levels of the drawn tree: a belief
        ``d`` transitions below the root is at ``2d``, its actions at ``2d + 1``."""
        nb, na = len(self.belief), len(self.action)
        b_parent = np.asarray(self.b_parent, dtype=int)
        a_parent = np.asarray(self.a_parent, dtype=int)
        b_depth = np.asarray(self.b_depth, dtype=int)
        parent = np.concatenate((np.where(b_parent >= 0, b_parent + nb, -1), a_parent))
        action = np.full((nb + na, inputs), np.nan)
        if na:
            action[nb:] = np.asarray(self.action)
        mean = np.full((nb + na, states), np.nan)
        mean[:nb] = np.asarray([b.mean for b in self.belief])
        return TreeArrays(
            parent=parent,
            depth=np.concatenate((2 * b_depth, 2 * b_depth[a_parent] + 1)),
            is_action=np.concatenate((np.zeros(nb, bool), np.ones(na, bool))),
            n=np.concatenate((self.b_n, self.a_n)).astype(int),
            q=np.concatenate((np.full(nb, np.nan), self.a_q)),
            action=action,
            belief_mean=mean,
        )


class TreeSearch:
    """DPW on ``problem`` with the given transition model, action proposals and leaf
    values. ``search`` builds a fresh tree from a root belief and returns the root action
    of highest Q with the search's statistics."""

    def __init__(
        self,
        problem: BeliefMDP,
        transition: Transition,
        next_action: ActionGenerator,
        estimate_value: ValueEstimator,
        settings: SearchSettings | None = None,
    ) -> None:
        self.problem = problem
        self.transition = transition
        self.next_action = next_action
        self.estimate_value = estimate_value
        self.settings = settings or SearchSettings()

    def search(
        self, root: GaussianBelief, rng: np.random.Generator, export_tree: bool = False
    ) -> tuple[np.ndarray, TreeStatistics]:
        """Run the iterations (or until the time budget) from ``root``; the chosen input is
        the zero input, clipped to the box, when the root is terminal."""
        start = time.perf_counter()
        deadline = start + self.settings.time_budget_ms / 1e3
        tree = _Tree(root)
        iterations = 0
        while iterations < self.settings.iterations:
            self._simulate(tree, 0, self.settings.depth, rng)
            iterations += 1
            if time.perf_counter() >= deadline:
                break
        elapsed = time.perf_counter() - start
        children = tree.b_children[0]
        root_q = np.array([tree.a_q[j] for j in children])
        if children:
            chosen = int(np.argmax(root_q))
            u = tree.action[children[chosen]].copy()
        else:
            chosen = -1
            u = np.clip(np.zeros_like(self.problem.u_low), self.problem.u_low, self.problem.u_high)
        inputs = self.problem.u_low.size
        stats = TreeStatistics(
            iterations=iterations,
            belief_nodes=len(tree.belief),
            action_nodes=len(tree.action),
            max_depth=tree.max_depth,
            search_time_s=elapsed,
            root_actions=np.array([tree.action[j] for j in children]).reshape(-1, inputs),
            root_n=np.array([tree.a_n[j] for j in children], dtype=int),
            root_q=root_q,
            chosen=chosen,
            tree=tree.arrays(root.mean.size, inputs) if export_tree else None,
        )
        return u, stats

    def _simulate(self, tree: _Tree, node: int, remaining: int, rng: np.random.Generator) -> float:
        """One DPW descent from belief ``node`` with ``remaining`` steps to the depth limit;
        returns the discounted return it observed (MCTS.jl's ``simulate``)."""
        s = self.settings
        belief = tree.belief[node]
        if self.problem.is_terminal(belief):
            return 0.0
        depth = tree.b_depth[node]
        if remaining == 0:
            return self.estimate_value(belief, 0, rng)

        children = tree.b_children[node]
        total = tree.b_n[node]
        if len(children) <= s.k_action * total**s.alpha_action:
            tree.add_action(node, np.asarray(self.next_action(belief, rng), dtype=float))
        a = _ucb_choice(children, tree.a_n, tree.a_q, total, s.exploration)

        successors = tree.a_children[a]
        transitions = tree.a_transitions[a]
        n_a = tree.a_n[a]
        new_node = False
        if not successors or (
            len(successors) <= s.k_state * n_a**s.alpha_state
            and not self.transition.deterministic(depth)
        ):
            nxt, r = self.transition.step(belief, tree.action[a], depth, rng)
            child = tree.add_belief(nxt, a, depth + 1)
            successors.append(child)
            new_node = True
        elif len(successors) == 1:
            child, r = transitions[0]
        else:
            child, r = transitions[int(rng.random() * len(transitions))]
        transitions.append((child, r))

        if new_node:
            future = self.estimate_value(tree.belief[child], remaining - 1, rng)
        else:
            future = self._simulate(tree, child, remaining - 1, rng)
        q = r + s.discount * future
        tree.b_n[node] = total + 1
        tree.a_n[a] = n_a + 1
        tree.a_q[a] += (q - tree.a_q[a]) / (n_a + 1)
        return q


def _ucb_choice(children: list[int], a_n: list[int], a_q: list[float], total: int, c: float) -> int:
    """The child of highest ``Q + c sqrt(log N / N_a)``; an untried child first."""
    log_total = math.log(total) if total > 0 else 0.0
    best, best_value = children[0], -math.inf
    for j in children:
        n = a_n[j]
        if n == 0:
            return j
        value = a_q[j] + c * math.sqrt(log_total / n)
        if value > best_value:
            best, best_value = j, value
    return best


class TreeSearchPlanner:
    """A :class:`planners.base.Planner` that runs a fresh :class:`TreeSearch` at every
    decision. Set ``export_tree`` to have the next decision's whole tree in its info."""

    def __init__(self, search: TreeSearch) -> None:
        self.search = search
        self.export_tree = False

    def act(
        self, belief: GaussianBelief, rng: np.random.Generator
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """The root action of highest Q; ``info["tree"]`` holds the search's statistics."""
        u, stats = self.search.search(belief, rng, export_tree=self.export_tree)
        info: dict[str, Any] = {
            "tree": stats,
            "search_time_ms": 1e3 * stats.search_time_s,
            "iterations": stats.iterations,
            "terminal_root": stats.chosen < 0,
        }
        return u, info

    def reset(self) -> None:
        """Nothing is carried between decisions: every search builds a new tree."""
