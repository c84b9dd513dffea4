"""The ``dualctrl tune`` command (parser and handler): cross-entropy tuning of a tree
planner's hyperparameters into a results store, the result as a scenario file. User errors
are raised as ConfigError, which the CLI turns into one line and exit code 2."""

from __future__ import annotations

import argparse
import sys
import time

from dualctrl_sim.experiments.commands import add_executor_options
from dualctrl_sim.experiments.executors import check_options
from dualctrl_sim.paths import check_output_file, path_argument

EXIT_FAILED_EPISODES = 1

DESCRIPTION = """\
Tune a tree planner's hyperparameters [actions per belief, beliefs per action, depth,
exploration constant] by the cross-entropy method, as the paper did. Each iteration's
population is a sweep of kind "tuning" in the results store (every evaluation is a stored
episode), so the same command run again after Ctrl-C or a kill recomputes nothing stored and
continues where it stopped. The tuned values are written as scenario fields that
`dualctrl run --config` and a sweep spec's `[scenario] config = ...` accept; `dualctrl
report` draws the tuning's history. Exit code 1 if an episode failed (run again to retry it).
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``tune`` to the CLI's subcommands."""
    tune = sub.add_parser(
        "tune",
        help="cross-entropy tuning of the tree planners' hyperparameters into a results store",
        description=DESCRIPTION,
    )
    tune.add_argument(
        "spec",
        type=path_argument,
        help="a tuning spec (TOML: [tune] and [scenario]), e.g. configs/tune_quick.toml",
    )
    tune.add_argument(
        "--db",
        type=path_argument,
        required=True,
        help="the SQLite results store the evaluations go to (and are resumed from)",
    )
    tune.add_argument(
        "--out",
        type=path_argument,
        required=True,
        help="the tuned scenario fields to write (a .toml file, written atomically)",
    )
    add_executor_options(tune)
    tune.add_argument(
        "--quiet",
        action="store_true",
        help="no progress bar, per-iteration lines or summary",
    )


def tune_command(args: argparse.Namespace) -> int:
    """Run (or resume) a tuning and write its result; exit code 1 if an episode failed."""
    from dualctrl_sim.experiments.store import ResultsStore
    from dualctrl_sim.experiments.tune import (
        HYPERPARAMETERS,
        load_tuning,
        run_tuning,
        tuned_toml,
        write_tuned,
    )

    tuning = load_tuning(args.spec)
    check_options(args.workers, args.backend, args.address)
    check_output_file(args.out, "--out", ".toml")
    check_output_file(args.db, "--db")
    start = time.perf_counter()
    with ResultsStore(args.db) as store:
        outcome = run_tuning(
            tuning, store, args.workers, args.backend, args.address, progress=not args.quiet
        )
    if outcome.failures:
        print(
            f"{len(outcome.failures)} episodes failed and were not stored; the tuning stopped "
            "at their iteration: run the same command again to retry them",
            file=sys.stderr,
        )
        return EXIT_FAILED_EPISODES
    result = outcome.result
    write_tuned(args.out, tuned_toml(tuning, result, args.spec))
    if not args.quiet:
        values = dict(zip(HYPERPARAMETERS, result.point, strict=True))
        print(
            f"{tuning.name}: {len(result.history)} iterations "
            f"({'converged' if result.converged else 'iteration limit'}), "
            f"{outcome.episodes} episodes ({outcome.already} already stored, {outcome.stored} "
            f"run and stored, {outcome.unstable} unstable) in {time.perf_counter() - start:.1f} s"
            f" -> {args.out}: " + ", ".join(f"{k} {v:g}" for k, v in values.items())
        )
    return 0
