"""Stress tests on real MuJoCo episodes: stress specs (validation, conditions, shared
worlds), a tiny stress run through the CLI into a store and its report (degradation
figures, ranking, unstable episodes), the ranking's statistics on known numbers, and the
quick spec end to end."""

from pathlib import Path

import numpy as np
import pytest
from cli_helpers import dualctrl
from matplotlib.image import imread

from dualctrl_sim.experiments.report import (
    KnobAxis,
    Outcomes,
    ranks,
    severe_change,
    wilson_interval,
    write_report,
)
from dualctrl_sim.experiments.store import ResultsStore
from dualctrl_sim.experiments.stress import knob_overrides, load_stress_spec, split_condition
from dualctrl_sim.experiments.sweep import run_sweep
from dualctrl_sim.scenario import ConfigError, Scenario
from dualctrl_sim.truth.knobs import KNOBS

CONFIGS = Path(__file__).parents[1] / "configs"
PLANNERS = ("mpc-oracle", "mpc")
# The lightest boxes and a stiff grip (grip_timeconst=mild: 0.02 s with the 0.2 kg pusher)
# blow up in trial 1 of this seed, for both planners; the goal region is widened so that
# some episodes of 5 steps succeed.
TINY = """
[stress]
name = "tiny-stress"
description = "two planners, two knobs and a combination, five steps"
seed = 4
trials = 2
planners = ["mpc-oracle", "mpc"]
knobs = ["grip_timeconst", "actuator_lag"]
severities = ["severe", "mild"]
combined = ["actuator_lag", "sensor_bias"]

[scenario]
steps = 5
param_lower_bound = 0.0375
goal_radius = 2.0
goal_hold_steps = 3
"""
CONDITIONS = [
    "nominal", "grip_timeconst=mild", "grip_timeconst=severe", "actuator_lag=mild",
    "actuator_lag=severe", "combined=mild", "combined=severe",
]  # fmt: skip
HEAD = '[stress]\nname = "x"\nseed = 1\ntrials = 1\nplanners = ["mpc"]\n'


def write(tmp_path, text, name="stress.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


# -- specs ------------------------------------------------------------------------------------


def test_expansion_into_conditions_on_shared_worlds(tmp_path):
    spec = load_stress_spec(write(tmp_path, TINY))
    assert (spec.kind, spec.shared_worlds, spec.planners) == ("stress", True, PLANNERS)
    assert [c.name for c in spec.conditions] == CONDITIONS  # severities in canonical order
    by_name = {c.name: c for c in spec.conditions}
    nominal = by_name["nominal"].scenario
    assert nominal.truth == "mujoco"  # the default of a stress spec
    for knob in KNOBS.values():
        assert getattr(nominal, knob.field) == getattr(Scenario(), knob.field)
    # grip_timeconst brings the moderate pusher mass it needs
    assert by_name["grip_timeconst=mild"].overrides == {
        "mujoco_pusher_mass": 0.2,
        "mujoco_grip_timeconst": 0.02,
    }
    assert by_name["combined=severe"].overrides == {
        "mujoco_actuator_lag": 0.1,
        "mujoco_sensor_bias": 0.1,
    }
    assert by_name["actuator_lag=severe"].scenario.steps == 5  # the base under every condition
    # trial k is the same world in every condition and for every planner; trials differ
    seeds: dict[int, set[int]] = {}
    for task in spec.tasks():
        seeds.setdefault(task.trial, set()).add(task.seed)
    assert len(spec.tasks()) == len(CONDITIONS) * 2 * 2
    assert all(len(s) == 1 for s in seeds.values()) and seeds[0] != seeds[1]


def test_every_knob_and_severity_by_default(tmp_path):
    spec = load_stress_spec(write(tmp_path, HEAD))
    assert len(spec.conditions) == 1 + 3 * len(KNOBS)
    assert spec.conditions[-1].name == "substeps=severe"
    assert spec.conditions[-1].scenario.mujoco_substeps == 1  # an integer field
    for condition in spec.conditions[1:]:
        knob, severity = split_condition(condition.name)
        level = ("mild", "moderate", "severe").index(severity)
        assert getattr(condition.scenario, KNOBS[knob].field) == KNOBS[knob].severity[level]
    assert split_condition("nominal") is None and split_condition("process_noise=0.1") is None


def test_knob_overrides_of_a_combination():
    both = knob_overrides(["pusher_mass", "grip_timeconst"], "severe")
    assert both == {"mujoco_pusher_mass": 0.5, "mujoco_grip_timeconst": 0.1}
    alone = knob_overrides(["grip_timeconst", "actuator_lag"], "mild")
    assert alone == {
        "mujoco_pusher_mass": 0.2,
        "mujoco_grip_timeconst": 0.02,
        "mujoco_actuator_lag": 0.02,
    }


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (HEAD + 'knobs = ["frictoin"]\n', "[stress] knobs: unknown knob 'frictoin'"),
        (HEAD + "knobs = []\n", "[stress] knobs: expected a non-empty list"),
        (HEAD + 'severities = ["harsh"]\n', "[stress] severities: expected a non-empty list"),
        (HEAD + 'severities = ["mild", "mild"]\n', "[stress] severities: listed twice"),
        (HEAD + 'combined = ["pusher_mass"]\n', "[stress] combined: expected two or more"),
        (HEAD + 'combined = ["pusher_mass", "pusher_mass"]\n', "listed twice"),
        (HEAD.replace("trials = 1", "trials = 0"), "[stress] trials: expected an integer >= 1"),
        (HEAD.replace('name = "x"\n', ""), "[stress] name: expected a non-empty string"),
        (HEAD.replace('planners = ["mpc"]', 'planners = ["mpcc"]'), "unknown planner 'mpcc'"),
        (HEAD + "horizon = 3\n", "[stress]: unknown key 'horizon'"),
        (HEAD + "[grid]\nprocess_noise = [0.1]\n", "unknown table or key 'grid'"),
        (HEAD.replace("[stress]", "[sweep]"), "a sweep spec (its table is [sweep])"),
        (HEAD + "[scenario]\nseed = 3\n", "set [stress] seed"),
        (HEAD + "[scenario]\nsteps = 0\n", "steps: must be at least 1"),
        (HEAD + "[scenario]\nmujoco_actuator_lag = 0.05\n", "every mismatch knob must be off"),
        (HEAD + '[scenario]\ntruth = "linear"\n', "act on the MuJoCo world only"),
    ],
)
def test_bad_stress_spec_is_one_config_error_naming_the_file(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_stress_spec(path)
    assert message in str(info.value) and str(path) in str(info.value)
    assert "\n" not in str(info.value)


def test_knobs_of_either_truth_run_on_the_linear_world(tmp_path):
    text = HEAD + 'knobs = ["sensor_noise", "drift_multiplier"]\n[scenario]\ntruth = "linear"\n'
    spec = load_stress_spec(write(tmp_path, text))
    assert {c.scenario.truth for c in spec.conditions} == {"linear"}
    assert len(spec.conditions) == 7


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (HEAD + '[scenario]\ntruth = "linear"\n', "act on the MuJoCo world only"),
        (None, "stress spec not found"),
    ],
)
def test_bad_stress_spec_on_the_cli_is_one_line_exit_2_and_no_store(tmp_path, text, message):
    spec = write(tmp_path, text) if text else tmp_path / "missing.toml"
    db = tmp_path / "results.sqlite"
    p = dualctrl("stress", spec, "--db", db, "--workers", "1")
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and str(spec) in lines[0], p.stderr
    assert not db.exists()


def test_help_explains_every_option():
    p = dualctrl("stress", "--help")
    assert p.returncode == 0
    text = " ".join(p.stdout.split())
    for option in ("--db", "--workers", "--backend", "--address", "--quiet"):
        assert option in text
    assert (
        "same world in every condition" in text
        and "resumable" in text
        and "dualctrl report" in text
    )


# -- the ranking's statistics -----------------------------------------------------------------


def test_wilson_interval_at_known_values():
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert np.isnan(wilson_interval(0, 0)).all()


def outcomes(reward, success, unstable):
    """Outcomes of one planner over (nominal, severe) x trials."""
    reward, success, unstable = (
        np.asarray(a, dtype=float)[:, None, :] for a in (reward, success, unstable)
    )
    zeros = np.zeros_like(reward)
    return Outcomes(reward, success, unstable, zeros, zeros)


AXIS = KnobAxis("k", [0, 1], ["0", "1"], ["nominal", "severe"], "k", "")


def test_severe_change_is_paired_by_trial_and_an_unstable_episode_is_the_worst():
    # trial by trial: -1, -2, -10; unpaired medians would differ by -3
    paired = outcomes([[10, 0, 5], [9, -2, -5]], [[1, 0, 1], [1, 0, 0]], [[0, 0, 0], [0, 0, 0]])
    change = severe_change(paired, AXIS, 0)
    assert (change.reward, change.success, change.pairs) == (-2, pytest.approx(-1 / 3), 3)
    assert change.cell() == "-2 / -33 pp"
    # two unstable severe episodes of three: the median change is -inf, and they fail
    nan = np.nan
    blown = outcomes([[10, 0, 5], [nan, nan, 4]], [[1, 1, 1], [0, 0, 1]], [[0, 0, 0], [1, 1, 0]])
    change = severe_change(blown, AXIS, 0)
    assert change.reward == -np.inf and change.cell() == "-inf / -67 pp"
    # unstable in both conditions: no information, left out
    both = outcomes([[nan, 0], [nan, -4]], [[0, 1], [0, 1]], [[1, 0], [1, 0]])
    assert severe_change(both, AXIS, 0).pairs == 1


def test_ranks_put_the_least_degraded_first_and_share_ties():
    changes = [
        severe_change(outcomes([[0, 0], [r, r]], [[1, 1], [s, s]], [[0, 0], [0, 0]]), AXIS, 0)
        for r, s in [(-5, 1), (-1, 0), (-5, 1), (-1, 1), (-20, 1)]
    ]
    assert list(ranks(changes)) == [3.5, 2, 3.5, 1, 5]


# -- a tiny stress run through the CLI, and its report -----------------------------------------


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The tiny stress spec run through the CLI on one worker, then reported by the CLI."""
    folder = tmp_path_factory.mktemp("tiny")
    spec, db, out = write(folder, TINY), folder / "results.sqlite", folder / "report"
    p = dualctrl("stress", spec, "--db", db, "--workers", "1")
    assert p.returncode == 0, p.stderr
    assert "28 episodes, 0 already stored, 28 run and stored (2 unstable or runaway)" in p.stdout
    again = dualctrl("stress", spec, "--db", db, "--workers", "1")
    assert again.returncode == 0 and "28 already stored, 0 run and stored" in again.stdout
    report = dualctrl("report", "--db", db, "--out", out)
    assert report.returncode == 0, report.stderr
    with ResultsStore(db, create=False) as store:
        rows = store.episodes()
        (registered,) = store.specs()
    return {"rows": rows, "spec": registered, "out": out, "text": (out / "report.md").read_text()}


def test_the_store_holds_a_stress_spec_on_shared_worlds(tiny):
    assert tiny["spec"]["kind"] == "stress"
    assert [c["name"] for c in tiny["spec"]["conditions"]] == CONDITIONS
    seeds: dict[int, set[int]] = {}
    for row in tiny["rows"]:
        seeds.setdefault(row["trial"], set()).add(row["seed"])
    assert all(len(s) == 1 for s in seeds.values())
    unstable = [
        (r["planner"], r["condition"], r["trial"]) for r in tiny["rows"] if r["status"] != "ok"
    ]
    assert sorted(unstable) == [
        ("mpc", "grip_timeconst=mild", 1),
        ("mpc-oracle", "grip_timeconst=mild", 1),
    ]
    assert all(r["success"] is None for r in tiny["rows"] if r["status"] != "ok")


def test_degradation_figures_are_real_pngs(tiny):
    for group in ("grip_timeconst", "actuator_lag", "combined"):
        path = tiny["out"] / f"stress_tiny-stress_{group}.png"
        assert f"]({path.name})" in tiny["text"]
        pixels = imread(path)
        assert pixels.shape[0] > 500 and pixels.shape[1] > 1000 and np.ptp(pixels) > 0
    assert not list(tiny["out"].glob("reward_*.png"))  # the sweep figures are not drawn


def paired_change(rows, planner, condition):
    """(median over trials of reward(condition) - reward(nominal), success-rate change),
    computed here from the stored rows."""
    by = {(r["condition"], r["trial"]): r for r in rows if r["planner"] == planner}
    trials = sorted({t for _, t in by})
    diffs = [by[condition, t]["total_reward"] - by["nominal", t]["total_reward"] for t in trials]
    rates = [np.mean([by[c, t]["success"] for t in trials]) for c in (condition, "nominal")]
    return float(np.median(diffs)), rates[0] - rates[1]


def test_ranking_table_has_the_paired_changes_of_the_store(tiny):
    text = tiny["text"]
    assert "## Stress test `tiny-stress`" in text and "two planners, two knobs" in text
    assert "| knob, most severe | mpc-oracle | mpc | pairs | order |" in text
    for condition, value in [("actuator_lag=severe", "0.1"), ("grip_timeconst=severe", "0.1")]:
        changes = {p: paired_change(tiny["rows"], p, condition) for p in PLANNERS}
        cells = [f"{r:+.0f} / {100 * s:+.0f} pp" for r, s in changes.values()]
        order = " > ".join(sorted(PLANNERS, key=lambda p: -changes[p][0]))
        row = f"| `{condition}` ({value}) | {cells[0]} | {cells[1]} | 2 | {order} |"
        assert row in text, row
    assert "| `combined=severe` (actuator_lag 0.1, sensor_bias 0.1) |" in text
    for planner in PLANNERS:  # the overall ranking names every planner
        assert f"\n| {planner} | " in text


def test_unstable_episodes_are_counted_and_fail(tiny):
    text = tiny["text"]
    assert "2 of 28 episodes went unstable" in text
    assert "| `grip_timeconst` | 1 of 4 | 1 of 4 |" in text
    assert "| nominal | 0 of 2 | 0 of 2 |" in text
    # the knob's table: the unstable trial is a failure of the two episodes
    by = {(r["planner"], r["condition"], r["trial"]): r for r in tiny["rows"]}
    medians = [f"{by[p, 'grip_timeconst=mild', 0]['total_reward']:.0f}" for p in PLANNERS]
    successes = [by[p, "grip_timeconst=mild", 0]["success"] for p in PLANNERS]
    row = "| `grip_timeconst=mild` (0.02) | " + " | ".join(
        f"{m} ({s}/2), 1 unstable" for m, s in zip(medians, successes, strict=True)
    )
    assert row + " |" in text
    assert "also set `mujoco_pusher_mass = 0.2`" in text


def test_csvs_carry_success(tiny):
    episodes = (tiny["out"] / "episodes.csv").read_text().splitlines()
    assert "success" in episodes[0].split(",")
    summary = (tiny["out"] / "summary.csv").read_text().splitlines()
    header = summary[0].split(",")
    grip = next(line.split(",") for line in summary if "grip_timeconst=mild,mpc-oracle" in line)
    by = {
        r["condition"]: r for r in tiny["rows"] if r["planner"] == "mpc-oracle" and r["trial"] == 0
    }
    assert float(grip[header.index("success_rate")]) == by["grip_timeconst=mild"]["success"] / 2


# -- the quick spec ---------------------------------------------------------------------------


@pytest.mark.slow  # about 40 s: run by .ci/run after the default suite
def test_quick_stress_spec_end_to_end(tmp_path):
    spec = load_stress_spec(CONFIGS / "stress_quick.toml")
    with ResultsStore(tmp_path / "results.sqlite") as store:
        outcome = run_sweep(spec, store, workers=1, progress=False)
    assert outcome.stored == outcome.total == 110 and not outcome.failures
    paths = write_report(tmp_path / "results.sqlite", tmp_path / "report")
    text = paths["report"].read_text()
    groups = ["coulomb_friction", "pusher_mass", "actuator_lag", "sensor_bias", "combined"]
    assert [k for k in paths if k.startswith("stress_")] == [
        f"stress_stress_quick_{g}" for g in groups
    ]
    header = "| knob, most severe | " + " | ".join(spec.planners) + " | pairs | order |"
    assert header in text
    ranking = text.split(header)[1].split("\n\n")[0].strip().splitlines()[1:]
    assert len(ranking) == len(groups)
    for line in ranking:  # every planner ranked on every knob
        assert sorted(line.split(" | ")[-1].rstrip(" |").split(" > ")) == sorted(spec.planners)


def test_full_stress_spec_is_valid():
    spec = load_stress_spec(CONFIGS / "stress.toml")
    assert len(spec.conditions) == 1 + 3 * len(KNOBS) + 3
    assert len(spec.tasks()) == 1550
    assert spec.conditions[0].scenario.tree_iterations == Scenario().tree_iterations
