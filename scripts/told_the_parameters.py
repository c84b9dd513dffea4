"""Why the tree planners do not cash in on the reorientation task: each planner told the
true parameters (its belief's parameters replaced by the truth, as the parameter oracle's
are), beside CE-MPC told them, on the design worlds (scenario seed 900, never a sweep's
trials). A planner that loses to MPC when nothing is left to learn loses in its control,
not in what it learns. Prints each configuration's median total reward and final angle
over the worlds, and every world's total.

    .venv/bin/python scripts/told_the_parameters.py [--episodes 10] [--workers 2]
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from dualctrl_sim.episode import run_episode
from dualctrl_sim.policies import PolicySetup, build_policy
from dualctrl_sim.scenario import build_scenario, load_toml

CONFIG = Path(__file__).parents[1] / "configs" / "reorientation.toml"
DESIGN_SEED = 900
MPC_LEAF = {"tree_leaf_value": "mpc", "tree_exploration_scale": "q-range",
            "tree_exploration": 0.3, "tree_iterations": 1000}  # fmt: skip
# (label, planner, what it is told, its scenario fields)
RUNS = [
    ("mpc", "mpc", "parameters", {}),
    ("mcts (the paper's)", "mcts", "parameters", {}),
    ("mcts-mpc, proposals 0.5, depth 12", "mcts", "parameters",
     MPC_LEAF | {"tree_mpc_probability": 0.5}),
    ("mcts-mpc, proposals 0.5, depth 1", "mcts", "parameters",
     MPC_LEAF | {"tree_mpc_probability": 0.5, "tree_depth": 1}),
    ("mcts-mpc, proposals 1.0, depth 1", "mcts", "parameters",
     MPC_LEAF | {"tree_mpc_probability": 1.0, "tree_depth": 1}),
    ("mcts-mpc, proposals 0.8, depth 3", "mcts", "parameters",
     MPC_LEAF | {"tree_mpc_probability": 0.8, "tree_depth": 3}),
    ("rollout", "rollout", "parameters", {}),
    ("dual-mpc, weight 0, closed-loop depth 0", "dual-mpc", "parameters",
     {"dual_weight": 0.0, "dual_rollout_depth": 0}),
    ("dual-mpc, weight 0, closed-loop depth 9", "dual-mpc", "parameters",
     {"dual_weight": 0.0, "dual_rollout_depth": 9}),
    ("mpc", "mpc", "nothing", {}),
    ("mcts-mpc, proposals 0.8, depth 3", "mcts", "nothing",
     MPC_LEAF | {"tree_mpc_probability": 0.8, "tree_depth": 3}),
    ("rollout", "rollout", "nothing", {}),
    ("dual-mpc, closed-loop depth 0, weight 1", "dual-mpc", "nothing",
     {"dual_weight": 1.0, "dual_rollout_depth": 0}),
    ("dual-mpc (its defaults)", "dual-mpc", "nothing", {}),
]  # fmt: skip


def _episode(task: tuple[int, int]) -> tuple[int, int, float, float]:
    """One run's one world: its total reward and final angle."""
    run, episode = task
    _, planner, knows, fields = RUNS[run]
    scenario = build_scenario({**load_toml(CONFIG), "seed": DESIGN_SEED, **fields})
    policy = build_policy(planner, scenario)
    told = PolicySetup(policy.name, policy.planner, knows=knows)
    result = run_episode(scenario, told, episode=episode)
    return run, episode, float(result.reward.sum()), float(result.true_hyperstate[-1, 2])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=10, help="design worlds (default 10)")
    parser.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    args = parser.parse_args(argv)
    if not 1 <= args.episodes <= 1000 or not 1 <= args.workers <= 64:
        print("error: --episodes must be in [1, 1000] and --workers in [1, 64]", file=sys.stderr)
        return 2
    tasks = [(r, e) for r in range(len(RUNS)) for e in range(args.episodes)]
    totals = np.empty((len(RUNS), args.episodes))
    angles = np.empty_like(totals)
    try:
        with ProcessPoolExecutor(args.workers) as pool:
            for run, episode, total, angle in pool.map(_episode, tasks):
                totals[run, episode], angles[run, episode] = total, angle
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    print(f"reorientation task, design worlds (seed {DESIGN_SEED}, episodes 0-{args.episodes - 1})")
    for (label, _, knows, _), total, angle in zip(RUNS, totals, angles, strict=True):
        told = "told the parameters" if knows == "parameters" else "not told"
        worlds = " ".join(f"{t:.0f}" for t in total)
        print(f"{label:48s} {told:20s} median {np.median(total):8.0f}  final |angle| "
              f"{np.median(np.abs(angle)):.3f}  worlds: {worlds}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
