"""What compiling costs a user (`dualctrl bench`): the first decision of a tree planner in a
new process with the compile cache warm (``mcts_warm_first_decision_s``: the tree search is
built from first-class functions that numba cannot cache, so every process compiles it),
and the whole cold compile, every planner and estimator from an empty cache
(``cold_compile_s``). Each is measured in a fresh Python process, as a user meets it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

from dualctrl_sim.scenario import ConfigError, Scenario

PLANNERS = ("mpc", "mpc-oracle", "mcts", "mcts-mpcleaf", "qmdp", "rollout")
ESTIMATORS = ("ukf", "iukf", "ekf", "pf")
CHILD = (
    "import json, sys; from dualctrl_sim.bench_compile import first_uses; "
    "print(json.dumps(first_uses(sys.argv[1].split(','), sys.argv[2].split(','))))"
)


def first_uses(planners: list[str], estimators: list[str]) -> dict[str, float]:
    """Seconds of each planner's first decision and each estimator's first step in this
    process (``estimators`` may be empty), at the default scenario's initial belief
    (``mcts-mpcleaf``: MCTS with the MPC leaf value)."""
    import numpy as np

    from dualctrl_sim.episode import episode_streams
    from dualctrl_sim.estimators import make_estimator
    from dualctrl_sim.policies import build_policy

    scenario = Scenario(steps=1)
    rngs = episode_streams(scenario.seed, 0)
    initial = scenario.draw_initial_hyperstate(rngs["initial"])
    belief = scenario.initial_belief(initial, rngs["initial"])
    out = {}
    for key in [p for p in planners if p]:
        policy = build_policy(*_planner(key, scenario))
        seen = policy.seen(belief, initial)
        t0 = time.perf_counter()
        policy.planner.act(seen, rngs["planner"])
        out[key] = time.perf_counter() - t0
    z = np.zeros(len(scenario.channels))
    for kind in [e for e in estimators if e]:
        estimator = make_estimator(scenario.replace(estimator=kind))
        estimator.start(belief, rngs["estimator"])
        t0 = time.perf_counter()
        estimator.step(belief, np.zeros(3), z)
        out[kind] = time.perf_counter() - t0
    return out


def _planner(key: str, scenario: Scenario) -> tuple[str, Scenario]:
    """The planner and scenario a key names: a planner's name, or ``mcts-mpcleaf``."""
    if key == "mcts-mpcleaf":
        return "mcts", scenario.replace(tree_leaf_value="mpc")
    return key, scenario


def _child(
    planners: tuple[str, ...], estimators: tuple[str, ...], cache: str | None
) -> tuple[dict[str, float], float]:
    """Run ``first_uses`` in a new process (with ``cache`` as its numba cache, if given):
    its timings and the process's wall time."""
    env = dict(os.environ)
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = cache
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", CHILD, ",".join(planners), ",".join(estimators)],
        capture_output=True, text=True, env=env, timeout=1800,
    )  # fmt: skip
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise ConfigError(f"bench: the compile benchmark's process failed: {tail}")
    return json.loads(done.stdout.strip().splitlines()[-1]), wall


def compile_benchmarks(cold: bool = True) -> dict[str, float]:
    """``mcts_warm_first_decision_s`` (the first MCTS decision of a new process, the cache
    warm) and, with ``cold``, ``cold_compile_s`` (a new process compiling every planner and
    estimator into an empty cache, start to end)."""
    warm, _ = _child(("mcts",), (), None)
    out = {"mcts_warm_first_decision_s": warm["mcts"]}
    if cold:
        with tempfile.TemporaryDirectory(prefix="dualctrl-cold-cache-") as cache:
            _, wall = _child(PLANNERS, ESTIMATORS, cache)
        out["cold_compile_s"] = wall
    return out
