"""The ``dualctrl sweep``, ``dualctrl stress`` and ``dualctrl report`` commands (parsers and
handlers); user errors are raised as ConfigError, which the CLI turns into one line and
exit code 2."""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import TYPE_CHECKING, Any

from dualctrl_sim.experiments.executors import BACKENDS, check_options
from dualctrl_sim.paths import (
    check_input_file,
    check_output_file,
    check_output_folder,
    path_argument,
)

if TYPE_CHECKING:
    from dualctrl_sim.experiments.spec import SweepSpec

EXIT_FAILED_EPISODES = 1
STRESS_DESCRIPTION = (
    "Run a stress spec's episodes into a results store, as `dualctrl sweep` does (resumable: "
    "the same command again runs only the missing episodes; Ctrl-C keeps the finished "
    "ones; an episode that fails with an error is not stored, and the command exits with "
    "code 1). The conditions are the nominal MuJoCo world (every mismatch knob off), each "
    "knob of the spec at the spec's severities (default: mild, moderate, severe), and "
    "optionally several knobs combined; trial k is the same world in every condition, so "
    "each knob's cost to a planner is paired by trial. `dualctrl report --db FILE --out "
    "DIR` then draws one degradation figure per knob and ranks the planners by how little "
    "they degrade."
)


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``sweep``, ``stress`` and ``report`` to the CLI's subcommands."""
    sweep = sub.add_parser(
        "sweep",
        help="run a sweep spec's episodes (planners x conditions x trials) into a results store",
    )
    sweep.add_argument(
        "spec", type=path_argument, help="a sweep spec (TOML), e.g. configs/smoke.toml"
    )
    _add_run_options(sweep)

    stress = sub.add_parser(
        "stress",
        help="run a stress spec: each mismatch knob at each severity, on shared worlds",
        description=STRESS_DESCRIPTION,
    )
    stress.add_argument(
        "spec", type=path_argument, help="a stress spec (TOML), e.g. configs/stress_quick.toml"
    )
    _add_run_options(stress)

    report = sub.add_parser(
        "report", help="a Markdown report with plots and CSV tables from a results store"
    )
    report.add_argument("--db", type=path_argument, required=True, help="the SQLite results store")
    report.add_argument("--out", type=path_argument, required=True, help="the report's folder")


def _add_run_options(parser: argparse.ArgumentParser) -> None:
    """The options of a command that runs a spec's episodes into a results store."""
    parser.add_argument(
        "--db",
        type=path_argument,
        required=True,
        help="the SQLite results store (created if missing; episodes already in it are kept "
        "and not run again)",
    )
    add_executor_options(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")


def add_executor_options(parser: argparse.ArgumentParser) -> None:
    """``--workers``, ``--backend`` and ``--address``: where a command's episodes run."""
    parser.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        help="worker processes (default: one per core)",
    )
    parser.add_argument(
        "--backend", choices=BACKENDS, default="local", help="local process pool, or Ray"
    )
    parser.add_argument(
        "--address", help="with --backend ray: the cluster to join (default: a local instance)"
    )


def sweep_command(args: argparse.Namespace) -> int:
    """Run the missing episodes of a sweep spec; exit code 1 if any episode failed."""
    from dualctrl_sim.experiments.spec import load_spec

    return _run_spec(load_spec(args.spec), args)


def stress_command(args: argparse.Namespace) -> int:
    """Run the missing episodes of a stress spec; exit code 1 if any episode failed."""
    from dualctrl_sim.experiments.stress import load_stress_spec

    return _run_spec(load_stress_spec(args.spec), args)


def _run_spec(spec: SweepSpec, args: argparse.Namespace) -> int:
    """Run the episodes of ``spec`` missing from the store ``args.db``, each stored as it
    finishes (Ctrl-C keeps them); exit code 1 if any failed."""
    from dualctrl_sim.experiments.store import ResultsStore
    from dualctrl_sim.experiments.sweep import run_sweep
    from dualctrl_sim.scene import check_scene

    check_options(args.workers, args.backend, args.address)
    check_output_file(args.db, "--db")
    for scene in {c.scenario.mujoco_scene for c in spec.conditions}:
        check_scene(scene)
    start = time.perf_counter()
    with ResultsStore(args.db) as store:
        outcome = run_sweep(
            spec, store, args.workers, args.backend, args.address, progress=not args.quiet
        )
    if not args.quiet:
        print(
            f"{spec.name}: {outcome.total} episodes, {outcome.already} already stored, "
            f"{outcome.stored} run and stored ({outcome.unstable} unstable or runaway) in "
            f"{time.perf_counter() - start:.1f} s -> {args.db}"
        )
    return failed_episodes(outcome)


def failed_episodes(outcome: Any) -> int:
    """Say on stderr how many episodes failed (not stored: the same command retries them);
    the exit code: EXIT_FAILED_EPISODES if any did, else 0."""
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

    check_input_file(args.db, "--db", "results store")
    check_output_folder(args.out, "--out")
    paths = write_report(args.db, args.out)
    print(f"wrote {paths['report']} ({len(paths) - 1} more files in {args.out})")
    return 0
