"""``dualctrl score``: a planner scored on the standard suite against the committed
baselines. Scoring a baseline reproduces its committed episodes bit for bit (what makes the
baselines paired with today's code), the oracle scores 1 and CE-MPC 0 everywhere, a change
that moves the worlds is refused with what differs, and any planner the CLI accepts is
scored end to end."""

import json
import os
import signal
import time
from pathlib import Path

import pytest
from test_interrupt import finish, start, wait_until

from dualctrl_sim.cli import main
from dualctrl_sim.experiments.baselines import read_baselines
from dualctrl_sim.experiments.score_cli import STORE_NAME
from dualctrl_sim.experiments.store import ResultsStore
from dualctrl_sim.experiments.suite import DEFAULT_SUITE, differences, fingerprints, load_suite

SUITE = load_suite(DEFAULT_SUITE)
BASELINES = read_baselines(SUITE)


def _score(planner: str, out: Path, *extra: str) -> int:
    argv = ["score", planner, "--out", str(out), "--workers", "1", "--quiet", *extra]
    return main(argv)


def _committed(planner: str, trials: int) -> dict[tuple[str, int], float]:
    return {
        (e.condition, e.trial): e.total_reward
        for e in BASELINES.episodes
        if e.planner == planner and e.trial < trials
    }


def _stored(out: Path, planner: str) -> dict[tuple[str, int], float]:
    with ResultsStore(out / STORE_NAME, create=False) as store:
        return {
            (r["condition"], r["trial"]): r["total_reward"]
            for r in store.episodes()
            if r["planner"] == planner
        }


def test_the_committed_baselines_fit_the_suite():
    assert BASELINES.meta["suite_version"] == SUITE.version
    # The same suite: the same fields (bar fields added since at their defaults) and draws.
    assert differences(BASELINES.meta["conditions"], fingerprints(SUITE.spec)) == ""
    planners = {e.planner for e in BASELINES.episodes}
    assert planners == set(SUITE.spec.planners)
    for planner in SUITE.spec.planners:  # every trial of every condition where it applies
        skipped = BASELINES.meta["not_applicable"].get(planner, {})
        for condition in SUITE.spec.conditions:
            trials = {e.trial for e in BASELINES.episodes
                      if e.planner == planner and e.condition == condition.name}  # fmt: skip
            expected = set() if condition.name in skipped else set(range(SUITE.spec.trials))
            assert trials == expected, (planner, condition.name)


def test_scoring_mpc_reproduces_its_committed_episodes(tmp_path):
    assert _score("mpc", tmp_path / "mpc", "--trials", "2") == 0
    assert _stored(tmp_path / "mpc", "mpc") == _committed("mpc", 2)  # bit for bit
    card = json.loads((tmp_path / "mpc" / "scorecard.json").read_text())
    assert [c["score"] for c in card["conditions"]] == [0.0] * len(SUITE.spec.conditions)
    assert card["trials"] == 2 and "Partial" in (tmp_path / "mpc" / "scorecard.md").read_text()


@pytest.mark.slow  # every trial of the suite: 120 episodes
def test_scoring_mpc_reproduces_all_its_committed_episodes(tmp_path):
    assert _score("mpc", tmp_path / "mpc") == 0
    assert _stored(tmp_path / "mpc", "mpc") == _committed("mpc", SUITE.spec.trials)


def test_the_oracle_scores_one_in_every_condition(tmp_path):
    assert _score("mpc-oracle", tmp_path / "oracle", "--trials", "3") == 0
    card = json.loads((tmp_path / "oracle" / "scorecard.json").read_text())
    assert [c["score"] for c in card["conditions"]] == [1.0] * len(SUITE.spec.conditions)
    assert card["overall"]["iqm"] == 1.0 and card["rank"] == 1


def test_a_user_planner_is_scored_end_to_end(tmp_path):
    out = tmp_path / "user"
    assert _score("user_planner:ConstantPush", out, "--trials", "2") == 0
    card = json.loads((out / "scorecard.json").read_text())
    assert card["planner"] == "user_planner:ConstantPush" and card["suite_version"] == 1
    assert all(c["paired"] == 2 and c["score"] < 0 for c in card["conditions"])  # worse than MPC
    assert card["rank"] == card["baselines_count"] + 1  # last
    assert (out / "scorecard.png").read_bytes().startswith(b"\x89PNG")
    text = (out / "scorecard.md").read_text()
    assert "# Scorecard: `user_planner:ConstantPush`" in text and "rank **" in text
    assert _score("user_planner:ConstantPush", out, "--trials", "2") == 0  # resumed: no rerun


@pytest.mark.slow  # 16 s, most of it loading torch and the model
def test_a_trained_model_is_not_scored_where_it_cannot_observe(tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")
    monkeypatch.chdir(DEFAULT_SUITE.parents[1])  # the model's path is the repository's
    out = tmp_path / "ppo"
    assert _score("sb3:docs/results/ppo/ppo.zip", out, "--trials", "2") == 0
    card = json.loads((out / "scorecard.json").read_text())
    by_name = {c["condition"]: c for c in card["conditions"]}
    pose = by_name["pose,noise=1e-2,q=0.02"]
    assert "observes shape" in pose["not_applicable"] and pose["paired"] == 0
    assert by_name["paper"]["paired"] == 2 and card["overall"]["conditions"] == 2
    assert "not scored, the planner does not apply" in (out / "scorecard.md").read_text()


def test_a_changed_default_is_refused_with_what_differs(tmp_path, capsys):
    # The same suite, its base scenario's process noise moved: as if a default had changed.
    source = DEFAULT_SUITE.read_text().replace(
        "[scenario]\n", "[scenario]\nprocess_noise = 0.011\n", 1
    )
    table = SUITE.baseline_dir
    suite = tmp_path / "suite.toml"
    suite.write_text(source.replace('baseline_table = "../docs/results/scorecard"',
                                    f'baseline_table = "{table}"'))  # fmt: skip
    out = tmp_path / "never"
    with pytest.raises(SystemExit) as stop:
        _score("mpc", out, "--suite", str(suite))
    assert stop.value.code == 2
    line = capsys.readouterr().err.strip()
    assert "the committed baselines no longer match today's code" in line, line
    assert "process_noise was 0.01, is 0.011" in line and "--rebuild-baselines" in line
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--out", "x"], "give a PLANNER, or --rebuild-baselines"),
        (["mpc", "--rebuild-baselines", "--out", "x"], "give a PLANNER, or --rebuild-baselines"),
        (["mpc", "--trials", "1", "--out", "x"], "--trials: must be in [2, 40]"),
        (["no-such-planner", "--out", "x"], "unknown planner 'no-such-planner'"),
        (["mpc", "--suite", "no/such.toml", "--out", "x"], "suite file not found"),
        (["mpc", "--workers", "0", "--out", "x"], "--workers must be at least 1"),
    ],
)
def test_bad_options_are_one_line_and_exit_2(tmp_path, capsys, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as stop:
        main(["score", *args])
    assert stop.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], lines
    assert not (tmp_path / "x").exists()


@pytest.mark.slow  # a real SIGINT to a real scoring
def test_ctrl_c_stops_a_scoring_and_leaves_no_card(tmp_path):
    out = tmp_path / "score"
    run = start("score", "mcts", "--out", out, "--workers", "1", "--trials", "10", "--quiet")
    wait_until(lambda: (out / STORE_NAME).exists(), run)
    time.sleep(2.0)
    os.killpg(run.pid, signal.SIGINT)
    _, stderr = finish(run, timeout=30)
    assert run.returncode == 130, stderr
    assert stderr.strip().splitlines()[-1] == "interrupted"
    assert not any(p.name.startswith("scorecard") for p in out.iterdir())


def test_a_field_added_at_its_default_leaves_the_baselines_valid():
    today = fingerprints(SUITE.spec)
    older = json.loads(json.dumps(today))
    for entry in older.values():  # as made before dual MPC's fields existed
        entry["fingerprint"] = "older"
        del entry["fields"]["dual_weight"]
    assert differences(older, today) == ""
    for entry in older.values():  # a field that existed, at another value: a difference
        entry["fields"]["rollout_horizon"] = 3
    assert "rollout_horizon was 3" in differences(older, today)
    for entry in older.values():  # the same fields, but other first draws: a difference
        entry["fields"]["rollout_horizon"] = today[next(iter(today))]["fields"]["rollout_horizon"]
        entry["draws"] = "another world"
    assert "first draws differ" in differences(older, today)
