"""How far the planners' model is from a world: the linear model's one-step and 10-step
open-loop prediction errors against a truth, from the same hyperstates under the same inputs.

The model's prediction is the linear truth (the paper's model stepped with the scenario's
discretisation, noise-free) started from the same hyperstate. By default the truth runs
without process noise and drift, so what remains in the state is the mismatch of the
physics, and in the observation that plus the sensor knobs; ``noise=True`` keeps the
scenario's process noise and drift (then ``drift_multiplier`` shows, along with the noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dualctrl_sim.model import N_PARAM, N_STATE, OM, PX, PY, TH, VX, VY
from dualctrl_sim.scenario import Scenario
from dualctrl_sim.truth import make_truth
from dualctrl_sim.truth.base import Truth
from dualctrl_sim.truth.knobs import KNOBS
from dualctrl_sim.truth.mujoco import UnstableSimulation

VELOCITIES = [VX, VY, OM]
OPEN_LOOP_STEPS = 10


@dataclass(frozen=True)
class PredictionError:
    """Error statistics of the model against a truth over sampled starts (medians and 95th
    percentiles over the samples)."""

    label: str
    discretisation: str
    velocity_change_rel_median: float  # one step: |dv_model - dv_truth| / |dv_truth|
    velocity_change_rel_p95: float
    observation_abs_median: float  # one step: max over channels of |z_model - z_truth|
    position_10_median: float  # 10 steps open loop: |p_model - p_truth| (m)
    position_10_p95: float
    angle_10_median: float  # 10 steps open loop: |theta_model - theta_truth| (rad)
    unstable: int  # starts where the truth's integration blew up (left out of the above)


def mismatch_configurations(
    scenario: Scenario, knobs: str | None, severities: bool, noise: bool
) -> list[tuple[str, Scenario]]:
    """The labelled worlds to measure: ``scenario`` with every knob off ("matched"), then
    ``scenario`` itself if it has knobs (labelled ``knobs``), then with ``severities`` each
    knob alone at its mild, moderate and severe values (a grip with the moderate pusher it
    needs; ``drift_multiplier`` only with ``noise``, as it scales the process noise)."""
    defaults = Scenario().to_dict()
    matched = scenario.replace(**{knob.field: defaults[knob.field] for knob in KNOBS.values()})
    out = [("matched", matched)]
    if knobs:
        out.append((knobs, scenario))
    if not severities:
        return out
    for name, knob in KNOBS.items():
        if name == "drift_multiplier" and not noise:
            continue
        for value in knob.severity:
            changes = {knob.field: int(value) if knob.field == "mujoco_substeps" else value}
            label = f"{name}={value:g}"
            if name == "grip_timeconst":
                changes["mujoco_pusher_mass"] = KNOBS["pusher_mass"].severity[1]
                label += f" pusher_mass={changes['mujoco_pusher_mass']:g}"
            out.append((label, matched.replace(**changes)))
    return out


def sample_starts(
    scenario: Scenario, samples: int, horizon: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Hyperstates (position in [-2, 2]^2, any angle, velocities ~ N(0, 1), parameters from
    the scenario's prior) and input sequences uniform in the input box."""
    starts = np.empty((samples, N_STATE + N_PARAM))
    for i in range(samples):
        starts[i] = scenario.draw_initial_hyperstate(rng)
    starts[:, [PX, PY]] = rng.uniform(-2.0, 2.0, (samples, 2))
    starts[:, TH] = rng.uniform(-math.pi, math.pi, samples)
    starts[:, VELOCITIES] = rng.standard_normal((samples, 3))
    inputs = rng.uniform(-scenario.u_bound, scenario.u_bound, (samples, horizon, 3))
    return starts, inputs


def prediction_error(
    scenario: Scenario,
    label: str,
    samples: int = 200,
    seed: int = 0,
    noise: bool = False,
) -> PredictionError:
    """The linear model's prediction errors against ``scenario.truth`` (process noise off
    unless ``noise``); ``label`` names the configuration in reports."""
    if not noise:
        scenario = scenario.replace(process_noise=0.0)
    model = make_truth(scenario.replace(truth="linear", process_noise=0.0, meas_noise=0.0))
    truth = make_truth(scenario)
    starts, inputs = sample_starts(scenario, samples, OPEN_LOOP_STEPS, np.random.default_rng(seed))
    dv_rel, z_err, pos_err, ang_err = [], [], [], []
    unstable = 0
    for k, (start, sequence) in enumerate(zip(starts, inputs, strict=True)):
        model.reset(np.random.default_rng([seed, k, 0]), start)
        truth.reset(np.random.default_rng([seed, k, 1]), start)
        try:
            errors = _errors_from(start, sequence, model, truth)
        except UnstableSimulation:
            unstable += 1
            continue
        for values, error in zip((dv_rel, z_err, pos_err, ang_err), errors, strict=True):
            values.append(error)
    if not dv_rel:
        raise UnstableSimulation(f"{label}: the simulation went unstable from every start")
    return PredictionError(
        label=label,
        discretisation=scenario.discretisation,
        velocity_change_rel_median=float(np.median(dv_rel)),
        velocity_change_rel_p95=float(np.percentile(dv_rel, 95)),
        observation_abs_median=float(np.median(z_err)),
        position_10_median=float(np.median(pos_err)),
        position_10_p95=float(np.percentile(pos_err, 95)),
        angle_10_median=float(np.median(ang_err)),
        unstable=unstable,
    )


def _errors_from(
    start: np.ndarray, sequence: np.ndarray, model: Truth, truth: Truth
) -> tuple[float, float, float, float]:
    """One start's errors: relative velocity change and largest observation error after the
    first step, position and angle errors after the whole open-loop sequence."""
    for step, u in enumerate(sequence):
        z_model, z_truth = model.step(u), truth.step(u)
        if step == 0:
            change_model = model.state()[VELOCITIES] - start[VELOCITIES]
            change_truth = truth.state()[VELOCITIES] - start[VELOCITIES]
            scale = max(float(np.linalg.norm(change_truth)), 1e-12)
            dv_rel = float(np.linalg.norm(change_model - change_truth)) / scale
            z_err = float(np.max(np.abs(z_model - z_truth)))
    end_model, end_truth = model.state(), truth.state()
    position = float(np.hypot(*(end_model[[PX, PY]] - end_truth[[PX, PY]])))
    return dv_rel, z_err, position, abs(float(end_model[TH] - end_truth[TH]))
