"""The command line: outputs, user planners, and one-line errors with exit code 2."""

import json

import numpy as np
import pytest
from cli_helpers import dualctrl

from dualctrl_sim.bench import TARGETS, verdict


def test_run_writes_summary_and_arrays(tmp_path):
    out = tmp_path / "run"
    p = dualctrl(
        *("run", "--planner", "mpc-oracle", "--truth", "linear", "--steps", "50", "--seed", "0"),
        *("--process-noise", "0", "--param-lower-bound", "0.0625", "--out", out),
    )
    assert p.returncode == 0, p.stderr
    summary = json.loads((out / "summary.json").read_text())
    required = ["planner", "truth", "seed", "steps", "total_reward", "rewards"]
    required += ["final_position_error", "final_speed", "param_abs_error_final"]
    required += ["ukf_diverged", "decision_time_ms_median"]
    assert set(required) <= set(summary)
    assert summary["final_position_error"] < 0.1 and summary["final_speed"] < 0.1
    arrays = np.load(out / "arrays.npz")
    assert arrays["true_hyperstate"].shape == (51, 11)
    assert "total reward" in p.stdout


def test_run_writes_a_recording(tmp_path):
    rrd = tmp_path / "rec" / "episode.rrd"
    p = dualctrl("run", "--steps", "5", "--out", tmp_path / "o", "--rrd", rrd, "--quiet")
    assert p.returncode == 0, p.stderr
    assert p.stdout == ""
    assert rrd.stat().st_size > 0


def test_config_file_and_user_planner(tmp_path):
    cfg = tmp_path / "s.toml"
    cfg.write_text('steps = 5\nreward_preset = "paper"\n')
    p = dualctrl(
        "run", "--config", cfg, "--planner", "user_planner:ConstantPush", "--out", tmp_path / "o"
    )
    assert p.returncode == 0, p.stderr
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["steps"] == 5 and summary["scenario"]["reward_velocity"] == 50.0
    assert np.all(np.load(tmp_path / "o" / "arrays.npz")["action"] == [-1.0, 0.0, 0.0])


@pytest.mark.parametrize(
    ("toml", "args", "message"),
    [
        ("stepz = 3\n", [], "unknown setting 'stepz'"),
        ("steps = -1\n", [], "steps: must be at least 1"),
        ("steps = [\n", [], "invalid TOML"),
        (None, ["--planner", "nope"], "unknown planner 'nope'"),
        (None, ["--planner", "no_such_module:X"], "cannot import"),
        (None, ["--process-noise", "abc"], "invalid float value"),
        (None, ["--config", "/nonexistent.toml"], "config file not found"),
        (None, ["--tree-steps", "every:0"], "--tree-steps: stride must be at least 1"),
        (None, ["--rrd", "episode.mp4"], "--rrd: expected a path ending in .rrd"),
        (None, ["--rrd", "/dev/null/such.rrd"], "cannot write to /dev/null"),
        (None, ["--rrd", "/proc/no/such.rrd"], "--rrd: cannot write to /proc/no/such.rrd"),
        (None, ["--planner", "mcts", "--iterations", "0"], "tree_iterations: must be at least 1"),
        (None, ["--planner", "qmdp", "--discount", "1.5"], "tree_discount: must be in (0, 1)"),
        (None, ["--time-budget-ms", "-5"], "tree_time_budget_ms: must be a positive number"),
        ("tree_leaf_value = 'mean'\n", [], "tree_leaf_value: expected one of"),
        ("mpc_solver = 'ecos'\n", [], "mpc_solver: expected one of ['simplex', 'osqp']"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, toml, args, message):
    extra = list(args)
    if toml is not None:
        cfg = tmp_path / "bad.toml"
        cfg.write_text(toml)
        extra += ["--config", cfg]
    out = tmp_path / "never"
    p = dualctrl("run", *extra, "--out", out)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], p.stderr
    assert "Traceback" not in p.stderr
    assert not out.exists()


@pytest.mark.slow  # 95 s: the whole bench, each tree planner compiled in its process
def test_bench_json(tmp_path):
    out = tmp_path / "bench.json"
    p = dualctrl("bench", "--quick", "--json", out)
    assert p.returncode == 0, p.stderr
    data = json.loads(out.read_text())
    keys = ("ukf_fast_us", "ukf_filterpy_us", "ukf_speedup", "mpc_solve_us", "mpc_osqp_us")
    planners = ("mcts_decision_ms", "qmdp_decision_ms", "mcts_mpcleaf_decision_ms",
                "rollout_decision_ms", "mcts_search_peak_mb")  # fmt: skip
    for key in (*keys, *planners):
        assert data[key] > 0
    assert "bench: the UKF step" in p.stderr  # it says what it measures as it goes
    # Both MPC solvers; the baselines' default, the simplex, is mpc_solve_us.
    assert data["mpc_solve_us"] == data["mpc_simplex_us"]
    assert data["mpc_simplex_fallbacks"] == 0
    # What compiling costs, in a new process (the cold compile is left out of --quick).
    assert data["mcts_warm_first_decision_s"] > 0 and "cold_compile_s" not in data
    # Every figure with a target is judged, in the JSON and in the printed table.
    assert data["targets"]["ukf_fast_us"]["target"] == "<= 5"
    for key, judged in data["targets"].items():
        assert judged["verdict"] == verdict(key, data[key])[1] in ("met", "missed")
        row = next(line for line in p.stdout.splitlines() if line.startswith(key + " "))
        assert row.split()[-2:] == [judged["target"].split()[1], judged["verdict"]]


def test_each_bench_figure_is_judged_against_its_target():
    assert verdict("ukf_fast_us", 5.0) == ("<= 5", "met")
    assert verdict("ukf_fast_us", 5.01) == ("<= 5", "missed")
    assert verdict("render_fps", 15.0) == (">= 15", "met")
    assert verdict("render_fps", 14.9) == (">= 15", "missed")
    assert verdict("f_compiled_us", 1.0) == ("", "")  # no target
    assert {"cold_compile_s", "mcts_warm_first_decision_s", "qmdp_decision_ms"} <= set(TARGETS)


@pytest.mark.parametrize("workers", ["0", "-1", "two", "nan"])
def test_compile_refuses_a_bad_worker_count(workers):
    p = dualctrl("compile", "--workers", workers)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "--workers" in lines[0] and "Traceback" not in p.stderr


def test_compile_fills_the_cache_so_that_no_later_process_compiles():
    # The suite's session warmed this source's cache already (tests/conftest.py) or the
    # command does it now; either way a second run compiles nothing and says so.
    first = dualctrl("compile", "--workers", "2", timeout=900)
    assert first.returncode == 0, first.stderr
    again = dualctrl("compile", "--workers", "1")
    assert again.returncode == 0, again.stderr
    assert "compiled every planner and estimator into" in again.stdout
    assert "(0 functions compiled, the rest loaded from the cache)" in again.stdout
