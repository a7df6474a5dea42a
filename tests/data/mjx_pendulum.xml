<!-- A pendulum for tests/test_mjx_model.py: a bob of 1 kg at 0.5 m below a hinge (own inertia 0.01 kg m^2
     about the hinge axis), joint damping 0.05 N m s, a motor of gear 1 limited to |ctrl| <= 2, RK4 at 0.02 s,
     no contacts and no constraints. The hand-written pendulum of the tests has the same physics: with
     I = 0.01 + 1 * 0.5^2, I th'' = -1 * 9.81 * 0.5 sin(th) - 0.05 th' + u (th = 0 hanging down). The tests
     add a slack joint limit (never reached) where MJX must run its constraint solver. -->
<mujoco model="mjx_pendulum">
  <option timestep="0.02" integrator="RK4" gravity="0 0 -9.81"/>
  <worldbody>
    <body name="pole" pos="0 0 0">
      <joint name="hinge" type="hinge" axis="0 1 0" damping="0.05"/>
      <inertial pos="0 0 -0.5" mass="1.0" diaginertia="0.01 0.01 0.01"/>
      <geom name="rod" type="capsule" fromto="0 0 0 0 0 -0.5" size="0.02" mass="0" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="torque" joint="hinge" gear="1" ctrllimited="true" ctrlrange="-2 2"/>
  </actuator>
</mujoco>
