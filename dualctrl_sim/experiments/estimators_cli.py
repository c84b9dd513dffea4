"""The ``dualctrl estimators`` command (parser and handler): every estimator of a
consistency spec filters the same recorded episodes, and the report says how consistent
each is. User errors are raised as ConfigError, which the CLI turns into one line and exit
code 2."""

from __future__ import annotations

import argparse
import shlex
import sys
import time

from dualctrl_sim.paths import check_output_folder, path_argument

DESCRIPTION = """\
Score the estimators (ukf, iukf, ekf, pf and variants of them) on the same recorded
episodes: each condition's episodes are recorded once with a fixed policy (by default the
oracle MPC, whose inputs depend on no estimator), every estimator filters their inputs and
observations from the same prior, and the report gives per condition and estimator the
ANEES and ANIS against their 95% chi-square bands, the paper's divergence rate, the
parameters' error over time, the time per step and the repairs. Nothing is written until
the work is done: Ctrl-C leaves the output folder as it was.
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``estimators`` to the CLI's subcommands."""
    parser = sub.add_parser(
        "estimators",
        help="how consistent each estimator is, on the same recorded episodes (a report)",
        description=DESCRIPTION,
    )
    parser.add_argument(
        "spec", type=path_argument, help="a consistency spec (TOML), e.g. configs/estimators.toml"
    )
    parser.add_argument(
        "--out", type=path_argument, required=True, help="the report's folder (created if missing)"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")


def estimators_command(args: argparse.Namespace) -> int:
    """Run a consistency spec and write its report."""
    from tqdm import tqdm

    from dualctrl_sim.experiments.consistency import load_consistency_spec, run_consistency
    from dualctrl_sim.experiments.report.estimators import write_consistency_report

    spec = load_consistency_spec(args.spec)
    check_output_folder(args.out, "--out")
    start = time.perf_counter()
    total = len(spec.conditions) * spec.episodes * len(spec.estimators)
    with tqdm(total=total, unit="filter", disable=True if args.quiet else None) as bar:
        summaries = run_consistency(spec, progress=bar.update)
    command = "dualctrl estimators " + shlex.join([str(args.spec), "--out", str(args.out)])
    written = write_consistency_report(spec, summaries, args.out, command)
    if not args.quiet:
        print(
            f"{spec.name}: {len(spec.conditions)} conditions x {spec.episodes} episodes x "
            f"{len(spec.estimators)} estimators in {time.perf_counter() - start:.1f} s -> "
            f"{written[0]}",
            file=sys.stderr,
        )
    return 0
