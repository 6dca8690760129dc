<!--
Push-T in metres: the benchmark's 512 px workspace at 1 px = 1 mm, centred on
the origin. The T block is the benchmark's (bar 120 x 30 mm, stem 30 x 90 mm)
with its body origin at the middle of the bar's top edge, like the benchmark's
vertex frame. The block moves in the table plane on slide-slide-hinge joints;
table friction is joint frictionloss (Coulomb) plus a little viscous damping,
so the only contacts are tool tip vs. the block's two boxes. These physics
parameters (timestep, friction, damping, actuators) are those of the
"mjx-friction" mechanics only; under the default "gym-pusht" mechanics the env
steps the model's qpos/qvel with envs/pusht/mechanics.py at 100 Hz and uses the
model for its geometry, cameras and rendering.
Groups: 0 visible and colliding, 1 visible only (goal, bar, decor), 3 hidden, 4 the
spare distractor objects (rendering only, parked out of sight; the cameras cast rays
at them only where a variation shows them, render.SPARE_GROUP).
-->
<mujoco model="pusht">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" cone="pyramidal" iterations="4" ls_iterations="8">
    <flag gravity="disable"/>
  </option>

  <asset>
    <material name="table" rgba="0.82 0.82 0.80 1"/>
    <material name="goal" rgba="0.56 0.93 0.56 1"/>
    <material name="block" rgba="0.47 0.53 0.60 1"/>
    <material name="tool" rgba="0.25 0.41 0.88 1"/>
    <material name="bar" rgba="0.30 0.30 0.32 1"/>
    <material name="distractor" rgba="0.70 0.70 0.70 1"/>
  </asset>

  <default>
    <geom contype="0" conaffinity="0" group="1" friction="0.6 0.005 0.0001"/>
    <default class="block">
      <geom type="box" contype="1" conaffinity="2" group="0" material="block" density="400"/>
    </default>
  </default>

  <worldbody>
    <geom name="table" type="plane" size="0.6 0.6 0.01" material="table"/>
    <!-- Goal region drawn on the table: the T at the goal pose (0, 0, pi/4). -->
    <body name="goal" pos="0 0 0" euler="0 0 0.7853981633974483">
      <geom name="goal_bar" type="box" pos="0 0.015 0.0005" size="0.06 0.015 0.0005" material="goal"/>
      <geom name="goal_stem" type="box" pos="0 0.075 0.0005" size="0.015 0.045 0.0005" material="goal"/>
    </body>

    <body name="block" pos="0 0 0.015">
      <joint name="block_x" type="slide" axis="1 0 0" frictionloss="2.0" damping="2.0"/>
      <joint name="block_y" type="slide" axis="0 1 0" frictionloss="2.0" damping="2.0"/>
      <joint name="block_yaw" type="hinge" axis="0 0 1" frictionloss="0.08" damping="0.02"/>
      <geom name="block_bar" class="block" pos="0 0.015 0" size="0.06 0.015 0.015"/>
      <geom name="block_stem" class="block" pos="0 0.075 0" size="0.015 0.045 0.015"/>
    </body>

    <body name="tool" pos="0 0 0.015">
      <joint name="tool_x" type="slide" axis="1 0 0" damping="40"/>
      <joint name="tool_y" type="slide" axis="0 1 0" damping="40"/>
      <geom name="tool_tip" type="sphere" size="0.015" mass="1.0" contype="2" conaffinity="1"
            group="0" material="tool"/>
      <!-- The 30 cm bar that carries the tool camera (visual only). -->
      <geom name="tool_bar" type="capsule" fromto="0 0 0.015 0 0 0.30" size="0.004" material="bar"/>
      <camera name="tool" pos="0 -0.10 0.30" xyaxes="1 0 0 0 0.866 0.5" fovy="60"/>
    </body>

    <camera name="scene" pos="0 -0.42 0.62" xyaxes="1 0 0 0 0.83 0.56" fovy="42"/>
    <light name="top" pos="0 0 1.5" dir="0 0 -1"/>

    <!-- Spare distractor objects of the Colosseum distractor factor (perturb.Distractors),
         for rendering only: no collisions, on a static body of their own (so their geom
         ids come after all others), parked 10 cm under the table. There no camera sees
         them: the table is one-sided and every camera stays above it and inside its
         square, so every ray towards them meets the table first. The factor moves them
         onto the table with RenderVariation.geom_pos_offset. The capsule stands in for a
         cylinder, which mjx.ray cannot hit. -->
    <body name="distractors">
      <geom name="distractor_0" type="box" pos="-0.06 0 -0.1" size="0.02 0.015 0.015"
            group="4" material="distractor"/>
      <geom name="distractor_1" type="capsule" pos="0 0 -0.1" size="0.012 0.015"
            group="4" material="distractor"/>
      <geom name="distractor_2" type="sphere" pos="0.06 0 -0.1" size="0.015"
            group="4" material="distractor"/>
    </body>
  </worldbody>

  <actuator>
    <position name="act_x" joint="tool_x" kp="400" ctrlrange="-0.256 0.256"/>
    <position name="act_y" joint="tool_y" kp="400" ctrlrange="-0.256 0.256"/>
  </actuator>
</mujoco>
