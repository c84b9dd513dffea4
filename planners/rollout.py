"""A rollout (policy-improvement) planner on a belief MDP: one step of policy iteration over a
base policy, evaluated by simulation.

At each decision ``K`` candidate first inputs are drawn: the base policy's own input at the
belief, Gaussian perturbations of it, and uniform draws from the input box. Each is scored
by ``M`` closed-loop rollouts through the problem's generative model (every transition a
belief update, so a candidate that teaches the filter something is seen to pay off through
the base policy's better later decisions): the candidate first, then the base policy for
the rest of the horizon, then a tail value (a leaf-value plug-in) at the belief reached.
All candidates face the same random draws (common random numbers: rollout ``m`` of every
candidate uses the same standard normals), so their scores differ by what the candidates
do, not by luck. The candidate of best mean discounted return is applied.

The planner knows nothing of boxes: the base policy is a ``next_action``-style plug-in
(:mod:`planners.actions`; e.g. certainty-equivalent MPC at the belief mean), the tail a
``estimate_value`` plug-in (:mod:`planners.leaf_values`), the problem a
:class:`planners.base.TreeModel`. The whole decision runs in one compiled function.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numba import njit

from planners.base import GaussianBelief, ModelValues, Plugin, TreeModel, TreeStatistics
from planners.specialise import require_compiled, require_plugin, specialise, template


@dataclass(frozen=True)
class RolloutSettings:
    """How many candidates (``candidates``, the base policy's input among them, ``uniform``
    of them drawn uniformly from the box, the rest perturbations of the base input with a
    standard deviation of ``perturbation`` times the box's half-width), how many rollouts
    per candidate (``samples``), how many steps each (``horizon``, the candidate's own
    included) and the ``discount``. A candidate replaces the base policy's input only if its
    mean return beats the base's by more than ``confidence`` standard errors of their
    paired difference (0: the best mean wins)."""

    candidates: int = 8
    uniform: int = 3
    perturbation: float = 0.3
    samples: int = 8
    horizon: int = 10
    discount: float = 0.99
    confidence: float = 2.0

    def __post_init__(self) -> None:
        check_candidates(self.candidates, self.uniform, self.perturbation)
        for name in ("samples", "horizon"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be at least 1, got {getattr(self, name)}")
        if not 0 < self.discount < 1:
            raise ValueError(f"discount: must be in (0, 1), got {self.discount}")
        if not (math.isfinite(self.confidence) and self.confidence >= 0):
            raise ValueError(f"confidence: must be non-negative, got {self.confidence}")


def check_candidates(candidates: int, uniform: int, perturbation: float) -> None:
    """ValueError unless the candidates' settings make sense: at least one candidate, fewer
    uniform draws than candidates (one is the base policy's), a non-negative perturbation."""
    if candidates < 1:
        raise ValueError(f"candidates: must be at least 1, got {candidates}")
    if not 0 <= uniform < candidates:
        raise ValueError(
            f"uniform: must be in [0, candidates - 1] (one candidate is the base "
            f"policy's), got {uniform}"
        )
    if not (math.isfinite(perturbation) and perturbation >= 0):
        raise ValueError(f"perturbation: must be a non-negative number, got {perturbation}")


@njit(cache=True)
def draw_candidates_into(candidates, low, high, uniform, perturbation, rng):
    """Candidates 1 on, beside the base policy's input in ``candidates[0]``: Gaussian
    perturbations of it (``perturbation`` times the box's half-width), then ``uniform``
    uniform draws from the box, each clipped to the box."""
    count = candidates.shape[0]
    for k in range(1, count):
        if k <= count - 1 - uniform:
            u = candidates[0] + perturbation * 0.5 * (high - low) * rng.standard_normal(low.size)
        else:
            u = low + (high - low) * rng.random(low.size)
        candidates[k] = np.minimum(np.maximum(u, low), high)


def candidate_statistics(
    candidates: np.ndarray, visits: np.ndarray, scores: np.ndarray, chosen: int, depth: int,
    elapsed: float,
) -> TreeStatistics:  # fmt: skip
    """A decision over candidate first inputs as a one-level tree: the candidates as the
    root's actions, with their visits and scores (so recordings draw them as a root)."""
    return TreeStatistics(
        iterations=int(visits.sum()),
        belief_nodes=1,
        action_nodes=candidates.shape[0],
        max_depth=depth,
        search_time_s=elapsed,
        root_actions=candidates.copy(),
        root_n=visits,
        root_q=scores.copy(),
        chosen=chosen,
    )


@template
def decide(
    model, base_params, tail_params, mean, cov, settings, rng, candidates, returns, *, base,
    tail,
):  # fmt: skip
    """Draw the candidates into ``candidates`` and the discounted return of each of their
    rollouts into ``returns`` (candidates x samples)."""
    count, uniform, perturbation, samples, horizon, discount = settings
    candidates[0] = base(base_params, model, mean, cov, rng)
    draw_candidates_into(candidates, model.u_low, model.u_high, uniform, perturbation, rng)
    normals = rng.standard_normal((samples, horizon, model.noise_size))
    for k in range(count):
        for m in range(samples):
            b_mean, b_cov = mean, cov
            ret, weight = 0.0, 1.0
            ended = False
            for h in range(horizon):
                if model.is_terminal(model.data, b_mean, b_cov):
                    ended = True
                    break
                u = candidates[k] if h == 0 else base(base_params, model, b_mean, b_cov, rng)
                b_mean, b_cov, r = model.generate(model.data, b_mean, b_cov, u, normals[m, h])
                ret += weight * r
                weight *= discount
            if not ended:
                ret += weight * tail(tail_params, model, b_mean, b_cov, 0, rng)
            returns[k, m] = ret


class RolloutPlanner:
    """A :class:`planners.base.Planner`: the candidate first input of best mean return over
    closed-loop rollouts of ``base`` through ``model``, ended by ``tail``. Each decision's
    info reports the candidates and their scores as a one-level ``TreeStatistics`` (the
    candidates as the root's actions, ``samples`` visits each), so recordings draw them as
    they draw a tree's root; ``counters`` as in :class:`planners.tree_search.TreeSearchPlanner`.

    The decision kernel is written out for the model's and plug-ins' kernels and loaded at
    the first decision (from numba's cache when a process compiled it before; otherwise
    compiled, a few seconds), in ``compile_time_s``, before that decision's clock starts."""

    def __init__(
        self,
        model: TreeModel,
        base: Plugin,
        tail: Plugin,
        settings: RolloutSettings | None = None,
    ) -> None:
        for name in ("generate", "is_terminal"):
            require_compiled(f"TreeModel.{name}", getattr(model, name))
        require_plugin("base policy", base)
        require_plugin("tail value", tail)
        self.model, self.base, self.tail = model, base, tail
        self.settings = settings or RolloutSettings()
        self.counters: dict[str, Any] = {}
        self.compile_time_s: float | None = None
        self._kernel: Any = None

    def act(
        self, belief: GaussianBelief, rng: np.random.Generator
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """The best candidate's input; ``info["tree"]`` holds the candidates' scores."""
        s = self.settings
        before = {name: count() for name, count in self.counters.items()}
        mean = np.array(belief.mean, dtype=float)
        cov = np.array(belief.cov, dtype=float)
        candidates = np.empty((s.candidates, self.model.u_low.size))
        returns = np.empty((s.candidates, s.samples))
        compiled = (s.candidates, s.uniform, s.perturbation, s.samples, s.horizon, s.discount)
        arguments = (ModelValues.of(self.model), self.base.params, self.tail.params, mean, cov,
                     compiled, rng, candidates, returns)  # fmt: skip
        if self._kernel is None:  # compile (or load) before the clock starts
            start = time.perf_counter()
            kernel = specialise(decide, {"base": self.base, "tail": self.tail}, self.model)
            self._kernel = kernel.compile(tuple(numba.typeof(v) for v in arguments))
            self.compile_time_s = time.perf_counter() - start
        start = time.perf_counter()
        self._kernel(*arguments)
        elapsed = time.perf_counter() - start
        chosen = _choice(returns, s.confidence)
        visits = np.full(s.candidates, s.samples)
        stats = candidate_statistics(candidates, visits, returns.mean(axis=1), chosen,
                                     s.horizon, elapsed)  # fmt: skip
        info: dict[str, Any] = {
            "tree": stats,
            "search_time_ms": 1e3 * elapsed,
            "fallback": False,
        }
        info |= {name: count() - before[name] for name, count in self.counters.items()}
        return candidates[chosen].copy(), info

    def reset(self) -> None:
        """Nothing is carried between decisions."""


def _choice(returns: np.ndarray, confidence: float) -> int:
    """The candidate of best mean return among those that beat the base policy's (row 0)
    by more than ``confidence`` standard errors of the paired difference; the base's own
    when none does."""
    scores = returns.mean(axis=1)
    if confidence == 0.0 or returns.shape[1] < 2:
        return int(np.argmax(scores))
    differences = returns - returns[0]
    standard_error = differences.std(axis=1, ddof=1) / np.sqrt(returns.shape[1])
    better = differences.mean(axis=1) > confidence * standard_error
    better[0] = True
    return int(np.argmax(np.where(better, scores, -np.inf)))
