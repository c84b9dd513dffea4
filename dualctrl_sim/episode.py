"""Algorithm 1 of the paper: policy -> truth -> observation -> estimator (the UKF by
default), for one episode.

Randomness: the episode's streams derive from ``SeedSequence(seed, spawn_key=(episode,))``:
initial conditions, truth noise, planner noise and the estimator's draws (a particle
filter's) are separate children, so changing the planner never changes the world's noise and
the same seed gives the same result bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable, Collection

import numpy as np

from dualctrl_sim.episode_log import EpisodeLog, decide, interrupted, runaway_reason
from dualctrl_sim.estimators.factory import make_estimator
from dualctrl_sim.interrupts import raise_if_received
from dualctrl_sim.policies import PolicySetup
from dualctrl_sim.results import EpisodeResult
from dualctrl_sim.scenario import Scenario
from dualctrl_sim.truth import make_truth
from planners.base import ObservingPlanner, Planner, TreePlanner

# A stream added later goes last: the children before it stay as they were.
STREAMS = ("initial", "truth", "planner", "estimator")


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
    progress: Callable[[int], object] | None = None,
) -> EpisodeResult:
    """Run one closed-loop episode and return its per-step record and summary.

    ``tree_steps``: the steps at which a tree planner (a ``planners.base.TreePlanner``) is
    asked for its whole tree, for the recording; ``progress(1)`` is called after each step
    (e.g. a progress bar's ``update``). A planner that observes (a
    ``planners.base.ObservingPlanner``) is shown each step's observation. Ctrl-C is
    KeyboardInterrupt, also where it came while
    a compiled kernel was calling back into Python (numba does, to build some objects), which
    turns it into a SystemError."""
    try:
        return _run_episode(scenario, policy, episode, tree_steps, progress)
    except SystemError as exc:
        if not interrupted(exc):
            raise
        raise KeyboardInterrupt from exc


def _run_episode(
    scenario: Scenario,
    policy: PolicySetup,
    episode: int,
    tree_steps: Collection[int],
    progress: Callable[[int], object] | None,
) -> EpisodeResult:
    """``run_episode``'s episode: Algorithm 1."""
    rngs = episode_streams(scenario.seed, episode)
    world = make_truth(scenario)
    estimator = make_estimator(scenario, noise_factor=policy.filter_noise_factor)
    initial = scenario.draw_initial_hyperstate(rngs["initial"])
    belief = scenario.initial_belief(initial, rngs["initial"])
    world.reset(rngs["truth"], initial)
    estimator.start(belief, rngs["estimator"])
    policy.planner.reset()
    log = EpisodeLog(scenario, policy.name, episode)
    log.start(world.state(), belief)
    # Overflow on the way to a runaway is reported as the episode's status, not as warnings.
    u_bound = scenario.u_bound
    with np.errstate(over="ignore", invalid="ignore"):
        for t in range(scenario.steps):
            raise_if_received()  # a Ctrl-C swallowed while a kernel compiled
            _request_tree(policy.planner, t in tree_steps)
            seen = policy.seen(belief, world.state())
            decision = decide(policy.planner, policy.name, seen, rngs["planner"], t, u_bound)
            observation = world.step(decision.u)
            _show(policy.planner, observation)
            try:
                filtered = estimator.step(belief, decision.u, observation)
            except np.linalg.LinAlgError as exc:
                log.run_away(f"the estimator's update failed ({exc})")
                break
            reason = runaway_reason(world.state(), filtered.belief)
            if reason:
                log.run_away(reason)
                break
            belief = filtered.belief
            log.record(decision, observation, filtered, world.state())
            if progress is not None:
                progress(1)
    return log.result()


def _show(planner: Planner, observation: np.ndarray) -> None:
    """Hand an observing planner the step's observation."""
    if isinstance(planner, ObservingPlanner):
        planner.observe(observation)


def _request_tree(planner: Planner, wanted: bool) -> None:
    """Ask a tree planner to hand over its next tree, or not."""
    if isinstance(planner, TreePlanner):
        planner.export_tree = wanted
