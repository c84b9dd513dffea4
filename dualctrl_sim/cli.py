"""The ``dualctrl`` command line: ``run`` one episode, ``render`` its video, measure the
``model-error`` against a world, ``sweep`` planners over conditions into a results store (or
``stress`` them with every mismatch knob, or ``tune`` a tree planner by the cross-entropy
method) and ``report`` on it, ``bench`` the hot paths.

Errors a user can cause end with one line on stderr and exit code 2, and nothing written; a
planner that fails at run time ends with one line and exit code 1 (``--debug`` shows its
traceback); an episode that runs away (its truth or belief stops being finite) writes its
outputs up to that step, says so in one line and exits with code 3; Ctrl-C stops any command
at once with exit code 130.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tomllib
from importlib import metadata
from pathlib import Path
from typing import Any, NoReturn

from tqdm import tqdm

from dualctrl_sim import compile_notice, interrupts
from dualctrl_sim.domains import Choice
from dualctrl_sim.episode_log import PlannerFault
from dualctrl_sim.experiments import commands as experiment_commands
from dualctrl_sim.experiments import estimators_cli, score_cli, tune_cli
from dualctrl_sim.model import REWARD_PRESETS
from dualctrl_sim.paths import check_output_file, check_output_folder, path_argument
from dualctrl_sim.scenario import (
    FIELDS,
    OPTION_GROUPS,
    SCENARIO_OPTIONS,
    ConfigError,
    Scenario,
    build_scenario,
    check_settings,
    load_toml,
)
from dualctrl_sim.truth.knobs import KNOBS, parse_knobs

EXIT_USAGE = 2
EXIT_RUNTIME = 1
# The episode ran away (its truth or belief stopped being finite): its outputs are written.
EXIT_RUNAWAY = 3
DESCRIPTION = (
    "A benchmark for dual control: a robot pushes a box whose mass, friction, inertia and "
    "contact offset are unknown and drift, estimating them while it steers the box to the "
    "goal. Run one episode, render its video, measure the linear model's error against a "
    "world, sweep planners over conditions into a results store (or stress them with every "
    "mismatch knob, or tune a tree planner), report on a store, and benchmark the hot paths."
)

TREE_PLANNERS = ("mcts", "qmdp")


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line."""

    def error(self, message: str) -> NoReturn:
        fail(f"{self.prog}: {message}")


def fail(message: str) -> NoReturn:
    """Print one line on stderr and exit with the usage error code."""
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(EXIT_USAGE)


def _version() -> str:
    """The installed distribution's version."""
    try:
        return metadata.version("dualctrl")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = _Parser(prog="dualctrl", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"dualctrl {_version()}")
    parser.add_argument(
        "--debug", action="store_true", help="show the traceback of a planner's run-time fault"
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    run = sub.add_parser(
        "run", help="run one episode: summary.json, arrays.npz, a .rrd recording, an mp4"
    )
    run.add_argument(
        "--planner",
        default="mpc",
        help="mcts, qmdp, rollout, dual-mpc, mpc, mpc-oracle, mpc-cautious, "
        "package.module:ClassName (a "
        "planner), sb3:PATH.zip (a Stable-Baselines3 model) or package.module:function (a "
        "callable observation -> input)",
    )
    _add_world_options(run)
    run.add_argument(
        "--episode", type=int, default=0, help="episode index within the seed (default: 0)"
    )
    run.add_argument(
        "--reward-preset", choices=sorted(REWARD_PRESETS), help="reward weights (default: code)"
    )
    _add_scenario_options(run, "episode")
    _add_scenario_options(run.add_argument_group(OPTION_GROUPS["tree"]), "tree")
    _add_scenario_options(run.add_argument_group(OPTION_GROUPS["bounding"]), "bounding")
    _add_scenario_options(run.add_argument_group(OPTION_GROUPS["rollout"]), "rollout")
    _add_scenario_options(run.add_argument_group(OPTION_GROUPS["dual"]), "dual")
    run.add_argument(
        "--out",
        type=path_argument,
        default=Path("runs/latest"),
        help="output directory (default: runs/latest)",
    )
    run.add_argument(
        "--rrd", type=path_argument, help="also write a Rerun recording of the episode here"
    )
    run.add_argument(
        "--tree-steps",
        default="every:10",
        help="steps whose search tree is drawn in the recording: 0,10,20 | every:N | none "
        "(default: every:10; tree planners only)",
    )
    run.add_argument("--video", type=path_argument, help="also render the episode to this .mp4")
    _add_video_options(run)
    run.add_argument("--quiet", action="store_true", help="print nothing on success")

    render = sub.add_parser("render", help="render a saved episode (its arrays.npz) to an mp4")
    render.add_argument(
        "episode", type=path_argument, help="a run's output folder or its arrays.npz"
    )
    render.add_argument("--out", type=path_argument, required=True, help="the .mp4 to write")
    render.add_argument("--scene", default="", help="an MJCF scene (default: the bundled one)")
    _add_video_options(render)

    error = sub.add_parser(
        "model-error",
        help="the linear model's one-step and 10-step prediction errors against a truth",
    )
    _add_world_options(error, truth_default="mujoco", model=False)  # it reports both
    error.add_argument(
        "--severities",
        action="store_true",
        help="also each knob alone at its mild, moderate and severe settings "
        "(drift_multiplier only with --noise)",
    )
    error.add_argument(
        "--samples", type=int, default=200, help="sampled starts per row (default: 200)"
    )
    error.add_argument(
        "--noise",
        action="store_true",
        help="keep the scenario's process noise and drift (default: off, the physics alone)",
    )
    error.add_argument("--json", type=path_argument, help="also write the rows as JSON")

    experiment_commands.add_parsers(sub)
    tune_cli.add_parser(sub)
    estimators_cli.add_parser(sub)
    score_cli.add_parser(sub)

    bench = sub.add_parser(
        "bench",
        help="the hot paths' timings and what compiling costs, each beside its target (met or "
        "missed)",
    )
    bench.add_argument(
        "--json",
        type=path_argument,
        help="also write the results as a JSON object: the figures by name, and under "
        "'targets' each judged figure's target and verdict",
    )
    bench.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke check)")

    compiling = sub.add_parser(
        "compile",
        help="compile every planner and estimator into the cache now (later processes load "
        "them instead of compiling)",
    )
    compiling.add_argument(
        "--workers",
        type=_positive_int,
        default=2,
        help="compiling processes at a time (default 2)",
    )
    return parser


def _positive_int(text: str) -> int:
    """An integer of at least 1, as an option's value."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _add_world_options(
    parser: argparse.ArgumentParser, truth_default: str = "linear", model: bool = True
) -> None:
    """Options that choose the scenario and its world: config, truth, knobs, and (unless
    ``model`` is false) the model's discretisation."""
    parser.add_argument(
        "--config",
        type=path_argument,
        help="TOML file of scenario settings (--knob, --set and the fields' own options override "
        "it; every source is checked, even where overridden)",
    )
    _add_field_option(parser, "truth", default=truth_default)
    parser.add_argument(
        "--knob",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a MuJoCo mismatch knob (repeatable): " + ", ".join(KNOBS),
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="any scenario field (repeatable; VALUE in TOML syntax, a bare word as a string; "
        "docs/fields.md lists them); overrides --config and --knob, and a field's own option "
        "(e.g. --steps) overrides it",
    )
    for option, name in SCENARIO_OPTIONS.items():
        world = FIELDS[name].metadata["group"] == "world" and option != "truth"
        if world and (model or name != "discretisation"):
            _add_field_option(parser, option)


def _add_scenario_options(parser: Any, group: str) -> None:
    """The options of the scenario fields the table puts in ``group``."""
    for option, name in SCENARIO_OPTIONS.items():
        if FIELDS[name].metadata["group"] == group:
            _add_field_option(parser, option)


def _add_field_option(parser: Any, option: str, default: Any = None) -> None:
    """``--option`` for the scenario field the table maps it to: its type and choices from
    the field's domain, its help from the field's doc and default (or ``default``, where a
    command has its own)."""
    f = FIELDS[SCENARIO_OPTIONS[option]]
    domain = f.metadata["domain"]
    shown = f.default if default is None else default
    if isinstance(shown, float):
        shown = f"{shown:.4g}"
    kwargs: dict[str, Any] = {"help": f"{f.metadata['doc']} (default: {shown})"}
    if isinstance(domain, Choice):
        kwargs["choices"] = list(domain.values)
    elif not isinstance(f.default, str):
        kwargs["type"] = type(f.default)
    parser.add_argument(f"--{option.replace('_', '-')}", **kwargs)


def _add_video_options(parser: argparse.ArgumentParser) -> None:
    """Size, frame rate and camera of a rendered video."""
    group = parser.add_argument_group("video")
    group.add_argument("--width", type=int, default=640, help="frame width (default: 640)")
    group.add_argument("--height", type=int, default=480, help="frame height (default: 480)")
    group.add_argument(
        "--fps", type=float, default=10.0, help="frames per second (default: 10, real time)"
    )
    group.add_argument(
        "--camera", default="overview", help="a camera of the scene (default: overview)"
    )


def _scenario_from_args(
    args: argparse.Namespace, defaults: dict[str, Any] | None = None
) -> Scenario:
    """The scenario's defaults, then the command's own ``defaults``, then the --config file,
    then the knobs, then --set, then --reward-preset, then the options of the fields (each
    later source wins).
    Each source is checked on its own first, so a bad value is an error even where a later
    source overrides it."""
    values: dict[str, Any] = dict(defaults or {})
    sources = [(f"--config {args.config}", load_toml(args.config) if args.config else {})]
    sources.append(("--knob", parse_knobs(args.knob)))
    sources.append(("--set", _parse_sets(getattr(args, "set", []))))
    if getattr(args, "reward_preset", None) is not None:
        sources.append(("--reward-preset", {"reward_preset": args.reward_preset}))
    for option, field_name in SCENARIO_OPTIONS.items():
        value = getattr(args, option, None)
        if value is not None:
            sources.append((f"--{option.replace('_', '-')}", {field_name: value}))
    for source, settings in sources:
        check_settings(settings, source)
        if "reward_preset" in settings:  # a later preset overrides earlier weights
            for key in ("reward_position", "reward_velocity", "reward_input", "reward_preset"):
                values.pop(key, None)
        values |= settings
    if getattr(args, "bound", None) is not None:
        values["tree_bounding"] = True
    return build_scenario(values)


def _parse_sets(items: list[str]) -> dict[str, Any]:
    """``--set FIELD=VALUE`` options as settings: VALUE in TOML syntax (``3``, ``0.5``,
    ``true``, ``"zoh"``, ``[1, 2]``), or else the bare text as a string."""
    values: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            fail(f"--set: expected FIELD=VALUE, got {item!r}")
        try:
            values[name] = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            values[name] = text.strip()
    return values


def _check_knobs_apply(knobs: list[str], scenario: Scenario) -> None:
    """Fail on a MuJoCo-only knob given for another world, which would silently do nothing."""
    for item in knobs:
        name = item.partition("=")[0].strip().replace("-", "_")
        if KNOBS[name].field.startswith("mujoco_") and scenario.truth != "mujoco":
            fail(f"--knob {name} acts on the MuJoCo world only; add --truth mujoco")


def _total(summary: dict[str, Any]) -> str:
    """The total reward as printed: none for an episode that ran away."""
    if summary["total_reward"] is None:
        return f"none ({summary['status']})"
    return f"{summary['total_reward']:.2f}"


def _number(x: float, decimals: int) -> str:
    """``x`` with ``decimals`` decimals, or in scientific notation where it is huge."""
    return f"{x:.{decimals}f}" if abs(x) < 1e6 else f"{x:.3g}"


def _print_summary(summary: dict[str, Any], paths: dict[str, Path]) -> None:
    err = summary["param_abs_error_final"]
    lines = [
        f"planner {summary['planner']}  truth {summary['truth']}  seed {summary['seed']}  "
        f"episode {summary['episode']}  steps {summary['steps']}",
        f"total reward          {_total(summary)}",
        f"final position error  {_number(summary['final_position_error'], 3)} m   "
        f"final speed {_number(summary['final_speed'], 3)} m/s",
        "final |param error|   " + "  ".join(f"{k} {_number(v, 3)}" for k, v in err.items()),
        f"{summary['scenario']['estimator'].upper() + ' diverged':<22}{summary['ukf_diverged']} "
        "(max statistic "
        f"{_number(summary['ukf_divergence_stat_max'], 1)} sigma; parameters alone "
        f"{_number(summary['ukf_param_divergence_stat_max'], 1)} sigma; "
        f"{summary['ukf_repairs']} PD repairs)",
        f"decision time         median {summary['decision_time_ms_median']:.3f} ms   "
        f"max {summary['decision_time_ms_max']:.3f} ms   fallbacks {summary['planner_fallbacks']}",
        "wrote " + ", ".join(str(p) for p in paths.values()),
    ]
    print("\n".join(lines))


def _run(args: argparse.Namespace) -> int:
    from dualctrl_sim.episode import run_episode
    from dualctrl_sim.outputs import MARKER, RunOutputs
    from dualctrl_sim.policies import build_policy
    from dualctrl_sim.recording_options import RecordingOptions, parse_tree_steps
    from dualctrl_sim.scene import check_scene

    if args.episode < 0:
        fail(f"--episode must be non-negative, got {args.episode}")
    scenario = _scenario_from_args(args)
    _check_knobs_apply(args.knob, scenario)
    check_scene(scenario.mujoco_scene)
    if scenario.tree_bounding and args.planner not in TREE_PLANNERS:
        fail(f"the bounding heuristic acts on tree planners ({', '.join(TREE_PLANNERS)}), "
             f"not on {args.planner}")  # fmt: skip
    try:
        tree_steps = parse_tree_steps(args.tree_steps, scenario.steps)
    except ValueError as exc:
        fail(str(exc))
    check_output_folder(args.out, "--out")
    if args.rrd is not None:
        check_output_file(args.rrd, "--rrd", ".rrd")
    if args.video is not None:
        check_output_file(args.video, "--video", ".mp4")
    policy = build_policy(args.planner, scenario)
    extra = [path for path in (args.rrd, args.video) if path is not None]
    with contextlib.ExitStack() as stack:
        renderer = None
        if args.video is not None:  # opened first: a missing GL backend fails before the run
            from dualctrl_sim.render import VideoRenderer

            options = _video_options(args, scenario.mujoco_scene)
            renderer = stack.enter_context(VideoRenderer(options))
        with tqdm(total=scenario.steps, unit="step", disable=None, leave=False) as bar:
            result = run_episode(
                scenario, policy, episode=args.episode, tree_steps=tree_steps, progress=bar.update
            )
        outputs = stack.enter_context(RunOutputs(args.out, extra))
        try:
            paths = {}
            if args.rrd is not None:
                from dualctrl_sim.record import write_recording

                options = RecordingOptions(tree_steps=tree_steps)
                write_recording(result, outputs.staged(args.rrd), options)
                paths["recording"] = args.rrd
            if renderer is not None:
                renderer.write(result, outputs.staged(args.video))
                paths["video"] = args.video
            saved = result.save(outputs.staged(args.out / MARKER).parent)
            paths = {name: args.out / path.name for name, path in saved.items()} | paths
            outputs.publish()
        except OSError as exc:  # e.g. a disk that filled during the run
            fail(f"cannot write the outputs to {args.out}: {exc.strerror or exc}")
    if not args.quiet:
        _print_summary(result.summary(), paths)
    if result.runaway:
        print(
            f"error: {result.runaway} (the outputs hold the steps before it; exit code "
            f"{EXIT_RUNAWAY})",
            file=sys.stderr,
        )
        return EXIT_RUNAWAY
    return 0


def _video_options(args: argparse.Namespace, scene: str) -> Any:
    from dualctrl_sim.render import RenderOptions

    return RenderOptions(
        width=args.width, height=args.height, fps=args.fps, camera=args.camera, scene=scene
    )


def _render(args: argparse.Namespace) -> None:
    from dualctrl_sim.render import load_episode_arrays, render_episode

    check_output_file(args.out, "--out", ".mp4")
    episode = load_episode_arrays(args.episode)
    path = render_episode(episode, args.out, _video_options(args, args.scene))
    print(f"wrote {path}")


def _model_error(args: argparse.Namespace) -> None:
    from dualctrl_sim.model_error import mismatch_configurations, prediction_error

    if args.samples < 1:
        fail(f"--samples must be at least 1, got {args.samples}")
    if args.json is not None:
        check_output_file(args.json, "--json")
    scenario = _scenario_from_args(args, defaults={"truth": "mujoco"})
    _check_knobs_apply(args.knob, scenario)
    knobs = " ".join(args.knob) if args.knob else None
    configurations = mismatch_configurations(scenario, knobs, args.severities, args.noise)
    rows = []
    for i, (label, config) in enumerate(configurations):
        for method in ("euler", "zoh"):
            print(f"[{i + 1}/{len(configurations)}] {label} ({method})", file=sys.stderr)
            rows.append(
                prediction_error(
                    config.replace(discretisation=method),
                    label,
                    samples=args.samples,
                    seed=scenario.seed,
                    noise=args.noise,
                )
            )
    _print_errors(rows, scenario.truth, args.samples, args.noise)
    if args.json is not None:
        from dataclasses import asdict

        from dualctrl_sim.results import write_atomic

        payload = json.dumps([asdict(row) for row in rows], indent=2).encode()
        write_atomic(args.json, lambda fh: fh.write(payload))


def _print_errors(rows: list[Any], truth: str, samples: int, noise: bool) -> None:
    header = (
        f"{'configuration':<36} {'model':<6} {'dv rel med':>10} {'dv rel p95':>10} "
        f"{'|dz| med':>9} {'pos10 med':>9} {'pos10 p95':>9} {'ang10 med':>9} {'unstable':>8}"
    )
    print(
        f"linear model vs {truth} truth, {samples} sampled starts per row, process noise "
        f"{'on' if noise else 'off'}"
    )
    print(header)
    for r in rows:
        print(
            f"{r.label:<36} {r.discretisation:<6} {r.velocity_change_rel_median:>10.4f} "
            f"{r.velocity_change_rel_p95:>10.4f} {r.observation_abs_median:>9.4f} "
            f"{r.position_10_median:>9.4f} {r.position_10_p95:>9.4f} {r.angle_10_median:>9.4f} "
            f"{r.unstable:>8}"
        )
    print("dv rel: one step, |dv_model - dv_truth| / |dv_truth| over (vx, vy, omega)")
    print("|dz|: one step, the largest error of an observed channel")
    print("pos10 (m), ang10 (rad): after 10 open-loop steps")
    print("unstable: starts where the world's integration blew up (left out of the rest)")


def _bench(args: argparse.Namespace) -> None:
    from dualctrl_sim.bench import run_benchmarks, verdict

    if args.json is not None:
        check_output_file(args.json, "--json")
    results = run_benchmarks(
        quick=args.quick, say=lambda what: print(f"bench: {what} ...", file=sys.stderr, flush=True)
    )
    width = max(map(len, results))
    print(f"{'figure':<{width}}  {'value':>10}  {'target':>8}  verdict")
    judged = {key: verdict(key, value) for key, value in results.items()}
    for key, value in results.items():
        target, met = judged[key]
        print(f"{key:<{width}}  {value:10.2f}  {target:>8}  {met}".rstrip())
    if args.json:
        from dualctrl_sim.results import write_atomic

        targets = {k: {"target": t, "verdict": m} for k, (t, m) in judged.items() if t}
        payload = json.dumps(results | {"targets": targets}, indent=2).encode()
        write_atomic(args.json, lambda fh: fh.write(payload))


def _compile(args: argparse.Namespace) -> None:
    from dualctrl_sim.bench_compile import warm
    from dualctrl_sim.compile_cache import warmed_marker

    def say(what: str) -> None:
        print(f"compile: {what}", file=sys.stderr, flush=True)

    seconds, compiled = warm(args.workers, say=say)
    marker = warmed_marker()
    where = f" into {marker.parent}" if marker is not None else ""
    print(f"compiled every planner and estimator{where} in {seconds:.1f} s "
          f"({compiled} functions compiled, the rest loaded from the cache)")  # fmt: skip


def _load_mujoco() -> None:
    """Import MuJoCo now, so that a broken GL setting (it reads MUJOCO_GL on import) is one
    line, not a traceback from deep inside a command."""
    try:
        import mujoco  # noqa: F401
    except Exception as exc:
        setting = os.environ.get("MUJOCO_GL", "")
        fail(f"cannot load MuJoCo with MUJOCO_GL={setting!r}: {type(exc).__name__}: {exc}")


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``dualctrl`` console script."""
    args = build_parser().parse_args(argv)
    if args.command != "report":  # the report reads a store only
        _load_mujoco()
    interrupts.install()
    if not getattr(args, "quiet", False):
        compile_notice.install()
    try:
        commands = {
            "run": _run,
            "render": _render,
            "model-error": _model_error,
            "bench": _bench,
            "compile": _compile,
            "sweep": experiment_commands.sweep_command,
            "stress": experiment_commands.stress_command,
            "report": experiment_commands.report_command,
            "tune": tune_cli.tune_command,
            "estimators": estimators_cli.estimators_command,
            "score": score_cli.score_command,
        }
        code = commands[args.command](args)
    except ConfigError as exc:
        fail(str(exc))
    except PlannerFault as exc:
        if args.debug:
            raise
        print(f"error: {exc} (--debug shows the traceback)", file=sys.stderr)
        return EXIT_RUNTIME
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. piped into `head`: the reader has gone, nothing to report
        sys.stderr.close()
        return 0
    return code or 0


if __name__ == "__main__":
    sys.exit(main())
