"""The ``dualctrl score`` command: score any planner on the standard suite against its
committed baselines, or rebuild those baselines. User errors are raised as ConfigError,
which the CLI turns into one line and exit code 2."""

from __future__ import annotations

import argparse
import shlex
import time
from pathlib import Path
from typing import Any

import numpy as np

from dualctrl_sim.experiments.commands import add_executor_options, failed_episodes
from dualctrl_sim.experiments.executors import check_options
from dualctrl_sim.paths import check_input_file, check_output_folder, path_argument
from dualctrl_sim.scenario import ConfigError

STORE_NAME = "episodes.sqlite"
DESCRIPTION = (
    "Score a planner on the standard suite (configs/suite.toml: fixed conditions, 40 shared "
    "worlds each): its episodes run into DIR/episodes.sqlite (resumable: the same command "
    "again runs only the missing ones), are paired trial by trial with the committed "
    "baselines' episodes, and DIR gets scorecard.md, scorecard.json and scorecard.png: per "
    "condition the normalized score (0: certainty-equivalent MPC, 1: the MPC oracle) with a "
    "paired bootstrap interval, overall the interquartile mean over the conditions and the "
    "planner's rank among the baselines. The baselines' fingerprints are checked first: if "
    "today's code would run other worlds, the command refuses and says what differs. "
    "--rebuild-baselines re-runs every baseline and rewrites the committed table."
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``score`` to the CLI's subcommands."""
    score = sub.add_parser(
        "score",
        help="score a planner on the standard suite against the committed baselines",
        description=DESCRIPTION,
    )
    score.add_argument(
        "planner",
        nargs="?",
        help="any planner the CLI accepts: a name, package.module:Class, sb3:PATH.zip or "
        "package.module:function (omit with --rebuild-baselines)",
    )
    score.add_argument(
        "--out",
        type=path_argument,
        required=True,
        help="the folder of the planner's store and its scorecard (created if missing)",
    )
    score.add_argument(
        "--suite",
        type=path_argument,
        help="the suite file (default: the repository's configs/suite.toml)",
    )
    score.add_argument(
        "--trials",
        type=int,
        help="score on the first N trials of each condition only (a partial score, said so "
        "on the card; default: all of them)",
    )
    score.add_argument(
        "--rebuild-baselines",
        action="store_true",
        help="re-run every baseline of the suite into DIR/episodes.sqlite and rewrite the "
        "committed baselines (their table and fingerprints)",
    )
    add_executor_options(score)
    score.add_argument("--quiet", action="store_true", help="no progress bar or summary")


def score_command(args: argparse.Namespace) -> int:
    """Score a planner, or rebuild the baselines; exit code 1 if an episode failed."""
    from dualctrl_sim.experiments.suite import DEFAULT_SUITE, load_suite

    if args.rebuild_baselines == (args.planner is not None):
        raise ConfigError("score: give a PLANNER, or --rebuild-baselines without one")
    check_options(args.workers, args.backend, args.address)
    check_output_folder(args.out, "--out")
    suite_path = args.suite or DEFAULT_SUITE
    check_input_file(suite_path, "--suite", "suite file")
    suite = load_suite(suite_path)
    trials = suite.spec.trials if args.trials is None else args.trials
    if not 2 <= trials <= suite.spec.trials:
        raise ConfigError(
            f"--trials: must be in [2, {suite.spec.trials}] (the suite's trials), got {trials}"
        )
    if args.rebuild_baselines:
        return _rebuild(suite, args)
    return _score(suite, args, trials)


def _score(suite: Any, args: argparse.Namespace, trials: int) -> int:
    from dualctrl_sim.experiments.baselines import (
        check_fingerprints,
        episode_from_row,
        read_baselines,
    )
    from dualctrl_sim.experiments.scorecard import score, write_scorecard
    from dualctrl_sim.experiments.spec import read_planners

    baselines = read_baselines(suite)
    check_fingerprints(suite, baselines)  # before any episode runs
    spec = suite.for_planner(args.planner, trials)
    read_planners([args.planner], variants=spec.variants)
    skipped = _not_applicable(spec).get(args.planner, {})
    if len(skipped) == len(spec.conditions):
        raise ConfigError(f"{args.planner} applies to no condition of the suite: "
                          + "; ".join(f"{c}: {why}" for c, why in skipped.items()))  # fmt: skip
    start = time.perf_counter()
    outcome, rows = _run(spec, args, only=lambda task: task.condition not in skipped)
    episodes = [episode_from_row(r) for r in rows if r["planner"] == args.planner]
    decision = {
        c.name: np.concatenate(
            [r["decision_ms"] for r in rows if r["condition"] == c.name and r["status"] == "ok"]
            or [np.empty(0)]
        )
        for c in spec.conditions
    }
    card = score(suite, baselines, args.planner, episodes, decision, trials, skipped)
    paths = write_scorecard(card, args.out)
    if not args.quiet:
        o = card.overall
        print(
            f"{args.planner}: overall {o.iqm:.2f} [{o.low:.2f}, {o.high:.2f}] on suite "
            f"{suite.spec.name} v{suite.version} ({trials} trials a condition), rank "
            f"{card.rank}; {outcome.stored} episodes run in {time.perf_counter() - start:.1f} s "
            f"-> {paths['md']}"
        )
    return failed_episodes(outcome)


def _not_applicable(spec: Any) -> dict[str, dict[str, str]]:
    """Planner -> condition -> why, for each planner of ``spec`` that cannot be built for a
    condition (e.g. a trained model that observes channels the condition does not measure)."""
    from dualctrl_sim.policies import build_policy

    out: dict[str, dict[str, str]] = {}
    for task in spec.tasks():
        if task.trial == 0:
            try:
                build_policy(task.policy, task.scenario)
            except ConfigError as exc:
                out.setdefault(task.planner, {})[task.condition] = str(exc)
    return out


def _run(spec: Any, args: argparse.Namespace, only: Any = None) -> tuple[Any, list[dict]]:
    """Run ``spec``'s missing episodes into the store in ``args.out``; the outcome and
    every stored row of the spec."""
    from dualctrl_sim.experiments.store import ResultsStore
    from dualctrl_sim.experiments.sweep import run_sweep

    progress = not args.quiet
    with ResultsStore(args.out / STORE_NAME) as store:
        outcome = run_sweep(
            spec, store, args.workers, args.backend, args.address, progress=progress, only=only
        )
        rows = [r for r in store.episodes(spec.spec_hash) if r["trial"] < spec.trials]
    return outcome, rows


def _rebuild(suite: Any, args: argparse.Namespace) -> int:
    """Run every baseline (where it applies) and rewrite the committed baselines."""
    from dualctrl_sim.experiments.baselines import episode_from_row, write_baselines

    spec = suite.spec
    not_applicable = _not_applicable(spec)

    def applies(task: Any) -> bool:
        return task.condition not in not_applicable.get(task.planner, {})

    start = time.perf_counter()
    outcome, rows = _run(spec, args, only=applies)
    if outcome.failures:
        return failed_episodes(outcome)
    command = "dualctrl score --rebuild-baselines " + shlex.join(
        ["--out", str(args.out), "--workers", str(args.workers)]
    )
    paths = write_baselines(suite, [episode_from_row(r) for r in rows], not_applicable, command)
    if not args.quiet:
        print(
            f"baselines of suite {spec.name} v{suite.version}: {len(rows)} episodes "
            f"({outcome.stored} run now) in {time.perf_counter() - start:.1f} s -> "
            + ", ".join(str(Path(p)) for p in paths)
        )
    return 0
