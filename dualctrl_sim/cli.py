"""The ``dualctrl`` command line: ``run`` one episode, ``bench`` the hot paths.

Errors a user can cause end with one line on stderr and exit code 2, and nothing written.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any, NoReturn

from dualctrl_sim.scenario import ConfigError, Scenario, build_scenario, load_toml

EXIT_USAGE = 2

# CLI option -> scenario field, for the options that map one to one.
SCENARIO_OPTIONS = {
    "truth": "truth",
    "steps": "steps",
    "seed": "seed",
    "process_noise": "process_noise",
    "param_lower_bound": "param_lower_bound",
    "reward_preset": "reward_preset",
    "horizon": "mpc_horizon",
    "cautious_factor": "cautious_noise_factor",
    "ukf_backend": "ukf_backend",
    "iterations": "tree_iterations",
    "depth": "tree_depth",
    "exploration": "tree_exploration",
    "k_action": "tree_k_action",
    "k_state": "tree_k_state",
    "discount": "tree_discount",
    "time_budget_ms": "tree_time_budget_ms",
}


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line."""

    def error(self, message: str) -> NoReturn:
        fail(f"{self.prog}: {message}")


def fail(message: str) -> NoReturn:
    """Print one line on stderr and exit with the usage error code."""
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(EXIT_USAGE)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = _Parser(prog="dualctrl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    run = sub.add_parser("run", help="run one episode: summary.json, arrays.npz, a .rrd recording")
    run.add_argument(
        "--planner",
        default="mpc",
        help="mcts, qmdp, mpc, mpc-oracle, mpc-cautious, or package.module:ClassName",
    )
    run.add_argument(
        "--config", type=Path, help="TOML file of scenario settings (CLI options override it)"
    )
    run.add_argument("--truth", help="ground truth (default: linear)")
    run.add_argument("--steps", type=int, help="control steps (default: 50)")
    run.add_argument("--seed", type=int, help="scenario seed (default: 0)")
    run.add_argument(
        "--episode", type=int, default=0, help="episode index within the seed (default: 0)"
    )
    run.add_argument(
        "--process-noise", type=float, help="process noise variance per step (default: 0.01)"
    )
    run.add_argument(
        "--param-lower-bound", type=float, help="parameter truncation bound (default: 0.0625)"
    )
    run.add_argument(
        "--reward-preset", choices=["code", "paper"], help="reward weights (default: code)"
    )
    run.add_argument("--horizon", type=int, help="MPC horizon (default: 12)")
    run.add_argument(
        "--cautious-factor", type=float, help="mpc-cautious process-noise inflation (default: 2)"
    )
    run.add_argument(
        "--ukf-backend", choices=["fast", "filterpy"], help="UKF implementation (default: fast)"
    )
    tree = run.add_argument_group("tree search (mcts, qmdp; defaults: the paper's)")
    tree.add_argument("--iterations", type=int, help="search iterations per decision (3000)")
    tree.add_argument("--depth", type=int, help="depth limit of the tree (12)")
    tree.add_argument("--exploration", type=float, help="UCB exploration constant c (27)")
    tree.add_argument(
        "--k-action", type=float, help="action widening k_a (16.85: 22 actions at 3000 visits)"
    )
    tree.add_argument(
        "--k-state", type=float, help="state widening k_s (3.83: 5 beliefs at 3000 visits)"
    )
    tree.add_argument("--discount", type=float, help="discount factor (0.99; the code's: 0.95)")
    tree.add_argument(
        "--time-budget-ms", type=float, help="wall-clock cap per decision in ms (none)"
    )
    run.add_argument(
        "--out",
        type=Path,
        default=Path("runs/latest"),
        help="output directory (default: runs/latest)",
    )
    run.add_argument("--rrd", type=Path, help="also write a Rerun recording of the episode here")
    run.add_argument(
        "--tree-steps",
        default="every:10",
        help="steps whose search tree is drawn in the recording: 0,10,20 | every:N | none "
        "(default: every:10; tree planners only)",
    )
    run.add_argument("--quiet", action="store_true", help="print nothing on success")

    bench = sub.add_parser("bench", help="micro-benchmarks of the UKF, MPC and model")
    bench.add_argument("--json", type=Path, help="also write the results as a flat JSON object")
    bench.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke check)")
    return parser


def _scenario_from_args(args: argparse.Namespace) -> Scenario:
    """Defaults, then the --config file, then the command-line options."""
    values: dict[str, Any] = load_toml(args.config) if args.config else {}
    for option, field_name in SCENARIO_OPTIONS.items():
        value = getattr(args, option)
        if value is None:
            continue
        if field_name == "reward_preset":  # the CLI preset overrides the config's weights
            for key in ("reward_position", "reward_velocity", "reward_input", "reward_preset"):
                values.pop(key, None)
        values[field_name] = value
    return build_scenario(values)


def _print_summary(summary: dict[str, Any], paths: dict[str, Path]) -> None:
    err = summary["param_abs_error_final"]
    lines = [
        f"planner {summary['planner']}  truth {summary['truth']}  seed {summary['seed']}  "
        f"episode {summary['episode']}  steps {summary['steps']}",
        f"total reward          {summary['total_reward']:.2f}",
        f"final position error  {summary['final_position_error']:.3f} m   "
        f"final speed {summary['final_speed']:.3f} m/s",
        "final |param error|   " + "  ".join(f"{k} {v:.3f}" for k, v in err.items()),
        f"UKF diverged          {summary['ukf_diverged']} (max statistic "
        f"{summary['ukf_divergence_stat_max']:.1f} sigma; parameters alone "
        f"{summary['ukf_param_divergence_stat_max']:.1f} sigma; "
        f"{summary['ukf_repairs']} PD repairs)",
        f"decision time         median {summary['decision_time_ms_median']:.3f} ms   "
        f"max {summary['decision_time_ms_max']:.3f} ms   fallbacks {summary['planner_fallbacks']}",
        "wrote " + ", ".join(str(p) for p in paths.values()),
    ]
    print("\n".join(lines))


def _check_writable(folder: Path) -> None:
    """Fail now, before any work, unless ``folder`` exists or can be created, writably."""
    existing = folder.absolute()
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir() or not os.access(existing, os.W_OK | os.X_OK):
        fail(f"cannot write to {folder} ({existing} is not a writable folder)")


def _run(args: argparse.Namespace) -> None:
    from dualctrl_sim.episode import run_episode
    from dualctrl_sim.policies import build_policy
    from dualctrl_sim.record import RecordingOptions, parse_tree_steps, write_recording

    if args.episode < 0:
        fail(f"--episode must be non-negative, got {args.episode}")
    scenario = _scenario_from_args(args)
    try:
        tree_steps = parse_tree_steps(args.tree_steps, scenario.steps)
    except ValueError as exc:
        fail(str(exc))
    if args.rrd is not None and args.rrd.suffix != ".rrd":
        fail(f"--rrd: expected a path ending in .rrd, got {args.rrd}")
    policy = build_policy(args.planner, scenario)
    for folder in (args.out, *([args.rrd.parent] if args.rrd is not None else [])):
        _check_writable(folder)
    result = run_episode(scenario, policy, episode=args.episode, tree_steps=tree_steps)
    try:  # the recording first: if its folder fails, no summary claims a finished run
        recording = None
        if args.rrd is not None:
            options = RecordingOptions(tree_steps=tree_steps)
            recording = write_recording(result, args.rrd, options)
        paths = result.save(args.out)
        if recording is not None:
            paths["recording"] = recording
    except OSError as exc:  # e.g. a folder that exists on paper only, a full disk
        fail(f"cannot write the outputs: {exc.strerror or exc} ({exc.filename or ''})")
    if not args.quiet:
        _print_summary(result.summary(), paths)


def _bench(args: argparse.Namespace) -> None:
    from dualctrl_sim.bench import run_benchmarks

    results = run_benchmarks(quick=args.quick)
    width = max(map(len, results))
    for key, value in results.items():
        print(f"{key:<{width}}  {value:10.2f}")
    if args.json:
        from dualctrl_sim.results import write_atomic

        args.json.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(args.json, lambda fh: fh.write(json.dumps(results, indent=2).encode()))


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``dualctrl`` console script."""
    args = build_parser().parse_args(argv)
    try:
        {"run": _run, "bench": _bench}[args.command](args)
    except ConfigError as exc:
        fail(str(exc))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. piped into `head`: the reader has gone, nothing to report
        sys.stderr.close()
        return 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
