"""Where numba caches this project's compiled kernels: one folder per version of the source.

Numba's cache notices a change to a kernel's own file, but not to a constant or a function
it takes from another module: after such a change it can load stale machine code (that
read past its arrays once, when the number of measured channels changed). So the cache
lives in a folder named after a hash of every source file of ``dualctrl_sim`` and
``planners``: any change to them starts a fresh cache, and nothing stale is ever loaded.

The folder is ``$DUALCTRL_CACHE_DIR`` (default ``~/.cache/dualctrl``, or
``$XDG_CACHE_HOME/dualctrl``) ``/numba-<hash>``, wherever the package is installed (an
editable checkout, a wheel, a read-only install directory); where that cannot be written,
a folder of the temporary directory. The three most recently made folders are kept.
``NUMBA_CACHE_DIR``, when set, is used as it is: who sets it takes over its invalidation.

It must be configured before any kernel is defined: numba picks a function's cache
location when the function is decorated, so the package's ``__init__`` calls
:func:`configure` first.
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import tempfile
import uuid
from pathlib import Path

ROOT_ENV = "DUALCTRL_CACHE_DIR"
KEEP = 3  # cache folders kept: the newest, by the time they were made
PACKAGES = ("dualctrl_sim", "planners")


@functools.cache
def source_hash() -> str:
    """A hash of every ``.py`` file of the two packages (names and contents), read once a
    process."""
    here = Path(__file__).resolve().parent.parent
    digest = hashlib.sha256()
    for package in PACKAGES:
        for file in sorted((here / package).rglob("*.py")):
            digest.update(str(file.relative_to(here)).encode())
            digest.update(file.read_bytes())
    return digest.hexdigest()[:16]


def default_root() -> Path:
    """``$DUALCTRL_CACHE_DIR``, else ``$XDG_CACHE_HOME/dualctrl``, else ``~/.cache/dualctrl``."""
    if os.environ.get(ROOT_ENV):
        return Path(os.environ[ROOT_ENV]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "dualctrl"


def _writable(folder: Path) -> bool:
    """Whether a file can be made in ``folder`` (made first if missing), tried by making one."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".probe-{uuid.uuid4().hex}"
        probe.touch()
        probe.unlink()
    except OSError:
        return False
    return True


def _prune(root: Path, keep: Path) -> None:
    """Remove all but the ``KEEP`` newest ``numba-*`` folders of ``root`` (never ``keep``)."""
    try:
        folders = sorted(root.glob("numba-*"), key=lambda p: p.stat().st_mtime, reverse=True)
    except OSError:
        return
    for old in folders[KEEP:]:
        if old != keep:
            shutil.rmtree(old, ignore_errors=True)


def configure() -> Path | None:
    """Point numba's cache at this source's folder (made, and older ones pruned, when
    new); the folder, or None where ``NUMBA_CACHE_DIR`` is set."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    name = f"numba-{source_hash()}"
    root = default_root()
    folder = root / name
    if not folder.is_dir():
        if not _writable(root / name):
            root = Path(tempfile.gettempdir()) / "dualctrl-cache"
            folder = root / name
            folder.mkdir(parents=True, exist_ok=True)
        _prune(root, folder)
    from numba.core import config  # numba reads its environment once, at import

    config.CACHE_DIR = str(folder)
    return folder


def warmed_marker() -> Path | None:
    """The file whose presence says that this source's cache holds every planner and
    estimator (``dualctrl compile`` made it); None where numba caches elsewhere."""
    from numba.core import config

    folder = config.CACHE_DIR
    if not folder or Path(folder).name != f"numba-{source_hash()}":
        return None
    return Path(folder) / "warmed"
