<!--
  Planar biped of decomp_gym's docs/spec.md section 3: a torso on two massless telescopic legs whose feet are
  pinned at (0, 0) (leg r) and (-df, 0) (leg l).

  The physical numbers below are the spec's, so that this file can be viewed on its own
  (python -m mujoco.viewer --mjcf biped.xml). decomp_gym.envs.biped.BipedEnv overwrites all of them
  from decomp_gym.systems.get_system("biped").parameters when it loads the file, so the
  ControlProblem stays the single source of truth.

  The torso is the only body: slide x, slide z and hinge theta about -y (counter-clockwise in the
  x-z view), with its frame origin at its centre of mass, so qpos[x], qpos[z] are the COM position
  and qvel[x], qvel[z] the COM velocity. The hip is the site "hip", d below the COM along the torso.

  The legs are massless, so they are force elements, not bodies (a leg body closed onto its foot
  with an equality constraint would be soft and miss the spec's f by about 1e-4):
  - leg_X is a spatial tendon from the foot to the hip; its length is the leg length and the motor
    F_X on it pushes the hip away from the foot along the leg.
  - The hip motor tau_X acts between torso and leg; as the leg is massless and pinned at the foot,
    it gives the torso a torque tau_X and the hip a force tau_X / l_X perpendicular to the leg,
    i.e. the generalised force tau_X * d(theta - alpha_X)/dq. The torque part is the site motor
    tau_X_torso. The angle part uses two tendons wound in opposite senses around a pulley of
    radius rho at the foot (pulley_X_a clockwise, pulley_X_b counter-clockwise): their lengths
    satisfy L_a - L_b = 2 rho alpha_X + const exactly, so motors with gears -1/(2 rho) and
    +1/(2 rho) and control tau_X produce exactly -tau_X * d(alpha_X)/dq (their axial parts cancel).
    Their anchors, side sites and pulleys are in hidden groups 3 and 4.
-->
<mujoco model="decomp_gym_biped">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>

  <visual>
    <global offwidth="1280" offheight="1280"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.1 0.1 0.1"/>
    <quality shadowsize="2048"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.6 0.75 0.9" rgb2="0.12 0.16 0.22" width="512" height="512"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.26 0.32 0.38" rgb2="0.2 0.25 0.3" width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="10 10" reflectance="0.15"/>
    <material name="torso" rgba="0.85 0.55 0.2 1"/>
    <material name="leg_r" rgba="0.8 0.15 0.15 1"/>
    <material name="leg_l" rgba="0.15 0.35 0.85 1"/>
    <material name="foot" rgba="0.3 0.3 0.3 1"/>
  </asset>

  <worldbody>
    <light name="key" pos="-1 -3 4" dir="0.2 0.6 -0.8" diffuse="0.7 0.7 0.7" castshadow="true"/>
    <geom name="floor" type="plane" pos="0 0 -0.05" size="6 6 0.1" material="grid" contype="0" conaffinity="0"/>
    <camera name="side" pos="-0.25 -3.4 0.75" xyaxes="1 0 0 0 0 1" fovy="45"/>

    <!-- feet (pinned): leg r at (0, 0), leg l at (-df, 0) -->
    <site name="foot_r" pos="0 0 0" size="0.02" rgba="0.8 0.15 0.15 1"/>
    <site name="foot_l" pos="-0.5 0 0" size="0.02" rgba="0.15 0.35 0.85 1"/>
    <!-- pulleys of the hip-torque tendons; cylinder axis along -y, so its 2D frame is the x-z plane -->
    <geom name="pulley_r" type="cylinder" pos="0 0 0" zaxis="0 -1 0" size="0.05 0.03" material="foot" contype="0" conaffinity="0"/>
    <geom name="pulley_l" type="cylinder" pos="-0.5 0 0" zaxis="0 -1 0" size="0.05 0.03" material="foot" contype="0" conaffinity="0"/>
    <site name="anchor_r_a" pos="-3 0 -0.1" size="0.01" group="4"/>
    <site name="anchor_r_b" pos="3 0 -0.1" size="0.01" group="4"/>
    <site name="side_r_a" pos="0.1 0 0" size="0.01" group="4"/>
    <site name="side_r_b" pos="-0.1 0 0" size="0.01" group="4"/>
    <site name="anchor_l_a" pos="-3.5 0 -0.1" size="0.01" group="4"/>
    <site name="anchor_l_b" pos="2.5 0 -0.1" size="0.01" group="4"/>
    <site name="side_l_a" pos="-0.4 0 0" size="0.01" group="4"/>
    <site name="side_l_b" pos="-0.6 0 0" size="0.01" group="4"/>

    <body name="torso" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <joint name="theta" type="hinge" axis="0 -1 0"/>
      <!-- explicit inertia; the geoms are visual only (mass 0) -->
      <inertial pos="0 0 0" mass="72" diaginertia="3 3 3"/>
      <geom name="torso" type="capsule" fromto="0 0 -0.12 0 0 0.42" size="0.11" material="torso" mass="0" contype="0" conaffinity="0"/>
      <geom name="head" type="sphere" pos="0 0 0.6" size="0.1" material="torso" mass="0" contype="0" conaffinity="0"/>
      <geom name="pelvis" type="capsule" fromto="0 -0.06 -0.2 0 0.06 -0.2" size="0.05" rgba="0.4 0.4 0.4 1" mass="0" contype="0" conaffinity="0"/>
      <site name="torso" pos="0 0 0" size="0.02" group="4"/>
      <site name="hip" pos="0 0 -0.2" size="0.035" rgba="0.95 0.95 0.95 1"/>
    </body>
  </worldbody>

  <tendon>
    <spatial name="leg_r" width="0.025" material="leg_r">
      <site site="foot_r"/>
      <site site="hip"/>
    </spatial>
    <spatial name="leg_l" width="0.025" material="leg_l">
      <site site="foot_l"/>
      <site site="hip"/>
    </spatial>
    <spatial name="pulley_r_a" group="3" width="0.003">
      <site site="anchor_r_a"/>
      <geom geom="pulley_r" sidesite="side_r_a"/>
      <site site="hip"/>
    </spatial>
    <spatial name="pulley_r_b" group="3" width="0.003">
      <site site="anchor_r_b"/>
      <geom geom="pulley_r" sidesite="side_r_b"/>
      <site site="hip"/>
    </spatial>
    <spatial name="pulley_l_a" group="3" width="0.003">
      <site site="anchor_l_a"/>
      <geom geom="pulley_l" sidesite="side_l_a"/>
      <site site="hip"/>
    </spatial>
    <spatial name="pulley_l_b" group="3" width="0.003">
      <site site="anchor_l_b"/>
      <geom geom="pulley_l" sidesite="side_l_b"/>
      <site site="hip"/>
    </spatial>
  </tendon>

  <!-- ctrl is set by the env from the spec's inputs: F_X drives one motor, tau_X three (same control). -->
  <actuator>
    <motor name="F_r" tendon="leg_r"/>
    <motor name="F_l" tendon="leg_l"/>
    <motor name="tau_r_torso" site="torso" gear="0 0 0 0 -1 0"/>
    <motor name="tau_r_pulley_a" tendon="pulley_r_a" gear="-10"/>
    <motor name="tau_r_pulley_b" tendon="pulley_r_b" gear="10"/>
    <motor name="tau_l_torso" site="torso" gear="0 0 0 0 -1 0"/>
    <motor name="tau_l_pulley_a" tendon="pulley_l_a" gear="-10"/>
    <motor name="tau_l_pulley_b" tendon="pulley_l_b" gear="10"/>
  </actuator>
</mujoco>
