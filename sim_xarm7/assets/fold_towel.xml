<!--
  fold_towel scene fragment: a 21 x 21 cm cloth (MuJoCo flex, 7 x 7 vertices) lying on the table.
  Merged into scene.xml by sim_xarm7.model.load_model. The task places the towel at reset by
  setting the vertices' slide joints, so the canonical pose here is only the compile-time layout.

  Simulation simplifications (documented in sim_xarm7/tasks/fold_towel.py):
  - The cloth rests on an invisible support plane at table height instead of the table box: a
    plane gives one contact per vertex instead of ~4 per triangle (4x faster physics).
  - No cloth self-collision: a folded layer lies in the same plane as the layer under it
    (self-collision of the folded cloth costs 5x the physics time).
  - The cloth does not collide with the fingers; a grasp is a "pinch" (the towel_pinch connect
    constraint) that the task engages when the closed pads are on a vertex.
-->
<mujoco model="fold_towel">
  <default>
    <default class="towel_support">
      <!-- Collides only with the towel's contact bit (4), nothing else in the scene. -->
      <geom type="plane" contype="0" conaffinity="4" group="3" rgba="0 0 0 0"/>
    </default>
  </default>

  <worldbody>
    <geom name="towel_support" class="towel_support" size="0.4 0.5 0.01" pos="0.35 0 0.0005"/>
    <!-- The grid is triangulated with diagonals from vertex 0 to 48, so the fold line of a
         corner-to-corner fold between corners 6 and 42 follows mesh edges. -->
    <flexcomp name="towel" type="grid" dim="2" count="7 7 1" spacing="0.035 0.035 0.035"
      pos="0.45 0 0.004" radius="0.003" mass="0.08" rgba="0.85 0.25 0.2 1">
      <contact contype="4" conaffinity="0" condim="3" friction="0.8" solref="0.01 1"
        selfcollide="none"/>
      <edge equality="true" solref="0.01 1"/>
    </flexcomp>
  </worldbody>

  <equality>
    <!-- The gripper's pinch on one towel vertex: the task retargets body2 and the anchors to the
         pinched vertex and switches the constraint on while the closed pads hold it. -->
    <connect name="towel_pinch" body1="gripper_base" body2="towel_0" anchor="0 0 0.172"
      active="false" solref="0.01 1"/>
  </equality>
</mujoco>
