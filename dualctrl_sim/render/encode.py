"""Encoding a video: frames piped to ffmpeg as they are drawn.

Frames go to ffmpeg (imageio-ffmpeg's binary) through a pipe, bottom-up as OpenGL reads them
(ffmpeg flips them), so encoding runs in parallel on another core and no frame is copied in
Python.
"""

from __future__ import annotations

import contextlib
import subprocess
import tempfile
from fractions import Fraction
from pathlib import Path

import imageio_ffmpeg
import numpy as np

from dualctrl_sim.render.base import RenderError, RenderOptions, one_line


class Encoder:
    """An ffmpeg process that encodes raw bottom-up RGB frames from its stdin to an h264
    (yuv420p) mp4 at ``path``; its messages are kept for the error of a failed encode."""

    def __init__(self, path: Path, options: RenderOptions) -> None:
        rate = Fraction(options.fps).limit_denominator(1001)
        command = [
            imageio_ffmpeg.get_ffmpeg_exe(),
            *("-hide_banner", "-nostats", "-loglevel", "error", "-y"),
            *("-f", "rawvideo", "-pix_fmt", "rgb24"),
            *("-video_size", f"{options.width}x{options.height}", "-framerate", str(rate)),
            *("-i", "pipe:0", "-vf", "vflip", "-an"),
            # veryfast: half the CPU of the default preset, and no bigger on these scenes
            *("-c:v", "libx264", "-preset", "veryfast", "-pix_fmt", "yuv420p"),
            *("-movflags", "+faststart"),
            *("-f", "mp4", str(path)),
        ]
        self.log = tempfile.TemporaryFile()  # noqa: SIM115 (closed by finish or abort)
        self.process = subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=self.log
        )

    def write(self, frame: np.ndarray) -> None:
        """Send one C-contiguous height x width x 3 uint8 frame (no copy is made)."""
        try:
            self.process.stdin.write(frame)
        except BrokenPipeError:
            self.process.wait()
            raise RenderError(f"ffmpeg stopped while encoding: {self._message()}") from None

    def finish(self) -> None:
        """Wait for the encode to end; RenderError if ffmpeg failed."""
        with contextlib.suppress(BrokenPipeError):
            self.process.stdin.close()
        status = self.process.wait()
        message = self._message()
        if status != 0:
            raise RenderError(f"ffmpeg failed (exit status {status}): {message}")

    def abort(self) -> None:
        """Stop ffmpeg without waiting for a finished file."""
        self.process.kill()
        self.process.wait()
        with contextlib.suppress(BrokenPipeError):
            self.process.stdin.close()
        self.log.close()

    def _message(self) -> str:
        self.log.seek(0)
        text = self.log.read().decode(errors="replace").strip()
        self.log.close()
        return one_line(text.splitlines()[-1]) if text else "no message"
