"""Off-screen videos: rendered from real episodes, decoded back and checked frame by frame."""

import ctypes.util
import dataclasses
import math
import os
import subprocess
import sys

import imageio
import numpy as np
import pytest
from scipy.stats import chi2

from dualctrl_sim import render
from dualctrl_sim.episode import run_episode
from dualctrl_sim.policies import build_policy
from dualctrl_sim.render import (
    RenderError,
    RenderOptions,
    SavedEpisode,
    VideoRenderer,
    draw,
    encode,
    gl,
    load_episode_arrays,
    render_episode,
)
from dualctrl_sim.render.overlay import header_lines, planner_label, table_lines
from dualctrl_sim.render.video import frame_rows
from dualctrl_sim.scenario import ConfigError, Scenario

STEPS = 5
SMALL = RenderOptions(width=330, height=246)  # even, but not multiples of 16


def decode(path):
    """(frames as an array, frames per second) of a video file."""
    with imageio.get_reader(path, "ffmpeg") as reader:
        fps = reader.get_meta_data()["fps"]
        frames = np.stack([frame for frame in reader])  # list() would ask len(): inf
    return frames, fps


# Where the overlay is drawn at 640 x 480 (mjFONTSCALE_100: 23-pixel lines from 6 pixels
# in): the header's 4 lines in the top left corner, the table's 6 in the bottom left one.
HEADER = np.s_[:100, :220]
REWARD_LINES = np.s_[55:95, :220]  # the header's third and fourth lines
TABLE = np.s_[-145:, :220]


def white_pixels(frame):
    """How many pixels of an RGB frame (or a region of one) show the overlay's white text."""
    return int(np.count_nonzero(frame.min(axis=-1) >= 200))


def changed_pixels(a, b, threshold=60):
    """Where two RGB frames (or regions) differ by more than ``threshold`` in a channel."""
    return np.abs(a.astype(int) - b.astype(int)).max(axis=-1) > threshold


def box_pixels(frame):
    """How many pixels show the box's orange (lit or shaded) in an RGB frame."""
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    return int(np.count_nonzero((r > 120) & (r - b > 70) & (r > g) & (g > b)))


def matching_belief(result):
    """The episode with a belief equal to the truth and a negligible covariance."""
    cov = np.broadcast_to(1e-12 * np.eye(11), result.belief_cov.shape)
    return SavedEpisode(result.true_hyperstate, result.true_hyperstate.copy(), cov)


@pytest.fixture(scope="module")
def episode():
    s = Scenario(steps=STEPS, seed=3)
    return run_episode(s, build_policy("mpc", s))


@pytest.fixture(scope="module")
def video(episode, tmp_path_factory):
    path = render_episode(episode, tmp_path_factory.mktemp("video") / "episode.mp4")
    return path, *decode(path)


def test_one_frame_per_row_at_the_requested_size(video):
    path, frames, fps = video
    assert path.name == "episode.mp4"
    assert frames.shape == (STEPS + 1, 480, 640, 3)
    assert fps == pytest.approx(10.0)
    assert [p.name for p in path.parent.iterdir()] == ["episode.mp4"]  # no temp file left


def test_odd_sizes_and_fps_come_out_exactly(episode, tmp_path):
    options = dataclasses.replace(SMALL, fps=4)
    path = render_episode(episode, str(tmp_path / "new" / "small.mp4"), options)
    assert path == tmp_path / "new" / "small.mp4"
    frames, fps = decode(path)
    assert frames.shape == (STEPS + 1, 246, 330, 3)
    assert fps == pytest.approx(4.0)


def test_frames_show_the_scene_and_the_box(video):
    _, frames, _ = video
    for frame in frames:
        assert frame.std() > 20  # not blank
        assert box_pixels(frame) > 500
    assert np.abs(np.diff(frames.astype(int), axis=0)).mean() > 0.5  # the box moves


def test_ghost_shows_where_the_belief_is_off(episode, tmp_path):
    """Moving the belief 2 m off the truth changes far more pixels than the contact marks
    and the (tiny) ellipse cover: only the ghost box explains it (measured: ~2500 pixels
    with the ghost, ~600 without)."""
    exact = matching_belief(episode)
    off_mean = exact.belief_mean.copy()
    off_mean[:, 0] += 2.0
    off = dataclasses.replace(exact, belief_mean=off_mean)
    same, _ = decode(render_episode(exact, tmp_path / "exact.mp4", SMALL))
    moved, _ = decode(render_episode(off, tmp_path / "off.mp4", SMALL))
    changed = np.abs(same.astype(int) - moved.astype(int)).max(axis=-1) > 40
    assert changed.sum(axis=(1, 2)).min() > 0.02 * changed[0].size


def test_scene_holds_the_estimate_at_the_belief(episode):
    """The ghost box sits at the belief mean, 2% larger than the box; the ellipse has the
    95% semi-axes of the position covariance."""
    scene = draw.prepare_scene(SMALL)
    renderer = draw.FrameRenderer(scene, SMALL, render.gl_backend())
    try:
        k = 1
        axes, angle = render.ellipse_axes(episode.belief_cov)
        renderer.draw(episode.true_hyperstate[k], episode.belief_mean[k], axes[k], angle[k])
        geoms = [renderer.scene.geoms[i] for i in range(renderer.scene.ngeom)]
    finally:
        renderer.close()
    ghost = [g for g in geoms if g.rgba[3] < 1 and g.type == 6]  # translucent boxes
    assert len(ghost) == 2  # the box and its heading stripe
    body = ghost[int(np.argmax([g.size[0] for g in ghost]))]
    np.testing.assert_allclose(body.pos[:2], episode.belief_mean[k, :2], atol=1e-9)
    np.testing.assert_allclose(body.size, 1.02 * np.array([0.5, 0.5, 0.2]), rtol=1e-6)
    ellipse = next(g for g in geoms if g.type == 4)  # mjGEOM_ELLIPSOID
    values = np.linalg.eigvalsh(episode.belief_cov[k, :2, :2])
    expected = np.sqrt(chi2.ppf(0.95, 2) * values)
    np.testing.assert_allclose(sorted(ellipse.size[:2]), expected, rtol=1e-5)


def test_camera_option_changes_the_picture(episode, tmp_path):
    top = dataclasses.replace(SMALL, camera="top")
    a, _ = decode(render_episode(episode, tmp_path / "overview.mp4", SMALL))
    b, _ = decode(render_episode(episode, tmp_path / "top.mp4", top))
    assert np.abs(a.astype(int) - b.astype(int)).mean() > 10


def test_non_finite_belief_rows_are_left_out(episode, tmp_path):
    mean, cov = episode.belief_mean.copy(), episode.belief_cov.copy()
    mean[2] = np.nan
    cov[3] = np.inf
    broken = SavedEpisode(episode.true_hyperstate, mean, cov)
    frames, _ = decode(render_episode(broken, tmp_path / "nan.mp4", SMALL))
    assert len(frames) == STEPS + 1


def test_saved_episode_renders(episode, tmp_path):
    episode.save(tmp_path / "run")
    saved = load_episode_arrays(tmp_path / "run")
    np.testing.assert_array_equal(saved.belief_cov, episode.belief_cov)
    np.testing.assert_array_equal(saved.reward, episode.reward)
    assert saved.planner == "mpc"
    frames, _ = decode(render_episode(saved, tmp_path / "run" / "video.mp4", SMALL))
    assert len(frames) == STEPS + 1


def test_overlay_is_drawn_in_its_corners(episode, video, tmp_path, monkeypatch):
    """Against the same video filmed without text, the overlay's white text and dark boxes
    show in the top and bottom left corners, and nothing else changes."""
    _, frames, _ = video
    original = draw.FrameRenderer.draw
    monkeypatch.setattr(draw.FrameRenderer, "draw", lambda self, *row: original(self, *row[:4]))
    plain, _ = decode(render_episode(episode, tmp_path / "plain.mp4"))
    for frame, bare in zip(frames, plain, strict=True):
        changed = changed_pixels(frame, bare)
        for corner, least_changed, least_white in ((HEADER, 500, 80), (TABLE, 2000, 800)):
            assert changed[corner].sum() > least_changed  # measured: 1000-1250, 3400-3650
            assert white_pixels(frame[corner]) > least_white  # measured: 170-310, 1350-1500
            assert white_pixels(bare[corner]) == 0
        changed[HEADER] = changed[TABLE] = False
        assert changed.sum() < 100  # encoding noise


def test_saved_episode_without_rewards_or_planner_renders(episode, video, tmp_path):
    """An episode saved without rewards and summary: the planner is unknown and the
    header has no reward lines; the table is as before."""
    episode.save(tmp_path)
    arrays = dict(np.load(tmp_path / "arrays.npz"))
    del arrays["reward"]
    np.savez(tmp_path / "arrays.npz", **arrays)
    (tmp_path / "summary.json").unlink()
    saved = load_episode_arrays(tmp_path)
    assert saved.reward is None and saved.planner is None
    frames, _ = decode(render_episode(saved, tmp_path / "old.mp4"))
    _, full, _ = video
    assert len(frames) == STEPS + 1
    for frame, with_rewards in zip(frames, full, strict=True):
        assert changed_pixels(frame[REWARD_LINES], with_rewards[REWARD_LINES]).sum() > 200
        assert changed_pixels(frame[TABLE], with_rewards[TABLE]).sum() < 20


def test_overlay_text_of_a_row():
    true, mean = np.zeros(11), np.zeros(11)
    true[6:], mean[6:] = [1.0, 0.5, 2.0, -0.25, 0.125], [1.2, 0.75, np.nan, 3e5, -0.1]
    cov = np.diag([1.0] * 6 + [0.04, 0.01, 1.0, np.inf, -1.0])
    assert table_lines(true, mean, cov) == (
        ("belief", "mean +- 2 sd | true"),
        ("m", "1.200 +- 0.400 | 1.000"),
        ("mu_v", "0.750 +- 0.200 | 0.500"),
        ("J", "nan +- 2.000 | 2.000"),
        ("rbx", "3.000e+05 +- inf | -0.250"),
        ("rby", "-0.100 +- nan | 0.125"),
    )
    assert header_lines("mcts", 0, 50, None, 0.0) == (
        ("planner", "mcts"),
        ("step", "0/50"),
        ("reward", "-"),
        ("cumulative", "0.00"),
    )
    assert header_lines("mpc", 3, 50, -1.254, -math.inf)[2:] == (
        ("reward", "-1.25"),
        ("cumulative", "-inf"),
    )
    assert header_lines(None, 7, 50, None, None) == (("planner", "?"), ("step", "7/50"))
    assert planner_label("") == "?"
    assert planner_label("café\nmpc") == "caf??mpc"
    long = planner_label("sb3:" + "d/" * 40 + "model.zip")
    assert len(long) == 40 and long.startswith("...") and long.endswith("d/model.zip")


def test_each_frame_shows_the_reward_of_the_step_that_led_to_it(episode):
    """Frame k shows reward k - 1 (frame 0 none) and the sum so far; the last frame's
    sum is the episode's total."""
    texts = [text for *_, text in frame_rows(episode)]
    assert len(texts) == STEPS + 1
    assert dict(texts[0].header) == {
        "planner": "mpc", "step": f"0/{STEPS}", "reward": "-", "cumulative": "0.00"
    }  # fmt: skip
    for k in range(1, STEPS + 1):
        header = dict(texts[k].header)
        assert header["step"] == f"{k}/{STEPS}"
        assert header["reward"] == f"{episode.reward[k - 1]:.2f}"
    assert header["cumulative"] == f"{episode.summary()['total_reward']:.2f}"
    k = 2
    sd = np.sqrt(episode.belief_cov[k, 6, 6])
    mass = f"{episode.belief_mean[k, 6]:.3f} +- {2 * sd:.3f} | {episode.true_hyperstate[k, 6]:.3f}"
    assert dict(texts[k].table)["m"] == mass


def test_font_grows_with_the_frame():
    assert [draw.font_scale(h) for h in (16, 246, 480, 720, 1080, 4096)] == [
        100, 100, 100, 150, 200, 300
    ]  # fmt: skip


def one_line_error(excinfo, *fragments):
    message = str(excinfo.value)
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message


def test_bad_camera_lists_the_scene_cameras(episode, tmp_path):
    with pytest.raises(ConfigError) as excinfo:
        render_episode(episode, tmp_path / "x.mp4", RenderOptions(camera="side"))
    one_line_error(excinfo, "'side'", "overview, top")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ConfigError, match="'side'"):  # before any episode runs
        VideoRenderer(RenderOptions(camera="side"))


def test_bad_scene_path(episode, tmp_path):
    with pytest.raises(ConfigError) as excinfo:
        render_episode(episode, tmp_path / "x.mp4", RenderOptions(scene=str(tmp_path / "no.xml")))
    one_line_error(excinfo, "no such file")
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><geom/></worldbody>")
    with pytest.raises(ConfigError) as excinfo:
        render_episode(episode, tmp_path / "x.mp4", RenderOptions(scene=str(bad)))
    one_line_error(excinfo, "invalid MJCF")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.xml"]


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("width", 0),
        ("width", -640),
        ("width", 641),
        ("height", 8192),
        ("height", 480.0),
        ("fps", 0),
        ("fps", float("nan")),
        ("fps", -10),
        ("camera", ""),
    ],
)
def test_bad_options_are_one_line_errors(field, value):
    with pytest.raises(ConfigError) as excinfo:
        RenderOptions(**{field: value})
    one_line_error(excinfo, field)


def test_bad_paths_and_arrays(episode, tmp_path):
    with pytest.raises(ConfigError) as excinfo:
        render_episode(episode, tmp_path / "x.avi")
    one_line_error(excinfo, ".mp4")
    short = SavedEpisode(episode.true_hyperstate, episode.belief_mean[:-1], episode.belief_cov)
    with pytest.raises(ConfigError) as excinfo:
        render_episode(short, tmp_path / "x.mp4")
    one_line_error(excinfo, "belief_mean")
    with pytest.raises(ConfigError) as excinfo:
        load_episode_arrays(tmp_path)
    one_line_error(excinfo, "no such file")
    (tmp_path / "arrays.npz").write_bytes(b"not an archive")
    with pytest.raises(ConfigError) as excinfo:
        load_episode_arrays(tmp_path)
    one_line_error(excinfo, "not a saved episode")
    episode.save(tmp_path)
    (tmp_path / "summary.json").write_text("{")
    with pytest.raises(ConfigError) as excinfo:
        load_episode_arrays(tmp_path)
    one_line_error(excinfo, "summary.json", "not a saved episode's summary")
    arrays = episode.true_hyperstate, episode.belief_mean, episode.belief_cov
    rewards = SavedEpisode(*arrays, reward=episode.reward[:-1])
    with pytest.raises(ConfigError) as excinfo:
        render_episode(rewards, tmp_path / "x.mp4")
    one_line_error(excinfo, "episode reward", f"({STEPS},)")


def test_failed_render_leaves_nothing_behind(episode, tmp_path, monkeypatch):
    """A failure mid-video removes the partial file and keeps an older video intact."""
    path = tmp_path / "episode.mp4"
    path.write_bytes(b"an older video")
    original = draw.FrameRenderer.draw
    calls = []

    def failing_draw(self, *row):
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("boom")
        return original(self, *row)

    monkeypatch.setattr(draw.FrameRenderer, "draw", failing_draw)
    with pytest.raises(RuntimeError, match="boom"):
        render_episode(episode, path, SMALL)
    assert [p.name for p in tmp_path.iterdir()] == ["episode.mp4"]
    assert path.read_bytes() == b"an older video"


@pytest.mark.parametrize("when", ["at once", "at the end"])
def test_encoder_failure_is_a_one_line_error(episode, tmp_path, monkeypatch, when):
    """ffmpeg's exit status is checked (imageio's writer ignores it): a failed encode is
    reported with ffmpeg's last message, and no partial file is published."""
    fake = tmp_path.parent / f"{tmp_path.name}-ffmpeg"
    body = "exit 1" if when == "at once" else "cat > /dev/null; echo 'out of disk' >&2; exit 1"
    fake.write_text(f"#!/bin/sh\n{body}\n")
    fake.chmod(0o755)
    monkeypatch.setattr(encode.imageio_ffmpeg, "get_ffmpeg_exe", lambda: str(fake))
    with pytest.raises(RenderError) as excinfo:
        render_episode(episode, tmp_path / "v.mp4", SMALL)
    one_line_error(excinfo, "ffmpeg", *(["out of disk"] if when == "at the end" else []))
    assert list(tmp_path.iterdir()) == []


RENDER_ZEROS = """
import numpy as np
from dualctrl_sim.render import SavedEpisode, render_episode
from dualctrl_sim.scenario import ConfigError
xi = np.ones((3, 11))
try:
    render_episode(SavedEpisode(xi, xi, np.zeros((3, 11, 11))), "{path}")
except ConfigError as exc:
    print(f"{{type(exc).__name__}}: {{exc}}")
"""


def render_in_subprocess(path, **env):
    """Render a tiny replay in a fresh interpreter with ``env`` (None: unset)."""
    env = {"PYOPENGL_PLATFORM": None} | env  # set in this process once EGL is imported
    environ = {k: v for k, v in os.environ.items() if k not in env}
    environ |= {k: v for k, v in env.items() if v is not None}
    script = RENDER_ZEROS.format(path=path)
    return subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=environ, timeout=120
    )


def test_no_egl_falls_back_to_osmesa_or_fails_in_one_line(tmp_path):
    path = tmp_path / "v.mp4"
    p = render_in_subprocess(path, __EGL_VENDOR_LIBRARY_FILENAMES="/nonexistent", MUJOCO_GL=None)
    assert p.returncode == 0, p.stderr
    if ctypes.util.find_library("OSMesa"):  # the fallback works: a notice and a video
        assert "egl is unavailable (" in p.stderr and "with osmesa instead" in p.stderr
        assert path.is_file()
    else:
        out = p.stdout.strip()
        assert out.startswith("RenderError: no working OpenGL backend"), p.stdout + p.stderr
        assert "\n" not in out and "egl: " in out and "osmesa: " in out and "install" in out
        assert list(tmp_path.iterdir()) == []


def test_mujoco_gl_is_the_only_backend_tried(tmp_path):
    p = render_in_subprocess(
        tmp_path / "v.mp4", MUJOCO_GL="glfw", DISPLAY=None, WAYLAND_DISPLAY=None
    )
    out = p.stdout.strip()
    assert out.startswith("RenderError: no working OpenGL backend"), p.stdout + p.stderr
    assert "(tried glfw: " in out
    assert "egl" not in out.split("; install")[0]
    assert list(tmp_path.iterdir()) == []


def test_fallback_backend_comes_with_a_one_line_notice(monkeypatch, capsys):
    monkeypatch.setattr(gl, "probe_backend", {"egl": "no EGL here", "osmesa": None}.get)
    monkeypatch.setattr(gl.platform, "system", lambda: "Linux")
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    assert gl.gl_backend.__wrapped__() == "osmesa"  # bypass the per-process choice
    notice = "dualctrl: egl is unavailable (no EGL here); rendering videos with osmesa instead\n"
    assert capsys.readouterr().err == notice


def test_mujoco_gl_values(monkeypatch):
    monkeypatch.setattr(gl.platform, "system", lambda: "Linux")
    assert gl.backend_candidates("") == ("egl", "osmesa")
    assert gl.backend_candidates(" EGL ") == ("egl",)
    for value in ("off", "vulkan"):
        with pytest.raises(RenderError) as excinfo:
            gl.backend_candidates(value)
        one_line_error(excinfo, f"MUJOCO_GL={value}")


def test_renderers_alive_together_each_draw_their_own(episode, tmp_path):
    top = RenderOptions(camera="top")  # another size: another shadow map
    alone, _ = decode(render_episode(episode, tmp_path / "alone.mp4", SMALL))
    with VideoRenderer(SMALL) as first, VideoRenderer(top) as second:
        mixed, _ = decode(first.write(episode, tmp_path / "first.mp4"))
        second.write(episode, tmp_path / "second.mp4")
        again, _ = decode(first.write(episode, tmp_path / "again.mp4"))
    assert np.abs(mixed.astype(int) - alone).mean() < 1
    assert np.abs(again.astype(int) - alone).mean() < 1


def test_one_renderer_films_many_episodes_and_each_frees_its_contexts(episode, tmp_path):
    rows = slice(0, 2)
    short = SavedEpisode(
        episode.true_hyperstate[rows], episode.belief_mean[rows], episode.belief_cov[rows]
    )
    with VideoRenderer(SMALL) as renderer:
        for i in range(3):
            renderer.write(short, tmp_path / f"a{i}.mp4")
    with pytest.raises(RenderError, match="closed"):
        renderer.write(short, tmp_path / "closed.mp4")
    for i in range(5):
        render_episode(short, tmp_path / f"b{i}.mp4", SMALL)
    assert len(list(tmp_path.glob("*.mp4"))) == 8 == len(list(tmp_path.iterdir()))
