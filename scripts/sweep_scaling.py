"""Sweep throughput against the number of workers (the README's scaling figure).

Runs the same sweep (the paper's scenario at process noise 0.01: mpc, qmdp and mcts, 50
steps) into a fresh store once per worker count and reports wall time, episodes per second
and the speed-up over one worker. Wall time includes everything a user waits for: starting
the workers and compiling the tree search in each (about 10 s). The episodes' own run times,
summed, tell start-up and idle time apart from episodes slowed by sharing the machine.

    .venv/bin/python scripts/sweep_scaling.py [--trials 40] [--workers 1 2] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from dualctrl_sim.experiments.spec import load_spec
from dualctrl_sim.experiments.store import ResultsStore
from dualctrl_sim.experiments.sweep import run_sweep

SPEC = """
[sweep]
name = "scaling"
seed = 1
trials = {trials}
planners = ["mpc", "qmdp", "mcts"]

[scenario]
config = "{config}"
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=40, help="trials per planner (40)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    config = Path(__file__).parents[1] / "configs" / "paper.toml"
    results = []
    with tempfile.TemporaryDirectory() as folder:
        spec_path = Path(folder) / "scaling.toml"
        spec_path.write_text(SPEC.format(trials=args.trials, config=config))
        spec = load_spec(spec_path)
        for workers in args.workers:
            with ResultsStore(Path(folder) / f"w{workers}.sqlite") as store:
                start = time.perf_counter()
                outcome = run_sweep(spec, store, workers=workers, progress=False)
                wall = time.perf_counter() - start
                busy = sum(row["wall_s"] for row in store.episodes(columns=["wall_s"]))
            results.append(
                {
                    "workers": workers,
                    "episodes": outcome.stored,
                    "wall_s": round(wall, 1),
                    "episode_s_total": round(busy, 1),
                }
            )
            print(
                f"{workers} workers: {outcome.stored} episodes in {wall:.1f} s "
                f"({outcome.stored / wall:.2f} episodes/s); the episodes themselves took "
                f"{busy:.1f} s in all (compilation included)",
                flush=True,
            )
    base = results[0]["wall_s"]
    for row in results:
        row["speedup"] = round(base / row["wall_s"], 2)
        print(f"{row['workers']} workers: {row['speedup']:.2f}x the first")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
