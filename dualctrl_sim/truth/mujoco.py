"""MuJoCo as the world: the pusher-and-box scene, integrated in RK4 substeps, with the
parameters randomised and drifting exactly as in the linear truth.

In matched mode (every knob off) the scene is the paper's continuous-time physics: the force
acts at the contact point along the world axes (a site actuator with a world reference
site), the viscous friction is the damping of the two slide joints, and the torque input
acts on the hinge. The 9-d observation comes from the scene's sensors, read after the step
with the input still applied, as the model's ``h(xi', u)`` (or, when the scenario measures
before the step, read with the input applied to the state it acts on: ``h(xi, u)``).
"""

from __future__ import annotations

import contextlib
import math
import warnings
from collections.abc import Iterator

import mujoco
import numpy as np

from dualctrl_sim.model import MU, N_HYPER, OM, PX, PY, RBX, RBY, TH, VX, VY, J, M
from dualctrl_sim.noise import HyperstateNoise, ParameterSchedule
from dualctrl_sim.scenario import ConfigError, Scenario
from dualctrl_sim.scene import (
    BOX_BODY,
    BOX_JOINTS,
    CONTACT_SITE,
    PUSHER_GEOM,
    compile_spec,
    load_spec,
    scene_path,
)
from dualctrl_sim.truth.mismatch import (
    GRIP_EQUALITY,
    PUSHER_BODY,
    apply_structural_knobs,
)

# The warnings by which MuJoCo says the simulation blew up (it then resets it silently).
_UNSTABLE = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQPOS,
)


@contextlib.contextmanager
def _mujoco_warnings() -> Iterator[list[str]]:
    """Collect MuJoCo's warnings instead of letting it append them to MUJOCO_LOG.TXT in the
    working folder (the truth reports them itself)."""
    messages: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(messages.append)
    try:
        yield messages
    finally:
        mujoco.set_mju_user_warning(previous)


class UnstableSimulation(ConfigError):
    """The integration blew up (too few substeps for the parameters, or a knob's stiffness):
    MuJoCo would reset the state and carry on, so the episode stops here instead."""


# Observation index -> (sensor name, component), in the model's OBS_NAMES order.
_OBSERVED = {
    0: ("contact_pos", 0),
    1: ("contact_pos", 1),
    2: ("angle", 0),
    3: ("contact_vel", 0),
    4: ("contact_vel", 1),
    5: ("angular_velocity", 0),
    6: ("contact_acc", 0),
    7: ("contact_acc", 1),
    8: ("angular_acc", 2),
    9: ("com_acc", 0),  # the centre of mass's (the authors' alpha_f, 11, is not physical)
    10: ("com_acc", 1),
    12: ("com_pos", 0),
    13: ("com_pos", 1),
    14: ("com_vel", 0),
    15: ("com_vel", 1),
}


def build_model(scenario: Scenario) -> mujoco.MjModel:
    """The scenario's scene with its structural knobs applied and its substep length set."""
    spec = load_spec(scenario.mujoco_scene)
    apply_structural_knobs(spec, scenario)
    model = compile_spec(spec, str(scene_path(scenario.mujoco_scene)))
    model.opt.timestep = scenario.dt / scenario.mujoco_substeps
    _check_box_frame(model)
    return model


def _check_box_frame(model: mujoco.MjModel) -> None:
    """The hyperstate maps onto the joints only if the box starts at the origin, unrotated,
    with its centre of mass at its frame and the joints along the world axes."""
    box = model.body(BOX_BODY)
    axes = np.array([model.joint(name).axis for name in BOX_JOINTS])
    if (
        np.any(box.pos[:2] != 0)
        or np.any(box.quat != [1, 0, 0, 0])
        or np.any(box.ipos != 0)
        or np.any(box.iquat != [1, 0, 0, 0])
        or not np.array_equal(axes, np.eye(3))
    ):
        raise ConfigError(
            f"the scene's body {BOX_BODY!r} must start at x = y = 0, unrotated, with its "
            "inertial frame at its body frame and joints box_x, box_y, box_yaw along x, y, z"
        )


class MujocoTruth:
    """The box push simulated by MuJoCo behind the ``Truth`` interface."""

    def __init__(self, scenario: Scenario) -> None:
        self.model = build_model(scenario)
        self.data = mujoco.MjData(self.model)
        self._substeps = scenario.mujoco_substeps
        self._noise = HyperstateNoise.of_truth(scenario)
        self._schedule = ParameterSchedule.of_truth(scenario)
        self._meas_std = math.sqrt(scenario.meas_noise)
        self._bias = scenario.mujoco_sensor_bias
        self._push_only = scenario.mujoco_push_only
        self._before = scenario.measurement_timing == "before"
        self._rng = np.random.default_rng(0)
        self._sensor_rng = self._rng
        self._steps = 0
        model = self.model
        self._box = model.body(BOX_BODY).id
        self._qpos = np.array([model.joint(n).qposadr[0] for n in BOX_JOINTS])
        self._qvel = np.array([model.joint(n).dofadr[0] for n in BOX_JOINTS])
        self._site = model.site(CONTACT_SITE).id
        self._pusher_geom = model.geom(PUSHER_GEOM).id
        self._observed = np.array(
            [model.sensor(_OBSERVED[k][0]).adr[0] + _OBSERVED[k][1] for k in scenario.channels]
        )
        self._grip = self._pusher_joints = None  # the rigid grip's constraint; the pusher's dofs
        if scenario.mujoco_pusher_mass > 0:
            if scenario.mujoco_grip_timeconst == 0:
                self._grip = model.equality(GRIP_EQUALITY).id
                model.eq_solref[self._grip] = [2 * model.opt.timestep, 1.0]  # the stiffest
            pusher = model.body(PUSHER_BODY)
            first = model.jnt_qposadr[pusher.jntadr[0]]
            self._pusher_joints = (first, model.jnt_dofadr[pusher.jntadr[0]])

    # -- the Truth interface ---------------------------------------------------------------

    def reset(self, rng: np.random.Generator, initial: np.ndarray) -> None:
        """Start from the true hyperstate ``initial`` at rest in the scene (lagged inputs at
        zero); ``rng`` drives the drift, and a child of it (spawned, so the drift's draws stay
        the same whether the sensors are noisy or not) the sensor noise."""
        self._rng = rng
        self._sensor_rng = rng.spawn(1)[0]
        self._steps = 0
        mujoco.mj_resetData(self.model, self.data)
        self._write(np.asarray(initial, dtype=float))
        if self._pusher_joints is not None:
            self._place_pusher()
        mujoco.mj_forward(self.model, self.data)

    def step(self, u: np.ndarray) -> np.ndarray:
        """Apply ``u`` for one control period; the sensors' view of the new state (of the
        state it acted on, when measured before the step)."""
        self.data.ctrl[:] = self._transmitted(np.asarray(u, dtype=float))
        self._steps += 1
        if self._before:
            mujoco.mj_forward(self.model, self.data)
            z = self.data.sensordata[self._observed] + self._bias
        with _mujoco_warnings() as messages:
            mujoco.mj_step(self.model, self.data, nstep=self._substeps)
        self._check_stable(messages)
        self._write(self._schedule.apply(self._noise.perturb(self.state(), self._rng), self._steps))
        mujoco.mj_forward(self.model, self.data)
        if not self._before:
            z = self.data.sensordata[self._observed] + self._bias
        if self._meas_std > 0.0:
            z += self._meas_std * self._sensor_rng.standard_normal(z.size)
        return z

    def state(self) -> np.ndarray:
        """The box's true hyperstate read from the simulation (its own parameters: a
        separate pusher's mass is not part of it)."""
        model, data = self.model, self.data
        xi = np.empty(N_HYPER)
        xi[[PX, PY, TH]] = data.qpos[self._qpos]
        xi[[VX, VY, OM]] = data.qvel[self._qvel]
        xi[M] = model.body_mass[self._box]
        xi[MU] = model.dof_damping[self._qvel[0]]
        xi[J] = model.body_inertia[self._box, 2]
        xi[[RBX, RBY]] = model.site_pos[self._site, :2]
        return xi

    # -- helpers ---------------------------------------------------------------------------

    def _check_stable(self, messages: list[str]) -> None:
        """Raise UnstableSimulation if MuJoCo flagged a bad state during the last step; pass
        its other warnings on as Python warnings."""
        if any(self.data.warning[w].number for w in _UNSTABLE):
            raise UnstableSimulation(
                f"the MuJoCo simulation went unstable in control step {self._steps} "
                f"({self._substeps} substeps of {self.model.opt.timestep * 1e3:.3g} ms); "
                "raise mujoco_substeps or soften the knobs"
            )
        for message in messages:
            warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=3)

    def _write(self, xi: np.ndarray) -> None:
        """Set the parameters (then MuJoCo's derived constants) and the state."""
        model, data = self.model, self.data
        model.body_mass[self._box] = xi[M]
        model.body_inertia[self._box, 2] = xi[J]
        model.dof_damping[self._qvel[:2]] = xi[MU]
        model.site_pos[self._site, :2] = xi[[RBX, RBY]]
        if self._pusher_joints is None:
            model.geom_pos[self._pusher_geom, :2] = xi[[RBX, RBY]]
        qpos, qvel = data.qpos.copy(), data.qvel.copy()
        # mj_setConst resets qpos to qpos0 and recomputes the grip's anchors: the state and
        # the anchors (the pusher's origin, the box's contact point) go in after it.
        mujoco.mj_setConst(model, data)
        if self._grip is not None:
            model.eq_data[self._grip, :6] = [0.0, 0.0, 0.0, xi[RBX], xi[RBY], 0.0]
        qpos[self._qpos] = xi[[PX, PY, TH]]
        qvel[self._qvel] = xi[[VX, VY, OM]]
        data.qpos[:] = qpos
        data.qvel[:] = qvel

    def _place_pusher(self) -> None:
        """Put a separate pusher at the box's contact point, moving with it."""
        mujoco.mj_forward(self.model, self.data)
        point = self.data.site_xpos[self._site]
        velocity = np.empty(6)
        mujoco.mj_objectVelocity(
            self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, self._site, velocity, 0
        )
        qpos, dof = self._pusher_joints
        self.data.qpos[qpos : qpos + 2] = point[:2]
        self.data.qvel[dof : dof + 2] = velocity[3:5]

    def _transmitted(self, u: np.ndarray) -> np.ndarray:
        """The input the contact passes on: with ``push_only``, that share of the force's
        pulling component (along the offset, away from the centre of mass) is lost."""
        if self._push_only == 0.0:
            return u
        theta = self.data.qpos[self._qpos[2]]
        rb = self.model.site_pos[self._site, :2]
        c, s = math.cos(theta), math.sin(theta)
        r = np.array([c * rb[0] - s * rb[1], s * rb[0] + c * rb[1]])
        norm = math.hypot(r[0], r[1])
        if norm == 0.0:
            return u
        direction = r / norm
        pull = max(float(direction @ u[:2]), 0.0)
        out = u.copy()
        out[:2] -= self._push_only * pull * direction
        return out
