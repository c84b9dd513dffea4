"""The paper's own model as the world: its dynamics stepped by the scenario's discretisation
(Euler or zero-order hold), with process noise on all 11 hyperstate components, truncated
parameters and the scenario's scheduled change of them."""

from __future__ import annotations

import numpy as np

from dualctrl_sim.model import discretisation_flag, h_compiled, step_compiled
from dualctrl_sim.noise import HyperstateNoise, ParameterSchedule
from dualctrl_sim.scenario import Scenario


class LinearTruth:
    """``xi' = f(xi, u) + w`` (parameters truncated), observed through the measured
    channels of ``h(xi', u)``, or of ``h(xi, u)`` when the scenario measures before the
    step."""

    def __init__(self, scenario: Scenario) -> None:
        self._dt = scenario.dt
        self._discretisation = discretisation_flag(scenario.discretisation)
        self._noise = HyperstateNoise.of_truth(scenario)
        self._schedule = ParameterSchedule.of_truth(scenario)
        self._steps = 0
        self._meas_std = np.sqrt(scenario.meas_noise)
        self._channels = np.array(scenario.channels)
        self._before = scenario.measurement_timing == "before"
        self._xi = np.zeros(11)
        self._rng = np.random.default_rng(0)
        self._sensor_rng = self._rng

    def reset(self, rng: np.random.Generator, initial: np.ndarray) -> None:
        """Start from ``initial``; ``rng`` drives the process noise, and a child of it
        (spawned, so the drift's draws stay the same) the sensor noise."""
        self._rng = rng
        self._sensor_rng = rng.spawn(1)[0]
        self._xi = np.array(initial, dtype=float)
        self._steps = 0

    def step(self, u: np.ndarray) -> np.ndarray:
        """One control period; the measured channels of ``h(xi', u)``, the new state's
        observation (of ``h(xi, u)``, the state the input acted on, when measured before)."""
        u = np.asarray(u, dtype=float)
        if self._before:
            z = h_compiled(self._xi, u)[self._channels]
        stepped = step_compiled(self._xi, u, self._dt, self._discretisation)
        self._steps += 1
        self._xi = self._schedule.apply(self._noise.perturb(stepped, self._rng), self._steps)
        if not self._before:
            z = h_compiled(self._xi, u)[self._channels]
        if self._meas_std > 0.0:
            z += self._meas_std * self._sensor_rng.standard_normal(z.size)
        return z

    def state(self) -> np.ndarray:
        """The true hyperstate (a copy)."""
        return self._xi.copy()
