"""Running one sweep task: an episode, condensed into the row the results store keeps.

This is the only code the executors ship to their workers, so it must stay importable and
picklable without the sweep's own state.
"""

from __future__ import annotations

import json
import time
from datetime import UTC, datetime
from typing import Any

import numpy as np

from dualctrl_sim.episode import run_episode
from dualctrl_sim.experiments.spec import EpisodeTask
from dualctrl_sim.experiments.store import encode_array
from dualctrl_sim.policies import build_policy
from dualctrl_sim.results import package_versions
from dualctrl_sim.truth.mujoco import UnstableSimulation


def run_task(task: EpisodeTask) -> dict[str, Any]:
    """Run ``task``'s episode and return its results-store row. A simulation that blows up
    is a result too (status ``unstable``, no reward): rerunning it would blow up again; so is
    an episode whose truth or belief stops being finite (status ``runaway``)."""
    start = time.perf_counter()
    row: dict[str, Any] = {
        "spec_hash": task.spec_hash,
        "planner": task.planner,
        "condition": task.condition,
        "trial": task.trial,
        "seed": task.seed,
        "steps": task.scenario.steps,
    }
    try:
        result = run_episode(task.scenario, build_policy(task.policy, task.scenario))
    except UnstableSimulation as exc:
        row |= {"status": "unstable", "error": str(exc)}
    else:
        if result.runaway:
            row |= {"status": "runaway", "error": result.runaway}
            return _finish(row, start)
        summary = result.summary()
        decision_ms = result.decision_time_s * 1e3
        row |= {
            "status": "ok",
            "error": "",
            "total_reward": summary["total_reward"],
            "rewards": encode_array("rewards", result.reward),
            "param_abs_error": encode_array("param_abs_error", result.param_abs_error),
            "param_abs_error_mean": summary["param_abs_error_mean"],
            "decision_ms": encode_array("decision_ms", decision_ms),
            "decision_ms_median": float(np.median(decision_ms)),
            "decision_ms_mean": float(decision_ms.mean()),
            "decision_ms_p95": float(np.percentile(decision_ms, 95)),
            "decision_ms_max": float(decision_ms.max()),
            "ukf_diverged": int(summary["ukf_diverged"]),
            "ukf_param_diverged": int(summary["ukf_param_diverged"]),
            "out_of_bound_fraction": summary["out_of_bound_fraction"],
            "success": int(summary["success"]),
            "final_position_error": summary["final_position_error"],
            "planner_fallbacks": summary["planner_fallbacks"],
            "ukf_repairs": summary["ukf_repairs"],
        }
    return _finish(row, start)


def _finish(row: dict[str, Any], start: float) -> dict[str, Any]:
    """``row`` with its wall time, the package versions and the time it finished."""
    row["wall_s"] = time.perf_counter() - start
    row["versions"] = json.dumps(package_versions())
    row["finished_at"] = datetime.now(UTC).isoformat(timespec="seconds")
    return row
