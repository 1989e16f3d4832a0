<!--
  UFACTORY xArm7 stand-in built from the public modified-DH table (docs in sim_xarm7/model.py).
  Each link body sits at its DH frame for q = 0: pos = (a, -d sin(alpha), d cos(alpha)),
  quat = RotX(alpha), joint axis = local z. Primitive geoms; masses, limits and servo gains are
  the published ones. Gripper: parallel, 0..85 mm, tool centre point 0.172 m past the flange.
-->
<mujoco model="xarm7">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="xarm7">
      <joint axis="0 0 1" armature="0.1" damping="1" frictionloss="0.1"/>
      <geom contype="0" conaffinity="0" group="2" material="xarm_white"/>
      <site group="4" rgba="1 0 0 1" size="0.005"/>
      <default class="shoulder">
        <joint/>
        <position kp="1500" kv="150" forcerange="-50 50"/>
      </default>
      <default class="elbow">
        <joint/>
        <position kp="1000" kv="100" forcerange="-30 30"/>
      </default>
      <default class="wrist">
        <joint/>
        <position kp="800" kv="80" forcerange="-20 20"/>
      </default>
      <default class="link">
        <geom type="capsule" size="0.045"/>
      </default>
      <default class="gripper">
        <geom type="box" contype="2" conaffinity="1" group="2" material="xarm_black"
          friction="1 0.005 0.0001" condim="4" solref="0.004 1"/>
        <default class="finger">
          <joint type="slide" axis="0 1 0" range="0 0.0425" armature="0.01" damping="5"
            frictionloss="0"/>
          <geom type="box" size="0.011 0.005 0.024" friction="1.5 0.02 0.002" condim="6"
            material="xarm_pad"/>
          <position kp="1000" kv="20" forcerange="-40 40" ctrlrange="0 0.0425"/>
        </default>
      </default>
    </default>
  </default>

  <asset>
    <material name="xarm_white" rgba="0.88 0.88 0.9 1"/>
    <material name="xarm_grey" rgba="0.55 0.56 0.6 1"/>
    <material name="xarm_black" rgba="0.12 0.12 0.13 1"/>
    <material name="xarm_pad" rgba="0.25 0.25 0.28 1"/>
  </asset>

  <worldbody>
    <body name="link_base" childclass="xarm7">
      <inertial pos="0 0 0.06" mass="2.0" diaginertia="0.008 0.008 0.006"/>
      <geom type="cylinder" size="0.065 0.07" pos="0 0 0.07" material="xarm_grey"/>
      <body name="link1" pos="0 0 0.267" gravcomp="1">
        <inertial pos="0 0 -0.06" mass="2.382" diaginertia="0.0056 0.0050 0.0029"/>
        <joint name="joint1" class="shoulder" range="-6.2832 6.2832"/>
        <geom class="link" fromto="0 0 -0.13 0 0 0.04" size="0.05"/>
        <body name="link2" quat="0.70710678 -0.70710678 0 0" gravcomp="1">
          <inertial pos="0 -0.12 0.01" mass="1.869" diaginertia="0.0163 0.0045 0.0152"/>
          <joint name="joint2" class="shoulder" range="-2.059 2.094"/>
          <geom class="link" fromto="0 0 -0.05 0 0 0.05"/>
          <geom class="link" fromto="0 0 0 0 -0.22 0" size="0.042"/>
          <body name="link3" pos="0 -0.293 0" quat="0.70710678 0.70710678 0 0" gravcomp="1">
            <inertial pos="0.03 0.01 -0.05" mass="1.638" diaginertia="0.0046 0.0039 0.0036"/>
            <joint name="joint3" class="elbow" range="-6.2832 6.2832"/>
            <geom class="link" fromto="0 0 -0.08 0 0 0" size="0.042"/>
            <geom class="link" fromto="0 0 0 0.0525 0 0" size="0.04"/>
            <body name="link4" pos="0.0525 0 0" quat="0.70710678 0.70710678 0 0" gravcomp="1">
              <inertial pos="0.06 -0.12 0" mass="1.727" diaginertia="0.0125 0.0040 0.0111"/>
              <joint name="joint4" class="elbow" range="-0.192 3.927"/>
              <geom class="link" fromto="0 0 -0.05 0 0 0.05" size="0.042"/>
              <geom class="link" fromto="0 0 0 0.0775 -0.3425 0" size="0.04"/>
              <body name="link5" pos="0.0775 -0.3425 0" quat="0.70710678 0.70710678 0 0"
                gravcomp="1">
                <inertial pos="0 0.01 -0.03" mass="1.32" diaginertia="0.0028 0.0026 0.0012"/>
                <joint name="joint5" class="elbow" range="-6.2832 6.2832"/>
                <geom class="link" fromto="0 0 -0.07 0 0 0" size="0.038"/>
                <body name="link6" quat="0.70710678 0.70710678 0 0" gravcomp="1">
                  <inertial pos="0.05 0.03 0" mass="1.325" diaginertia="0.0021 0.0020 0.0014"/>
                  <joint name="joint6" class="wrist" range="-1.693 3.1416"/>
                  <geom class="link" fromto="0 0 -0.045 0 0 0.045" size="0.038"/>
                  <geom class="link" fromto="0 0 0 0.076 0.097 0" size="0.036"/>
                  <body name="link7" pos="0.076 0.097 0" quat="0.70710678 -0.70710678 0 0"
                    gravcomp="1">
                    <inertial pos="0 0 -0.01" mass="0.17" diaginertia="0.0001 0.0001 0.0001"/>
                    <joint name="joint7" class="wrist" range="-6.2832 6.2832"/>
                    <geom type="cylinder" size="0.035 0.01" pos="0 0 -0.01" material="xarm_grey"/>
                    <site name="flange"/>
                    <body name="gripper_base" gravcomp="1">
                      <inertial pos="0 0 0.06" mass="0.6" diaginertia="0.0012 0.0012 0.0006"/>
                      <geom class="gripper" size="0.03 0.05 0.05" pos="0 0 0.05"/>
                      <geom type="box" size="0.02 0.015 0.012" pos="0.045 0 0.06" contype="0"
                        conaffinity="0" material="xarm_grey" mass="0"/>
                      <camera name="wrist" pos="0.07 0 0.06" xyaxes="0 -1 0 -0.98 0 -0.2"
                        fovy="80"/>
                      <site name="tcp" pos="0 0 0.172" group="4"/>
                      <body name="left_finger" pos="0 0 0.148" gravcomp="1">
                        <inertial pos="0 0.005 0" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
                        <joint name="left_finger" class="finger"/>
                        <geom name="left_pad" class="finger" pos="0 0.005 0"/>
                        <geom class="gripper" size="0.011 0.008 0.025" pos="0 0.018 -0.03"/>
                      </body>
                      <body name="right_finger" pos="0 0 0.148" gravcomp="1">
                        <inertial pos="0 -0.005 0" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
                        <joint name="right_finger" class="finger" axis="0 -1 0"/>
                        <geom name="right_pad" class="finger" pos="0 -0.005 0"/>
                        <geom class="gripper" size="0.011 0.008 0.025" pos="0 -0.018 -0.03"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <equality>
    <joint joint1="right_finger" joint2="left_finger" polycoef="0 1 0 0 0" solref="0.005 1"/>
  </equality>

  <actuator>
    <position name="act1" joint="joint1" class="shoulder" ctrlrange="-6.2832 6.2832"/>
    <position name="act2" joint="joint2" class="shoulder" ctrlrange="-2.059 2.094"/>
    <position name="act3" joint="joint3" class="elbow" ctrlrange="-6.2832 6.2832"/>
    <position name="act4" joint="joint4" class="elbow" ctrlrange="-0.192 3.927"/>
    <position name="act5" joint="joint5" class="elbow" ctrlrange="-6.2832 6.2832"/>
    <position name="act6" joint="joint6" class="wrist" ctrlrange="-1.693 3.1416"/>
    <position name="act7" joint="joint7" class="wrist" ctrlrange="-6.2832 6.2832"/>
    <position name="gripper" joint="left_finger" class="finger"/>
  </actuator>
</mujoco>
