<!-- CENTAURO on a floor with the two task props of the paper (Sec. IV): a wall with three push buttons for
     the left-hand reaching task, and a table with a box for the two-arm squeeze. World frame = pelvis frame
     at home (x forward, y left, z up). Layout and sizes are explained in README.md. -->
<mujoco model="centauro scene">
  <include file="centauro.xml"/>

  <statistic center="0.7 -0.6 0.8" extent="3"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="200" elevation="-20"/>
  </visual>

  <asset>
    <texture type="2d" name="groundplane" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3"
      markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texuniform="true" texrepeat="5 5" reflectance="0.2"/>
    <material name="wall" rgba="0.85 0.82 0.75 1"/>
    <material name="button" rgba="0.9 0.15 0.1 1"/>
    <material name="wood" rgba="0.55 0.4 0.25 1"/>
    <material name="cardboard" rgba="0.75 0.6 0.4 1"/>
  </asset>

  <worldbody>
    <light pos="0 0 3.5" dir="0 0 -1" directional="true"/>
    <geom name="floor" size="0 0 0.05" type="plane" material="groundplane"/>

    <!-- Reaching task: button faces at x = 1.42 m, 0.42 m beyond the left ball tip's farthest forward reach
         from the home pelvis (1.0 m, arm stretched), so every button needs base motion. 10 x 10 cm buttons
         stand 3 cm proud of the wall face (x = 1.45), 1 m apart laterally (y = 0.2, 1.2, -0.8) and at three
         heights in the hand's range (z = 1.05, 1.30, 0.85). A touch sensor (same name as the button) reads
         the normal force of contacts on the button geom inside its site box. -->
    <body name="wall" pos="1.5 0.2 1">
      <geom name="wall" type="box" size="0.05 1.6 1" material="wall"/>
    </body>
    <body name="button_1" pos="1.435 0.2 1.05">
      <geom name="button_1" type="box" size="0.015 0.05 0.05" material="button"/>
      <site name="button_1" type="box" size="0.03 0.06 0.06" rgba="1 1 0 0.2"/>
    </body>
    <body name="button_2" pos="1.435 1.2 1.3">
      <geom name="button_2" type="box" size="0.015 0.05 0.05" material="button"/>
      <site name="button_2" type="box" size="0.03 0.06 0.06" rgba="1 1 0 0.2"/>
    </body>
    <body name="button_3" pos="1.435 -0.8 0.85">
      <geom name="button_3" type="box" size="0.015 0.05 0.05" material="button"/>
      <site name="button_3" type="box" size="0.03 0.06 0.06" rgba="1 1 0 0.2"/>
    </body>

    <!-- Squeeze task: 0.8 x 0.8 m table, top at z = 0.75 m, 2.6 m to the robot's right (clear of the wall,
         y < -2.2); the robot drives to pelvis (0.43, -2.6), squats ~9 cm and closes its hands on the box
         sides about 6 cm above the box centre (CENTAURO's forearms hang ~0.2 m below the balls at home, so
         the box is tall enough to keep them off the table top). Box 0.22 (x) x 0.26 (y) x 0.30 (z) m,
         2.5 kg: at home the ball hands' inner surfaces are at y = +-0.141 m, 1.1 cm outside the box sides
         (+-0.13 m). Friction 1.0 (box) / 1.2 (hands), condim 4: a squeeze of
         2.5 kg * 9.81 / (2 * 1.2) = 10 N per hand holds it. -->
    <body name="table" pos="1.25 -2.6 0">
      <geom name="table_top" type="box" size="0.4 0.4 0.02" pos="0 0 0.73" material="wood"/>
      <geom name="table_leg_1" type="box" size="0.025 0.025 0.355" pos="0.25 0.25 0.355" material="wood"/>
      <geom name="table_leg_2" type="box" size="0.025 0.025 0.355" pos="0.25 -0.25 0.355" material="wood"/>
      <geom name="table_leg_3" type="box" size="0.025 0.025 0.355" pos="-0.25 0.25 0.355" material="wood"/>
      <geom name="table_leg_4" type="box" size="0.025 0.025 0.355" pos="-0.25 -0.25 0.355" material="wood"/>
    </body>
    <!-- Transport with the vertical motion shared (scenarios/box_transport_lower.toml): a stand 0.15 m lower
         than the table, 0.7 m to its left (top at z = 0.60 m), narrower than the box (0.18 m in y against
         0.26) so the forearms beside the box clear it when the box is set down. -->
    <body name="stand" pos="1 -1.9 0">
      <geom name="stand" type="box" size="0.12 0.09 0.30" pos="0 0 0.30" material="wood"/>
    </body>
    <body name="box" pos="1 -2.6 0.9">
      <freejoint name="box"/>
      <inertial pos="0 0 0" mass="2.5" diaginertia="0.0328333 0.0288333 0.0241667"/>
      <geom name="box" type="box" size="0.11 0.13 0.15" condim="4" friction="1 0.02 0.0001" material="cardboard"/>
    </body>
  </worldbody>

  <sensor>
    <touch name="button_1" site="button_1"/>
    <touch name="button_2" site="button_2"/>
    <touch name="button_3" site="button_3"/>
  </sensor>
</mujoco>
