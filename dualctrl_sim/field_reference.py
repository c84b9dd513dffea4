"""The field reference: every scenario field with its default, its domain and its meaning,
as Markdown (``docs/fields.md``, written by ``scripts/field_reference.py`` and held equal to
the declarations by a test)."""

from __future__ import annotations

import math

from dualctrl_sim.scenario import FIELDS, OPTION_GROUPS

HEADER = """# Scenario fields

Every setting of an episode, as declared in `dualctrl_sim/scenario.py` (this page is
generated from those declarations by `scripts/field_reference.py`; a test keeps it equal to
them). Set any field in a TOML file (`dualctrl run --config FILE`, a sweep spec's
`[scenario]`, `[grid]` or `[[conditions]]`) or with `dualctrl run --set FIELD=VALUE`; the
fields with an option in the last column have a command-line option of their own. Noise
levels are variances per step. `reward_preset = "code" | "paper"` sets the three reward
weights at once.

Where several sources set the same field, the later wins: the field's default, then the
`--config` file, then `--knob`, then `--set`, then `--reward-preset`, then the field's own
option. Every source is checked on its own, so a bad value is an error even where a later
source overrides it. The noises, the priors and the initial state have physical upper
limits (a variance of 100 per step, a noise multiplier of 100, an initial state or prior
mean of 100): a larger value cannot mean anything for a box on a floor a few metres wide.
An episode whose truth or belief still stops being finite ends there with the status
`runaway at step k` (`dualctrl run` exits with code 3; a sweep stores it as `runaway`).

| field | default | domain | meaning | option |
|---|---|---|---|---|
"""


def _default(value: object) -> str:
    if isinstance(value, bool):
        return "`true`" if value else "`false`"
    if isinstance(value, float):
        return "`inf`" if math.isinf(value) else f"`{value:.6g}`"
    if isinstance(value, str):
        return f'`"{value}"`'
    if isinstance(value, tuple):
        return "`[" + ", ".join(f"{v:g}" for v in value) + "]`"
    return f"`{value}`"


def field_reference() -> str:
    """The Markdown page of every field, in declaration order."""
    rows = []
    for name, f in FIELDS.items():
        meta = f.metadata
        option = meta["option"]
        where = f"`--{option.replace('_', '-')}`" if option else ""
        if option and meta["group"] in ("tree", "bounding"):
            where += f" ({OPTION_GROUPS[meta['group']].split(' (')[0]})"
        doc = meta["doc"].replace("|", "\\|")
        rows.append(
            f"| `{name}` | {_default(f.default)} | {meta['domain'].describe()} | {doc} | {where} |"
        )
    return HEADER + "\n".join(rows) + "\n"
