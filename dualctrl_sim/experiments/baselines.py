"""The committed baselines of a suite: one CSV row per episode (``baselines.csv``) and what
made them (``baselines.json``: the suite's version, the code version, the command, each
condition's fingerprint, and the planners that do not apply to a condition, with why).

Totals are written as Python writes a float (``repr``), which reads back to the same bits,
so that a planner scored today can be compared with them episode by episode, and a test can
check that scoring a baseline reproduces its committed episodes exactly.
"""

from __future__ import annotations

import csv
import io
import json
import subprocess
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from dualctrl_sim.experiments.suite import Suite, differences, fingerprints
from dualctrl_sim.results import write_atomic
from dualctrl_sim.scenario import ConfigError

CSV_NAME, META_NAME = "baselines.csv", "baselines.json"
COLUMNS = (
    "condition", "planner", "trial", "seed", "status", "total_reward", "decision_ms_median",
    "decision_ms_p95", "success", "wall_s",
)  # fmt: skip
REBUILD = "dualctrl score --rebuild-baselines --out DIR"


@dataclass(frozen=True)
class Episode:
    """One stored episode as a scorecard needs it; ``total_reward`` None unless it
    finished (status ``ok``)."""

    condition: str
    planner: str
    trial: int
    seed: int
    status: str
    total_reward: float | None
    decision_ms_median: float
    decision_ms_p95: float
    success: bool
    wall_s: float


def episode_from_row(row: dict[str, Any]) -> Episode:
    """An Episode from a results store's row (its arrays decoded, as ``ResultsStore``
    gives them); an unfinished one's decision times are NaN."""
    ok = row["status"] == "ok"
    decision = np.asarray(row["decision_ms"]) if ok else np.full(1, np.nan)
    return Episode(
        **_identity(row),
        total_reward=float(row["total_reward"]) if ok else None,
        decision_ms_median=float(np.median(decision)),
        decision_ms_p95=float(np.percentile(decision, 95)),
        success=bool(row["success"]) if ok else False,
        wall_s=float(row["wall_s"]),
    )


def _identity(row: dict[str, Any]) -> dict[str, Any]:
    """Which episode a row (of the store or of the CSV) is, and how it ended."""
    return {
        "condition": row["condition"],
        "planner": row["planner"],
        "trial": int(row["trial"]),
        "seed": int(row["seed"]),
        "status": row["status"],
    }


@dataclass(frozen=True)
class Baselines:
    """A suite's committed baselines: their episodes and what made them."""

    episodes: list[Episode]
    meta: dict[str, Any]


def read_baselines(suite: Suite) -> Baselines:
    """The committed baselines of ``suite``; ConfigError if they are missing or unreadable,
    or were made for another version of the suite."""
    folder = suite.baseline_dir
    try:
        meta = json.loads((folder / META_NAME).read_text())
        text = (folder / CSV_NAME).read_text()
    except FileNotFoundError as exc:
        raise ConfigError(
            f"the suite's baselines are missing ({exc.filename}); make them with `{REBUILD}`"
        ) from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot read the suite's baselines in {folder}: {exc}") from None
    if meta.get("suite_version") != suite.version:
        raise ConfigError(
            f"the committed baselines are of suite version {meta.get('suite_version')}, the "
            f"suite is version {suite.version}; rebuild them with `{REBUILD}`"
        )
    return Baselines([_parse_row(row) for row in csv.DictReader(io.StringIO(text))], meta)


def _parse_row(row: dict[str, str]) -> Episode:
    total = row["total_reward"]
    return Episode(
        **_identity(row),
        total_reward=float(total) if total else None,
        decision_ms_median=float(row["decision_ms_median"]),
        decision_ms_p95=float(row["decision_ms_p95"]),
        success=row["success"] == "1",
        wall_s=float(row["wall_s"]),
    )


def check_fingerprints(suite: Suite, baselines: Baselines) -> None:
    """ConfigError, saying what differs and how to rebuild, unless every condition of
    ``suite`` has today the fingerprint its committed baselines were made with."""
    differs = differences(baselines.meta["conditions"], fingerprints(suite.spec))
    if differs:
        raise ConfigError(
            f"the committed baselines no longer match today's code: {differs}; rebuild them "
            f"with `{REBUILD}` (it re-runs every baseline) or score on the code that made "
            f"them ({baselines.meta.get('code_version', 'unknown')})"
        )


def write_baselines(
    suite: Suite, episodes: list[Episode], not_applicable: dict[str, dict[str, str]], command: str
) -> list[Path]:
    """Write the baselines' table and what made it into the suite's baseline folder."""
    order = {name: i for i, name in enumerate(c.name for c in suite.spec.conditions)}
    planners = {name: i for i, name in enumerate(suite.spec.planners)}
    rows = sorted(episodes, key=lambda e: (order[e.condition], planners[e.planner], e.trial))
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(COLUMNS)
    for e in rows:
        writer.writerow(
            [e.condition, e.planner, e.trial, e.seed, e.status,
             "" if e.total_reward is None else repr(e.total_reward),
             repr(e.decision_ms_median), repr(e.decision_ms_p95), int(e.success),
             f"{e.wall_s:.3f}"]
        )  # fmt: skip
    meta = {
        "suite": suite.spec.name,
        "suite_version": suite.version,
        "code_version": code_version(),
        "made": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": command,
        "trials": suite.spec.trials,
        "planners": list(suite.spec.planners),
        "not_applicable": not_applicable,
        "conditions": fingerprints(suite.spec),
    }
    folder = suite.baseline_dir
    paths = [folder / CSV_NAME, folder / META_NAME]
    write_atomic(paths[0], lambda fh: fh.write(buffer.getvalue().encode()))
    write_atomic(paths[1], lambda fh: fh.write(json.dumps(meta, indent=2).encode() + b"\n"))
    return paths


def code_version() -> str:
    """The commit of this checkout (with ``+changes`` if its tracked files differ from it),
    or the installed version where there is no checkout."""
    from dualctrl_sim.results import package_versions

    root = Path(__file__).resolve().parents[2]
    try:
        commit = _git(root, "rev-parse", "--short=12", "HEAD")
        dirty = _git(root, "status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.CalledProcessError):
        return f"dualctrl {package_versions()['dualctrl']}"
    return commit + ("+changes" if dirty else "")


def _git(root: Path, *args: str) -> str:
    done = subprocess.run(
        ["git", "-C", str(root), *args], capture_output=True, text=True, check=True, timeout=30
    )
    return done.stdout.strip()
