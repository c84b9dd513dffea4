"""What every stage of the video pipeline shares: its error, the options of a video, and
one-line messages."""

from __future__ import annotations

from dataclasses import dataclass

from dualctrl_sim.scenario import ConfigError

MAX_SIDE = 4096  # pixels; bigger frames are no use here and strain software GL
MAX_FPS = 1000.0


class RenderError(ConfigError):
    """Rendering or encoding cannot be done here (no OpenGL backend, ffmpeg failed)."""


@dataclass(frozen=True)
class RenderOptions:
    """How a video is made: frame size in pixels, frames per second (10: one frame per
    0.1 s control step, real time), the scene camera to film with, and the scene file
    ("" is the bundled scene; a path goes through ``scene.load_model``)."""

    width: int = 640
    height: int = 480
    fps: float = 10.0
    camera: str = "overview"
    scene: str = ""

    def __post_init__(self) -> None:
        """ConfigError (one line) on a bad size, rate or camera name."""
        for name in ("width", "height"):
            value = getattr(self, name)
            ok = isinstance(value, int) and not isinstance(value, bool)
            if not ok or not 16 <= value <= MAX_SIDE or value % 2:
                raise ConfigError(
                    f"video {name}: must be an even number of pixels from 16 to {MAX_SIDE} "
                    f"(h264 with yuv420p), got {value!r}"
                )
        fps = self.fps
        if isinstance(fps, bool) or not isinstance(fps, int | float) or not 0 < fps <= MAX_FPS:
            raise ConfigError(f"video fps: must be a number in (0, {MAX_FPS:g}], got {fps!r}")
        if not isinstance(self.camera, str) or not self.camera:
            raise ConfigError(f"video camera: must be a camera name, got {self.camera!r}")


def one_line(text: object) -> str:
    """``text`` as one line, for an error message (runs of whitespace made one space)."""
    return " ".join(str(text).split())
