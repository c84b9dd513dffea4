"""The report of a results store: its files from a real (tiny) sweep, the CSVs against the
store, the paper's claims on synthetic rewards, and one-line errors."""

import csv
import json
import re
import sqlite3
import tomllib
from collections import defaultdict

import numpy as np
import pytest
from cli_helpers import dualctrl
from matplotlib.image import imread

from dualctrl_sim.experiments import claims
from dualctrl_sim.experiments.claims import FAILS, HOLDS, UNTESTABLE, SweepRewards
from dualctrl_sim.experiments.report import EPISODE_CSV, PAPER_VALUES, write_report
from dualctrl_sim.experiments.spec import PAPER_FIGURES, load_spec
from dualctrl_sim.experiments.store import ResultsStore
from dualctrl_sim.experiments.sweep import run_sweep
from dualctrl_sim.scenario import ConfigError

PLANNERS = ("mpc-oracle", "mpc")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

SPEC = """
[sweep]
name = "tiny"
description = "two planners, two noise levels, short episodes"
seed = 3
trials = 3
planners = ["mpc-oracle", "mpc"]
paper_figure = "noise"
time_domain = "process_noise=0.03"

[scenario]
steps = 5

[grid]
process_noise = [0.005, 0.03]
"""


def swept_store(folder, spec: str, episodes: int):
    """A real results store in ``folder``: the sweep ``spec`` run on one worker process,
    which must store ``episodes`` episodes and fail none."""
    (folder / "tiny.toml").write_text(spec)
    db = folder / "results.sqlite"
    with ResultsStore(db) as store:
        outcome = run_sweep(load_spec(folder / "tiny.toml"), store, workers=1, progress=False)
    assert outcome.stored == episodes and not outcome.failures
    return db


@pytest.fixture(scope="module")
def store_path(tmp_path_factory):
    """A real results store: a tiny sweep run on one worker process."""
    return swept_store(tmp_path_factory.mktemp("store"), SPEC, 12)


@pytest.fixture(scope="module")
def report(store_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "new" / "folder"
    return write_report(store_path, out)


def stored_episodes(db):
    with ResultsStore(db, create=False) as store:
        return store.episodes()


def read_csv(path):
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def test_report_names_every_planner_and_links_its_figures(report):
    text = report["report"].read_text()
    assert report["report"].name == "report.md"
    for planner in PLANNERS:
        assert planner in text
    for name in ("reward_tiny", "time_domain_tiny", "decision_time", "profile_tiny"):
        assert f"]({report[name].name})" in text
    assert "fig:noise_plot" in text and "same axis" in text and "Like the paper" in text
    assert "| MPC oracle is best |" in text


def test_every_figure_is_a_real_png(report):
    pngs = [p for p in report.values() if p.suffix == ".png"]
    assert len(pngs) == 4
    for path in pngs:
        assert path.read_bytes().startswith(PNG_SIGNATURE)
        pixels = imread(path)
        assert pixels.size > 0 and np.ptp(pixels) > 0


def test_episodes_csv_has_one_row_per_stored_episode(report, store_path):
    rows = read_csv(report["episodes"])
    episodes = stored_episodes(store_path)
    assert list(rows[0]) == list(EPISODE_CSV)
    assert len(rows) == len(episodes) == 12
    key = lambda r: (r["planner"], r["condition"], int(r["trial"]))  # noqa: E731
    by_key = {key(r): r for r in episodes}
    for row in rows:
        assert float(row["total_reward"]) == by_key[key(row)]["total_reward"]
        assert row["spec"] == "tiny" and int(row["seed"]) == by_key[key(row)]["seed"]


def test_summary_means_are_the_means_of_the_episodes(report):
    groups = defaultdict(list)
    for row in read_csv(report["episodes"]):
        if row["status"] == "ok":
            groups[row["spec"], row["condition"], row["planner"]].append(float(row["total_reward"]))
    summary = read_csv(report["summary"])
    assert len(summary) == len(groups) == 4
    for row in summary:
        rewards = np.array(groups[row["spec"], row["condition"], row["planner"]])
        assert int(row["n"]) == rewards.size == 3
        assert np.isclose(float(row["mean"]), rewards.mean(), rtol=1e-12)
        sem = rewards.std(ddof=1) / np.sqrt(rewards.size)
        assert np.isclose(float(row["sem"]), sem, rtol=1e-12)
        assert np.isclose(float(row["median"]), np.median(rewards), rtol=1e-12)
        # the report's medians table shows the same median
        cell = f"{np.median(rewards):.1f}"
        text = report["report"].read_text()
        medians = text[text.index("Medians of the same episodes") :]
        line = next(x for x in medians.splitlines() if x.startswith(f"| `{row['condition']}`"))
        assert cell in line


def test_reward_table_gives_the_per_step_means_beside_the_papers(report):
    # the paper's values are per-step means: ours beside them are the sums over 5 steps / 5
    summary = {(r["condition"], r["planner"]): r for r in read_csv(report["summary"])}
    text = report["report"].read_text()
    table = text[text.index("mean per step beside the paper's") :]
    header = next(x for x in table.splitlines() if x.startswith("| condition"))
    assert "mpc per step" in header and "mpc (paper, per step)" in header
    column = header.split(" | ").index("mpc per step")
    for condition in ("process_noise=0.005", "process_noise=0.03"):
        line = next(x for x in table.splitlines() if x.startswith(f"| `{condition}`"))
        row = summary[condition, "mpc"]
        mean, sem = float(row["mean"]) / 5, float(row["sem"]) / 5
        assert line.split(" | ")[column] == f"{mean:.1f} ± {sem:.1f}"


def test_the_level_table_compares_our_per_step_means_with_the_papers(report):
    summary = {(r["condition"], r["planner"]): r for r in read_csv(report["summary"])}
    paper = tomllib.loads(PAPER_VALUES.read_text())["figures"]["noise"]["planners"]["mpc"]
    text = report["report"].read_text()
    table = text[text.index("Our per-step means against the paper's") :]
    header = next(x for x in table.splitlines() if x.startswith("| condition"))
    cells = lambda line: [c.strip() for c in line.strip("|").split("|")]  # noqa: E731
    column = cells(header).index("mpc")
    for condition, noise in (("process_noise=0.005", 0.005), ("process_noise=0.03", 0.03)):
        theirs = paper["mean"][paper["x"].index(noise)]
        ours = float(summary[condition, "mpc"]["mean"]) / 5
        level = (ours - theirs) / abs(theirs)
        line = next(x for x in table.splitlines() if x.startswith(f"| `{condition}`"))
        word = "within" if abs(level) <= 0.25 else "outside"
        assert cells(line)[column] == f"{level:+.0%} ({word})"


def test_the_printed_command_reproduces_an_episode(report, store_path, tmp_path):
    line = next(li for li in report["report"].read_text().splitlines() if "trial 0: `" in li)
    command = re.search(r"`dualctrl run ([^`]*)`", line).group(1).split()
    p = dualctrl("run", *command, "--out", tmp_path / "run", "--quiet")
    assert p.returncode == 0, p.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    stored = [r for r in stored_episodes(store_path) if r["seed"] == summary["seed"]]
    match = next(r for r in stored if r["planner"] == summary["planner"])
    assert summary["total_reward"] == pytest.approx(match["total_reward"], rel=1e-9)


def test_paper_values_cover_both_figures_and_table_ii():
    paper = tomllib.loads(PAPER_VALUES.read_text())
    assert set(paper["figures"]) | set(paper["tables"]) == set(PAPER_FIGURES)
    table = paper["tables"]["bounding"]
    assert table["bounds"] == [6.0, 5.0, 4.0]
    assert table["percent_outside"] == [2.5, 6.3, 27.3]
    assert table["percent_outside_heuristic"] == [0.5, 2.2, 11.3]
    assert table["reward_heuristic"] == [-147.0, -153.3, -181.6]
    for figure in paper["figures"].values():
        assert figure["axis"] in ("process_noise", "param_lower_bound")
        for values in figure["planners"].values():
            assert len(values["x"]) == len(values["mean"]) == len(values["sem"]) == 6
    assert set(paper["figures"]["lower_bound"]["planners"]) == {
        "mpc-oracle", "mpc", "mpc-cautious", "qmdp", "mcts"
    }  # fmt: skip
    assert paper["figures"]["noise"]["planners"]["mcts"]["mean"][-1] == -301.4418364422


# -- the claims on synthetic rewards -------------------------------------------------------


def sweep(levels, **means):
    """Rewards of 40 trials per level: each planner's mean per level, a world effect that
    every planner of a trial shares (common random numbers) and a little noise of its own."""
    rng = np.random.default_rng(1)
    world = rng.normal(0.0, 30.0, (len(levels), 40))
    rewards = {
        name.replace("_", "-"): np.asarray(m, float)[:, None]
        + world
        + rng.normal(0, 3, world.shape)
        for name, m in means.items()
    }
    return SweepRewards(np.asarray(levels, float), rewards)


NOISE = (0.005, 0.02, 0.03)
BOUNDS = (0.0375, 0.0625, 0.1)
CASES = {
    "oracle_is_best": (
        lambda s: claims.oracle_is_best({"noise": s, "lower bound": None}),
        sweep(NOISE, mpc_oracle=[-100] * 3, mpc=[-200] * 3, mcts=[-150] * 3),
        sweep(NOISE, mpc_oracle=[-100] * 3, mpc=[-200, -200, -90], mcts=[-150] * 3),
    ),
    "similar_at_lowest_noise": (
        claims.similar_at_lowest_noise,
        sweep(NOISE, mpc=[-200, -300, -900], qmdp=[-200, -250, -300], mcts=[-200, -240, -290]),
        sweep(NOISE, mpc=[-200, -300, -900], qmdp=[-200, -250, -300], mcts=[-170, -240, -290]),
    ),
    "beat_mpc_at_high_noise": (
        claims.beat_mpc_at_high_noise,
        sweep(NOISE, mpc=[-200, -500, -900], qmdp=[-200, -300, -320], mcts=[-200, -290, -300]),
        sweep(NOISE, mpc=[-200, -300, -900], qmdp=[-200, -300, -320], mcts=[-200, -290, -300]),
    ),
    "mcts_beats_qmdp_at_high_noise": (
        claims.mcts_beats_qmdp_at_high_noise,
        sweep(NOISE, qmdp=[-200, -300, -320], mcts=[-200, -299, -300]),
        sweep(NOISE, qmdp=[-200, -300, -320], mcts=[-200, -290, -330]),
    ),
    "mpc_degrades_with_lower_bound": (
        claims.mpc_degrades_with_lower_bound,
        sweep(BOUNDS, mpc=[-550, -260, -150]),
        sweep(BOUNDS, mpc=[-150, -160, -150]),
    ),
    "mcts_flat_across_bounds": (
        claims.mcts_flat_across_bounds,
        sweep(BOUNDS, mcts=[-190, -185, -190]),
        sweep(BOUNDS, mcts=[-400, -185, -190]),
    ),
    "cautious_beats_mpc": (
        claims.cautious_beats_mpc,
        sweep(BOUNDS, mpc=[-550, -260, -150], mpc_cautious=[-460, -190, -148]),
        sweep(BOUNDS, mpc=[-550, -260, -150], mpc_cautious=[-560, -270, -152]),
    ),
}


@pytest.mark.parametrize("name", CASES)
def test_claim_verdicts_on_synthetic_rewards(name):
    claim, holds, fails = CASES[name]
    assert claim(holds).verdict == HOLDS, claim(holds)
    assert claim(fails).verdict == FAILS, claim(fails)
    assert claim(None).verdict == UNTESTABLE
    result = claim(holds)
    assert result.claim and result.test and result.detail


def test_too_wide_a_spread_is_not_flat():
    rng = np.random.default_rng(2)
    wide = rng.normal(-190.0, 600.0, (3, 40))  # means about equal, SE far beyond the margin
    result = claims.mcts_flat_across_bounds(SweepRewards(np.array(BOUNDS), {"mcts": wide}))
    assert result.verdict == FAILS, result


def test_claims_need_their_planners_and_trials():
    assert claims.beat_mpc_at_high_noise(sweep(NOISE, mpc=[0] * 3, mcts=[0] * 3)).verdict == (
        UNTESTABLE
    )
    unrun = sweep(NOISE, mpc=[0] * 3, qmdp=[0] * 3, mcts=[0] * 3)
    unrun.rewards["mcts"][-1] = np.nan  # the top level not run yet
    result = claims.beat_mpc_at_high_noise(unrun)
    assert result.verdict == UNTESTABLE and "0.03" in result.detail


def test_unstable_episodes_are_left_out_of_the_means():
    mean, sem, n = claims.mean_sem(np.array([1.0, np.nan, 3.0]))
    assert (mean, n) == (2.0, 2) and sem == pytest.approx(1.0)


def test_ukf_divergence_counts():
    none = {"mpc": np.zeros(5), "mcts": np.array([0, 0, np.nan])}
    some = {"mpc": np.zeros(5), "mcts": np.array([0, 1, np.nan])}
    assert claims.ukf_never_diverges(none, none).verdict == HOLDS
    result = claims.ukf_never_diverges(some, none)
    assert result.verdict == FAILS and "mcts: 1 of 2" in result.detail
    assert claims.ukf_never_diverges({}, {}).verdict == UNTESTABLE


# -- errors ------------------------------------------------------------------------------------


def test_unusable_stores_are_one_line_errors(tmp_path, store_path):
    with pytest.raises(ConfigError, match="results store not found"):
        write_report(tmp_path / "missing.sqlite", tmp_path / "out")
    (tmp_path / "notes.txt").write_text("not a database\n" * 100)
    with pytest.raises(ConfigError, match="not a usable results store"):
        write_report(tmp_path / "notes.txt", tmp_path / "out")
    sqlite3.connect(tmp_path / "other.sqlite").execute("CREATE TABLE t (x)").connection.close()
    with pytest.raises(ConfigError, match="not a dualctrl results store"):
        write_report(tmp_path / "other.sqlite", tmp_path / "out")
    ResultsStore(tmp_path / "empty.sqlite").close()
    with pytest.raises(ConfigError, match="no episodes stored yet"):
        write_report(tmp_path / "empty.sqlite", tmp_path / "out")
    (tmp_path / "taken").write_text("")
    with pytest.raises(ConfigError, match="report folder is a file"):
        write_report(store_path, tmp_path / "taken")


def test_cli_reports_a_missing_store_in_one_line(tmp_path):
    p = dualctrl("report", "--db", tmp_path / "missing.sqlite", "--out", tmp_path / "out")
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("error: --db: results store not found")
    assert not (tmp_path / "out").exists()
