"""An episode whose truth or belief stops being finite is a result, not a crash: it stops at
that step with the status ``runaway at step k``, in the run's summary (exit code 3), in the
results store and in the report; its total reward is none, never a -inf presented as a
score."""

import json

import numpy as np
import pytest

from dualctrl_sim.cli import EXIT_RUNAWAY, main
from dualctrl_sim.episode import run_episode
from dualctrl_sim.experiments.report import write_report
from dualctrl_sim.experiments.spec import load_spec
from dualctrl_sim.experiments.store import ResultsStore
from dualctrl_sim.experiments.sweep import run_sweep
from dualctrl_sim.policies import build_policy
from dualctrl_sim.scenario import build_scenario

# Tiny masses beside large frictions: an explosive Euler step (mu_v dt / m >> 2), in which
# the state and the filter overflow within a few dozen steps.
EXPLOSIVE = {
    "param_lower_bound": 0.001,
    "param_prior_mean": 0.01,
    "param_prior_var": 100.0,
    "friction_max": 100.0,
}
SETS = [item for name, value in EXPLOSIVE.items() for item in ("--set", f"{name}={value}")]


def test_a_runaway_run_writes_its_steps_and_exits_3(tmp_path, capsys, recwarn):
    out, rrd = tmp_path / "run", tmp_path / "run.rrd"
    code = main(["run", "--seed", "5", *SETS, "--out", str(out), "--rrd", str(rrd)])
    assert code == EXIT_RUNAWAY
    captured = capsys.readouterr()
    assert "total reward          none (runaway at step 37" in captured.out
    assert captured.err.strip().splitlines()[-1].startswith("error: runaway at step 37: ")
    # the overflow on the way (the truth's, the recording's float32) is the status, not noise
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]
    assert rrd.stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"].startswith("runaway at step 37: ")
    assert summary["total_reward"] is None and summary["steps_run"] == 37
    arrays = np.load(out / "arrays.npz")
    assert arrays["reward"].shape == (37,) and arrays["true_hyperstate"].shape == (38, 11)
    assert np.all(np.isfinite(arrays["true_hyperstate"])) and np.all(np.isfinite(arrays["reward"]))


def test_a_finished_episode_has_status_ok_and_a_total():
    scenario = build_scenario({"steps": 3})
    result = run_episode(scenario, build_policy("mpc", scenario))
    summary = result.summary()
    assert summary["status"] == "ok" and summary["steps_run"] == 3
    assert summary["total_reward"] == pytest.approx(result.reward.sum())


def test_a_runaway_episode_is_stored_and_reported_as_such(tmp_path):
    spec_path = tmp_path / "explosive.toml"
    fields = "".join(f"{name} = {value}\n" for name, value in EXPLOSIVE.items())
    spec_path.write_text(
        '[sweep]\nname = "explosive"\nseed = 5\ntrials = 4\nplanners = ["mpc"]\n'
        f"[scenario]\nsteps = 60\n{fields}"
    )
    db = tmp_path / "results.sqlite"
    with ResultsStore(db) as store:
        outcome = run_sweep(load_spec(spec_path), store, workers=1, progress=False)
        rows = store.episodes()
    runaway = [r for r in rows if r["status"] == "runaway"]
    assert runaway and outcome.unstable == len(runaway) and outcome.failures == []
    assert all(r["error"].startswith("runaway at step ") for r in runaway)
    assert all(r["total_reward"] is None for r in runaway)
    write_report(db, tmp_path / "report")
    text = (tmp_path / "report" / "report.md").read_text()
    assert "| ok | unstable | runaway |" in text
    assert f"trial {runaway[0]['trial']}: runaway (runaway at step " in text
