<!--
  Table-top scene around the xArm7: the arm base stands on the table top (z = 0), the workspace
  is in front of it (+x). Render settings are chosen for a software renderer: no shadows,
  reflections, skybox, haze or multisampling. Tasks add their objects to <asset>/<worldbody>.
-->
<mujoco model="xarm7 table scene">
  <include file="xarm7.xml"/>

  <option timestep="0.004" integrator="implicitfast" cone="elliptic" impratio="5"/>

  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
    <rgba haze="0 0 0 0"/>
    <global offwidth="640" offheight="480"/>
  </visual>

  <default>
    <default class="scene">
      <geom contype="1" conaffinity="3" condim="3" friction="1 0.005 0.0001"/>
      <site group="4" size="0.005"/>
    </default>
  </default>

  <asset>
    <texture name="table_grain" type="2d" builtin="checker" rgb1="0.62 0.52 0.40"
      rgb2="0.58 0.48 0.37" width="64" height="64"/>
    <material name="table_top" texture="table_grain" texrepeat="6 6" reflectance="0"/>
    <material name="floor" rgba="0.3 0.32 0.35 1" reflectance="0"/>
  </asset>

  <worldbody>
    <light name="top" pos="0.4 0 1.6" dir="0 0 -1" diffuse="0.6 0.6 0.6" castshadow="false"/>
    <geom name="floor" type="plane" size="2 2 0.05" pos="0 0 -0.75" material="floor"
      contype="0" conaffinity="0"/>
    <body name="table" childclass="scene">
      <geom name="table_top" type="box" size="0.5 0.6 0.02" pos="0.35 0 -0.02"
        material="table_top"/>
    </body>
    <camera name="front" pos="1.0 0 0.75" xyaxes="0 1 0 -0.735 0 0.678" fovy="50"/>
  </worldbody>

  <keyframe>
    <!-- TCP 0.30 m above the table at (0.40, 0, 0.30), pointing down, gripper open. -->
    <key name="home" qpos="0 -0.269 0 1.0947 0 1.3633 0 0.0425 0.0425"
      ctrl="0 -0.269 0 1.0947 0 1.3633 0 0.0425"/>
  </keyframe>
</mujoco>
