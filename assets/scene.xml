<!-- The pusher-and-box scene: the box model plus floor, light and cameras. -->
<mujoco model="box_push scene">
  <include file="box_push.xml"/>

  <statistic center="0.5 0.5 0.2" extent="4"/>

  <visual>
    <headlight diffuse="0.35 0.35 0.35" ambient="0.2 0.2 0.2" specular="0 0 0"/>
    <rgba haze="0.15 0.25 0.35 1"/>
    <global azimuth="-120" elevation="-45" offwidth="1920" offheight="1080"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512"
             height="3072"/>
    <texture type="2d" name="groundplane" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4"
             rgb2="0.1 0.2 0.3" markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texuniform="true" texrepeat="2 2"
              reflectance="0.1"/>
  </asset>

  <worldbody>
    <light pos="0 0 6" dir="0 0 -1" directional="true" diffuse="0.6 0.6 0.6"/>
    <geom name="floor" size="0 0 0.05" type="plane" material="groundplane" friction="0 0 0"/>
    <camera name="overview" pos="1.5 -5.5 6.5" xyaxes="1 0 0 0 0.76 0.65" fovy="45"/>
    <camera name="top" pos="0.5 0.5 9" xyaxes="1 0 0 0 1 0" fovy="45"/>
  </worldbody>
</mujoco>
