"""Off-screen videos of episodes, written as h264 mp4.

The pipeline in stages, each a module importing only those above it:

- ``base``: the options of a video, its error, one-line messages;
- ``gl``: the OpenGL backend of the process (probed in subprocesses) and its contexts;
- ``overlay``: the text written over each frame (planner, step, rewards, and the belief
  against the truth of each parameter), as plain strings;
- ``draw``: the scene prepared for filming and the frame renderer (the truth replayed, the
  belief drawn over it, the overlay text written on top);
- ``encode``: the ffmpeg process the frames are piped to;
- ``video``: what a video is made from (an episode's arrays) and the renderer that films
  and encodes an episode into an mp4.

What the rest of the code uses is importable from here.
"""

from dualctrl_sim.render.base import RenderError, RenderOptions
from dualctrl_sim.render.draw import ellipse_axes
from dualctrl_sim.render.gl import gl_backend
from dualctrl_sim.render.video import (
    Replay,
    SavedEpisode,
    VideoRenderer,
    check_replay,
    load_episode_arrays,
    render_episode,
)

__all__ = [
    "RenderError",
    "RenderOptions",
    "Replay",
    "SavedEpisode",
    "VideoRenderer",
    "check_replay",
    "ellipse_axes",
    "gl_backend",
    "load_episode_arrays",
    "render_episode",
]
