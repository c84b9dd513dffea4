"""The problem protocol planners are written against, and the planner protocol itself.

Planners know nothing of boxes: a problem hands them a Gaussian belief, an input box, a
reward, a generative model of the belief MDP (as compiled kernels, for tree search) and
(for MPC) a linear model with L1 weights at a given estimate. Anything that
implements these protocols can be planned on, including a 1-D toy with a known answer.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np


class GaussianBelief(NamedTuple):
    """A Gaussian belief ``N(mean, cov)`` over a problem's (hyper)state (a named tuple:
    cheap to create in tree search's inner loop)."""

    mean: np.ndarray
    cov: np.ndarray


@dataclass(frozen=True)
class LinearL1Model:
    """What certainty-equivalent MPC needs at one estimate: ``x' = A x + B u`` from ``x0``,
    cost ``sum state_weights.|x| + input_weights.|u|``, inputs in ``[-u_max, u_max]``."""

    a: np.ndarray
    b: np.ndarray
    x0: np.ndarray
    state_weights: np.ndarray
    input_weights: np.ndarray
    u_max: np.ndarray

    def validate(self) -> None:
        """Raise ValueError for inconsistent shapes or a negative weight or bound (the
        solvers' check of a model, made before anything is solved)."""
        n, m = self.b.shape
        expected = {"a": (n, n), "x0": (n,), "state_weights": (n,), "input_weights": (m,)}
        expected["u_max"] = (m,)
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise ValueError(
                    f"model.{name} has shape {getattr(self, name).shape}, expected {shape} "
                    f"for b of shape {(n, m)}"
                )
        for name in ("state_weights", "input_weights", "u_max"):
            if np.any(getattr(self, name) < 0):
                raise ValueError(f"model.{name} must be non-negative")


class LinearisableProblem(Protocol):
    """A problem MPC can plan on: a linear model with an L1 cost at a hyperstate estimate."""

    def linear_model(self, estimate: np.ndarray) -> LinearL1Model:
        """The linear model and cost at the estimate (a point of the problem's state space)."""
        ...


class TreeModel(NamedTuple):
    """A belief MDP as the compiled tree search needs it: the problem's data and its
    kernels, each a numba-compiled function (``@numba.njit``) taking ``data`` first.
    ``mean``/``cov`` are a Gaussian belief's arrays, ``u`` an input, ``rng`` a
    ``numpy.random.Generator`` (numba draws from the same stream).

    - ``generate(data, mean, cov, u, normals) -> (mean', cov', reward)``: a successor
      belief drawn from ``T(. | b, u)`` and the reward of ``(b, u)``: the belief MDP's
      ``G``, its randomness given as ``noise_size`` standard normal draws (so that a caller
      can hold them fixed: common random numbers).
    - ``propagate(data, mean, cov, u) -> (mean', reward)``: the mean stepped by the
      deterministic model, as if it were the true state (QMDP below the root).
    - ``is_terminal(data, mean, cov) -> bool``: planning stops at this belief.
    - ``reward(data, mean, cov, u) -> float``: the reward of ``u`` at the belief
      ``N(mean, cov)`` (the same as ``generate`` returns).
    - ``linearise(data, state) -> (A, B, x0, state_weights, input_weights, u_max)``: the
      linear model with L1 cost at a point of the state space, as in
      :class:`LinearL1Model` (for MPC proposals inside the tree).

    ``u_low``/``u_high`` bound the inputs.
    """

    data: tuple
    generate: Callable
    propagate: Callable
    is_terminal: Callable
    reward: Callable
    linearise: Callable
    u_low: np.ndarray
    u_high: np.ndarray
    noise_size: int


MODEL_KERNELS = ("generate", "propagate", "is_terminal", "reward", "linearise")


class ModelValues(NamedTuple):
    """A :class:`TreeModel`'s values without its kernels: what compiled searches and
    plug-ins receive as ``model`` (its kernels are bound by name, see
    :mod:`planners.specialise`)."""

    data: tuple
    u_low: np.ndarray
    u_high: np.ndarray
    noise_size: int

    @classmethod
    def of(cls, model: TreeModel) -> ModelValues:
        """The values of ``model``."""
        return cls(model.data, model.u_low, model.u_high, model.noise_size)


class Plugin(NamedTuple):
    """A plug-in of a search: a kernel, the parameters handed to it first, and the
    plug-ins it calls (``parts``: pairs of the kernel's keyword-only argument and the
    plug-in bound to it; see :mod:`planners.specialise`). ``next_action`` kernels:
    ``(params, model, mean, cov, rng) -> u``; ``estimate_value`` kernels: ``(params,
    model, mean, cov, remaining_depth, rng) -> value``."""

    kernel: Callable
    params: tuple
    parts: tuple[tuple[str, Plugin], ...] = ()


@dataclass(frozen=True)
class TreeArrays:
    """A whole search tree as plain arrays, one entry per node (belief and action nodes
    alike); node 0 is the root belief. Fields that do not apply to a node kind are NaN."""

    parent: np.ndarray  # int, -1 for the root
    depth: np.ndarray  # int, 0 at the root
    is_action: np.ndarray  # bool: action node (True) or belief node (False)
    n: np.ndarray  # visit count
    q: np.ndarray  # action value (NaN for belief nodes)
    action: np.ndarray  # (nodes, inputs); NaN rows for belief nodes
    belief_mean: np.ndarray  # (nodes, states); NaN rows for action nodes


@dataclass(frozen=True)
class TreeStatistics:
    """What a tree planner reports of one decision, as ``info["tree"]``: the search's size,
    the root's actions with their visit counts and values, the chosen one, and, when asked
    for (see ``Planner``), the whole tree."""

    iterations: int
    belief_nodes: int
    action_nodes: int
    max_depth: int
    search_time_s: float
    root_actions: np.ndarray  # (actions, inputs)
    root_n: np.ndarray  # (actions,)
    root_q: np.ndarray  # (actions,)
    chosen: int  # index into root_actions
    tree: TreeArrays | None = None


@runtime_checkable
class Planner(Protocol):
    """A policy on beliefs. ``act`` returns the input and a dict of diagnostics (timings,
    solver status, and for tree planners ``info["tree"]``, a ``TreeStatistics``); ``reset``
    clears per-episode state."""

    def act(
        self, belief: GaussianBelief, rng: np.random.Generator
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """The input to apply for this belief."""
        ...

    def reset(self) -> None:
        """Forget everything carried between decisions of one episode."""
        ...


@runtime_checkable
class TreePlanner(Planner, Protocol):
    """A planner that can hand over its whole search tree: the episode sets ``export_tree``
    before each decision, True on the steps whose tree is to be recorded, and the planner
    then fills ``TreeStatistics.tree`` in that decision's ``info["tree"]``."""

    export_tree: bool


@runtime_checkable
class ObservingPlanner(Planner, Protocol):
    """A planner that also sees the raw observations (a policy trained on them, say): the
    episode hands it each step's observation with ``observe``, after the step and before
    the next ``act``; ``reset`` means that none has been seen yet."""

    def observe(self, observation: np.ndarray) -> None:
        """The observation the last input produced."""
        ...
