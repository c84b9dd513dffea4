<!--
  The pushed box of dualctrl: a rigid box that moves in the floor plane (slide x, slide y,
  hinge z), gripped by a pusher at the contact point. Its inertial frame is its body frame,
  so the body position is the centre of mass and the contact site's position is the paper's
  body-frame offset r_b (from the centre of mass to the contact point).

  The MuJoCo truth (dualctrl_sim/truth/mujoco.py) sets the randomised parameters at run time:
  mass and inertia (body "box"), viscous friction (damping of the two slide joints) and the
  offset (site "contact" and geom "pusher"). The values below are the nominal ones (all 1).

  Inputs (world frame, applied at the contact site): force_x, force_y and the torque about z.
  Sensors give the paper's 9-d measurement: contact-point position, velocity and
  acceleration, and the box's angle, angular velocity and angular acceleration.
-->
<mujoco model="box_push">
  <compiler angle="radian" autolimits="true"/>

  <!-- 20 RK4 substeps per 0.1 s control period; the truth sets the timestep from its
       substeps setting. RK4 because the viscous friction is a joint damping. -->
  <option timestep="0.005" integrator="RK4"/>

  <default>
    <default class="box_push">
      <geom contype="0" conaffinity="0"/>
      <default class="visual">
        <geom group="2" mass="0"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="box" rgba="0.85 0.55 0.25 1"/>
    <material name="pusher" rgba="0.2 0.45 0.85 1"/>
    <material name="goal" rgba="0.2 0.75 0.3 1"/>
  </asset>

  <worldbody>
    <!-- The reference frame of the force actuators: world axes at the origin. -->
    <site name="world_frame" pos="0 0 0" size="0.01" group="5"/>
    <!-- The goal pose: the origin, facing +x. -->
    <site name="goal" type="cylinder" pos="0 0 0.002" size="0.12 0.002" material="goal"/>
    <site name="goal_heading" type="box" pos="0.25 0 0.003" size="0.25 0.02 0.002"
          material="goal"/>

    <body name="box" childclass="box_push" pos="0 0 0.2">
      <inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/>
      <joint name="box_x" type="slide" axis="1 0 0" damping="1"/>
      <joint name="box_y" type="slide" axis="0 1 0" damping="1"/>
      <joint name="box_yaw" type="hinge" axis="0 0 1"/>
      <geom name="box" type="box" size="0.5 0.5 0.2" material="box" mass="0"/>
      <geom name="heading" class="visual" type="box" pos="0.35 0 0.201" size="0.15 0.03 0.002"
            rgba="0.3 0.2 0.1 1"/>
      <site name="contact" pos="1 1 0" size="0.02"/>
      <geom name="pusher" class="visual" type="sphere" pos="1 1 0" size="0.08"
            material="pusher"/>
    </body>
  </worldbody>

  <actuator>
    <!-- A site transmission with a world-fixed reference site: the force acts at the contact
         point along the world axes, wherever the box has turned. -->
    <general name="force_x" site="contact" refsite="world_frame" gear="1 0 0 0 0 0"/>
    <general name="force_y" site="contact" refsite="world_frame" gear="0 1 0 0 0 0"/>
    <general name="torque" joint="box_yaw" gear="1"/>
  </actuator>

  <sensor>
    <framepos name="contact_pos" objtype="site" objname="contact"/>
    <framelinvel name="contact_vel" objtype="site" objname="contact"/>
    <framelinacc name="contact_acc" objtype="site" objname="contact"/>
    <jointpos name="angle" joint="box_yaw"/>
    <jointvel name="angular_velocity" joint="box_yaw"/>
    <frameangacc name="angular_acc" objtype="body" objname="box"/>
    <!-- The centre of mass's (objtype "body": the inertial frame), for sensors = "com". -->
    <framepos name="com_pos" objtype="body" objname="box"/>
    <framelinvel name="com_vel" objtype="body" objname="box"/>
    <framelinacc name="com_acc" objtype="body" objname="box"/>
  </sensor>
</mujoco>
