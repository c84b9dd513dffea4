"""How long ``dualctrl report`` takes on a large store (the README's figure; target < 5 s
for 10,000 episodes).

Builds a store of ``--episodes`` episodes, then times the whole command as a user runs it:
interpreter start-up, imports, reading, plots, files. With ``--source``, the store repeats
the rows of a real store under new trial numbers (same specs and conditions, so the report
has the same shape); without it, the store is synthetic: both paper sweeps
(``configs/paper_noise.toml``, ``configs/paper_lower_bound.toml``) registered and filled
through ``ResultsStore`` with drawn episodes of 50 steps (heavy-tailed rewards, a few
unstable ones), trials added until there are ``--episodes``.

    .venv/bin/python scripts/report_benchmark.py --source runs/paper.sqlite [--episodes 10000]
    .venv/bin/python scripts/report_benchmark.py [--episodes 10000]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from dualctrl_sim.experiments.spec import EpisodeTask, load_spec
from dualctrl_sim.experiments.store import ResultsStore, encode_array
from dualctrl_sim.model import N_PARAM

CONFIGS = Path(__file__).parents[1] / "configs"
SYNTHETIC_SPECS = ("paper_noise.toml", "paper_lower_bound.toml")
# a planner's typical reward per step in the synthetic store (the oracle best)
LEVELS = {"mpc-oracle": -90.0, "mpc": -170.0, "mpc-cautious": -160.0, "qmdp": -230.0,
          "mcts": -190.0}  # fmt: skip


def grow(source: Path, target: Path, episodes: int) -> int:
    """Copy ``source`` to ``target`` and repeat its episodes until there are ``episodes``."""
    shutil.copyfile(source, target)
    with sqlite3.connect(target) as db:
        db.execute("PRAGMA journal_mode=DELETE")
        have = db.execute("SELECT COUNT(*) FROM episodes").fetchone()[0]
        if have == 0:
            raise SystemExit(f"{source} has no episodes")
        columns = [row[1] for row in db.execute("PRAGMA table_info(episodes)")]
        shift = db.execute("SELECT MAX(trial) + 1 FROM episodes").fetchone()[0]
        copy = 1
        while have < episodes:
            offset = shift * copy
            selected = ", ".join(f"trial + {offset}" if c == "trial" else c for c in columns)
            db.execute(
                f"INSERT INTO episodes ({', '.join(columns)}) SELECT {selected} FROM episodes "
                f"WHERE trial < {shift} LIMIT {episodes - have}"
            )
            have = db.execute("SELECT COUNT(*) FROM episodes").fetchone()[0]
            copy += 1
    return have


def synthesise(target: Path, episodes: int, seed: int = 0) -> int:
    """A store at ``target`` of ``episodes`` drawn episodes of both paper sweeps, written
    through ``ResultsStore`` (one ``add_episode`` per row, as a sweep stores them)."""
    rng = np.random.default_rng(seed)
    specs = [load_spec(CONFIGS / name) for name in SYNTHETIC_SPECS]
    groups = sum(len(s.conditions) * len(s.planners) for s in specs)
    trials = math.ceil(episodes / groups)
    stored = 0
    with ResultsStore(target) as store:
        for spec in specs:
            spec = dataclasses.replace(spec, trials=trials)  # the same hash
            store.register(spec)
            for task in spec.tasks():
                if stored == episodes:
                    return stored
                store.add_episode(_episode(task, rng))
                stored += 1
    return stored


def _episode(task: EpisodeTask, rng: np.random.Generator) -> dict[str, Any]:
    """One drawn episode's row: a planner's level, a heavy tail, 1% unstable."""
    steps = task.scenario.steps
    row = {
        "spec_hash": task.spec_hash, "planner": task.planner, "condition": task.condition,
        "trial": task.trial, "seed": task.seed, "steps": steps, "wall_s": 0.1,
        "versions": json.dumps({}), "finished_at": "2024-01-01T00:00:00+00:00",
    }  # fmt: skip
    if rng.random() < 0.01:
        return row | {"status": "unstable", "error": "synthetic"}
    level = LEVELS.get(task.planner, -200.0) * (1 + 20 * task.scenario.process_noise)
    rewards = level * rng.lognormal(0.0, 0.5) + rng.normal(0.0, 20.0, steps)
    errors = rng.uniform(0.0, 0.5, (steps + 1, N_PARAM)).astype(np.float32)
    decision_ms = rng.lognormal(0.0, 1.0, steps).astype(np.float32)
    return row | {
        "status": "ok", "error": "", "total_reward": float(rewards.sum()),
        "rewards": encode_array("rewards", rewards),
        "param_abs_error": encode_array("param_abs_error", errors),
        "param_abs_error_mean": float(errors.mean()),
        "decision_ms": encode_array("decision_ms", decision_ms),
        "decision_ms_median": float(np.median(decision_ms)),
        "decision_ms_mean": float(decision_ms.mean()),
        "decision_ms_p95": float(np.percentile(decision_ms, 95)),
        "decision_ms_max": float(decision_ms.max()),
        "ukf_diverged": int(rng.random() < 0.02), "ukf_param_diverged": 0,
        "out_of_bound_fraction": float(rng.uniform(0, 0.1)), "success": int(rng.random() < 0.5),
        "final_position_error": float(rng.uniform(0, 2)), "planner_fallbacks": 0,
        "ukf_repairs": 0,
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, help="a real results store (else synthetic)")
    parser.add_argument("--episodes", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=3, help="timed runs (3)")
    args = parser.parse_args()
    dualctrl = Path(sys.executable).with_name("dualctrl")
    with tempfile.TemporaryDirectory() as folder:
        db = Path(folder) / "large.sqlite"
        if args.source:
            count = grow(args.source, db, args.episodes)
        else:
            count = synthesise(db, args.episodes)
        times = []
        for repeat in range(args.repeats):
            start = time.perf_counter()
            subprocess.run(
                [dualctrl, "report", "--db", db, "--out", Path(folder) / f"report{repeat}"],
                check=True,
                capture_output=True,
            )
            times.append(time.perf_counter() - start)
    kind = "" if args.source else " (synthetic)"
    print(
        f"{count} episodes{kind}: dualctrl report took "
        + ", ".join(f"{t:.2f}" for t in times)
        + " s"
    )


if __name__ == "__main__":
    main()
