"""Every scenario field is declared once (default, domain, doc), and every one rejects NaN,
infinities, wrong types and values outside its domain with one clear message."""

import json
import math
from pathlib import Path

import pytest

from dualctrl_sim.cli import build_parser, main
from dualctrl_sim.domains import Choice, Flag, Integer, PerComponent, Real, Text, Vector
from dualctrl_sim.field_reference import field_reference
from dualctrl_sim.scenario import FIELDS, SCENARIO_OPTIONS, ConfigError, Scenario, build_scenario

DOCS = Path(__file__).parents[1] / "docs"


def _bad_values(domain):
    """Values outside ``domain``: NaN and infinities, a wrong type, beyond each bound."""
    if isinstance(domain, Real):
        bad = [math.nan, -math.inf, "1.0", True]
        if not domain.allow_inf:
            bad.append(math.inf)
        if math.isfinite(domain.low):
            bad.append(domain.low if domain.low_open else domain.low - 1.0)
        if math.isfinite(domain.high):
            bad.append(domain.high if domain.high_open else domain.high + 1.0)
        return bad
    if isinstance(domain, Integer):
        bad = [domain.low - 1, 1.5, math.nan, "3", True]
        if domain.high < 2**63 - 1:
            bad.append(domain.high + 1)
        return bad
    if isinstance(domain, Choice):
        return ["no-such-choice", 1, math.nan]
    if isinstance(domain, Flag):
        return [1, "true", math.nan]
    if isinstance(domain, Text):
        return [1, math.nan, "a\x00b"]
    if isinstance(domain, Vector):
        return [
            [1.0] * (domain.length - 1),
            [math.nan] * domain.length,
            [math.inf] * domain.length,
            "1",
        ]
    if isinstance(domain, PerComponent):  # a bad number, or a list with one bad entry
        bad = _bad_values(domain.element)
        good = next(v for v in (1.0, 0.5, 0.0) if v >= domain.element.low)
        lists = [[good] * (domain.length - 1) + [v] for v in bad if not isinstance(v, str)]
        return bad + lists + [[good] * (domain.length + 1), "1"]
    raise AssertionError(f"a domain without bad values: {domain!r}")


CASES = [(name, value) for name, f in FIELDS.items() for value in _bad_values(f.metadata["domain"])]


@pytest.mark.parametrize(("name", "value"), CASES, ids=[f"{n}={v!r}" for n, v in CASES])
def test_every_field_rejects_values_outside_its_domain(name, value):
    with pytest.raises(ConfigError) as caught:
        build_scenario({name: value})
    message = str(caught.value)
    assert message.startswith(f"{name}"), message
    assert "\n" not in message


def test_every_field_is_declared_with_a_domain_and_a_doc_and_its_default_inside():
    Scenario()  # every default passes its own domain
    for name, f in FIELDS.items():
        assert f.metadata["doc"] and "\n" not in f.metadata["doc"], name
        assert f.metadata["domain"].describe(), name


def test_the_sigma_point_weights_are_defined_wherever_kappa_is_accepted():
    near = build_scenario({"ukf_kappa": -10.999, "ukf_alpha": 1e-3})
    wm, wc, scale = near.make_ukf().settings.weights(11)
    assert math.isfinite(scale) and scale > 0 and all(map(math.isfinite, (*wm, *wc)))
    with pytest.raises(ConfigError, match="ukf_kappa: must be a number above -11"):
        build_scenario({"ukf_kappa": -11})


def test_the_field_reference_is_the_declarations():
    assert (DOCS / "fields.md").read_text() == field_reference(), (
        "docs/fields.md is stale: run scripts/field_reference.py"
    )


def test_every_command_line_option_of_a_field_is_in_the_help():
    text = build_parser()._subparsers._group_actions[0].choices["run"].format_help()
    for option, name in SCENARIO_OPTIONS.items():
        assert name in FIELDS
        assert f"--{option.replace('_', '-')}" in text


def test_set_reaches_any_field_and_bad_sets_are_one_line(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["run", "--steps", "2", "--out", str(out), "--quiet"]
    assert main([*args, "--set", "u_max=2.5", "--set", "initial_draw=estimate"]) == 0
    scenario = json.loads((out / "summary.json").read_text())["scenario"]
    assert (scenario["u_max"], scenario["initial_draw"]) == (2.5, "estimate")
    assert main([*args, "--set", "u_max=[5, 5, 0]"]) == 0  # one bound each: push only
    assert json.loads((out / "summary.json").read_text())["scenario"]["u_max"] == [5, 5, 0]
    for bad, message in [
        ("u_max", "--set: expected FIELD=VALUE"),
        ("u_max=nan", "u_max: must be in [0, 1000000], got nan"),
        ("u_max=[5, 5]", "u_max: expected a number or a list of 3 numbers (Fx, Fy, T)"),
        ("u_max=[5, 5, nan]", "u_max[T]: must be in [0, 1000000], got nan"),
        ("u_max=[0, 0, 0]", "u_max: at least one input's bound must be positive"),
        ("dt=1e6", "dt: must be in (0, 1], got 1000000.0"),
        ("no_field=1", "unknown setting 'no_field'"),
    ]:
        with pytest.raises(SystemExit) as exit_info:
            main([*args, "--set", bad])
        assert exit_info.value.code == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err


def test_summary_json_is_strict_json_even_with_infinite_settings(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "--steps", "2", "--out", str(out), "--quiet"]) == 0
    text = (out / "summary.json").read_text()

    def refuse(token):
        raise AssertionError(f"non-standard JSON token {token}")

    summary = json.loads(text, parse_constant=refuse)
    assert summary["scenario"]["tree_time_budget_ms"] == "inf"


def test_version_and_a_description_that_ends_its_sentence(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.startswith("dualctrl 0.")
    description = build_parser().description
    assert description.endswith(".") and "``" not in description
