"""The ``dualctrl sweep`` and ``dualctrl report`` commands (parsers and handlers); user
errors are raised as ConfigError, which the CLI turns into one line and exit code 2."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from dualctrl_sim.experiments.executors import BACKENDS, check_options

EXIT_FAILED_EPISODES = 1


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``sweep`` and ``report`` to the CLI's subcommands."""
    sweep = sub.add_parser(
        "sweep",
        help="run a sweep spec's episodes (planners x conditions x trials) into a results store",
    )
    sweep.add_argument("spec", type=Path, help="a sweep spec (TOML), e.g. configs/smoke.toml")
    sweep.add_argument("--db", type=Path, required=True, help="the SQLite results store")
    sweep.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        help="worker processes (default: one per core)",
    )
    sweep.add_argument(
        "--backend", choices=BACKENDS, default="local", help="local process pool, or Ray"
    )
    sweep.add_argument(
        "--address", help="with --backend ray: the cluster to join (default: a local instance)"
    )
    sweep.add_argument("--quiet", action="store_true", help="no progress bar or summary")

    report = sub.add_parser(
        "report", help="a Markdown report with plots and CSV tables from a results store"
    )
    report.add_argument("--db", type=Path, required=True, help="the SQLite results store")
    report.add_argument("--out", type=Path, required=True, help="the report's folder")


def sweep_command(args: argparse.Namespace) -> int:
    """Run the missing episodes of a spec; exit code 1 if any episode failed."""
    from dualctrl_sim.experiments.spec import load_spec
    from dualctrl_sim.experiments.store import ResultsStore
    from dualctrl_sim.experiments.sweep import run_sweep

    spec = load_spec(args.spec)
    check_options(args.workers, args.backend, args.address)
    start = time.perf_counter()
    with ResultsStore(args.db) as store:
        outcome = run_sweep(
            spec, store, args.workers, args.backend, args.address, progress=not args.quiet
        )
    if not args.quiet:
        print(
            f"{spec.name}: {outcome.total} episodes, {outcome.already} already stored, "
            f"{outcome.stored} run and stored ({outcome.unstable} unstable) in "
            f"{time.perf_counter() - start:.1f} s -> {args.db}"
        )
    if outcome.failures:
        print(
            f"{len(outcome.failures)} episodes failed and were not stored; "
            "run the same command again to retry them",
            file=sys.stderr,
        )
        return EXIT_FAILED_EPISODES
    return 0


def report_command(args: argparse.Namespace) -> int:
    """Write the report of every sweep in a results store."""
    from dualctrl_sim.experiments.report import write_report

    paths = write_report(args.db, args.out)
    print(f"wrote {paths['report']} ({len(paths) - 1} more files in {args.out})")
    return 0
