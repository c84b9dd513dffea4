"""What happened inside a sweep's episodes that its store does not keep: each planner's mean
input magnitude, the final angle, and the contact offset's posterior standard deviation
over time, over one condition's trials, re-run from the spec (the same worlds, so the
totals reproduce the store's; give ``--db`` to check that they do).

    .venv/bin/python scripts/trial_diagnostics.py configs/dual_conditions.toml reorient \
        --planners mpc,mpc-param-oracle,rollout,dual-mpc --db runs/dual.sqlite

The offset's standard deviation is ``sqrt((P_rbx + P_rby) / 2)``, the root mean of its two
components' posterior variances, as the estimator holds it after each step.
"""

from __future__ import annotations

import argparse
import sqlite3
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from dualctrl_sim.episode import run_episode
from dualctrl_sim.experiments.spec import EpisodeTask, load_spec
from dualctrl_sim.model import N_STATE
from dualctrl_sim.policies import build_policy
from dualctrl_sim.scenario import ConfigError

OFFSET = [N_STATE + 3, N_STATE + 4]
SD_STEPS = (5, 20)  # and the last


def _episode(task: EpisodeTask) -> tuple[str, int, dict[str, float]]:
    """One planner's one trial, and what it did."""
    result = run_episode(task.scenario, build_policy(task.policy, task.scenario))
    variance = result.belief_cov[:, OFFSET, OFFSET].mean(axis=1)
    sd = np.sqrt(variance)
    stats = {
        "total": float(result.reward.sum()),
        "mean |u|": float(np.linalg.norm(result.action, axis=1).mean()),
        "final |angle|": float(abs(result.true_hyperstate[-1, 2])),
        "offset sd at 0": float(sd[0]),
    }
    stats |= {f"offset sd after {k}": float(sd[min(k, sd.size - 1)]) for k in SD_STEPS}
    stats["offset sd at the end"] = float(sd[-1])
    return task.planner, task.trial, stats


def _stored(db: str, condition: str) -> dict[tuple[str, int], float]:
    """The store's totals of ``condition``, by planner and trial."""
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as conn:
        rows = conn.execute(
            "SELECT planner, trial, total_reward FROM episodes WHERE condition = ?", (condition,)
        ).fetchall()
    return {(p, t): r for p, t, r in rows}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("spec", help="the sweep's spec (TOML)")
    parser.add_argument("condition", help="the condition's name")
    parser.add_argument("--planners", default="mpc", help="comma-separated (default mpc)")
    parser.add_argument("--db", help="the sweep's store: check the totals against it")
    parser.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    args = parser.parse_args(argv)
    try:
        spec = load_spec(args.spec)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    planners = args.planners.split(",")
    unknown = [p for p in planners if p not in spec.planners]
    if args.condition not in [c.name for c in spec.conditions] or unknown or args.workers < 1:
        print(f"error: condition {args.condition!r} or planners {unknown} not in the spec, "
              "or --workers below 1", file=sys.stderr)  # fmt: skip
        return 2
    tasks = [t for t in spec.tasks() if t.condition == args.condition and t.planner in planners]
    try:
        with ProcessPoolExecutor(args.workers) as pool:
            done = list(pool.map(_episode, tasks))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    stored = _stored(args.db, args.condition) if args.db else {}
    mismatched = [(p, k) for p, k, s in done
                  if stored and not np.isclose(s["total"], stored.get((p, k), np.nan))]  # fmt: skip
    print(f"{args.condition}: medians (means for mean |u|) over {spec.trials} trials")
    for planner in planners:
        rows = [s for p, _, s in done if p == planner]
        cells = []
        for name in rows[0]:
            values = np.array([r[name] for r in rows])
            centre = values.mean() if name == "mean |u|" else np.median(values)
            cells.append(f"{name} {centre:.3g}")
        print(f"  {planner}: " + ", ".join(cells))
    if args.db:
        print(f"totals reproduce the store's: {len(done) - len(mismatched)} of {len(done)}")
    return 1 if mismatched else 0


if __name__ == "__main__":
    sys.exit(main())
