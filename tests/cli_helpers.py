"""Running the ``dualctrl`` command line in a subprocess, as a user would."""

import os
import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).parent


def dualctrl(*args, cwd=None, timeout=300):
    """Run ``dualctrl ARGS`` (with the tests' folder importable, for user planners)."""
    env = os.environ | {"PYTHONPATH": str(TESTS)}
    return subprocess.run(
        [sys.executable, "-m", "dualctrl_sim.cli", *map(str, args)],
        capture_output=True, text=True, env=env, cwd=cwd, timeout=timeout,
    )  # fmt: skip
