"""What an episode keeps of each step, filled in as Algorithm 1 runs: the true hyperstate,
the belief, the input, the reward scored on the truth, the observation, the decision's time
and info, and the filter's health (the paper's divergence statistic, repairs)."""

from __future__ import annotations

import time
from typing import Any, NamedTuple

import numpy as np

from dualctrl_sim.estimators.base import FilterStep, divergence_statistic
from dualctrl_sim.model import N_HYPER, N_INPUT, N_STATE, reward_compiled
from dualctrl_sim.results import EpisodeResult
from dualctrl_sim.scenario import Scenario
from planners.base import GaussianBelief, Planner


class PlannerFault(RuntimeError):
    """A planner failed at run time (it raised, or returned something that is not an
    input): reported as one line naming the planner and the step, exit code 1."""

    def __init__(self, planner: str, step: int, fault: str) -> None:
        super().__init__(f"planner {planner!r} failed at step {step}: {fault}")


def interrupted(exc: BaseException) -> bool:
    """Whether ``exc`` is Ctrl-C in disguise: a KeyboardInterrupt that came while a compiled
    kernel was calling back into Python (numba does, to build some objects), which numba
    turns into a SystemError caused by it."""
    cause = exc.__cause__
    while cause is not None and not isinstance(cause, KeyboardInterrupt):
        cause = cause.__cause__
    return cause is not None


class Decision(NamedTuple):
    """One decision: the input applied (clipped to the box), the planner's info and its
    wall time."""

    u: np.ndarray
    info: dict[str, Any]
    seconds: float


def decide(
    planner: Planner, name: str, belief: GaussianBelief, rng: np.random.Generator, step: int,
    u_bound: np.ndarray,
) -> Decision:  # fmt: skip
    """Ask ``planner`` for its input at ``belief``, timed. A planner that raises, or returns
    anything but a finite input of the right shape and a dict, is a PlannerFault naming the
    planner, the step and the fault (the original exception as its cause)."""
    t0 = time.perf_counter()
    try:
        u, info = planner.act(belief, rng)
    except Exception as exc:
        if interrupted(exc):
            raise KeyboardInterrupt from exc
        raise PlannerFault(name, step, f"{type(exc).__name__}: {exc}") from exc
    seconds = time.perf_counter() - t0
    try:
        u = np.asarray(u, dtype=float)
    except (TypeError, ValueError):
        raise PlannerFault(name, step, f"returned an input that is not numbers: {u!r}") from None
    if u.shape != (N_INPUT,) or not np.all(np.isfinite(u)):
        raise PlannerFault(
            name, step, f"returned an invalid input {u!r} (need {N_INPUT} finite numbers)"
        )
    if not isinstance(info, dict):
        raise PlannerFault(name, step, f"returned info of type {type(info).__name__}, not a dict")
    return Decision(np.clip(u, -u_bound, u_bound), info, seconds)


def runaway_reason(true_hyperstate: np.ndarray, belief: GaussianBelief) -> str:
    """Why an episode cannot go on after a step (its truth or belief is no longer finite),
    or an empty string if it can."""
    if not np.all(np.isfinite(true_hyperstate)):
        return "the true hyperstate is not finite"
    if not (np.all(np.isfinite(belief.mean)) and np.all(np.isfinite(belief.cov))):
        return "the belief is not finite"
    return ""


class EpisodeLog:
    """Per-step arrays of one episode, preallocated; ``start`` records the state before the
    first step, ``record`` each step, ``result`` hands them over as an EpisodeResult."""

    def __init__(self, scenario: Scenario, planner: str, episode: int) -> None:
        steps = scenario.steps
        self.scenario, self.planner, self.episode = scenario, planner, episode
        self._state_w = scenario.reward_weights.state_vector()
        self._input_w = scenario.reward_weights.input_vector()
        self.true_xi = np.empty((steps + 1, N_HYPER))
        self.means = np.empty((steps + 1, N_HYPER))
        self.covs = np.empty((steps + 1, N_HYPER, N_HYPER))
        self.divergence = np.empty(steps + 1)
        self.param_divergence = np.empty(steps + 1)
        self.actions = np.empty((steps, N_INPUT))
        self.rewards = np.empty(steps)
        self.observations = np.empty((steps, len(scenario.channels)))
        self.decision_s = np.empty(steps)
        self.repairs = np.zeros(steps, dtype=np.int64)
        self.fallbacks = 0
        self.infos: list[dict[str, Any]] = []
        self.runaway = ""
        self._t = 0

    def start(self, true_hyperstate: np.ndarray, belief: GaussianBelief) -> None:
        """The truth and the belief before the first step."""
        self._state(0, true_hyperstate, belief)

    def record(
        self, decision: Decision, observation: np.ndarray, filtered: FilterStep,
        true_hyperstate: np.ndarray,
    ) -> None:  # fmt: skip
        """One step: its decision, the observation it produced, the filter's step on it and
        the truth after it. The reward is scored on the truth before the step."""
        t = self._t
        self.actions[t] = decision.u
        self.rewards[t] = reward_compiled(self.true_xi[t], decision.u, self._state_w, self._input_w)
        self.decision_s[t] = decision.seconds
        self.fallbacks += int(bool(decision.info.get("fallback", False)))
        self.infos.append(decision.info)
        self.observations[t] = observation
        self.repairs[t] = filtered.repairs
        self._t = t + 1
        self._state(t + 1, true_hyperstate, filtered.belief)

    def run_away(self, reason: str) -> None:
        """Stop the log before the step it is at: that step's truth or belief broke down."""
        self.runaway = f"runaway at step {self._t}: {reason}"

    def _state(self, k: int, true_hyperstate: np.ndarray, belief: GaussianBelief) -> None:
        self.true_xi[k] = true_hyperstate
        self.means[k] = belief.mean
        self.covs[k] = belief.cov
        error = true_hyperstate - belief.mean
        self.divergence[k] = divergence_statistic(error, belief.cov)
        self.param_divergence[k] = divergence_statistic(
            error[N_STATE:], belief.cov[N_STATE:, N_STATE:]
        )

    def result(self) -> EpisodeResult:
        """The whole episode's record: its steps up to a runaway, if it ran away."""
        steps, states = self._t, self._t + 1
        return EpisodeResult(
            planner=self.planner,
            scenario=self.scenario,
            episode=self.episode,
            true_hyperstate=self.true_xi[:states],
            belief_mean=self.means[:states],
            belief_cov=self.covs[:states],
            action=self.actions[:steps],
            reward=self.rewards[:steps],
            observation=self.observations[:steps],
            decision_time_s=self.decision_s[:steps],
            divergence_stat=self.divergence[:states],
            param_divergence_stat=self.param_divergence[:states],
            ukf_repairs=self.repairs[:steps],
            planner_fallbacks=self.fallbacks,
            planner_info=tuple(self.infos),
            runaway=self.runaway,
        )
