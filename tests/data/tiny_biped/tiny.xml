<!-- A minimal test biped written for choreo's tests: a box torso on two one-joint legs with wide feet. -->
<mujoco model="tiny_biped">
  <compiler angle="radian"/>
  <default>
    <joint damping="0.2" armature="0.01" frictionloss="0.02"/>
    <geom friction="0.8 0.005 0.0001"/>
  </default>
  <worldbody>
    <body name="torso" pos="0 0 0.3">
      <freejoint name="root"/>
      <geom name="torso_geom" type="box" size="0.05 0.08 0.06" mass="1.0"/>
      <body name="head" pos="0 0 0.09">
        <joint name="neck" type="hinge" axis="0 0 1" range="-1 1"/>
        <geom type="sphere" size="0.03" mass="0.1"/>
      </body>
      <body name="l_leg" pos="0 0.05 -0.06">
        <joint name="l_hip" type="hinge" axis="0 1 0" range="-1.5 1.5"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.16" size="0.015" mass="0.2"/>
        <body name="l_foot" pos="0 0 -0.18">
          <geom name="l_sole" type="box" size="0.06 0.03 0.01" mass="0.1"/>
        </body>
      </body>
      <body name="r_leg" pos="0 -0.05 -0.06">
        <joint name="r_hip" type="hinge" axis="0 1 0" range="-1.5 1.5"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.16" size="0.015" mass="0.2"/>
        <body name="r_foot" pos="0 0 -0.18">
          <geom name="r_sole" type="box" size="0.06 0.03 0.01" mass="0.1"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
