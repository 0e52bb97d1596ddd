<!--
  Quadcopter of decomp_gym's docs/spec.md section 3: one free rigid body with four Crazyflie-style motors on a
  site at its centre of mass: thrust T along body z and the body torques (l F_phi, l F_theta,
  k_M F_psi) about body x, y, z.

  The physical numbers below are the spec's, so that this file can be viewed on its own.
  decomp_gym.envs.quadcopter.QuadcopterEnv overwrites them (mass, inertia, the gears l and k_M,
  gravity and the timestep) from decomp_gym.systems.get_system("quadcopter") when it loads the file.

  Rotor layout (visual only; the dynamics use T, F_phi, F_theta, F_psi directly): rotor 1 at +x,
  rotor 2 at -y, rotor 3 at -x, rotor 4 at +y, so F_phi = F4 - F2 and F_theta = F3 - F1.
-->
<mujoco model="decomp_gym_quadcopter">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.00025" integrator="RK4" gravity="0 0 -9.81">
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
    <material name="frame" rgba="0.2 0.2 0.22 1"/>
    <material name="rotor" rgba="0.75 0.75 0.8 0.8"/>
    <material name="front" rgba="0.85 0.15 0.15 0.9"/>
  </asset>

  <worldbody>
    <light name="key" pos="-1 -2 4" dir="0.2 0.4 -0.9" diffuse="0.7 0.7 0.7" castshadow="true"/>
    <geom name="floor" type="plane" size="8 8 0.1" material="grid" contype="0" conaffinity="0"/>
    <!-- a target marker at the goal height z = 1 -->
    <site name="goal" pos="0 0 1" size="0.015" rgba="0.2 0.8 0.2 0.6" group="1"/>

    <body name="quad" pos="0 0 1">
      <freejoint name="root"/>
      <!-- explicit inertia; the geoms are visual only (mass 0) -->
      <inertial pos="0 0 0" mass="0.5" diaginertia="0.00486 0.00486 0.0088"/>
      <camera name="chase" mode="trackcom" pos="0.9 -1.1 0.55" xyaxes="0.774 0.6332 0 -0.2285 0.2793 0.9326" fovy="45"/>
      <geom name="hub" type="box" size="0.05 0.05 0.02" material="frame" mass="0" contype="0" conaffinity="0"/>
      <geom name="arm_x" type="capsule" fromto="-0.225 0 0 0.225 0 0" size="0.012" material="frame" mass="0" contype="0" conaffinity="0"/>
      <geom name="arm_y" type="capsule" fromto="0 -0.225 0 0 0.225 0" size="0.012" material="frame" mass="0" contype="0" conaffinity="0"/>
      <geom name="rotor_1" type="cylinder" pos="0.225 0 0.02" size="0.09 0.004" material="front" mass="0" contype="0" conaffinity="0"/>
      <geom name="rotor_2" type="cylinder" pos="0 -0.225 0.02" size="0.09 0.004" material="rotor" mass="0" contype="0" conaffinity="0"/>
      <geom name="rotor_3" type="cylinder" pos="-0.225 0 0.02" size="0.09 0.004" material="rotor" mass="0" contype="0" conaffinity="0"/>
      <geom name="rotor_4" type="cylinder" pos="0 0.225 0.02" size="0.09 0.004" material="rotor" mass="0" contype="0" conaffinity="0"/>
      <site name="thrust" pos="0 0 0" size="0.01" group="4"/>
    </body>
  </worldbody>

  <actuator>
    <motor name="T" site="thrust" gear="0 0 1 0 0 0"/>
    <motor name="F_phi" site="thrust" gear="0 0 0 0.225 0 0"/>
    <motor name="F_theta" site="thrust" gear="0 0 0 0 0.225 0"/>
    <motor name="F_psi" site="thrust" gear="0 0 0 0 0 0.0382550336"/>
  </actuator>
</mujoco>
