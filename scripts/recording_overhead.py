"""The cost of recording: median wall time of a 50-step MPC episode, and of writing its Rerun
recording afterwards, over several seeds (issue target: recording < 10% of the episode).

    .venv/bin/python scripts/recording_overhead.py [--seeds 10]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from dualctrl_sim.episode import run_episode
from dualctrl_sim.policies import build_policy
from dualctrl_sim.record import write_recording
from dualctrl_sim.scenario import Scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--planner", default="mpc")
    args = parser.parse_args()
    episode_s, record_s, sizes = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(-1, args.seeds):  # seed -1: warm-up (compilation), not counted
            s = Scenario(seed=max(seed, 0))
            t0 = time.perf_counter()
            result = run_episode(s, build_policy(args.planner, s))
            t1 = time.perf_counter()
            path = write_recording(result, Path(tmp) / f"{seed}.rrd")
            t2 = time.perf_counter()
            if seed >= 0:
                episode_s.append(t1 - t0)
                record_s.append(t2 - t1)
                sizes.append(path.stat().st_size)
    ep, rec = np.median(episode_s), np.median(record_s)
    print(f"{args.planner}, 50 steps, seeds 0..{args.seeds - 1}")
    print(f"episode median    {ep * 1e3:8.1f} ms")
    print(f"recording median  {rec * 1e3:8.1f} ms  ({100 * rec / ep:.1f}% of the episode)")
    print(f"recording size    {np.median(sizes) / 1e6:8.2f} MB median")


if __name__ == "__main__":
    main()
