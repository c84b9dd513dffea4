"""MCTS and QMDP on the box push with the linear truth: whole episodes at the paper's
settings, the command-line options, and determinism."""

import json

import numpy as np
import pytest
from cli_helpers import dualctrl
from test_record import column, read_back

from dualctrl_sim.cli import main
from dualctrl_sim.episode import run_episode
from dualctrl_sim.policies import build_policy
from dualctrl_sim.scenario import Scenario
from planners.tree_search import SearchSettings


@pytest.mark.slow  # 19 s: 50 searches of 3000 iterations
def test_mcts_runs_50_steps_at_the_papers_settings_and_records_its_trees(tmp_path):
    rrd = tmp_path / "mcts.rrd"
    out = tmp_path / "out"
    p = dualctrl("run", "--planner", "mcts", "--steps", "50", "--rrd", rrd, "--out", out)
    assert p.returncode == 0, p.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["planner"] == "mcts" and summary["steps"] == 50
    assert np.isfinite(summary["total_reward"])
    chunks = read_back(rrd)
    graphs = column(chunks, "/tree/graph", "GraphNodes:node_ids")
    assert len(graphs) == 5 and all(len(g) > 100 for g in graphs)  # every 10th step
    iterations = column(chunks, "/tree/iterations", "Scalars:scalars")
    assert [v[0] for v in iterations] == [3000.0] * 50


def test_tree_statistics_of_a_push_decision_at_the_papers_settings():
    s = Scenario(steps=2)
    result = run_episode(s, build_policy("mcts", s), tree_steps=[1])
    first, second = (info["tree"] for info in result.planner_info)
    assert s.search_settings() == SearchSettings()  # the paper's defaults
    for stats in (first, second):
        assert stats.iterations == 3000 and stats.root_n.sum() == 3000
        assert 15 <= stats.root_actions.shape[0] <= 22  # 22 after 3000 visits, at most
        assert np.all(np.abs(stats.root_actions) <= 5.0)
        assert stats.belief_nodes == 3001  # each iteration ends in one new belief
        assert 1 <= stats.max_depth <= 12
        np.testing.assert_array_equal(result.action[0 if stats is first else 1],
                                      stats.root_actions[stats.chosen])  # fmt: skip
    assert first.tree is None and second.tree is not None
    assert len(second.tree.n) == second.belief_nodes + second.action_nodes
    for info in result.planner_info:  # about one new action in five is MPC's
        share = info["mpc_proposals"] / info["tree"].action_nodes
        assert 0.1 < share < 0.3 and info["mpc_proposal_failures"] == 0


def test_qmdp_episode_and_same_seed_same_episode():
    s = Scenario(steps=8, tree_iterations=600)
    runs = [run_episode(s, build_policy("qmdp", s)) for _ in range(2)]
    np.testing.assert_array_equal(runs[0].action, runs[1].action)
    np.testing.assert_array_equal(runs[0].belief_mean, runs[1].belief_mean)
    assert runs[0].planner_info[0]["tree"].max_depth > 3  # deterministic steps go deep


def test_cli_tree_options_reach_the_search(tmp_path):
    out = tmp_path / "out"
    args = ["--iterations", "200", "--depth", "5", "--exploration", "10", "--k-action", "4"]
    args += ["--k-state", "2", "--discount", "0.95", "--time-budget-ms", "5000"]
    # In-process: the options' path is what is tested, and a subprocess would compile the
    # tree search again (numba cannot cache it), some 25 s on a fresh clone.
    assert (
        main(["run", "--planner", "qmdp", "--steps", "3", *args, "--out", str(out), "--quiet"]) == 0
    )
    arrays = np.load(out / "arrays.npz")
    assert arrays["action"].shape == (3, 3)
    s = Scenario(tree_iterations=200, tree_depth=5, tree_exploration=10.0, tree_k_action=4.0,
                 tree_k_state=2.0, tree_discount=0.95, tree_time_budget_ms=5000.0,
                 steps=3)  # fmt: skip
    np.testing.assert_array_equal(run_episode(s, build_policy("qmdp", s)).action,
                                  arrays["action"])  # fmt: skip
