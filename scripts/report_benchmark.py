"""How long ``dualctrl report`` takes on a large store (the README's figure; target < 5 s
for 10,000 episodes).

Builds a store of ``--episodes`` real episodes by repeating the rows of a source store under
new trial numbers (same specs and conditions, so the report has the same shape), then times
the whole command as a user runs it: interpreter start-up, imports, reading, plots, files.

    .venv/bin/python scripts/report_benchmark.py --source runs/paper.sqlite [--episodes 10000]
"""

from __future__ import annotations

import argparse
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def grow(source: Path, target: Path, episodes: int) -> int:
    """Copy ``source`` to ``target`` and repeat its episodes until there are ``episodes``."""
    shutil.copyfile(source, target)
    with sqlite3.connect(target) as db:
        db.execute("PRAGMA journal_mode=DELETE")
        have = db.execute("SELECT COUNT(*) FROM episodes").fetchone()[0]
        if have == 0:
            raise SystemExit(f"{source} has no episodes")
        columns = [row[1] for row in db.execute("PRAGMA table_info(episodes)")]
        shift = db.execute("SELECT MAX(trial) + 1 FROM episodes").fetchone()[0]
        copy = 1
        while have < episodes:
            offset = shift * copy
            selected = ", ".join(f"trial + {offset}" if c == "trial" else c for c in columns)
            db.execute(
                f"INSERT INTO episodes ({', '.join(columns)}) SELECT {selected} FROM episodes "
                f"WHERE trial < {shift} LIMIT {episodes - have}"
            )
            have = db.execute("SELECT COUNT(*) FROM episodes").fetchone()[0]
            copy += 1
    return have


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, required=True, help="a real results store")
    parser.add_argument("--episodes", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=3, help="timed runs (3)")
    args = parser.parse_args()
    dualctrl = Path(sys.executable).with_name("dualctrl")
    with tempfile.TemporaryDirectory() as folder:
        db = Path(folder) / "large.sqlite"
        count = grow(args.source, db, args.episodes)
        times = []
        for repeat in range(args.repeats):
            start = time.perf_counter()
            subprocess.run(
                [dualctrl, "report", "--db", db, "--out", Path(folder) / f"report{repeat}"],
                check=True,
                capture_output=True,
            )
            times.append(time.perf_counter() - start)
    print(f"{count} episodes: dualctrl report took " + ", ".join(f"{t:.2f}" for t in times) + " s")


if __name__ == "__main__":
    main()
