"""Monte Carlo tree search with double progressive widening (DPW) on a belief MDP.

One search core serves both tree planners of the paper: MCTS-DPW (every transition is a
belief update, :mod:`planners.mcts`) and QMDP tree search (only the first one is,
:mod:`planners.qmdp`); they are two configurations of it, differing only in the setting
``belief_levels``, the number of levels below the root whose transitions are belief updates
(deeper ones step the mean with the problem's deterministic model). The algorithm is that of
MCTS.jl's DPW solver (``src/dpw.jl``): UCB action selection, action widening ``k_a
N^alpha_a``, state widening ``k_s N^alpha_s``, a depth limit, a discount, an iteration count
and an optional wall-clock budget, and the root action of highest Q. Behaviour is varied by
plugging kernels in, as there: ``next_action`` proposes a new action at a belief node
(:mod:`planners.actions`), ``estimate_value`` values a new leaf
(:mod:`planners.leaf_values`).

The search runs compiled: the problem is a :class:`planners.base.TreeModel` of numba
kernels, the plug-ins are :class:`planners.base.Plugin` templates, and the whole descent
and backup of an iteration happen in one numba function, written out for them by
:mod:`planners.specialise` and cached by numba like every other kernel. The tree lives in
preallocated flat arrays (node lists as linked lists through sibling indices), grown
between chunks of iterations; the wall-clock budget is checked between chunks too, as
compiled code has no clock.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numba
import numpy as np
from numba import njit

from planners.base import (
    MODEL_KERNELS,
    GaussianBelief,
    ModelValues,
    Plugin,
    TreeArrays,
    TreeModel,
    TreeStatistics,
)
from planners.specialise import require_compiled, require_plugin, specialise, template


def widening_constant(count: float, iterations: int, alpha: float) -> float:
    """The widening constant ``k`` that allows about ``count`` children after
    ``iterations`` visits: ``k = count / iterations^alpha`` (how the paper's tuned counts of
    actions per belief and beliefs per action become DPW's ``k``)."""
    return count / iterations**alpha


PAPER_ITERATIONS = 3000
PAPER_ALPHA = 1.0 / 30.0
PAPER_K_ACTION = widening_constant(22, PAPER_ITERATIONS, PAPER_ALPHA)
PAPER_K_STATE = widening_constant(5, PAPER_ITERATIONS, PAPER_ALPHA)
EXPLORATION_SCALES = ("absolute", "q-range")
# What an expansion returns up the path: MCTS.jl's ``r + discount * estimate_value`` with the
# expanded node updated (today's DPW), or that of MCTS.jl v0.2.0, which the authors' code
# ran: ``r + estimate_value`` undiscounted, the expanded node not updated, and 0 (not the
# leaf value) where the depth runs out (``src/dpw.jl`` of that tag; fixed in d77f22e).
EXPANSION_VALUES = ("mcts.jl", "mcts.jl-0.2")
ROOT_CHOICES = ("q", "visits")
CHUNK = 64  # iterations per compiled call; the time budget is checked between calls


@dataclass(frozen=True)
class SearchSettings:
    """The DPW solver's settings; the defaults are the paper's tuned values (Section
    "Implementation Details": 3000 iterations, 22 actions per belief, 5 beliefs per action,
    depth 12, exploration constant 27, discount 0.99, alpha 1/30 for both widenings).
    ``time_budget_ms`` stops the search early once that much wall time has passed (``inf``:
    never); the budget is checked every 64 iterations, and the first 64 always run.
    ``belief_levels`` is the number of levels below the root whose transitions are belief
    updates (``None``: all of them, MCTS on the belief MDP; 1: QMDP); deeper transitions step
    the mean with the problem's deterministic model. ``exploration_scale`` says what the
    exploration constant multiplies: ``"absolute"`` (MCTS.jl, the paper: ``c`` in units of
    reward) or ``"q-range"`` (``c`` times the spread of the Q values tried at the node, so
    that the search means the same at any reward scale). ``root_choice`` is the action the
    search returns: the root's of highest Q (``"q"``, MCTS.jl) or the most visited one
    (``"visits"``, ties to the higher Q: less swayed by a rarely tried action's lucky
    value). ``expansion_value`` is what an expansion returns (``EXPANSION_VALUES``)."""

    iterations: int = PAPER_ITERATIONS
    depth: int = 12
    exploration: float = 27.0
    k_action: float = PAPER_K_ACTION
    alpha_action: float = PAPER_ALPHA
    k_state: float = PAPER_K_STATE
    alpha_state: float = PAPER_ALPHA
    discount: float = 0.99
    time_budget_ms: float = math.inf
    belief_levels: int | None = None
    exploration_scale: str = "absolute"
    root_choice: str = "q"
    expansion_value: str = "mcts.jl"

    def __post_init__(self) -> None:
        if self.expansion_value not in EXPANSION_VALUES:
            raise ValueError(
                f"expansion_value: must be one of {list(EXPANSION_VALUES)}, "
                f"got {self.expansion_value!r}"
            )
        if self.root_choice not in ROOT_CHOICES:
            raise ValueError(
                f"root_choice: must be one of {list(ROOT_CHOICES)}, got {self.root_choice!r}"
            )
        if self.exploration_scale not in EXPLORATION_SCALES:
            raise ValueError(
                f"exploration_scale: must be one of {list(EXPLORATION_SCALES)}, "
                f"got {self.exploration_scale!r}"
            )
        if self.belief_levels is not None and self.belief_levels < 0:
            raise ValueError(f"belief_levels: must be non-negative, got {self.belief_levels}")
        if self.iterations < 1:
            raise ValueError(f"iterations: must be at least 1, got {self.iterations}")
        if self.depth < 1:
            raise ValueError(f"depth: must be at least 1, got {self.depth}")
        checks = {
            "exploration": (self.exploration >= 0, "a non-negative number"),
            "k_action": (self.k_action > 0, "a positive number"),
            "k_state": (self.k_state > 0, "a positive number"),
            "alpha_action": (0 <= self.alpha_action <= 1, "in [0, 1]"),
            "alpha_state": (0 <= self.alpha_state <= 1, "in [0, 1]"),
            "discount": (0 < self.discount < 1, "in (0, 1)"),
            "time_budget_ms": (self.time_budget_ms > 0, "positive (inf: no budget)"),
        }
        for name, (ok, allowed) in checks.items():
            value = getattr(self, name)
            if not ok or math.isnan(value) or (name != "time_budget_ms" and math.isinf(value)):
                raise ValueError(f"{name}: must be {allowed}, got {value}")


class _Tree(NamedTuple):
    """The search tree as flat arrays. Belief node ``i``: ``b_mean[i]``, ``b_cov[i]``,
    visits, depth, parent action (-1 at the root), the reward of the transition into it,
    its action children as a list (head, tail, count) linked through ``a_next``. Action
    node ``j``: input ``a_u[j]``, visits, Q, parent belief, its belief children (head,
    tail, count) linked through ``b_next``. ``count`` holds the numbers of belief and action
    nodes and the deepest belief level reached."""

    b_mean: np.ndarray
    b_cov: np.ndarray
    b_n: np.ndarray
    b_depth: np.ndarray
    b_parent: np.ndarray
    b_reward: np.ndarray
    b_head: np.ndarray
    b_tail: np.ndarray
    b_kids: np.ndarray
    b_next: np.ndarray
    a_u: np.ndarray
    a_n: np.ndarray
    a_q: np.ndarray
    a_parent: np.ndarray
    a_head: np.ndarray
    a_tail: np.ndarray
    a_kids: np.ndarray
    a_next: np.ndarray
    count: np.ndarray


def _new_tree(belief_capacity: int, action_capacity: int, states: int, inputs: int) -> _Tree:
    def ints(size: int) -> np.ndarray:
        return np.full(size, -1, dtype=np.int64)

    nb, na = belief_capacity, action_capacity
    return _Tree(
        np.empty((nb, states)), np.empty((nb, states, states)), np.zeros(nb, np.int64),
        np.zeros(nb, np.int64), ints(nb), np.zeros(nb), ints(nb), ints(nb),
        np.zeros(nb, np.int64), ints(nb),
        np.empty((na, inputs)), np.zeros(na, np.int64), np.zeros(na), ints(na), ints(na),
        ints(na), np.zeros(na, np.int64), ints(na),
        np.zeros(3, np.int64),
    )  # fmt: skip


def _grown(tree: _Tree, beliefs_needed: int, actions_needed: int) -> _Tree:
    """``tree`` with room for that many more belief and action nodes (copied into larger
    arrays when it has not)."""
    nb, na = int(tree.count[0]), int(tree.count[1])
    cap_b, cap_a = tree.b_mean.shape[0], tree.a_u.shape[0]
    if nb + beliefs_needed <= cap_b and na + actions_needed <= cap_a:
        return tree
    new_b = max(cap_b, 2 * (nb + beliefs_needed))
    new_a = max(cap_a, 2 * (na + actions_needed))
    bigger = _new_tree(new_b, new_a, tree.b_mean.shape[1], tree.a_u.shape[1])
    for name, old in zip(_Tree._fields, tree, strict=True):
        if name == "count":
            bigger.count[:] = old
        elif name.startswith("b_"):
            getattr(bigger, name)[:nb] = old[:nb]
        else:
            getattr(bigger, name)[:na] = old[:na]
    return bigger


@njit(cache=True)
def zero_input(u_low, u_high):
    """The zero input clipped to the input box: what a planner applies or assumes when it
    has nothing better (a terminal root, a failed MPC proposal, the leaf value's input)."""
    return np.minimum(np.maximum(np.zeros(u_low.size), u_low), u_high)


@njit(cache=True)
def _add_belief(tree, mean, cov, parent, depth, reward):
    i = tree.count[0]
    tree.count[0] = i + 1
    tree.b_mean[i] = mean
    tree.b_cov[i] = cov
    tree.b_n[i] = 0
    tree.b_depth[i] = depth
    tree.b_parent[i] = parent
    tree.b_reward[i] = reward
    tree.b_head[i] = tree.b_tail[i] = -1
    tree.b_kids[i] = 0
    tree.b_next[i] = -1
    if depth > tree.count[2]:
        tree.count[2] = depth
    if parent >= 0:
        _append(tree.a_head, tree.a_tail, tree.a_kids, tree.b_next, parent, i)
    return i


@njit(cache=True)
def _append(head, tail, kids, next_sibling, owner, item):
    """Append ``item`` to the child list of ``owner`` (kept as head, tail and count, with
    the items linked through ``next_sibling``)."""
    if tail[owner] < 0:
        head[owner] = item
    else:
        next_sibling[tail[owner]] = item
    tail[owner] = item
    kids[owner] += 1


@njit(cache=True)
def _add_action(tree, node, u):
    """Add ``u`` below belief ``node`` unless it is there already (DPW's repeat check)."""
    j = tree.b_head[node]
    while j >= 0:
        same = True
        for k in range(u.shape[0]):
            if tree.a_u[j, k] != u[k]:
                same = False
                break
        if same:
            return
        j = tree.a_next[j]
    j = tree.count[1]
    tree.count[1] = j + 1
    tree.a_u[j] = u
    tree.a_n[j] = 0
    tree.a_q[j] = 0.0
    tree.a_parent[j] = node
    tree.a_head[j] = tree.a_tail[j] = -1
    tree.a_kids[j] = 0
    tree.a_next[j] = -1
    _append(tree.b_head, tree.b_tail, tree.b_kids, tree.a_next, node, j)


@njit(cache=True)
def _ucb_choice(tree, node, c, relative):
    """The action of highest ``Q + c' sqrt(log N / N_a)`` below ``node``; an untried one
    first, the earliest added among equals. ``c' = c``, or with ``relative`` ``c`` times the
    spread of the node's tried Q values (their largest magnitude while they are all equal),
    so that the choice does not change when every reward is scaled."""
    total = tree.b_n[node]
    log_total = math.log(total) if total > 0 else 0.0
    scale = 1.0
    if relative:
        low, high = math.inf, -math.inf
        j = tree.b_head[node]
        while j >= 0:
            if tree.a_n[j] == 0:
                return j
            low = min(low, tree.a_q[j])
            high = max(high, tree.a_q[j])
            j = tree.a_next[j]
        scale = high - low if high > low else max(abs(low), abs(high))
    best, best_value = -1, -math.inf
    j = tree.b_head[node]
    while j >= 0:
        n = tree.a_n[j]
        if n == 0:
            return j
        value = tree.a_q[j] + c * scale * math.sqrt(log_total / n)
        if value > best_value:
            best, best_value = j, value
        j = tree.a_next[j]
    return best


@njit(cache=True)
def _nth_child(tree, a, k):
    i = tree.a_head[a]
    for _ in range(k):
        i = tree.b_next[i]
    return i


@template
def iterate(
    model, action_params, value_params, tree, settings, belief_levels, iterations, rng,
    path_b, path_a, path_r, *, next_action, estimate_value,
):  # fmt: skip
    """Run ``iterations`` DPW iterations on ``tree`` (MCTS.jl's ``simulate``, with the
    recursion unrolled into a descent that records its path and a backup along it; with
    ``legacy``, v0.2.0's: an expansion returns its reward plus the leaf value undiscounted
    and leaves its own node as it was, and the depth running out is worth 0)."""
    depth_limit, c, relative, k_a, alpha_a, k_s, alpha_s, gamma, legacy = settings
    for _ in range(iterations):
        node, remaining, length, leaf = 0, depth_limit, 0, 0.0
        while True:
            mean, cov = tree.b_mean[node], tree.b_cov[node]
            if model.is_terminal(model.data, mean, cov):
                leaf = 0.0
                break
            if remaining == 0:
                leaf = 0.0 if legacy else estimate_value(value_params, model, mean, cov, 0, rng)
                break
            if tree.b_kids[node] <= k_a * tree.b_n[node] ** alpha_a:
                _add_action(tree, node, next_action(action_params, model, mean, cov, rng))
            a = _ucb_choice(tree, node, c, relative)
            path_b[length], path_a[length] = node, a
            depth = tree.b_depth[node]
            kids = tree.a_kids[a]
            stochastic = depth < belief_levels
            if kids == 0 or (stochastic and kids <= k_s * tree.a_n[a] ** alpha_s):
                u = tree.a_u[a]
                if stochastic:
                    normals = rng.standard_normal(model.noise_size)
                    m2, c2, r = model.generate(model.data, mean, cov, u, normals)
                else:
                    m2, r = model.propagate(model.data, mean, cov, u)
                    c2 = cov
                child = _add_belief(tree, m2, c2, a, depth + 1, r)
                leaf = estimate_value(value_params, model, m2, c2, remaining - 1, rng)
                if legacy:
                    leaf += r
                else:
                    path_r[length] = r
                    length += 1
                break
            child = tree.a_head[a] if kids == 1 else _nth_child(tree, a, int(rng.random() * kids))
            path_r[length] = tree.b_reward[child]
            length += 1
            node, remaining = child, remaining - 1
        q = leaf
        for i in range(length - 1, -1, -1):
            q = path_r[i] + gamma * q
            b, a = path_b[i], path_a[i]
            tree.b_n[b] += 1
            tree.a_n[a] += 1
            tree.a_q[a] += (q - tree.a_q[a]) / tree.a_n[a]


class TreeSearch:
    """DPW on a :class:`TreeModel` with the given action proposals, leaf values and settings
    (which say how many levels below the root step by belief updates). ``search`` builds a
    fresh tree from a root belief and returns the root action of highest Q with the search's
    statistics.

    The search kernel is written out for the model's and plug-ins' kernels and loaded at
    the first search (from numba's cache when a process compiled it before; otherwise
    compiled, a few seconds), in ``compile_time_s``, before that search's clock and budget
    start."""

    def __init__(
        self,
        model: TreeModel,
        next_action: Plugin,
        estimate_value: Plugin,
        settings: SearchSettings | None = None,
    ) -> None:
        for name in MODEL_KERNELS:
            require_compiled(f"TreeModel.{name}", getattr(model, name))
        require_plugin("next_action", next_action)
        require_plugin("estimate_value", estimate_value)
        self.model = model
        self.next_action = next_action
        self.estimate_value = estimate_value
        self.settings = settings or SearchSettings()
        levels = self.settings.belief_levels
        self.belief_levels = self.settings.depth if levels is None else levels
        self.compile_time_s: float | None = None  # set by the first search
        self._kernel: Callable | None = None

    def search(
        self, root: GaussianBelief, rng: np.random.Generator, export_tree: bool = False
    ) -> tuple[np.ndarray, TreeStatistics]:
        """Run the iterations (or until the time budget) from ``root``; the chosen input is
        the zero input, clipped to the box, when the root is terminal."""
        s = self.settings
        mean = np.array(root.mean, dtype=float)
        cov = np.array(root.cov, dtype=float)
        first = min(s.iterations, CHUNK)
        tree = _new_tree(min(s.iterations, 4096) + 1, first * s.depth + 1, mean.size,
                         self.model.u_low.size)  # fmt: skip
        _add_belief(tree, mean, cov, -1, 0, 0.0)
        compiled = (s.depth, s.exploration, s.exploration_scale == "q-range", s.k_action,
                    s.alpha_action, s.k_state, s.alpha_state, s.discount,
                    s.expansion_value == "mcts.jl-0.2")  # fmt: skip
        path_b = np.empty(s.depth, np.int64)
        path_a = np.empty(s.depth, np.int64)
        path_r = np.empty(s.depth)

        values = ModelValues.of(self.model)

        def arguments(chunk: int) -> tuple:
            return (
                values, self.next_action.params, self.estimate_value.params, tree, compiled,
                self.belief_levels, chunk, rng, path_b, path_a, path_r,
            )  # fmt: skip

        if self._kernel is None:  # compile (or load) before the clock starts
            compile_start = time.perf_counter()
            parts = {"next_action": self.next_action, "estimate_value": self.estimate_value}
            kernel = specialise(iterate, parts, self.model)
            signature = tuple(numba.typeof(v) for v in arguments(1))
            # The compiled entry point, called directly: the dispatcher would type every
            # argument again at each call (~0.3 ms for these nested tuples).
            self._kernel = kernel.compile(signature)
            self.compile_time_s = time.perf_counter() - compile_start
        start = time.perf_counter()
        deadline = start + s.time_budget_ms / 1e3
        done = 0
        while done < s.iterations:
            chunk = min(CHUNK, s.iterations - done)
            tree = _grown(tree, chunk, chunk * s.depth)
            self._kernel(*arguments(chunk))
            done += chunk
            if time.perf_counter() >= deadline:
                break
        elapsed = time.perf_counter() - start
        return self._choice(tree, done, elapsed, export_tree)

    def _choice(
        self, tree: _Tree, iterations: int, elapsed: float, export_tree: bool
    ) -> tuple[np.ndarray, TreeStatistics]:
        """The root action the settings' ``root_choice`` picks (the first added among
        equals) and the statistics."""
        children = _children(tree, 0)
        root_q = tree.a_q[children]
        if children.size:
            if self.settings.root_choice == "visits":  # most visited, then highest Q
                chosen = int(np.lexsort((-root_q, -tree.a_n[children]))[0])
            else:
                chosen = int(np.argmax(root_q))
            u = tree.a_u[children[chosen]].copy()
        else:
            chosen = -1
            u = zero_input(self.model.u_low, self.model.u_high)
        stats = TreeStatistics(
            iterations=iterations,
            belief_nodes=int(tree.count[0]),
            action_nodes=int(tree.count[1]),
            max_depth=int(tree.count[2]),
            search_time_s=elapsed,
            root_actions=tree.a_u[children].copy(),
            root_n=tree.a_n[children].copy(),
            root_q=root_q.copy(),
            chosen=chosen,
            tree=_arrays(tree) if export_tree else None,
        )
        return u, stats


def _children(tree: _Tree, node: int) -> np.ndarray:
    """The action children of belief ``node`` in the order they were added."""
    out = []
    j = int(tree.b_head[node])
    while j >= 0:
        out.append(j)
        j = int(tree.a_next[j])
    return np.array(out, dtype=np.int64)


def _arrays(tree: _Tree) -> TreeArrays:
    """The tree as :class:`TreeArrays`: belief nodes first (in creation order, so node 0 is
    the root), then action nodes. ``depth`` counts levels of the drawn tree: a belief ``d``
    transitions below the root is at ``2d``, its actions at ``2d + 1``."""
    nb, na = int(tree.count[0]), int(tree.count[1])
    b_parent, a_parent = tree.b_parent[:nb], tree.a_parent[:na]
    b_depth = tree.b_depth[:nb]
    action = np.full((nb + na, tree.a_u.shape[1]), np.nan)
    action[nb:] = tree.a_u[:na]
    mean = np.full((nb + na, tree.b_mean.shape[1]), np.nan)
    mean[:nb] = tree.b_mean[:nb]
    return TreeArrays(
        parent=np.concatenate((np.where(b_parent >= 0, b_parent + nb, -1), a_parent)),
        depth=np.concatenate((2 * b_depth, 2 * b_depth[a_parent] + 1)),
        is_action=np.concatenate((np.zeros(nb, bool), np.ones(na, bool))),
        n=np.concatenate((tree.b_n[:nb], tree.a_n[:na])),
        q=np.concatenate((np.full(nb, np.nan), tree.a_q[:na])),
        action=action,
        belief_mean=mean,
    )


class TreeSearchPlanner:
    """A :class:`planners.base.TreePlanner` that runs a fresh :class:`TreeSearch` at every
    decision, on ``model`` with the given plug-ins and settings (MCTS and QMDP are two
    settings of it: :mod:`planners.mcts`, :mod:`planners.qmdp`). Set ``export_tree`` to have
    the next decision's whole tree in its info. ``counters`` names running counts of the
    plug-ins (callables, e.g. the MPC proposal's calls and failures); each decision's info
    reports how much each grew during it."""

    def __init__(
        self,
        model: TreeModel,
        next_action: Plugin,
        estimate_value: Plugin,
        settings: SearchSettings | None = None,
    ) -> None:
        self.search = TreeSearch(model, next_action, estimate_value, settings)
        self.export_tree = False
        self.counters: dict[str, Callable[[], int]] = {}

    def act(
        self, belief: GaussianBelief, rng: np.random.Generator
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """The root action of highest Q; ``info["tree"]`` holds the search's statistics."""
        before = {name: count() for name, count in self.counters.items()}
        u, stats = self.search.search(belief, rng, export_tree=self.export_tree)
        info: dict[str, Any] = {
            "tree": stats,
            "search_time_ms": 1e3 * stats.search_time_s,
            "iterations": stats.iterations,
            "fallback": stats.chosen < 0,  # a terminal root: the zero input
        }
        info |= {name: count() - before[name] for name, count in self.counters.items()}
        return u, info

    def reset(self) -> None:
        """Nothing is carried between decisions: every search builds a new tree."""
