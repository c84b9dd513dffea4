"""The model-mismatch knobs of the worlds: the scenario field each one sets and its severity
scale, named for the command line (``--knob NAME=VALUE``) and the documentation's table.

Every knob is off by default, which leaves the MuJoCo world the paper's continuous-time
physics ("matched mode"). ``truth/mismatch.py`` makes the scene edits the structural ones
need; the others act while the world steps.
"""

from __future__ import annotations

from dataclasses import dataclass

from dualctrl_sim.scenario import ConfigError


@dataclass(frozen=True)
class Knob:
    """One mismatch knob: the scenario field it sets, and what its values mean."""

    field: str
    unit: str
    severity: tuple[float, float, float]  # mild, moderate, severe
    what: str


KNOBS: dict[str, Knob] = {
    "coulomb_friction": Knob(
        "mujoco_coulomb_friction",
        "coefficient",
        (0.05, 0.2, 0.5),
        "dry floor friction (the box rests on the floor under gravity); the model has only "
        "viscous friction",
    ),
    "pusher_mass": Knob(
        "mujoco_pusher_mass",
        "kg",
        (0.05, 0.2, 0.5),
        "the pusher becomes a body of this mass that the inputs drive and that drags the box "
        "by its grip; the model's input acts on the box directly",
    ),
    "grip_timeconst": Knob(
        "mujoco_grip_timeconst",
        "s",
        (0.02, 0.05, 0.1),
        "the grip between pusher and box becomes a damped spring of this time constant "
        "(needs pusher_mass > 0); the model's grip is rigid",
    ),
    "push_only": Knob(
        "mujoco_push_only",
        "share",
        (0.25, 0.5, 1.0),
        "share of the pulling force (along the offset, away from the centre of mass) that "
        "the contact cannot transmit; 1: the pusher can push but not pull",
    ),
    "actuator_lag": Knob(
        "mujoco_actuator_lag",
        "s",
        (0.02, 0.05, 0.1),
        "first-order lag of this time constant between the commanded and the applied input",
    ),
    "sensor_noise": Knob(
        "meas_noise",
        "variance",
        (1e-6, 1e-4, 1e-2),
        "white noise on every measured channel (either truth)",
    ),
    "sensor_bias": Knob(
        "mujoco_sensor_bias",
        "channel units",
        (0.001, 0.01, 0.1),
        "a constant offset on every measured channel",
    ),
    "drift_multiplier": Knob(
        "truth_drift_multiplier",
        "x variance",
        (2.0, 5.0, 10.0),
        "the parameters drift with this many times the variance the filter assumes (either truth)",
    ),
    "substeps": Knob(
        "mujoco_substeps",
        "RK4 substeps",
        (10.0, 4.0, 1.0),
        "integrator substeps per 0.1 s control period (default 20); fewer integrate the "
        "physics more coarsely",
    ),
}


def parse_knobs(items: list[str]) -> dict[str, float | int]:
    """Scenario fields from ``NAME=VALUE`` strings (one clear error for a bad one)."""
    values: dict[str, float | int] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip().replace("-", "_")
        if not sep or name not in KNOBS:
            raise ConfigError(
                f"--knob: expected NAME=VALUE with NAME one of {', '.join(KNOBS)}, got {item!r}"
            )
        try:
            number = float(text)
        except ValueError:
            raise ConfigError(f"--knob {name}: expected a number, got {text!r}") from None
        field = KNOBS[name].field
        if field == "mujoco_substeps":
            if not number.is_integer():
                raise ConfigError(f"--knob substeps: expected an integer, got {text!r}")
            values[field] = int(number)
        else:
            values[field] = number
    return values
