"""Compiling: the whole cache warmed at once (``dualctrl compile``), and what compiling
costs a user (``dualctrl bench``).

Every kernel is cached on disk (:mod:`dualctrl_sim.compile_cache`; the tree search's and
the rollout planner's through :mod:`planners.specialise`), so a process compiles only what
no process compiled before for this source. :func:`warm` compiles every planner and
estimator of the default scenario in worker processes, in two phases so that no two
workers compile the same kernel: first the MPC's simplex beside the estimators, then the
searches that call both. The benchmarks are measured in fresh processes, as a user meets
them: ``mcts_warm_first_decision_s`` (the first MCTS decision of a new process, the cache
warm) and ``cold_compile_s`` (:func:`warm` into an empty cache, start to end)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

from dualctrl_sim.compile_cache import warmed_marker
from dualctrl_sim.scenario import ConfigError, Scenario

PLANNERS = ("mpc", "mpc-oracle", "mcts", "mcts-mpcleaf", "qmdp", "rollout", "dual-mpc")
ESTIMATORS = ("ukf", "iukf", "ekf", "pf")
# What each worker compiles, phase by phase: a phase's groups share no kernel that the
# phases before it have not compiled.
PHASES = (
    (("mpc",), ("ukf", "iukf", "ekf", "belief-mdp")),
    (("mcts", "qmdp", "mpc-oracle", "pf", "dual-mpc"), ("mcts-mpcleaf", "rollout")),
)
CHILD = (
    "import json, sys; from dualctrl_sim.bench_compile import first_uses; "
    "print(json.dumps(first_uses(sys.argv[1].split(','))))"
)


def first_uses(names: list[str]) -> dict[str, dict[str, object]]:
    """Each named planner's first decision and each estimator's first step in this
    process, at the default scenario's initial belief (``mcts-mpcleaf``: MCTS with the MPC
    leaf value; ``belief-mdp``: one step of the tree search's generative model): its
    seconds, the functions numba compiled for it, and what it returned (the input, or the
    belief's mean), for checking that a cached kernel computes what a freshly compiled one
    does."""
    import numpy as np
    from numba.core import event

    from dualctrl_sim.episode import episode_streams

    scenario = Scenario(steps=1)
    rngs = episode_streams(scenario.seed, 0)
    initial = scenario.draw_initial_hyperstate(rngs["initial"])
    belief = scenario.initial_belief(initial, rngs["initial"])
    out: dict[str, dict[str, object]] = {}
    for key in [n for n in names if n]:
        with event.install_recorder("numba:compile") as recorder:
            t0 = time.perf_counter()
            result = _first_use(key, scenario, belief, initial, rngs)
            seconds = time.perf_counter() - t0
        compiled = sum(1 for _, record in recorder.buffer if record.is_start)
        out[key] = {"seconds": seconds, "compiled": compiled, "result": np.asarray(result).tolist()}
    return out


def _first_use(key: str, scenario: Scenario, belief, initial, rngs) -> object:
    """What the first use of ``key`` returns (see :func:`first_uses`)."""
    import numpy as np

    from dualctrl_sim.estimators.factory import make_estimator
    from dualctrl_sim.policies import build_policy
    from dualctrl_sim.problem import BoxPushProblem

    if key in ESTIMATORS:
        estimator = make_estimator(scenario.replace(estimator=key))
        estimator.start(belief, rngs["estimator"])
        z = np.zeros(len(scenario.channels))
        return estimator.step(belief, np.zeros(3), z).belief.mean
    if key == "belief-mdp":
        return BoxPushProblem(scenario).generate(belief, np.ones(3), rngs["planner"])[0].mean
    policy = build_policy(*_planner(key, scenario))
    return policy.planner.act(policy.seen(belief, initial), rngs["planner"])[0]


def _planner(key: str, scenario: Scenario) -> tuple[str, Scenario]:
    """The planner and scenario a key names: a planner's name, or ``mcts-mpcleaf``."""
    if key == "mcts-mpcleaf":
        return "mcts", scenario.replace(tree_leaf_value="mpc")
    return key, scenario


def child_first_uses(
    names: tuple[str, ...], env: dict[str, str] | None = None
) -> dict[str, dict[str, object]]:
    """:func:`first_uses` in a new process (with ``env`` added to its environment)."""
    done = subprocess.run(
        [sys.executable, "-c", CHILD, ",".join(names)],
        capture_output=True, text=True, env=dict(os.environ) | (env or {}), timeout=1800,
    )  # fmt: skip
    if done.returncode != 0:
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise ConfigError(f"compile: a compiling process failed: {tail}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def warm(
    workers: int = 2,
    say: Callable[[str], object] = lambda message: None,
    env: dict[str, str] | None = None,
) -> tuple[float, int]:
    """Compile every planner and estimator of the default scenario into the cache, in
    ``workers`` processes at a time (1: one process, phase after phase): the seconds it
    took and the functions compiled (0 where the cache held them all). ``say`` is told
    each group as it starts and ends."""
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    start = time.perf_counter()

    def compile_group(group: tuple[str, ...]) -> int:
        t0 = time.perf_counter()
        say(f"compiling {', '.join(group)}")
        uses = child_first_uses(group, env)
        compiled = sum(int(use["compiled"]) for use in uses.values())
        say(f"compiled {', '.join(group)} in {time.perf_counter() - t0:.1f} s "
            f"({compiled} functions)")  # fmt: skip
        return compiled

    if workers == 1:
        compiled = compile_group(tuple(n for phase in PHASES for group in phase for n in group))
    else:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            compiled = sum(sum(pool.map(compile_group, phase)) for phase in PHASES)
    marker = warmed_marker()
    if marker is not None and not (env or {}).get("NUMBA_CACHE_DIR"):
        marker.touch()
    return time.perf_counter() - start, compiled


def compile_benchmarks(cold: bool = True) -> dict[str, float]:
    """``mcts_warm_first_decision_s`` (the first MCTS decision of a new process, the cache
    warm) and, with ``cold``, ``cold_compile_s`` (:func:`warm` on two workers into an
    empty cache, start to end)."""
    warm_use = child_first_uses(("mcts",))
    out = {"mcts_warm_first_decision_s": float(warm_use["mcts"]["seconds"])}
    if cold:
        with tempfile.TemporaryDirectory(prefix="dualctrl-cold-cache-") as cache:
            out["cold_compile_s"] = warm(2, env={"NUMBA_CACHE_DIR": cache})[0]
    return out
