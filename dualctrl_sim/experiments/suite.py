"""The standard suite of ``dualctrl score`` (``configs/suite.toml``): a versioned sweep of
fixed conditions on shared worlds, the baseline planners whose episodes are committed, and
the fingerprint of each condition, which tells whether those episodes still are what
today's code would run.

A suite file is a sweep spec whose ``[sweep]`` table is a ``[suite]`` table: ``version``,
``name``, ``seed``, ``trials``, ``baselines`` (the planners) and ``baseline_table`` (the
folder of the committed baselines, relative to the file); ``[scenario]``, ``[variants]``
and ``[[conditions]]`` as in any spec.

A condition's fingerprint hashes every resolved scenario field of its first trial (not only
those that differ from the defaults, so that a changed default is seen) and the first
draws of that trial's world, to ten significant digits: the initial hyperstate, the
filter's initial belief and the world's state and observation after one step at zero
input. A change to the model, the worlds, the seeding or a default changes it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dualctrl_sim.experiments.report.margin import BASELINE, ORACLE
from dualctrl_sim.experiments.spec import (
    SweepSpec,
    load_spec_file,
    parse_sweep,
    read_integer,
    read_string,
)
from dualctrl_sim.model import N_INPUT
from dualctrl_sim.results import strict_json
from dualctrl_sim.scenario import ConfigError, Scenario

OUTSIDE_PREFIXES = ("sb3:",)
DRAW_DIGITS = 10  # significant digits of the first draws that a fingerprint hashes
SUITE_KEYS = {"version", "name", "description", "seed", "trials", "baselines", "baseline_table"}
# The repository's suite, for a checkout or an editable install (a wheel ships no configs/).
DEFAULT_SUITE = Path(__file__).resolve().parents[2] / "configs" / "suite.toml"


@dataclass(frozen=True)
class Suite:
    """A validated suite: its version, the sweep of its baselines (every condition, every
    baseline planner) and the folder of its committed baselines."""

    version: int
    spec: SweepSpec
    baseline_dir: Path

    def for_planner(self, planner: str, trials: int | None = None) -> SweepSpec:
        """The suite's sweep for ``planner`` alone (a variant of the suite's by its name),
        on its first ``trials`` trials (all by default): the same worlds, trial by trial,
        as the baselines'."""
        variants = tuple(v for v in self.spec.variants if v.name == planner)
        return dataclasses.replace(
            self.spec, planners=(planner,), variants=variants, trials=trials or self.spec.trials
        )


def load_suite(path: str | Path) -> Suite:
    """Read and validate a suite file; every error is one ConfigError line naming it."""
    return load_spec_file(path, "suite", _parse)


def _parse(data: dict[str, Any], path: Path) -> Suite:
    if "sweep" in data:
        raise ConfigError("a suite has a [suite] table, not [sweep]")
    suite = data.get("suite")
    if not isinstance(suite, dict):
        raise ConfigError("[suite]: missing (version, name, seed, trials, baselines, ...)")
    extra = sorted(set(suite) - SUITE_KEYS)
    if extra:
        raise ConfigError(f"[suite]: unknown key {extra[0]!r} (known: {sorted(SUITE_KEYS)})")
    version = read_integer(suite, "version", minimum=1, section="suite")
    table = read_string(suite, "baseline_table", required=True, section="suite")
    baselines = suite.get("baselines")
    if not isinstance(baselines, list) or not all(isinstance(b, str) for b in baselines):
        raise ConfigError(f"[suite] baselines: expected a list of planners, got {baselines!r}")
    if not {ORACLE, BASELINE} <= set(baselines):
        raise ConfigError(f"[suite] baselines: must hold {ORACLE!r} and {BASELINE!r}")
    # Outside policies (a trained model) are loaded only where they run (a rebuild), so that
    # scoring a planner needs none of their libraries.
    inside = [b for b in baselines if not b.startswith(OUTSIDE_PREFIXES)]
    sweep = {k: suite[k] for k in ("name", "description", "seed", "trials") if k in suite}
    sweep |= {"planners": inside, "shared_worlds": True}
    rest = {k: v for k, v in data.items() if k != "suite"}
    spec = parse_sweep({"sweep": sweep, **rest}, path)
    spec = dataclasses.replace(spec, planners=tuple(baselines))
    return Suite(version, spec, (path.parent / table).resolve())


def trial_scenario(spec: SweepSpec, condition: int, trial: int) -> Scenario:
    """The scenario of one (condition, trial) of ``spec``, its seed included."""
    c = spec.conditions[condition]
    return c.scenario.replace(seed=spec.trial_seed(c, trial))


def fingerprints(spec: SweepSpec) -> dict[str, dict[str, Any]]:
    """Per condition: its ``fingerprint`` (a short hash), the resolved scenario ``fields`` of
    its first trial and the hash of its first ``draws``."""
    out = {}
    for i, condition in enumerate(spec.conditions):
        scenario = trial_scenario(spec, i, 0)
        fields = strict_json(scenario.to_dict())
        draws = first_draws(scenario)
        text = json.dumps({"fields": fields, "draws": draws}, sort_keys=True)
        digest = hashlib.sha256(text.encode()).hexdigest()[:16]
        out[condition.name] = {"fingerprint": digest, "fields": fields, "draws": draws}
    return out


def first_draws(scenario: Scenario) -> str:
    """A hash of the first draws of episode 0's world: the initial hyperstate, the initial
    belief, and the true hyperstate and observation after one step at zero input."""
    from dualctrl_sim.episode import episode_streams
    from dualctrl_sim.truth import make_truth

    rngs = episode_streams(scenario.seed, 0)
    initial = scenario.draw_initial_hyperstate(rngs["initial"])
    belief = scenario.initial_belief(initial, rngs["initial"])
    world = make_truth(scenario)
    world.reset(rngs["truth"], initial)
    observation = world.step(np.zeros(N_INPUT))
    values = np.concatenate(
        [np.ravel(a) for a in (initial, belief.mean, belief.cov, world.state(), observation)]
    )
    # Ten significant digits: a changed model or world moves these far more, while another
    # processor's last bits (an FMA, MuJoCo's build) must not make the baselines unusable.
    text = ",".join(f"{v:.{DRAW_DIGITS}g}" for v in values.tolist())
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def differences(committed: dict[str, dict[str, Any]], today: dict[str, dict[str, Any]]) -> str:
    """In words, what differs between two suites' fingerprints (empty if nothing does)."""
    if set(committed) != set(today):
        return f"the conditions differ (committed: {sorted(committed)}; today: {sorted(today)})"
    defaults = strict_json(Scenario().to_dict())
    for name, now in today.items():
        then = committed[name]
        if then["fingerprint"] == now["fingerprint"]:
            continue
        # A field added since, at its default, is the old behaviour by construction (a new
        # setting's default is what the code did before it): it changes no episode.
        added = {
            k for k in now["fields"].keys() - then["fields"].keys()
            if now["fields"][k] == defaults.get(k)
        }  # fmt: skip
        changed = sorted(
            k for k in then["fields"].keys() | now["fields"].keys()
            if k not in added and then["fields"].get(k) != now["fields"].get(k)
        )  # fmt: skip
        if changed:
            first = changed[0]
            was, now_value = then["fields"].get(first), now["fields"].get(first)
            more = f" and {len(changed) - 1} more field(s)" if len(changed) > 1 else ""
            return f"condition {name!r}: {first} was {was!r}, is {now_value!r}{more}"
        if then["draws"] != now["draws"]:
            return (
                f"condition {name!r}: every field is the same, but the world's first draws "
                "differ (the model, a world or the seeding changed)"
            )
    return ""
