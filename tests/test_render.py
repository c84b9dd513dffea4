"""Off-screen videos: rendered from real episodes, decoded back and checked frame by frame."""

import ctypes.util
import dataclasses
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
from dualctrl_sim.scenario import ConfigError, Scenario

STEPS = 5
SMALL = RenderOptions(width=330, height=246)  # even, but not multiples of 16


def decode(path):
    """(frames as an array, frames per second) of a video file."""
    with imageio.get_reader(path, "ffmpeg") as reader:
        fps = reader.get_meta_data()["fps"]
        frames = np.stack([frame for frame in reader])  # list() would ask len(): inf
    return frames, fps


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
    frames, _ = decode(render_episode(saved, tmp_path / "run" / "video.mp4", SMALL))
    assert len(frames) == STEPS + 1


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
