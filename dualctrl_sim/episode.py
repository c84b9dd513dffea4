"""Algorithm 1 of the paper: policy -> truth -> observation -> UKF, for one episode.

Randomness: the episode's streams derive from ``SeedSequence(seed, spawn_key=(episode,))``:
initial conditions, truth noise and planner noise are separate children, so changing the
planner never changes the world's noise and the same seed gives the same result bit for bit.
"""

from __future__ import annotations

import time
from collections.abc import Collection

import numpy as np

from dualctrl_sim.model import N_HYPER, N_STATE, reward_compiled
from dualctrl_sim.policies import PolicySetup
from dualctrl_sim.results import EpisodeResult
from dualctrl_sim.scenario import Scenario
from dualctrl_sim.truth import make_truth
from dualctrl_sim.ukf import divergence_statistic
from planners.base import GaussianBelief

STREAMS = ("initial", "truth", "planner")


def episode_streams(seed: int, episode: int) -> dict[str, np.random.Generator]:
    """Independent generators of one episode, named by what they drive."""
    children = np.random.SeedSequence(seed, spawn_key=(episode,)).spawn(len(STREAMS))
    return {
        name: np.random.default_rng(child) for name, child in zip(STREAMS, children, strict=True)
    }


def run_episode(
    scenario: Scenario,
    policy: PolicySetup,
    episode: int = 0,
    tree_steps: Collection[int] = (),
) -> EpisodeResult:
    """Run one closed-loop episode and return its per-step record and summary.

    ``tree_steps``: the steps at which a tree planner (one with an ``export_tree``
    attribute) is asked for its whole tree, for the recording. Ctrl-C is KeyboardInterrupt,
    also where it came while a compiled kernel was calling back into Python (numba does, to
    build some objects), which turns it into a SystemError."""
    try:
        return _run_episode(scenario, policy, episode, tree_steps)
    except SystemError as exc:
        cause = exc.__cause__
        while cause is not None and not isinstance(cause, KeyboardInterrupt):
            cause = cause.__cause__
        if cause is None:
            raise
        raise KeyboardInterrupt from exc


def _run_episode(
    scenario: Scenario, policy: PolicySetup, episode: int, tree_steps: Collection[int]
) -> EpisodeResult:
    """``run_episode``'s episode."""
    rngs = episode_streams(scenario.seed, episode)
    state_w = scenario.reward_weights.state_vector()
    input_w = scenario.reward_weights.input_vector()
    u_bound = scenario.u_bound
    ukf = scenario.make_ukf(noise_factor=policy.filter_noise_factor)
    truth = make_truth(scenario)
    xi0 = scenario.draw_initial_hyperstate(rngs["initial"])
    belief = scenario.initial_belief(xi0, rngs["initial"])
    truth.reset(rngs["truth"], xi0)
    policy.planner.reset()

    steps = scenario.steps
    true_xi = np.empty((steps + 1, N_HYPER))
    means = np.empty((steps + 1, N_HYPER))
    covs = np.empty((steps + 1, N_HYPER, N_HYPER))
    actions = np.empty((steps, 3))
    rewards = np.empty(steps)
    observations = np.empty((steps, 9))
    decision_s = np.empty(steps)
    divergence = np.empty(steps + 1)
    param_divergence = np.empty(steps + 1)
    repairs = np.zeros(steps, dtype=np.int64)
    fallbacks = 0
    infos: list[dict] = []
    exports_tree = hasattr(policy.planner, "export_tree")
    zero_cov = np.zeros((N_HYPER, N_HYPER))

    def record_belief(k: int) -> None:
        true_xi[k] = truth.state()
        means[k] = belief.mean
        covs[k] = belief.cov
        error = true_xi[k] - belief.mean
        divergence[k] = divergence_statistic(error, belief.cov)
        param_divergence[k] = divergence_statistic(error[N_STATE:], belief.cov[N_STATE:, N_STATE:])

    record_belief(0)
    for t in range(steps):
        seen = GaussianBelief(true_xi[t].copy(), zero_cov) if policy.observes_truth else belief
        if exports_tree:
            policy.planner.export_tree = t in tree_steps
        t0 = time.perf_counter()
        u, info = policy.planner.act(seen, rngs["planner"])
        decision_s[t] = time.perf_counter() - t0
        fallbacks += int(bool(info.get("fallback", False)))
        infos.append(info)
        u = np.asarray(u, dtype=float)
        if u.shape != (3,) or not np.all(np.isfinite(u)):
            raise ValueError(f"planner {policy.name!r} returned an invalid input {u!r} at step {t}")
        u = np.clip(u, -u_bound, u_bound)
        actions[t] = u
        rewards[t] = reward_compiled(true_xi[t], u, state_w, input_w)  # scored on the truth
        observations[t] = truth.step(u)
        step = ukf.step(belief, u, observations[t])
        belief = step.belief
        repairs[t] = step.repairs
        record_belief(t + 1)

    return EpisodeResult(
        planner=policy.name,
        scenario=scenario,
        episode=episode,
        true_hyperstate=true_xi,
        belief_mean=means,
        belief_cov=covs,
        action=actions,
        reward=rewards,
        observation=observations,
        decision_time_s=decision_s,
        divergence_stat=divergence,
        param_divergence_stat=param_divergence,
        ukf_repairs=repairs,
        planner_fallbacks=fallbacks,
        planner_info=tuple(infos),
    )
