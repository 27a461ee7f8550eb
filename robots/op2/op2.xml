<!--
  ROBOTIS OP2 (DARwIn-OP2), 20 DOF: choreo's own model, written by tools/make_op2_mjcf.py.
  Joint names, origins and signed axes follow ROBOTIS-OP2-Common (robotis_op2_description), so a joint
  angle q maps to the MX-28 goal position 2048 + q * 2048 / pi. Figures and choices: robots/op2/README.md.
  The robot only: no floor, no actuators (choreo adds position servos from robot.toml).
-->
<mujoco model="robotis_op2">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.004" integrator="implicitfast"/>
  <default>
    <joint type="hinge" damping="0.43" armature="0.004" frictionloss="0.04" range="-2.6179939 2.6179939"/>
    <geom contype="1" conaffinity="1" condim="3" priority="1" solref="0.008 1" friction="1 0.005 0.0001" rgba="0.35 0.37 0.4 1"/>
    <site type="sphere" size="0.006" group="4" rgba="1 0.3 0.1 1"/>
    <default class="collision"/>
    <default class="sole"><geom rgba="0.15 0.15 0.17 1"/></default>
    <default class="visual"><geom contype="0" conaffinity="0" group="2" rgba="0.6 0.6 0.62 1"/></default>
  </default>
  <worldbody>
    <body name="body_link" pos="0 0 0.36">
      <freejoint name="root"/>
      <inertial pos="-0.0206 0 -0.0336" mass="0.975" diaginertia="0.001878 0.001758 0.001811"/>
      <geom name="torso" class="collision" type="box" pos="-0.0235 0 -0.03525" size="0.051 0.0545 0.053"/>
      <site name="pelvis" pos="-0.005 0 -0.1222"/>
      <site name="neck" pos="0 0 0.0205"/>
      <site name="imu" pos="-0.0235 0 -0.03525"/>
      <body name="head_pan_link" pos="0 0 0.0205">
        <joint name="head_pan" axis="0 0 1"/>
        <inertial pos="0 0 0.0097" mass="0.0243" diaginertia="6.24e-06 3.119e-06 5.081e-06"/>
        <geom name="neck" class="visual" type="box" pos="0 0 0.01625" size="0.011 0.0225 0.01625"/>
        <body name="head_tilt_link" pos="0 0 0.03" quat="0.95882 0 0.284015 0">
          <joint name="head_tilt" axis="0 -1 0"/>
          <inertial pos="-0.0117338 0 0.020639" mass="0.158" diaginertia="0.0001224 0.0001224 0.0001224"/>
          <geom name="head" class="collision" type="sphere" pos="-0.0140955 0 0.0272134" size="0.044"/>
          <site name="head_top" pos="-0.0422533 0 0.0705726"/>
          <site name="camera" pos="0.0331999 0 0.0344378"/>
        </body>
      </body>
      <body name="l_sho_pitch_link" pos="0 0.0575 0">
        <joint name="l_sho_pitch" axis="0 1 0"/>
        <inertial pos="-0.0103 0.0042 -0.0135" mass="0.0259" diaginertia="1.564e-06 2.903e-06 3.362e-06"/>
        <geom name="l_shoulder" class="collision" type="box" pos="0 0.01775 -0.007" size="0.0225 0.01775 0.02"/>
        <body name="l_sho_roll_link" pos="0 0.0245 -0.016" quat="0.92388 0.382683 0 0">
          <joint name="l_sho_roll" axis="-1 0 0"/>
          <inertial pos="0 -2.72187e-18 -0.0362039" mass="0.168" diaginertia="6.474e-05 6.755e-05 3.149e-05"/>
          <geom name="l_upper_arm" class="collision" type="capsule" fromto="0.003 0 -0.008 0.008 0 -0.058" size="0.021"/>
          <body name="l_el_link" pos="0.016 0 -0.06" quat="0.707107 0 -0.707107 0">
            <joint name="l_el" axis="0 1 0"/>
            <inertial pos="-0.0158018 0.00933381 -0.0634" mass="0.0592" fullinertia="5.3948e-05 5.9242e-05 1.411e-05 2.45e-07 -8.25901e-07 6.39225e-07"/>
            <geom name="l_forearm" class="collision" type="capsule" fromto="-0.015 0 -0.012 -0.015 0 -0.108" size="0.02"/>
            <site name="l_hand" pos="-0.015 0 -0.127"/>
          </body>
        </body>
      </body>
      <body name="l_hip_yaw_link" pos="-0.005 0.037 -0.0907">
        <joint name="l_hip_yaw" axis="0 0 -1"/>
        <inertial pos="0 0 -0.0213" mass="0.167" diaginertia="2.295e-05 4.243e-05 3.688e-05"/>
        <geom name="l_hip_bracket" class="visual" type="box" pos="0.0027 0 -0.0213" size="0.02525 0.013 0.02125"/>
        <body name="l_hip_roll_link" pos="0 0 -0.0315">
          <joint name="l_hip_roll" axis="-1 0 0"/>
          <inertial pos="-0.0139 0.0001 -0.0182" mass="0.119" diaginertia="2.822e-05 8.635e-05 7.441e-05"/>
          <geom name="l_hip_servos" class="collision" type="box" pos="-0.01745 -0.00275 -0.0135" size="0.0433 0.0231 0.0253"/>
          <body name="l_hip_pitch_link" pos="0 0 0">
            <joint name="l_hip_pitch" axis="0 -1 0"/>
            <inertial pos="0.0003 -0.0007 -0.063" mass="0.119" diaginertia="0.0001059 9.792e-05 3.223e-05"/>
            <geom name="l_thigh" class="collision" type="box" pos="0.0045 0 -0.0553" size="0.0225 0.0265 0.0405"/>
            <body name="l_knee_link" pos="0 0 -0.093">
              <joint name="l_knee" axis="0 -1 0"/>
              <inertial pos="-0.0065 0.0006 -0.054" mass="0.0703" diaginertia="6.253e-05 5.785e-05 1.904e-05"/>
              <geom name="l_shin" class="collision" type="box" pos="-0.0015 0 -0.0465" size="0.0335 0.028 0.0355"/>
              <body name="l_ank_pitch_link" pos="0 0 -0.093">
                <joint name="l_ank_pitch" axis="0 1 0"/>
                <inertial pos="-0.0185 0 5.55112e-17" mass="0.167" diaginertia="3.784e-05 9.244e-05 8.869e-05"/>
                <geom name="l_ankle_servos" class="collision" type="box" pos="-0.01745 -0.00275 0.0133" size="0.0433 0.0231 0.0253"/>
                <body name="l_ank_roll_link" pos="0 0 0">
                  <joint name="l_ank_roll" axis="1 0 0"/>
                  <inertial pos="-0.0005 0.0095 -0.026" mass="0.0794" diaginertia="2.925e-05 7.199e-05 0.0001004"/>
                  <geom name="l_sole" class="sole" type="box" pos="0.00025 0.0105 -0.0295" size="0.052 0.033 0.004"/>
                  <geom name="l_ankle_bracket" class="visual" type="box" pos="0 0.0105 -0.0143" size="0.012 0.033 0.015"/>
                  <site name="l_toe" pos="0.0526 0.0105 -0.0335"/>
                  <site name="l_heel" pos="-0.0521 0.0105 -0.0335"/>
                  <site name="l_sole" pos="0.00025 0.0105 -0.0335"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="r_sho_pitch_link" pos="0 -0.0575 0">
        <joint name="r_sho_pitch" axis="0 -1 0"/>
        <inertial pos="-0.0103 -0.0042 -0.0135" mass="0.0259" diaginertia="1.564e-06 2.903e-06 3.362e-06"/>
        <geom name="r_shoulder" class="collision" type="box" pos="0 -0.01775 -0.007" size="0.0225 0.01775 0.02"/>
        <body name="r_sho_roll_link" pos="0 -0.0245 -0.016" quat="0.92388 -0.382683 0 0">
          <joint name="r_sho_roll" axis="-1 0 0"/>
          <inertial pos="0 2.72187e-18 -0.0362039" mass="0.168" diaginertia="6.474e-05 6.755e-05 3.149e-05"/>
          <geom name="r_upper_arm" class="collision" type="capsule" fromto="0.003 0 -0.008 0.008 0 -0.058" size="0.021"/>
          <body name="r_el_link" pos="0.016 0 -0.06" quat="0.707107 0 -0.707107 0">
            <joint name="r_el" axis="0 -1 0"/>
            <inertial pos="-0.0158018 -0.00933381 -0.0634" mass="0.0592" fullinertia="5.3948e-05 5.9242e-05 1.411e-05 -2.45e-07 -8.25901e-07 -6.39225e-07"/>
            <geom name="r_forearm" class="collision" type="capsule" fromto="-0.015 0 -0.012 -0.015 0 -0.108" size="0.02"/>
            <site name="r_hand" pos="-0.015 0 -0.127"/>
          </body>
        </body>
      </body>
      <body name="r_hip_yaw_link" pos="-0.005 -0.037 -0.0907">
        <joint name="r_hip_yaw" axis="0 0 -1"/>
        <inertial pos="0 0 -0.0213" mass="0.167" diaginertia="2.295e-05 4.243e-05 3.688e-05"/>
        <geom name="r_hip_bracket" class="visual" type="box" pos="0.0027 0 -0.0213" size="0.02525 0.013 0.02125"/>
        <body name="r_hip_roll_link" pos="0 0 -0.0315">
          <joint name="r_hip_roll" axis="-1 0 0"/>
          <inertial pos="-0.0139 -0.0001 -0.0182" mass="0.119" diaginertia="2.822e-05 8.635e-05 7.441e-05"/>
          <geom name="r_hip_servos" class="collision" type="box" pos="-0.01745 0.00275 -0.0135" size="0.0433 0.0231 0.0253"/>
          <body name="r_hip_pitch_link" pos="0 0 0">
            <joint name="r_hip_pitch" axis="0 1 0"/>
            <inertial pos="0.0003 0.0007 -0.063" mass="0.119" diaginertia="0.0001059 9.792e-05 3.223e-05"/>
            <geom name="r_thigh" class="collision" type="box" pos="0.0045 0 -0.0553" size="0.0225 0.0265 0.0405"/>
            <body name="r_knee_link" pos="0 0 -0.093">
              <joint name="r_knee" axis="0 1 0"/>
              <inertial pos="-0.0065 -0.0006 -0.054" mass="0.0703" diaginertia="6.253e-05 5.785e-05 1.904e-05"/>
              <geom name="r_shin" class="collision" type="box" pos="-0.0015 0 -0.0465" size="0.0335 0.028 0.0355"/>
              <body name="r_ank_pitch_link" pos="0 0 -0.093">
                <joint name="r_ank_pitch" axis="0 -1 0"/>
                <inertial pos="-0.0185 0 5.55112e-17" mass="0.167" diaginertia="3.784e-05 9.244e-05 8.869e-05"/>
                <geom name="r_ankle_servos" class="collision" type="box" pos="-0.01745 0.00275 0.0133" size="0.0433 0.0231 0.0253"/>
                <body name="r_ank_roll_link" pos="0 0 0">
                  <joint name="r_ank_roll" axis="1 0 0"/>
                  <inertial pos="-0.0005 -0.0095 -0.026" mass="0.0794" diaginertia="2.925e-05 7.199e-05 0.0001004"/>
                  <geom name="r_sole" class="sole" type="box" pos="0.00025 -0.0105 -0.0295" size="0.052 0.033 0.004"/>
                  <geom name="r_ankle_bracket" class="visual" type="box" pos="0 -0.0105 -0.0143" size="0.012 0.033 0.015"/>
                  <site name="r_toe" pos="0.0526 -0.0105 -0.0335"/>
                  <site name="r_heel" pos="-0.0521 -0.0105 -0.0335"/>
                  <site name="r_sole" pos="0.00025 -0.0105 -0.0335"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <contact>
    <!-- Within one leg the boxes over-fill the links around the knee and ankle horns: they would
         collide inside the servo limits (deep knee bends, steep ankles), the real links nest. -->
    <exclude body1="l_hip_roll_link" body2="l_knee_link"/>
    <exclude body1="l_hip_roll_link" body2="l_ank_pitch_link"/>
    <exclude body1="l_hip_roll_link" body2="l_ank_roll_link"/>
    <exclude body1="l_hip_pitch_link" body2="l_ank_pitch_link"/>
    <exclude body1="l_hip_pitch_link" body2="l_ank_roll_link"/>
    <exclude body1="l_knee_link" body2="l_ank_roll_link"/>
    <exclude body1="r_hip_roll_link" body2="r_knee_link"/>
    <exclude body1="r_hip_roll_link" body2="r_ank_pitch_link"/>
    <exclude body1="r_hip_roll_link" body2="r_ank_roll_link"/>
    <exclude body1="r_hip_pitch_link" body2="r_ank_pitch_link"/>
    <exclude body1="r_hip_pitch_link" body2="r_ank_roll_link"/>
    <exclude body1="r_knee_link" body2="r_ank_roll_link"/>
  </contact>
</mujoco>
