<!--
  The scene of the planar n-link arm of decomp_gym's docs/spec.md section 3: floor, lights, camera and the
  base mount. The links are added by decomp_gym.envs.manipulator.manipulator_spec() with
  mujoco.MjSpec, from decomp_gym.systems.get_system("manipulator", n_links=n).parameters:

  - link j is a body hanging from the end of link j-1 (the first from the body "base"), with a
    hinge "theta_j" about -y (counter-clockwise in the x-z view) at its upper end;
  - each link is a uniform rod of mass m_j and length l_j: an explicit inertial with the mass at the
    midpoint and inertia m_j l_j^2 / 12 about the hinge axis (the inertia about the rod's own axis is
    irrelevant in the plane and set to 1e-12, as MuJoCo needs it positive);
  - a motor "tau_j" on each hinge.

  The links are modelled upright (the goal), with ref = pi on theta_1 and 0 on the others, so
  qpos[theta_j] is the spec's relative angle (all zero hangs down) and the upright goal is the model's
  exact reference pose.
-->
<mujoco model="decomp_gym_manipulator">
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
    <material name="base" rgba="0.3 0.3 0.32 1"/>
    <material name="link_odd" rgba="0.85 0.55 0.2 1"/>
    <material name="link_even" rgba="0.2 0.45 0.85 1"/>
    <material name="joint" rgba="0.9 0.9 0.9 1"/>
  </asset>

  <worldbody>
    <light name="key" pos="-1 -3 4" dir="0.2 0.6 -0.8" diffuse="0.7 0.7 0.7" castshadow="true"/>
    <geom name="floor" type="plane" pos="0 0 -1.2" size="6 6 0.1" material="grid" contype="0" conaffinity="0"/>
    <camera name="side" pos="0 -2.9 0.3" xyaxes="1 0 0 0 0 1" fovy="45"/>
    <geom name="pedestal" type="cylinder" fromto="0 0.08 -1.2 0 0.08 0" size="0.05" material="base" contype="0" conaffinity="0"/>
    <!-- the arm's shoulder is the origin of this body -->
    <body name="base" pos="0 0 0">
      <geom name="shoulder" type="cylinder" fromto="0 -0.06 0 0 0.08 0" size="0.06" material="base" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
