"""An episode's record (per-step arrays) and summary, and their atomic serialisation."""

from __future__ import annotations

import functools
import json
import math
import os
import tempfile
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from dualctrl_sim.estimators.base import DIVERGENCE_SIGMAS
from dualctrl_sim.model import (
    HYPERSTATE_NAMES,
    INPUT_NAMES,
    N_STATE,
    OBS_NAMES,
    PARAM_NAMES,
    PX,
    PY,
    VX,
    VY,
)
from dualctrl_sim.scenario import Scenario

VERSIONED = ("dualctrl", "numpy", "scipy", "numba", "osqp", "filterpy", "mujoco")


def package_versions() -> dict[str, str]:
    """Versions of the packages that shape a result (read once per process)."""
    return dict(_installed_versions())


@functools.cache
def _installed_versions() -> tuple[tuple[str, str], ...]:
    out = []
    for name in VERSIONED:
        try:
            out.append((name, metadata.version(name)))
        except metadata.PackageNotFoundError:
            out.append((name, "absent"))
    return tuple(out)


# The column names of the arrays in arrays.npz that have named columns (stored beside them
# as NAME_columns; covariances are indexed by the hyperstate's names on both axes; the
# observation's columns are the scenario's measured channels).
ARRAY_COLUMNS = {
    f"{name}_columns": np.array(columns)
    for name, columns in {
        "true_hyperstate": HYPERSTATE_NAMES,
        "belief_mean": HYPERSTATE_NAMES,
        "belief_cov": HYPERSTATE_NAMES,
        "action": INPUT_NAMES,
        "param_abs_error": PARAM_NAMES,
    }.items()
}


@dataclass(frozen=True)
class EpisodeResult:
    """Per-step arrays of one episode; index ``k`` of state-like arrays is before step ``k``
    (``steps + 1`` rows), action-like arrays have ``steps`` rows. ``divergence_stat`` is the
    paper's criterion on the whole hyperstate; ``param_divergence_stat`` the same criterion
    on the parameters' marginal belief alone (the whole-hyperstate one is dominated by the
    near-noiselessly observed directions, whose posterior variance is ~1e-7)."""

    planner: str
    scenario: Scenario
    episode: int
    true_hyperstate: np.ndarray
    belief_mean: np.ndarray
    belief_cov: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    observation: np.ndarray
    decision_time_s: np.ndarray
    divergence_stat: np.ndarray
    param_divergence_stat: np.ndarray
    ukf_repairs: np.ndarray
    planner_fallbacks: int
    planner_info: tuple[dict[str, Any], ...] = ()  # each decision's info (not serialised)
    # Empty for an episode that ran all its steps; else why it stopped ("runaway at step k:
    # ..."): the arrays then end before step k, whose truth or belief was no longer finite.
    runaway: str = ""

    @property
    def status(self) -> str:
        """``ok``, or the runaway's reason (``runaway at step k: ...``)."""
        return self.runaway or "ok"

    @property
    def out_of_bound_fraction(self) -> float:
        """Share of the steps after which the true state's norm exceeds the scenario's
        ``state_bound`` (the paper's "percent outside bounds")."""
        norms = np.linalg.norm(self.true_hyperstate[1:, :N_STATE], axis=1)
        return float(np.mean(norms > self.scenario.state_bound))

    @property
    def success(self) -> bool:
        """Whether the box reached the goal region and stayed there: its true position within
        the scenario's ``goal_radius`` of the goal after each of the last
        ``goal_hold_steps`` steps."""
        hold = min(self.scenario.goal_hold_steps, self.scenario.steps)
        final = self.true_hyperstate[-hold:]
        return bool(np.all(np.hypot(final[:, PX], final[:, PY]) <= self.scenario.goal_radius))

    @property
    def param_abs_error(self) -> np.ndarray:
        """|true - estimated| of the 5 parameters at every step, shape (steps + 1, 5)."""
        return np.abs(self.true_hyperstate[:, N_STATE:] - self.belief_mean[:, N_STATE:])

    def summary(self) -> dict[str, Any]:
        """The headline numbers (JSON-serialisable). A runaway episode has no total reward
        (``null``): the sum of the steps before it is no score to compare."""
        final = self.true_hyperstate[-1]
        err = self.param_abs_error
        decision_ms = (
            self.decision_time_s * 1e3 if self.decision_time_s.size else np.full(1, np.nan)
        )
        return {
            "planner": self.planner,
            "truth": self.scenario.truth,
            "seed": self.scenario.seed,
            "episode": self.episode,
            "steps": self.scenario.steps,
            "status": self.status,
            "steps_run": len(self.reward),
            "total_reward": None if self.runaway else float(self.reward.sum()),
            "rewards": self.reward.tolist(),
            "final_position_error": float(np.hypot(final[PX], final[PY])),
            "final_speed": float(np.hypot(final[VX], final[VY])),
            "param_abs_error_final": dict(zip(PARAM_NAMES, err[-1].tolist(), strict=True)),
            "param_abs_error_mean": float(err.mean()),
            "out_of_bound_fraction": self.out_of_bound_fraction,
            "success": self.success,
            "ukf_diverged": bool(np.any(self.divergence_stat > DIVERGENCE_SIGMAS)),
            "ukf_divergence_stat_max": float(self.divergence_stat.max()),
            "ukf_param_diverged": bool(np.any(self.param_divergence_stat > DIVERGENCE_SIGMAS)),
            "ukf_param_divergence_stat_max": float(self.param_divergence_stat.max()),
            "ukf_repairs": int(self.ukf_repairs.sum()),
            "planner_fallbacks": int(self.planner_fallbacks),
            "decision_time_ms_median": float(np.median(decision_ms)),
            "decision_time_ms_max": float(decision_ms.max()),
            "scenario": self.scenario.to_dict(),
            "versions": package_versions(),
        }

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-step arrays by name (what ``arrays.npz`` holds), and for each array with
        named columns a ``NAME_columns`` array of those names."""
        return (
            {
                "true_hyperstate": self.true_hyperstate,
                "belief_mean": self.belief_mean,
                "belief_cov": self.belief_cov,
                "action": self.action,
                "reward": self.reward,
                "observation": self.observation,
                "decision_time_s": self.decision_time_s,
                "divergence_stat": self.divergence_stat,
                "param_divergence_stat": self.param_divergence_stat,
                "ukf_repairs": self.ukf_repairs,
                "param_abs_error": self.param_abs_error,
            }
            | ARRAY_COLUMNS
            | {"observation_columns": np.array([OBS_NAMES[k] for k in self.scenario.channels])}
        )

    def save(self, out_dir: str | Path) -> dict[str, Path]:
        """Write ``summary.json`` and ``arrays.npz`` into ``out_dir``, each atomically."""
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        summary = json.dumps(strict_json(self.summary()), indent=2, allow_nan=False).encode()
        paths = {"summary": out_dir / "summary.json", "arrays": out_dir / "arrays.npz"}
        write_atomic(paths["arrays"], lambda fh: np.savez_compressed(fh, **self.arrays()))
        write_atomic(paths["summary"], lambda fh: fh.write(summary))
        return paths


def strict_json(value: Any) -> Any:
    """``value`` with every non-finite float written as the string ``"inf"``, ``"-inf"`` or
    ``"nan"``, so that it serialises as standard JSON (which has no such numbers): e.g. the
    default ``tree_time_budget_ms`` (no budget) or the statistic of a filter that blew up."""
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [strict_json(v) for v in value]
    return value


def write_atomic(path: Path, write) -> None:
    """Write a file through ``write(binary_file)`` to a temp file, then rename it into place,
    so a reader never sees a half-written file; the folder is made if it is missing."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        publish(Path(tmp), path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def publish(tmp: Path, path: Path) -> None:
    """Give a finished temp file the usual permissions (mkstemp makes it private) and
    rename it into place."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, path)
