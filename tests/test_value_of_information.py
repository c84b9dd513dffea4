"""What planning for information recovers: the partial oracles, the expected belief reward,
the share of the oracle margin with its paired-bootstrap interval, and a real sweep with a
planner variant reported end to end."""

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from dualctrl_sim.experiments.report import write_report
from dualctrl_sim.experiments.report.margin import share_interval
from dualctrl_sim.experiments.report.margin_axes import graded_axes
from dualctrl_sim.experiments.spec import load_spec
from dualctrl_sim.experiments.store import ResultsStore
from dualctrl_sim.experiments.sweep import run_sweep
from dualctrl_sim.model import expected_reward_compiled, reward_compiled
from dualctrl_sim.policies import build_policy
from dualctrl_sim.problem import BoxPushProblem
from dualctrl_sim.scenario import Scenario
from planners.base import GaussianBelief

CONFIGS = Path(__file__).parents[1] / "configs"

SPEC = """
[sweep]
name = "voi-tiny"
seed = 5
trials = 4
shared_worlds = true
planners = ["mpc-oracle", "mpc-param-oracle", "mpc", "mpc-long"]

[scenario]
steps = 6

[variants.mpc-long]
planner = "mpc"
mpc_horizon = 20

[[conditions]]
name = "full"

[[conditions]]
name = "full,sensors=pose"
sensors = "pose"
meas_noise = 1e-4
filter_meas_noise = 1e-4
"""


@pytest.mark.parametrize(
    ("knows", "part"),
    [("parameters", slice(6, 11)), ("state", slice(0, 6)), ("everything", slice(0, 11))],
)
def test_an_oracle_sees_the_truth_in_its_part_and_the_belief_elsewhere(knows, part):
    s = Scenario()
    policy = build_policy({"parameters": "mpc-param-oracle", "state": "mpc-state-oracle",
                           "everything": "mpc-oracle"}[knows], s)  # fmt: skip
    assert policy.knows == knows
    belief = GaussianBelief(np.arange(11.0), np.eye(11) + 0.1)
    truth = -np.arange(11.0) - 1
    seen = policy.seen(belief, truth)
    rest = np.ones(11, bool)
    rest[part] = False
    np.testing.assert_array_equal(seen.mean[part], truth[part])
    np.testing.assert_array_equal(seen.mean[rest], belief.mean[rest])
    assert np.all(seen.cov[part] == 0) and np.all(seen.cov[:, part] == 0)
    np.testing.assert_array_equal(seen.cov[np.ix_(rest, rest)], belief.cov[np.ix_(rest, rest)])
    assert build_policy("mpc", s).seen(belief, truth) is belief


def test_the_expected_belief_reward_is_the_rewards_mean_over_the_belief():
    s = Scenario()
    rng = np.random.default_rng(0)
    mean = np.concatenate([[0.3, -0.2, 0.05, 1.0, 0.0, -0.4], np.ones(5)])
    cov = np.diag(np.concatenate([[0.04, 0.09, 0.01, 0.25, 0.0, 0.16], np.full(5, 0.1)]))
    u = np.array([1.0, -2.0, 0.5])
    w_s, w_i = s.reward_weights.state_vector(), s.reward_weights.input_vector()
    draws = rng.multivariate_normal(mean, cov, 400_000)
    monte_carlo = -(np.abs(draws[:, :6]) @ w_s).mean() - w_i @ np.abs(u)
    expected = expected_reward_compiled(mean, cov, u, w_s, w_i)
    assert expected == pytest.approx(monte_carlo, rel=2e-3)
    assert expected < reward_compiled(mean, u, w_s, w_i)  # uncertainty costs: E|x| >= |E x|
    belief = GaussianBelief(mean, cov)
    assert BoxPushProblem(s.replace(belief_reward="expected")).reward(belief, u) == expected
    assert BoxPushProblem(s).reward(belief, u) == reward_compiled(mean, u, w_s, w_i)


def test_the_share_and_its_interval_on_known_differences():
    rng = np.random.default_rng(1)
    margins = rng.uniform(800, 1200, 60)
    share, low, high = share_interval(0.5 * margins, margins, rng)
    assert share == low == high == pytest.approx(0.5, abs=1e-12)  # exactly half, every resample
    share, low, high = share_interval(0.5 * margins + rng.normal(0, 30, 60), margins, rng)
    assert abs(share - 0.5) < 0.05 and low < share < high and low < 0.5 < high
    behind = -0.3 * margins + rng.normal(0, 20, 60)
    share, low, high = share_interval(behind, margins, rng)
    assert high < 0 and low < share < high
    level = rng.normal(0, 200, 60)
    _, low, high = share_interval(level, margins, rng)
    assert low < 0 < high


def test_the_value_of_information_spec_loads():
    spec = load_spec(CONFIGS / "value_of_information.toml")
    assert len(spec.conditions) == 18 and spec.trials >= 40 and spec.shared_worlds
    assert {"mpc-oracle", "mpc-param-oracle", "mpc", "mcts-mpc", "rollout"} <= set(spec.planners)
    variant = {v.name: v for v in spec.variants}["mcts-mpc"]
    assert variant.planner == "mcts" and variant.overrides["tree_leaf_value"] == "mpc"
    for condition in spec.conditions:  # the sensors' noise and the filter's R agree
        assert condition.scenario.meas_noise == condition.scenario.filter_meas_noise


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    folder = tmp_path_factory.mktemp("voi")
    (folder / "spec.toml").write_text(SPEC)
    db = folder / "results.sqlite"
    with ResultsStore(db) as store:
        outcome = run_sweep(load_spec(folder / "spec.toml"), store, workers=1, progress=False)
        assert outcome.stored == 32 and not outcome.failures
        episodes = store.episodes()
    return write_report(db, folder / "report"), episodes


def test_a_sweep_with_a_variant_reports_the_share_each_planner_recovers(report):
    paths, episodes = report
    assert {e["planner"] for e in episodes} == {"mpc-oracle", "mpc-param-oracle", "mpc", "mpc-long"}
    text = paths["report"].read_text()
    assert "the share of the oracle's margin recovered" in text
    assert f"]({paths['margin_voi-tiny'].name})" in text
    assert imread(paths["margin_voi-tiny"]).shape[2] in (3, 4)
    with paths["margin_csv_voi-tiny"].open(newline="") as fh:
        rows = {(r["condition"], r["planner"]): r for r in csv.DictReader(fh)}
    conditions = ("full", "full,sensors=pose")
    assert set(rows) == {(c, p) for c in conditions for p in ("mpc-param-oracle", "mpc-long")}
    by = {(e["condition"], e["planner"], e["trial"]): e["total_reward"] for e in episodes}
    for (condition, planner), row in rows.items():
        d = [by[condition, planner, k] - by[condition, "mpc", k] for k in range(4)]
        m = [by[condition, "mpc-oracle", k] - by[condition, "mpc", k] for k in range(4)]
        assert float(row["share"]) == pytest.approx(np.median(d) / np.median(m), rel=1e-12)
        assert float(row["share_low"]) <= float(row["share_high"])
        assert int(row["wins"]) == sum(x > 0 for x in d)
        has_param_share = planner != "mpc-param-oracle"
        assert math.isfinite(float(row["param_share"] or "nan")) == has_param_share


def test_the_graded_conditions_are_drawn_along_their_axis(report):
    paths, _ = report
    assert f"]({paths['margin_axes_voi-tiny'].name})" in paths["report"].read_text()
    assert imread(paths["margin_axes_voi-tiny"]).shape[2] in (3, 4)


def test_a_grade_is_named_after_its_base_and_its_axis():
    names = ["reorient", "reorient,torque=1", "paper,jump", "reorient,q=1e-4",
             "reorient,torque=5", "other,torque=1", "reorient,=3"]  # fmt: skip
    assert graded_axes(names) == {
        "reorient,torque": [("reorient", "reorient"), ("1", "reorient,torque=1"),
                            ("5", "reorient,torque=5")],
        "reorient,q": [("reorient", "reorient"), ("1e-4", "reorient,q=1e-4")],
    }  # fmt: skip
    assert graded_axes(["paper", "paper,jump"]) == {}


def test_the_rollout_planners_candidates_and_scores_are_in_its_recording(tmp_path):
    from rerun.chunk import RrdReader

    from dualctrl_sim.episode import run_episode
    from dualctrl_sim.record import write_recording

    s = Scenario(steps=3, rollout_samples=2, rollout_horizon=3)
    result = run_episode(s, build_policy("rollout", s))
    path = write_recording(result, tmp_path / "rollout.rrd")
    values = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path in ("/tree/root_n", "/tree/root_q"):
            batch = chunk.to_record_batch()
            values.setdefault(chunk.entity_path, []).extend(
                batch.column("BarChart:values").to_pylist()
            )
    assert len(values["/tree/root_n"]) == 3  # one bar chart per decision
    first = values["/tree/root_n"][0][0]["buffer"]
    assert first == [2.0] * s.rollout_candidates  # each candidate's rollouts
    scores = values["/tree/root_q"][0][0]["buffer"]
    np.testing.assert_allclose(scores, result.planner_info[0]["tree"].root_q)
