"""An explicit dual MPC: certainty-equivalent MPC's cost plus what each first input
teaches, both computed without sampling noise.

At each decision ``K`` candidate first inputs are drawn, as the rollout planner draws them
(:mod:`planners.rollout`): the base policy's input (CE-MPC at the belief's mean), Gaussian
perturbations of it, and uniform draws from the input box. Each candidate ``u`` is scored
by

    J(u) = C(u) - weight * sum_k s_k P'_kk(u) / P_kk,
    C(u) = R(b, u) + sum_{d=1..D} discount^d R(b_d, pi(b_d)) + discount^(D+1) V(b_(D+1))

- ``m'(u)`` and ``P'(u)`` are the belief after ``u`` with the observation the filter
  predicts (the problem's generative model with every random draw zero: the belief's mean
  stepped without process noise and observed without sensor noise). The covariance of a
  Gaussian filter's update does not depend on the measured value, so ``P'(u)`` is exactly
  the covariance the filter will hold after ``u``, whatever is observed.
- ``C(u)`` is the CE return of ``u``: the first step, then ``D`` closed-loop steps of the
  base policy ``pi`` (CE-MPC at each belief's mean), each belief ``b_d`` stepped with the
  predicted observation, then ``V``, the value of the certainty-equivalent plan from a
  belief's mean (a leaf-value plug-in, e.g. :func:`planners.leaf_values.mpc_plan_value`).
  The closed-loop steps are there because the plan's value alone is a critic that a choice
  among many candidates exploits: told the parameters, picking the best of random
  candidates by ``R + discount V`` loses to CE-MPC itself (docs/dual_conditions.md).
- ``s_k = |V(m + sigma_k e_k) - 2 V(m) + V(m - sigma_k e_k)|`` is how much that value moves
  over one standard deviation of the current belief along component ``k``, at second
  order: the spread of the value that uncertainty about ``k`` leaves open. Second order,
  because the first-order sensitivity vanishes where the value is even in a parameter (a
  gain of unknown sign). ``P'_kk / P_kk`` is the share of that uncertainty the candidate
  leaves (below 1 where the candidate's observation teaches about ``k``).

So the information term is the predicted posterior variance of each component, weighted by
what the value is sensitive to, in units of reward; ``weight`` trades it against the CE
part (0: the candidate of best one-step-then-CE return, which teaches nothing on purpose).
Dual MPC in the sense of the control literature (an explicit dual controller: a
cost that rewards the anticipated reduction of uncertainty, e.g. Mesbah, "Stochastic model
predictive control with active uncertainty learning", 2018); the choice of this term is
this benchmark's (docs/FIDELITY.md).

The planner knows nothing of boxes: the base policy is a ``next_action`` plug-in, the value
an ``estimate_value`` plug-in, the problem a :class:`planners.base.TreeModel`. The whole
decision runs in one compiled, cached function (:mod:`planners.specialise`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from planners.base import GaussianBelief, ModelValues, Plugin, TreeModel
from planners.rollout import candidate_statistics, check_candidates, draw_candidates_into
from planners.specialise import require_compiled, require_plugin, specialise, template


@dataclass(frozen=True)
class DualMPCSettings:
    """How many candidates (``candidates``, the base policy's input among them, ``uniform``
    of them uniform draws from the box, the rest perturbations of the base input with a
    standard deviation of ``perturbation`` times the box's half-width), the ``discount`` of
    the return after the first step, the ``rollout_depth`` ``D`` of closed-loop base-policy
    steps before the value, and the information term's ``weight``."""

    candidates: int = 16
    uniform: int = 6
    perturbation: float = 0.3
    discount: float = 0.99
    weight: float = 0.3
    rollout_depth: int = 9

    def __post_init__(self) -> None:
        check_candidates(self.candidates, self.uniform, self.perturbation)
        if self.rollout_depth < 0:
            raise ValueError(f"rollout_depth: must be non-negative, got {self.rollout_depth}")
        if not (math.isfinite(self.weight) and self.weight >= 0):
            raise ValueError(f"weight: must be a non-negative number, got {self.weight}")
        if not 0 < self.discount < 1:
            raise ValueError(f"discount: must be in (0, 1), got {self.discount}")


@template
def decide(
    model, base_params, value_params, mean, cov, settings, rng, candidates, scores, spread, *,
    base, value,
):  # fmt: skip
    """Draw the candidates into ``candidates``, the value's spread along each component
    into ``spread`` and each candidate's score into ``scores``, columns: the score, the CE
    part ``C`` and the information penalty."""
    count, uniform, perturbation, discount, weight, depth = settings
    candidates[0] = base(base_params, model, mean, cov, rng)
    draw_candidates_into(candidates, model.u_low, model.u_high, uniform, perturbation, rng)
    centre = value(value_params, model, mean, cov, 0, rng)
    shifted = mean.copy()
    for k in range(mean.size):
        spread[k] = 0.0
        if cov[k, k] > 0.0:
            sigma = math.sqrt(cov[k, k])
            shifted[k] = mean[k] + sigma
            up = value(value_params, model, shifted, cov, 0, rng)
            shifted[k] = mean[k] - sigma
            down = value(value_params, model, shifted, cov, 0, rng)
            shifted[k] = mean[k]
            spread[k] = abs(up - 2.0 * centre + down)
    quiet = np.zeros(model.noise_size)  # the predicted observation: every draw zero
    for j in range(count):
        new_mean, new_cov, reward = model.generate(model.data, mean, cov, candidates[j], quiet)
        ce, weight_d, m, p = reward, discount, new_mean, new_cov
        for _ in range(depth):
            if model.is_terminal(model.data, m, p):
                break
            u = base(base_params, model, m, p, rng)
            m, p, r = model.generate(model.data, m, p, u, quiet)
            ce += weight_d * r
            weight_d *= discount
        ce += weight_d * value(value_params, model, m, p, 0, rng)
        penalty = 0.0
        for k in range(mean.size):
            if spread[k] > 0.0:
                penalty += spread[k] * new_cov[k, k] / cov[k, k]
        scores[j, 0] = ce - weight * penalty
        scores[j, 1] = ce
        scores[j, 2] = penalty


class DualMPCPlanner:
    """A :class:`planners.base.Planner`: the candidate first input of best dual score
    ``J(u)`` (module docstring) on ``model``, with ``base`` proposing the CE input and
    ``value`` valuing a belief's mean. Each decision's info reports the candidates and their
    scores as a one-level ``TreeStatistics`` (so recordings draw them as a tree's root),
    the information penalty of the chosen input and of CE-MPC's (``info_penalty``,
    ``ce_info_penalty``), and ``counters`` as in
    :class:`planners.tree_search.TreeSearchPlanner`.

    The decision kernel is written out for the model's and plug-ins' kernels and loaded at
    the first decision (from numba's cache when a process compiled it before), in
    ``compile_time_s``, before that decision's clock starts."""

    def __init__(
        self,
        model: TreeModel,
        base: Plugin,
        value: Plugin,
        settings: DualMPCSettings | None = None,
    ) -> None:
        for name in ("generate", "is_terminal"):
            require_compiled(f"TreeModel.{name}", getattr(model, name))
        require_plugin("base policy", base)
        require_plugin("value", value)
        self.model, self.base, self.value = model, base, value
        self.settings = settings or DualMPCSettings()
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
        scores = np.empty((s.candidates, 3))
        spread = np.empty(mean.size)
        compiled = (s.candidates, s.uniform, float(s.perturbation), float(s.discount),
                    float(s.weight), s.rollout_depth)  # fmt: skip
        arguments = (ModelValues.of(self.model), self.base.params, self.value.params, mean, cov,
                     compiled, rng, candidates, scores, spread)  # fmt: skip
        if self._kernel is None:  # compile (or load) before the clock starts
            start = time.perf_counter()
            kernel = specialise(decide, {"base": self.base, "value": self.value}, self.model)
            self._kernel = kernel.compile(tuple(numba.typeof(v) for v in arguments))
            self.compile_time_s = time.perf_counter() - start
        start = time.perf_counter()
        self._kernel(*arguments)
        elapsed = time.perf_counter() - start
        chosen = int(np.argmax(scores[:, 0]))  # the first of equals: CE-MPC's own among them
        visits = np.ones(s.candidates, dtype=np.int64)
        stats = candidate_statistics(candidates, visits, scores[:, 0], chosen, 1, elapsed)
        info: dict[str, Any] = {
            "tree": stats,
            "search_time_ms": 1e3 * elapsed,
            "fallback": False,
            "info_penalty": float(scores[chosen, 2]),
            "ce_info_penalty": float(scores[0, 2]),
        }
        info |= {name: count() - before[name] for name, count in self.counters.items()}
        return candidates[chosen].copy(), info

    def reset(self) -> None:
        """Nothing is carried between decisions."""
