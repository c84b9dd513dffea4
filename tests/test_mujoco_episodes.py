"""Episodes in the MuJoCo world: every planner runs against it, the command line reaches its
knobs, and the model-error command reports the mismatch they make."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from cli_helpers import dualctrl

from dualctrl_sim.episode import run_episode
from dualctrl_sim.policies import build_policy
from dualctrl_sim.scenario import Scenario

PLANNERS = ["mpc", "mpc-oracle", "mpc-cautious", "qmdp", "mcts"]


@pytest.mark.parametrize("planner", PLANNERS)
def test_every_planner_runs_in_the_mujoco_world(planner):
    s = Scenario(truth="mujoco", steps=4, tree_iterations=200)
    result = run_episode(s, build_policy(planner, s))
    assert np.all(np.isfinite(result.reward)) and np.all(np.isfinite(result.belief_mean))
    # The states are the simulation's: they move, and the parameters stay in their bounds.
    assert not np.allclose(result.true_hyperstate[0], result.true_hyperstate[-1])
    assert result.true_hyperstate[:, 6:].min() >= s.param_lower_bound


def test_the_oracle_brings_the_box_home_in_the_noise_free_mujoco_world():
    s = Scenario(truth="mujoco", process_noise=0.0, steps=40)
    result = run_episode(s, build_policy("mpc-oracle", s))
    final = result.true_hyperstate[-1]
    assert np.hypot(final[0], final[1]) < 0.05 and np.hypot(final[3], final[4]) < 0.05


def test_run_takes_the_truth_and_knobs(tmp_path):
    out = tmp_path / "run"
    p = dualctrl(
        *("run", "--truth", "mujoco", "--steps", "3", "--out", out, "--quiet"),
        *("--knob", "push_only=1", "--knob", "actuator_lag=0.05"),
    )
    assert p.returncode == 0, p.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["truth"] == "mujoco"
    scenario = summary["scenario"]
    assert scenario["mujoco_push_only"] == 1.0 and scenario["mujoco_actuator_lag"] == 0.05


MUJOCO = ["--truth", "mujoco"]


@pytest.mark.parametrize(
    "args, message",
    [
        ([*MUJOCO, "--knob", "gravity=2"], "--knob: expected NAME=VALUE with NAME one of"),
        ([*MUJOCO, "--knob", "push_only=lots"], "--knob push_only: expected a number"),
        ([*MUJOCO, "--knob", "push_only=2"], "mujoco_push_only: must be in [0, 1]"),
        ([*MUJOCO, "--knob", "substeps=2.5"], "--knob substeps: expected an integer"),
        ([*MUJOCO, "--knob", "grip_timeconst=0.1"], "needs mujoco_pusher_mass > 0"),
        (["--truth", "linear", "--knob", "push_only=1"], "acts on the MuJoCo world only"),
    ],
)
def test_bad_knobs_are_one_line_and_exit_2(tmp_path, args, message):
    out = tmp_path / "run"
    p = dualctrl("run", "--steps", "2", "--out", out, *args)
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and message in p.stderr, p.stderr
    assert not out.exists()


@pytest.mark.parametrize("truth", ["mujoco", "linear"])  # a video draws in the scene too
@pytest.mark.parametrize(
    "content, message",
    [(None, "mujoco_scene: no such file"), ("<mujoco><worldbody><body>", "invalid MJCF")],
)
def test_a_bad_scene_is_one_line_and_exit_2(tmp_path, content, message, truth):
    scene = tmp_path / "scene.xml"
    if content is not None:
        scene.write_text(content)
    cfg = tmp_path / "s.toml"
    cfg.write_text(f'truth = "{truth}"\nmujoco_scene = "{scene}"\n')
    out = tmp_path / "run"
    p = dualctrl("run", "--config", cfg, "--steps", "2", "--out", out)
    assert p.returncode == 2 and p.stderr.count("\n") == 1, p.stderr
    assert message in p.stderr
    assert not out.exists()


def test_model_error_reports_each_discretisation_and_the_knobs_mismatch(tmp_path):
    report = tmp_path / "errors.json"
    p = dualctrl(
        *("model-error", "--samples", "30", "--knob", "coulomb_friction=0.3"),
        *("--json", report),
    )
    assert p.returncode == 0, p.stderr
    rows = json.loads(report.read_text())
    assert [(r["label"], r["discretisation"]) for r in rows] == [
        ("matched", "euler"),
        ("matched", "zoh"),
        ("coulomb_friction=0.3", "euler"),
        ("coulomb_friction=0.3", "zoh"),
    ]
    matched, rubbed = rows[1], rows[3]
    assert rubbed["position_10_median"] > 3 * matched["position_10_median"]
    assert "matched" in p.stdout and "coulomb_friction=0.3" in p.stdout


def test_a_broken_gl_setting_is_one_line_and_exit_2(tmp_path):
    env = os.environ | {"MUJOCO_GL": "bogus"}
    p = subprocess.run(
        [sys.executable, "-m", "dualctrl_sim.cli", "run", "--out", str(tmp_path / "run")],
        capture_output=True, text=True, env=env, timeout=120,
    )  # fmt: skip
    assert p.returncode == 2 and p.stderr.count("\n") == 1, p.stderr
    assert "MUJOCO_GL='bogus'" in p.stderr
    assert not (tmp_path / "run").exists()


def test_the_shipped_mismatch_config_runs_with_its_knobs():
    from pathlib import Path

    import mujoco

    from dualctrl_sim.scenario import build_scenario, load_toml
    from dualctrl_sim.truth.mujoco import MujocoTruth

    config = Path(__file__).parents[1] / "configs" / "mujoco_mismatch.toml"
    s = build_scenario(load_toml(config)).replace(steps=3)
    assert (s.truth, s.discretisation) == ("mujoco", "zoh")
    model = MujocoTruth(s).model
    assert model.joint("box_z").type == mujoco.mjtJoint.mjJNT_SLIDE  # it rests on the floor
    assert set(model.actuator_dyntype.tolist()) == {int(mujoco.mjtDyn.mjDYN_FILTEREXACT)}
    assert np.all(np.isfinite(run_episode(s, build_policy("mpc", s)).reward))


def test_video_without_any_gl_backend_is_one_line_exit_2_before_the_episode(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    env |= {"__EGL_VENDOR_LIBRARY_FILENAMES": "/nonexistent"}  # EGL finds no driver
    out, video = tmp_path / "run", tmp_path / "run" / "episode.mp4"
    p = subprocess.run(
        [sys.executable, "-m", "dualctrl_sim.cli", "run", "--truth", "mujoco", "--steps", "2",
         "--out", str(out), "--video", str(video)],
        capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    from dualctrl_sim.render.gl import probe_backend

    if probe_backend("osmesa") is None:  # the fallback exists here: a notice, then a video
        assert p.returncode == 0 and "rendering videos with osmesa" in p.stderr, p.stderr
        assert video.stat().st_size > 0
    else:
        assert p.returncode == 2 and p.stderr.count("\n") == 1, p.stderr
        assert "no working OpenGL backend" in p.stderr
        assert not out.exists()


def test_render_films_a_saved_mujoco_run(tmp_path):
    import imageio.v3 as iio

    out = tmp_path / "run"
    assert (
        dualctrl("run", "--truth", "mujoco", "--steps", "4", "--out", out, "--quiet").returncode
        == 0
    )
    video = tmp_path / "top.mp4"
    p = dualctrl(
        "render", out, "--out", video, "--camera", "top", "--width", "320", "--height", "240"
    )
    assert p.returncode == 0, p.stderr
    frames = iio.imread(video, plugin="FFMPEG")
    assert frames.shape == (5, 240, 320, 3)
    p = dualctrl("render", out, "--out", tmp_path / "x.mp4", "--camera", "nope")
    assert p.returncode == 2 and "has no camera named 'nope'" in p.stderr


def test_severities_measure_each_knob_alone_at_three_settings():
    from dualctrl_sim.model_error import mismatch_configurations
    from dualctrl_sim.truth.knobs import KNOBS

    s = Scenario(truth="mujoco", mujoco_push_only=1.0)
    plain = mismatch_configurations(s, "push_only=1", severities=False, noise=False)
    assert [label for label, _ in plain] == ["matched", "push_only=1"]
    assert plain[0][1].mujoco_push_only == 0.0 and plain[1][1] == s
    quiet = mismatch_configurations(s, None, severities=True, noise=False)
    noisy = mismatch_configurations(s, None, severities=True, noise=True)
    assert len(quiet) == 1 + 3 * (len(KNOBS) - 1) and len(noisy) == 1 + 3 * len(KNOBS)
    for label, world in noisy[1:]:
        name, value = label.split()[0].split("=")
        assert getattr(world, KNOBS[name].field) == float(value)
        others = [k for k in KNOBS.values() if k.field != KNOBS[name].field]
        changed = [
            k.field for k in others if getattr(world, k.field) != getattr(Scenario(), k.field)
        ]
        assert changed == (["mujoco_pusher_mass"] if name == "grip_timeconst" else [])
