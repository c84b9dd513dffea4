"""One run's output files, staged out of sight and published together, so that a run that
is killed (Ctrl-C, ``kill -9``, a full disk) leaves either all of its outputs or none.

Files are written into hidden staging folders beside their destinations: one for the output
folder (``.NAME.partial-PID-TAG`` beside it) and one beside each file that lies outside it.
Publishing renames them into place. A new output folder appears in one rename; into an
existing one, its ``summary.json`` (the marker that a run finished) is removed first and
the new one renamed in last, so a ``summary.json`` always belongs to the files beside it.
Each run first removes the staging folders of runs that are no longer alive.
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
from pathlib import Path
from types import TracebackType

MARKER = "summary.json"
_PARTIAL = re.compile(r"\.(?P<name>.+)\.partial-(?P<pid>\d+)-[0-9a-f]+$")


def _alive(pid: int) -> bool:
    """Whether a process of this id exists (on this machine)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def remove_stale(destination: Path) -> None:
    """Remove what dead runs left beside ``destination``: their staging folders, and the
    hidden temporary files of atomic writes (``.NAME.*.tmp``) of this name."""
    folder = destination.parent
    if not folder.is_dir():
        return
    for entry in folder.iterdir():
        match = _PARTIAL.match(entry.name)
        if match and match["name"] == destination.name and not _alive(int(match["pid"])):
            shutil.rmtree(entry, ignore_errors=True)
        elif entry.name.startswith(f".{destination.name}.") and entry.name.endswith(".tmp"):
            entry.unlink(missing_ok=True)


class RunOutputs:
    """The outputs of one run: the folder ``out_dir`` and files anywhere else (``extra``).
    Use as a context manager; :meth:`staged` gives the path to write a destination's file
    to, :meth:`publish` puts everything in place; leaving the context unpublished (an error,
    Ctrl-C) removes what was staged."""

    def __init__(self, out_dir: Path, extra: list[Path]) -> None:
        self.out_dir = Path(out_dir).absolute()
        self._extra = [Path(p).absolute() for p in extra]
        self._tag = f"partial-{os.getpid()}-{secrets.token_hex(4)}"
        self._folders: dict[Path, Path] = {}  # staging folder -> what it becomes
        self._published = False

    def __enter__(self) -> RunOutputs:
        for destination in (self.out_dir, *self._extra):
            remove_stale(destination)
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        trace: TracebackType | None,
    ) -> None:
        if not self._published:
            for staging in self._folders:
                shutil.rmtree(staging, ignore_errors=True)

    def _staging(self, destination: Path) -> Path:
        staging = destination.parent / f".{destination.name}.{self._tag}"
        if staging not in self._folders:
            staging.mkdir(parents=True)
            self._folders[staging] = destination
        return staging

    def staged(self, destination: Path) -> Path:
        """Where to write the file that is to end up at ``destination``."""
        destination = Path(destination).absolute()
        if destination.is_relative_to(self.out_dir):
            path = self._staging(self.out_dir) / destination.relative_to(self.out_dir)
            path.parent.mkdir(parents=True, exist_ok=True)
            return path
        return self._staging(destination) / destination.name

    def publish(self) -> None:
        """Rename every staged file into place: the files outside the output folder first,
        then the folder (a ``summary.json`` last)."""
        folder = None
        for staging, destination in self._folders.items():
            if destination == self.out_dir:
                folder = staging
                continue
            os.replace(staging / destination.name, destination)
            staging.rmdir()
        if folder is not None:
            self._publish_folder(folder)
        self._published = True

    def _publish_folder(self, staging: Path) -> None:
        if not self.out_dir.exists():
            os.rename(staging, self.out_dir)
            return
        (self.out_dir / MARKER).unlink(missing_ok=True)
        files = sorted(
            (p for p in staging.rglob("*") if p.is_file()), key=lambda p: p.name == MARKER
        )
        for path in files:
            target = self.out_dir / path.relative_to(staging)
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(path, target)
        shutil.rmtree(staging)
