<mujoco model="render_scene">
  <!-- Scene for tests/test_render.py: analytic primitives at known poses and a
       few cameras whose views are derived by hand in the tests. -->
  <asset>
    <material name="floor_mat" rgba="0.8 0.8 0.8 1"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.1" material="floor_mat"/>
    <geom name="ball" type="sphere" pos="0.3 0 0.2" size="0.1" rgba="1 0 0 1"/>
    <geom name="egg" type="ellipsoid" pos="0 -0.35 0.1" euler="0 0 20" size="0.12 0.06 0.08" rgba="0 1 0 1" contype="0" conaffinity="0"/>
    <body name="crate" pos="-0.3 0.1 0.1" euler="0 0 30">
      <joint name="crate_x" type="slide" axis="1 0 0"/>
      <geom name="crate" type="box" size="0.1 0.08 0.1" rgba="0 0 1 1"/>
    </body>
    <body name="rig" pos="0 0 1">
      <joint name="rig_z" type="slide" axis="0 0 1"/>
      <geom name="rig_hidden" type="box" size="0.05 0.05 0.05" group="3"/>
      <camera name="wrist" pos="0 0 0" fovy="45"/>
    </body>
    <camera name="top" pos="0 0 1.5" fovy="50"/>
    <camera name="angled" pos="0 -1.5 1.2" xyaxes="1 0 0 0 0.6 0.8" fovy="50"/>
    <camera name="ball_cam" pos="0.3 0 1" fovy="20"/>
    <camera name="crate_cam" pos="-0.3 0.1 0.6" fovy="40"/>
    <camera name="sky" pos="0 0 1" xyaxes="1 0 0 0 -1 0" fovy="45"/>
  </worldbody>
</mujoco>
