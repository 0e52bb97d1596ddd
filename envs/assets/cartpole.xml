<!--
  Cart-pole of decomp_gym's docs/spec.md section 3: a cart of mass mc on a rail (slide x) and a pole that is a
  point mass mp at distance l from the pivot (hinge theta), driven by a force F on the cart and a
  torque tau at the pivot (the pivot motor reacts on the cart).

  The spec's equations are those of a point mass on a massless rod, so the pole body has its whole mass
  at the tip and zero rotational inertia about the pivot axis; the rod and bob geoms are visual only.
  theta = 0 hangs down. The pole is modelled upright with the hinge's ref = pi, so qpos[theta] is
  The spec's theta and the upright goal theta = pi is the model's exact reference pose (no rounding of
  sin(pi) in the kinematics).

  The physical numbers below are the spec's, so that this file can be viewed on its own.
  decomp_gym.envs.cartpole.CartpoleEnv overwrites them from decomp_gym.systems.get_system("cartpole").
-->
<mujoco model="decomp_gym_cartpole">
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
    <material name="cart" rgba="0.85 0.55 0.2 1"/>
    <material name="pole" rgba="0.2 0.45 0.85 1"/>
    <material name="rail" rgba="0.35 0.35 0.35 1"/>
  </asset>

  <worldbody>
    <light name="key" pos="-1 -3 4" dir="0.2 0.6 -0.8" diffuse="0.7 0.7 0.7" castshadow="true"/>
    <geom name="floor" type="plane" pos="0 0 -1.05" size="6 6 0.1" material="grid" contype="0" conaffinity="0"/>
    <geom name="rail" type="capsule" fromto="-1.8 0.06 0 1.8 0.06 0" size="0.015" material="rail" contype="0" conaffinity="0"/>
    <camera name="side" pos="0 -3.6 0.2" xyaxes="1 0 0 0 0 1" fovy="45"/>

    <body name="cart" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0"/>
      <inertial pos="0 0 0" mass="5" diaginertia="0.05 0.05 0.05"/>
      <geom name="cart" type="box" size="0.2 0.08 0.1" material="cart" mass="0" contype="0" conaffinity="0"/>
      <body name="pole" pos="0 0 0">
        <!-- rotation about -y: counter-clockwise in the x-z view; the bob moves to +x for theta > 0 -->
        <joint name="theta" type="hinge" axis="0 -1 0" ref="3.141592653589793"/>
        <!-- point mass at the tip; the inertia about the hinge axis (y) is 1e-12 (MuJoCo needs it positive), a relative change of 1e-12 in the pole inertia m l^2 -->
        <inertial pos="0 0 0.9" mass="1" diaginertia="1e-9 1e-12 1e-9"/>
        <geom name="rod" type="capsule" fromto="0 0 0 0 0 0.9" size="0.02" material="pole" mass="0" contype="0" conaffinity="0"/>
        <geom name="bob" type="sphere" pos="0 0 0.9" size="0.07" material="pole" mass="0" contype="0" conaffinity="0"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="F" joint="x"/>
    <motor name="tau" joint="theta"/>
  </actuator>
</mujoco>
