<!--
  wipe_board scene fragment: a whiteboard lying on the table, a grid of marks drawn on it and a
  whiteboard eraser (felt pad + handle) beside it. Merged into scene.xml by
  sim_xarm7.model.load_model.

  The board is a mocap body so the task can place it at reset. The marks are visual-only geoms
  (no contact), 3.2 cm ink squares 3.5 cm apart; the task draws an episode's dirt by making a
  subset of them opaque and erases a mark (alpha -> 0) while the pressed eraser pad covers its
  centre. The pad is 6 x 9 cm with its long side across the sweep, so a sweep along the board's
  x clears a band about two and a half rows wide. The eraser handle is narrow along y, the axis
  the fingers close on.
-->
<mujoco model="wipe_board">
  <default>
    <default class="whiteboard">
      <geom type="box" contype="1" conaffinity="3" condim="3" friction="0.3 0.005 0.0001"
        rgba="0.96 0.96 0.97 1"/>
      <default class="whiteboard_mark">
        <geom type="box" size="0.016 0.016 0.0004" contype="0" conaffinity="0" group="1"
          rgba="0.1 0.15 0.6 1"/>
      </default>
    </default>
    <default class="eraser">
      <geom type="box" contype="1" conaffinity="3" condim="4" friction="1 0.005 0.0001"/>
    </default>
  </default>

  <worldbody>
    <body name="whiteboard" mocap="true" pos="0.45 0 0.005" childclass="whiteboard">
      <geom name="whiteboard" size="0.16 0.11 0.005"/>
      <geom name="whiteboard_frame_near" size="0.165 0.005 0.007" pos="0 -0.115 0.002"
        rgba="0.5 0.5 0.55 1"/>
      <geom name="whiteboard_frame_far" size="0.165 0.005 0.007" pos="0 0.115 0.002"
        rgba="0.5 0.5 0.55 1"/>
      <!-- 5 rows (along the board's y) by 8 columns (along x) of marks on the top face. -->
      <replicate count="5" offset="0 0.035 0" sep="_r">
        <replicate count="8" offset="0.035 0 0" sep="_c">
          <geom name="mark" class="whiteboard_mark" pos="-0.1225 -0.07 0.0055"/>
        </replicate>
      </replicate>
    </body>

    <!-- A spring-loaded eraser: the felt pad hangs under the handle on a preloaded vertical
         spring (600 N/m, 1.2 N preload, 12 mm travel), so pressing it a few millimetres onto the
         board gives a few newtons whatever the arm's few-millimetre tracking error. Body origin:
         the pad centre at rest. -->
    <body name="eraser" pos="0.45 -0.2 0.008" childclass="eraser">
      <freejoint name="eraser"/>
      <geom name="eraser_handle" size="0.025 0.014 0.018" pos="0 0 0.032" mass="0.03"
        rgba="0.15 0.35 0.75 1"/>
      <site name="eraser_grasp" pos="0 0 0.024" group="4"/>
      <body name="eraser_head">
        <joint name="eraser_spring" type="slide" axis="0 0 1" range="0 0.012" stiffness="600"
          springref="-0.002" damping="2" armature="0.001"/>
        <geom name="eraser_pad" size="0.03 0.045 0.008" mass="0.04" rgba="0.35 0.35 0.38 1"/>
      </body>
    </body>
  </worldbody>
</mujoco>
