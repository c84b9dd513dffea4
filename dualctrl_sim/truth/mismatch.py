"""The scene edits of the structural mismatch knobs (``truth/knobs.py`` lists every knob):
floor contact with dry friction, a pusher body with a compliant grip, actuator lag."""

from __future__ import annotations

import mujoco

from dualctrl_sim.scenario import Scenario
from dualctrl_sim.scene import ACTUATORS, BOX_BODY, CONTACT_SITE, PUSHER_GEOM

PUSHER_BODY = "pusher"
GRIP_SITE = "grip"
GRIP_EQUALITY = "grip"
GRIP_SPRING = "grip_spring"
LIFT_JOINT = "box_z"


def apply_structural_knobs(spec: mujoco.MjSpec, scenario: Scenario) -> None:
    """Edit the scene for the knobs that change its structure (floor contact, a pusher body,
    a compliant grip, actuator lag); the others act at run time."""
    if scenario.mujoco_coulomb_friction > 0:
        _rest_on_floor(spec, scenario.mujoco_coulomb_friction)
    if scenario.mujoco_pusher_mass > 0:
        _separate_pusher(spec, scenario.mujoco_pusher_mass, scenario.mujoco_grip_timeconst)
    if scenario.mujoco_actuator_lag > 0:
        for name in ACTUATORS:
            actuator = spec.actuator(name)
            actuator.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
            actuator.dynprm[0] = scenario.mujoco_actuator_lag


def _rest_on_floor(spec: mujoco.MjSpec, coefficient: float) -> None:
    """Let the box fall onto the floor and slide on it with dry friction ``coefficient``
    (the box's friction wins over the floor's: higher contact priority)."""
    box = spec.body(BOX_BODY)
    box.add_joint(name=LIFT_JOINT, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1])
    geom = spec.geom(BOX_BODY)
    geom.contype = geom.conaffinity = 1
    geom.condim = 3
    geom.friction = [coefficient, 0.0, 0.0]
    geom.priority = 1
    for other in spec.geoms:
        if other.type == mujoco.mjtGeom.mjGEOM_PLANE:
            other.contype = other.conaffinity = 1


def _separate_pusher(spec: mujoco.MjSpec, mass: float, grip_timeconst: float) -> None:
    """Make the pusher a body of ``mass`` moving in the plane, driven by the force inputs
    and holding the box's contact point: rigidly (a ``connect`` constraint) or, with a grip
    time constant ``tau``, through a critically damped zero-length spring of stiffness
    ``mass / tau^2`` and damping ``2 mass / tau``."""
    old = spec.geom(PUSHER_GEOM)
    size, material = list(old.size), old.material
    spec.delete(old)
    pusher = spec.worldbody.add_body(name=PUSHER_BODY, pos=[0, 0, spec.body(BOX_BODY).pos[2]])
    pusher.add_joint(name="pusher_x", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1, 0, 0])
    pusher.add_joint(name="pusher_y", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 1, 0])
    pusher.add_geom(
        name=PUSHER_GEOM,
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=size,
        material=material,
        contype=0,
        conaffinity=0,
        mass=mass,
    )
    pusher.add_site(name=GRIP_SITE, size=[0.02, 0, 0])
    for name in ACTUATORS[:2]:
        spec.actuator(name).target = GRIP_SITE
    if grip_timeconst > 0:
        spring = spec.add_tendon(
            name=GRIP_SPRING,
            stiffness=mass / grip_timeconst**2,
            damping=2 * mass / grip_timeconst,
            springlength=[0.0, 0.0],
        )
        spring.wrap_site(GRIP_SITE)
        spring.wrap_site(CONTACT_SITE)
        return
    spec.add_equality(
        name=GRIP_EQUALITY,
        type=mujoco.mjtEq.mjEQ_CONNECT,
        objtype=mujoco.mjtObj.mjOBJ_BODY,
        name1=PUSHER_BODY,
        name2=BOX_BODY,
    )
