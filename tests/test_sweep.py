"""Sweeps on real episodes: the smoke spec end to end, results independent of the worker
count and the backend, and a sweep killed with ``kill -9`` then resumed."""

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import dualctrl

from dualctrl_sim.experiments.spec import load_spec
from dualctrl_sim.experiments.store import ResultsStore
from dualctrl_sim.experiments.sweep import run_sweep

SMOKE = Path(__file__).parents[1] / "configs" / "smoke.toml"
# Columns that record how an episode ran, not what happened in it.
RUN_COLUMNS = {"wall_s", "finished_at", "versions", "decision_ms"} | {
    f"decision_ms_{s}" for s in ("median", "mean", "p95", "max")
}

TINY = """
[sweep]
name = "tiny"
seed = 11
trials = 2
planners = ["mpc-oracle", "mpc"]

[scenario]
steps = 10

[grid]
process_noise = [0.01, 0.03]
"""


def outcomes(db: Path) -> dict[tuple, dict]:
    """Every stored episode's results by its key, without the columns that vary by run."""
    with ResultsStore(db, create=False) as store:
        rows = store.episodes()
    out = {}
    for row in rows:
        key = (row["spec_hash"], row["planner"], row["condition"], row["trial"])
        out[key] = {
            k: (v.tobytes() if isinstance(v, np.ndarray) else v)
            for k, v in row.items()
            if k not in RUN_COLUMNS
        }
    return out


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory) -> Path:
    """The smoke sweep, run through the API on one worker."""
    db = tmp_path_factory.mktemp("one") / "results.sqlite"
    with ResultsStore(db) as store:
        outcome = run_sweep(load_spec(SMOKE), store, workers=1, progress=False)
    assert outcome.stored == outcome.total == 30 and not outcome.failures
    return db


@pytest.mark.slow  # 39 s with the one-worker sweep it compares against
def test_smoke_sweep_on_two_workers_equals_one_worker(one_worker, tmp_path):
    db = tmp_path / "results.sqlite"
    p = dualctrl("sweep", SMOKE, "--db", db, "--workers", "2")
    assert p.returncode == 0, p.stderr
    assert "30 episodes, 0 already stored, 30 run and stored (0 unstable or runaway)" in p.stdout
    assert "30/30" in p.stderr and "ep/s" in p.stderr  # the progress bar
    reference = outcomes(one_worker)
    assert outcomes(db) == reference
    rows = list(reference.values())
    assert {r["planner"] for r in rows} == set(load_spec(SMOKE).planners)
    assert all(r["status"] == "ok" and np.isfinite(r["total_reward"]) for r in rows)
    # all planners of a (condition, trial) faced the same world
    seeds = {}
    for r in rows:
        seeds.setdefault((r["condition"], r["trial"]), set()).add(r["seed"])
    assert all(len(s) == 1 for s in seeds.values()) and len(seeds) == 6

    again = dualctrl("sweep", SMOKE, "--db", db, "--workers", "2")
    assert again.returncode == 0 and "30 already stored, 0 run" in again.stdout
    assert outcomes(db) == reference

    report = dualctrl("report", "--db", db, "--out", tmp_path / "report")
    assert report.returncode == 0, report.stderr
    text = (tmp_path / "report" / "report.md").read_text()
    assert all(planner in text for planner in load_spec(SMOKE).planners)
    for name in ("reward_smoke.png", "time_domain_smoke.png", "decision_time.png"):
        assert (tmp_path / "report" / name).read_bytes().startswith(b"\x89PNG")
    assert len((tmp_path / "report" / "episodes.csv").read_text().splitlines()) == 31


def _stored(db: Path) -> int:
    if not db.exists():
        return 0
    try:
        with sqlite3.connect(db, timeout=10) as connection:
            return connection.execute("SELECT COUNT(*) FROM episodes").fetchone()[0]
    except sqlite3.OperationalError:  # the tables are not made yet
        return 0


def _children(pid: int) -> list[int]:
    found = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True)
    return [int(p) for p in found.stdout.split()]


@pytest.mark.slow  # 36 s: a sweep killed and resumed, in processes of its own
def test_killed_sweep_resumes_with_nothing_lost_or_repeated(one_worker, tmp_path):
    db = tmp_path / "results.sqlite"
    command = [sys.executable, "-m", "dualctrl_sim.cli", "sweep", str(SMOKE), "--db", str(db)]
    sweep = subprocess.Popen([*command, "--workers", "2", "--quiet"])
    deadline = time.monotonic() + 240
    while _stored(db) < 4 and time.monotonic() < deadline and sweep.poll() is None:
        time.sleep(0.1)
    workers = _children(sweep.pid)
    os.kill(sweep.pid, signal.SIGKILL)
    sweep.wait()
    before = outcomes(db)
    assert 4 <= len(before) < 30, "the sweep must be killed mid-way"
    assert workers, "the sweep runs its episodes in worker processes"
    deadline = time.monotonic() + 20  # the workers die with their parent
    while any(Path(f"/proc/{w}").exists() for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(Path(f"/proc/{w}").exists() for w in workers), "orphaned workers"

    p = dualctrl("sweep", SMOKE, "--db", db, "--workers", "2")
    assert p.returncode == 0, p.stderr
    assert f"{len(before)} already stored, {30 - len(before)} run and stored" in p.stdout
    after = outcomes(db)
    assert {k: after[k] for k in before} == before  # what was stored stays as it was
    assert after == outcomes(one_worker)  # and the whole equals an uninterrupted run
    assert _stored(db) == 30


@pytest.mark.slow  # 13 s: a local Ray instance starts, and its workers load every kernel
def test_ray_backend_gives_the_local_results(tmp_path):
    pytest.importorskip("ray")
    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY)
    local, ray = tmp_path / "local.sqlite", tmp_path / "ray.sqlite"
    with ResultsStore(local) as store:
        run_sweep(load_spec(spec), store, workers=1, progress=False)
    p = dualctrl("sweep", spec, "--db", ray, "--workers", "2", "--backend", "ray")
    assert p.returncode == 0, p.stderr
    assert "8 episodes, 0 already stored, 8 run and stored" in p.stdout
    assert outcomes(ray) == outcomes(local)


UNSTABLE = """
[sweep]
name = "stiff-grip"
seed = 2
trials = 6
planners = ["mpc-oracle"]

[scenario]
truth = "mujoco"
steps = 5
param_lower_bound = 0.0375
mujoco_pusher_mass = 0.2
mujoco_grip_timeconst = 0.02
"""


def test_a_blown_up_simulation_is_stored_as_unstable(tmp_path):
    # The stiffest grip on the lightest boxes blows up at 20 substeps in trial 5 of this seed.
    spec_path = tmp_path / "stiff.toml"
    spec_path.write_text(UNSTABLE)
    spec = load_spec(spec_path)
    with ResultsStore(tmp_path / "results.sqlite") as store:
        outcome = run_sweep(spec, store, workers=1, progress=False)
        assert (outcome.stored, outcome.unstable, outcome.failures) == (6, 1, [])
        rows = {r["trial"]: r for r in store.episodes()}
        assert run_sweep(spec, store, workers=1, progress=False).stored == 0  # not retried
    assert rows[5]["status"] == "unstable" and rows[5]["total_reward"] is None
    assert "went unstable" in rows[5]["error"]
    assert all(rows[t]["status"] == "ok" and rows[t]["error"] == "" for t in range(5))
