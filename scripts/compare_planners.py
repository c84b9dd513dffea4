"""Planners over N seeds of one scenario: mean total reward +- standard error, UKF
divergence (the paper's criterion, on the hyperstate and on the parameters alone), planner
fallbacks, the median over episodes of the mean absolute parameter error, and the median
decision time.

    .venv/bin/python scripts/compare_planners.py [--seeds 20] [--process-noise 0.01]
        [--policies mcts qmdp mpc-oracle mpc mpc-cautious] [--set tree_discount=0.95 ...]

``--set KEY=VALUE`` sets any scenario field (VALUE in TOML syntax); also reported: the
median total reward, as a few runaway episodes dominate the mean.
"""

from __future__ import annotations

import argparse
import tomllib

import numpy as np

from dualctrl_sim.episode import run_episode
from dualctrl_sim.policies import build_policy
from dualctrl_sim.scenario import Scenario

POLICIES = ("mcts", "qmdp", "mpc-oracle", "mpc", "mpc-cautious")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--process-noise", type=float, default=0.01)
    parser.add_argument("--param-lower-bound", type=float, default=0.0625)
    parser.add_argument("--policies", nargs="+", default=list(POLICIES))
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    overrides = {}
    for item in args.set:
        key, _, value = item.partition("=")
        overrides[key] = tomllib.loads(f"v = {value}")["v"]
    truth = Scenario().replace(**overrides).truth
    print(f"process noise {args.process_noise}, lower bound {args.param_lower_bound}, "
          f"seeds 0..{args.seeds - 1}, 50 steps, {truth} truth {overrides or ''}")  # fmt: skip
    print(f"{'policy':<14}{'total reward':>22}{'median':>9}{'UKF diverged':>14}{'(params)':>10}"
          f"{'fallbacks':>11}{'|param err| median':>20}{'decision ms':>13}")  # fmt: skip
    for name in args.policies:
        rows = []
        for seed in range(args.seeds):
            s = Scenario(seed=seed, process_noise=args.process_noise,
                         param_lower_bound=args.param_lower_bound).replace(**overrides)  # fmt: skip
            rows.append(run_episode(s, build_policy(name, s)).summary())
        total = np.array([r["total_reward"] for r in rows])
        sem = total.std(ddof=1) / np.sqrt(total.size)
        diverged = sum(r["ukf_diverged"] for r in rows)
        param_diverged = sum(r["ukf_param_diverged"] for r in rows)
        fallbacks = sum(r["planner_fallbacks"] for r in rows)
        err = np.median([r["param_abs_error_mean"] for r in rows])
        decision = np.median([r["decision_time_ms_median"] for r in rows])
        print(f"{name:<14}{total.mean():>12.1f} +- {sem:>6.1f}{np.median(total):>9.0f}"
              f"{diverged:>9}/{len(rows):<4}"
              f"{param_diverged:>6}/{len(rows):<4}{fallbacks:>10}{err:>20.3f}"
              f"{decision:>13.1f}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
