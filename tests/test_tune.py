"""Cross-entropy tuning end to end: a tiny tuning of MCTS through the command line stores
each iteration's candidates x trials as episodes, continues when its iteration limit is
raised, recomputes nothing when run again (the same tuned.toml), writes fields that
`dualctrl run --config` and a sweep spec accept, and reports one tuning section with its
figure; the spec's errors are one line naming the file."""

import sqlite3
import tomllib

import numpy as np
import pytest
from cli_helpers import dualctrl
from matplotlib.image import imread

from dualctrl_sim.experiments.report import write_report
from dualctrl_sim.experiments.spec import load_spec
from dualctrl_sim.experiments.store import ResultsStore
from dualctrl_sim.experiments.tune import (
    TUNED_FIELDS,
    candidate_scores,
    condition_name,
    load_tuning,
    split_spec_name,
)
from dualctrl_sim.scenario import ConfigError, build_scenario, load_toml
from planners.cem import population_rng, sample_population
from planners.tree_search import widening_constant

SPEC = """
[tune]
name = "tiny"
description = "a tiny tuning of MCTS"
planner = "mcts"
seed = 3
trials = 2
population = 4
elite = 2
iterations = {iterations}

[scenario]
steps = 4
tree_iterations = 40
"""


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    """One iteration, then the limit raised to two and run again, then once more as is."""
    folder = tmp_path_factory.mktemp("tune")
    spec, db, out = folder / "tiny.toml", folder / "tune.sqlite", folder / "tuned.toml"
    runs = []
    for iterations in (1, 2, 2):
        spec.write_text(SPEC.format(iterations=iterations))
        runs.append(dualctrl("tune", spec, "--db", db, "--out", out, "--workers", 1, cwd=folder))
        assert runs[-1].returncode == 0, runs[-1].stderr
        runs[-1].tuned = out.read_bytes()
    return {"folder": folder, "spec": spec, "db": db, "out": out, "runs": runs}


def iteration_episodes(db) -> dict[int, list[tuple]]:
    """(condition, trial, finished_at) of the stored episodes, by iteration."""
    with sqlite3.connect(db) as con:
        rows = con.execute(
            "SELECT s.name, s.kind, e.condition, e.trial, e.finished_at FROM episodes e "
            "JOIN specs s USING (spec_hash) ORDER BY s.name, e.condition, e.trial"
        ).fetchall()
    out: dict[int, list[tuple]] = {}
    for name, kind, condition, trial, finished_at in rows:
        assert kind == "tuning"
        out.setdefault(split_spec_name(name)[2], []).append((condition, trial, finished_at))
    return out


@pytest.mark.slow  # the tuned fixture, 33 s: three tuning commands
def test_each_iteration_stores_its_candidates_times_trials(tuned):
    tuning = load_tuning(tuned["spec"])
    episodes = iteration_episodes(tuned["db"])
    assert sorted(episodes) == [0, 1]
    # Iteration 0's population, redrawn: its candidates are the stored conditions.
    population = sample_population(
        tuning.setup.initial, population_rng(3, 0), tuning.setup.settings
    )
    names = {condition_name(c) for c in population}
    assert len(names) == 4  # distinct here, so population x trials episodes
    assert sorted((c, t) for c, t, _ in episodes[0]) == sorted(
        (n, t) for n in names for t in (0, 1)
    )
    assert len(episodes[1]) == 2 * len({c for c, _, _ in episodes[1]})
    # A candidate's condition sets the widening constants of its counts.
    with ResultsStore(tuned["db"], create=False) as store:
        condition = store.specs()[0]["conditions"][0]
    actions = float(condition["name"].split(",")[0].split("=")[1])
    assert condition["scenario"]["tree_k_action"] == pytest.approx(
        widening_constant(actions, 40, 1 / 30)
    )


@pytest.mark.slow  # the tuned fixture
def test_raising_the_limit_continues_and_a_rerun_computes_nothing(tuned):
    first, second, third = tuned["runs"]
    assert "8 episodes (0 already stored, 8 run" in first.stdout
    assert "(8 already stored," in second.stdout  # iteration 0 kept, iteration 1 run
    assert "tiny iteration 1/2 (stored)" in second.stderr
    assert "0 run and stored" in third.stdout
    assert "tiny iteration 2/2 (stored)" in third.stderr
    assert second.tuned == third.tuned  # the same result, recomputed from the stored scores
    assert first.tuned != second.tuned
    for line in ("largest eigenvalue", "elite mean", "best"):
        assert line in third.stderr


@pytest.mark.slow  # the tuned fixture
def test_tuned_fields_load_in_run_and_in_a_sweep_spec(tuned):
    folder, out = tuned["folder"], tuned["out"]
    fields = tomllib.loads(out.read_text())
    assert sorted(fields) == sorted(TUNED_FIELDS)
    assert "stopped at the iteration limit" in out.read_text()
    scenario = build_scenario(load_toml(out))
    assert isinstance(scenario.tree_depth, int) and scenario.tree_depth >= 1
    run = dualctrl(
        "run", "--config", out, "--planner", "mpc", "--steps", 2, "--out", folder / "run",
        "--quiet", cwd=folder,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    (folder / "sweep.toml").write_text(
        '[sweep]\nname = "uses_tuned"\nseed = 1\ntrials = 1\nplanners = ["mcts"]\n\n'
        '[scenario]\nconfig = "tuned.toml"\nsteps = 3\n'
    )
    condition = load_spec(folder / "sweep.toml").conditions[0].scenario
    assert condition.tree_k_state == fields["tree_k_state"]
    assert condition.tree_exploration == fields["tree_exploration"]


@pytest.mark.slow  # the tuned fixture
def test_the_report_has_one_tuning_section_with_its_figure(tuned):
    report = tuned["folder"] / "report"
    paths = write_report(tuned["db"], report)
    text = (report / "report.md").read_text()
    assert text.count("## Tuning `tiny` (mcts)") == 1
    assert "## Sweep" not in text and "## Decision time" not in text
    assert "| 2 |" in text  # a row per iteration
    image = imread(paths["tuning_tiny"])
    assert image.ndim == 3 and image.shape[1] > 1000
    assert image[..., :3].std() > 0.05  # something is drawn
    rows = (report / "tuning_tiny.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 4  # header, two iterations of four candidates
    # The report's final mean is the one tuned.toml holds.
    fields = tomllib.loads(tuned["out"].read_text())
    mean = [float(v) for v in text.split("**[")[1].split("]**")[0].split(", ")]
    assert mean[0] == pytest.approx(fields["tree_k_action"] * 40 ** (1 / 30))
    assert mean[1] == pytest.approx(fields["tree_k_state"] * 40 ** (1 / 30))
    assert mean[2:] == [fields["tree_depth"], fields["tree_exploration"]]


def test_unstable_episodes_score_as_the_worst_and_missing_ones_as_nan():
    rows = [
        {"condition": "a", "trial": 0, "status": "ok", "total_reward": -10.0},
        {"condition": "a", "trial": 1, "status": "ok", "total_reward": -20.0},
        {"condition": "b", "trial": 0, "status": "unstable", "total_reward": None},
        {"condition": "b", "trial": 1, "status": "ok", "total_reward": -30.0},
        {"condition": "c", "trial": 0, "status": "ok", "total_reward": -5.0},
    ]
    scores = candidate_scores(["a", "b", "c"], 2, rows)
    assert scores[0] == -15.0
    assert scores[1] == -30.0  # the unstable trial counts as the worst finished episode
    assert np.isnan(scores[2])  # trial 1 missing
    rows[0]["total_reward"] = np.nan  # a broken total counts as unstable too
    assert candidate_scores(["a", "b", "c"], 2, rows)[0] == (-30.0 - 20.0) / 2
    only_unstable = [{"condition": "a", "trial": 0, "status": "unstable", "total_reward": None}]
    assert candidate_scores(["a"], 1, only_unstable)[0] == -np.inf


BAD_SPECS = [
    ("[tune]\nplanner = 'mcts'\nseed = 1\ntrials = 1\n", "[tune] name"),
    ("[tune]\nname = 'a b'\nplanner = 'mcts'\nseed = 1\ntrials = 1\n", "letters, digits"),
    ("[tune]\nname = 'x'\nplanner = 'mpc'\nseed = 1\ntrials = 1\n", "[tune] planner"),
    ("[tune]\nname = 'x'\nplanner = 'mcts'\ntrials = 1\n", "[tune] seed: missing"),
    ("[tune]\nname = 'x'\nplanner = 'mcts'\nseed = 1\n", "[tune] trials: missing"),
    ("[tune]\nname = 'x'\nplanner = 'mcts'\nseed = 1\ntrials = 1\nelite = 60\n", "elite"),
    ("[tune]\nname = 'x'\nplanner = 'mcts'\nseed = 1\ntrials = 1\nmean = [1, 2]\n", "mean"),
    ("[tune]\nname = 'x'\nplanner = 'mcts'\nseed = 1\ntrials = 1\ncov = [1, 1, 1, -1]\n", "cov"),
    (
        "[tune]\nname = 'x'\nplanner = 'mcts'\nseed = 1\ntrials = 1\n"
        "cov = [[1, 2, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n",
        "symmetric",
    ),
    ("[tune]\nname = 'x'\nplanner = 'mcts'\nseed = 1\ntrials = 1\nstop = 3\n", "unknown key"),
    (
        "[tune]\nname = 'x'\nplanner = 'mcts'\nseed = 1\ntrials = 1\n[scenario]\ntree_depth = 4\n",
        "[scenario] tree_depth: set by each candidate",
    ),
    (
        "[tune]\nname = 'x'\nplanner = 'mcts'\nseed = 1\ntrials = 1\n[scenario]\nsteps = 0\n",
        "steps",
    ),
    ("[tune]\nname = 'x'\nplanner = 'mcts'\nseed = 1\ntrials = 1\n[grid]\n", "unknown table"),
]


@pytest.mark.parametrize(("text", "message"), BAD_SPECS)
def test_bad_specs_fail_with_one_line_naming_the_file(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_tuning(path)
    assert str(info.value).startswith(f"{path}: ")
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_command_line_errors_touch_no_store(tmp_path):
    spec = tmp_path / "tiny.toml"
    spec.write_text(SPEC.format(iterations=1))
    db = tmp_path / "never.sqlite"
    bad_out = dualctrl("tune", spec, "--db", db, "--out", tmp_path / "tuned.txt")
    assert bad_out.returncode == 2
    assert bad_out.stderr.strip().splitlines() == [
        f"error: --out: expected a path ending in .toml, got {tmp_path / 'tuned.txt'}"
    ]
    missing = dualctrl("tune", tmp_path / "nope.toml", "--db", db, "--out", tmp_path / "t.toml")
    assert missing.returncode == 2 and "tuning spec not found" in missing.stderr
    assert not db.exists()
    helped = dualctrl("tune", "--help")
    for option in ("--db", "--out", "--workers", "--backend", "--address", "--quiet"):
        assert option in helped.stdout
