"""Paths a user gives on the command line, checked before any work: an empty path is refused
when the options are parsed, and every output (a folder, a file, a results store) is
probed for writability before a command computes anything, so that a bad path is one line
and exit code 2, never a traceback after minutes of work.

Writability is probed, not read off the permission bits: as root every ``os.access`` says
yes, yet ``/proc``, a read-only mount or a full disk still refuse a new file. The probe
creates a hidden file in the nearest folder that exists and removes it at once.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

from dualctrl_sim.domains import ConfigError

PROBE_PREFIX = ".dualctrl-probe-"


def path_argument(text: str) -> Path:
    """argparse's ``type`` for a path: refuses an empty (or blank) one, which ``Path`` would
    silently read as the current folder."""
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a path, got an empty string")
    if "\x00" in text:
        raise argparse.ArgumentTypeError("a path cannot contain NUL characters")
    return Path(text)


def unwritable_ancestor(folder: Path) -> Path | None:
    """The nearest existing folder at or above ``folder`` if this process cannot create a
    file in it (so ``folder`` cannot be made or written), else None."""
    existing = Path(folder).absolute()
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        return existing
    try:
        fd, name = tempfile.mkstemp(dir=existing, prefix=PROBE_PREFIX)
    except OSError:
        return existing
    os.close(fd)
    os.unlink(name)
    return None


def check_output_folder(path: Path, option: str) -> None:
    """ConfigError now unless ``path`` is, or can be made, a folder this process writes in."""
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{option}: {path} is a file, not a folder")
    _check_creatable(path, path, option)


def check_output_file(path: Path, option: str, suffix: str | None = None) -> None:
    """ConfigError now unless ``path`` (ending in ``suffix``, where given) can be written as
    a file: not a folder, and its folder is or can be made writable."""
    if suffix is not None and path.suffix != suffix:
        raise ConfigError(f"{option}: expected a path ending in {suffix}, got {path}")
    if path.is_dir():
        raise ConfigError(f"{option}: {path} is a folder; give a file name")
    _check_creatable(path.parent, path, option)


def check_input_file(path: Path, option: str, what: str) -> None:
    """ConfigError now unless ``path`` is an existing file (``what`` names it)."""
    if not path.exists():
        raise ConfigError(f"{option}: {what} not found: {path}")
    if not path.is_file():
        raise ConfigError(f"{option}: {path} is not a file ({what})")


def _check_creatable(folder: Path, shown: Path, option: str) -> None:
    existing = unwritable_ancestor(folder)
    if existing is not None:
        raise ConfigError(
            f"{option}: cannot write to {shown} ({existing} is not a writable folder)"
        )
