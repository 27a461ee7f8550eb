<?xml version="1.0" encoding="utf-8"?>
<!-- choreo's own model of the SoftBank/Aldebaran NAO V6 (H25), 21 DOF (wrists and hands fixed).
     Written for choreo (Apache-2.0). Link offsets, joint axes, masses, COMs and inertias are figures
     read from the ros-naoqi naoV50 URDF (BSD-3-Clause); V6 head mass/COM, joint ranges and motor
     figures as listed in robots/nao/README.md. Collision geometry: our own primitives (no meshes).
     Units: m, kg, rad. No actuators, no floor: choreo adds both from robot.toml. -->
<mujoco model="nao_v6">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <default>
    <default class="nao">  <!-- robot defaults only (the floor that choreo adds keeps its own) -->
      <geom contype="1" conaffinity="0" condim="3" friction="1 0.005 0.0001" rgba="0.85 0.85 0.87 1"/>
      <site size="0.005" rgba="1 0.3 0.2 1" group="4"/>
      <joint type="hinge" limited="true"/>
      <default class="leg">
        <geom contype="3" conaffinity="2"/>
      </default>
      <default class="sole">
        <geom contype="3" conaffinity="2" rgba="0.3 0.3 0.33 1"/>
      </default>
      <!-- motor type 3, gear ratio 150.27: rotor ~0.9 g cm^2 x ratio^2 -->
      <default class="m3_150">
        <joint armature="0.0020" damping="0.02" frictionloss="0.02"/>
      </default>
      <!-- motor type 3, gear ratio 173.22: rotor ~0.9 g cm^2 x ratio^2 -->
      <default class="m3_173">
        <joint armature="0.0027" damping="0.02" frictionloss="0.02"/>
      </default>
      <!-- motor type 4, gear ratio 150.27: rotor ~1.3 g cm^2 x ratio^2 -->
      <default class="m4_150">
        <joint armature="0.0030" damping="0.02" frictionloss="0.02"/>
      </default>
      <!-- motor type 1, gear ratio 201.3: rotor ~5.0 g cm^2 x ratio^2 -->
      <default class="m1_201">
        <joint armature="0.0202" damping="0.05" frictionloss="0.05"/>
      </default>
      <!-- motor type 5, gear ratio 130.85: rotor ~5.0 g cm^2 x ratio^2 -->
      <default class="m5_131">
        <joint armature="0.0086" damping="0.05" frictionloss="0.05"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="torso" pos="0 0 0.335" childclass="nao">
      <freejoint name="root"/>
      <inertial pos="-0.00413 0 0.04342" mass="1.04956" fullinertia="0.0030836 0.0028835 0.0015924 1.4312e-05 -3.3021e-05 -2.7079e-05"/>
      <geom name="torso_col" type="box" pos="-0.005 0 0.03" size="0.05 0.065 0.09"/>
      <site name="pelvis" pos="0 0 -0.085"/>
      <site name="neck" pos="0 0 0.1265"/>
      <site name="imu" pos="-0.008 0.00606 0.027"/>
      <body name="Neck" pos="0 0 0.1265">
        <joint name="HeadYaw" class="m3_150" axis="0 0 1" range="-2.0857 2.0857"/>
        <inertial pos="-1e-05 0 -0.02742" mass="0.07842" fullinertia="1.6032e-05 1.7039e-05 5.5337e-06 1.57e-09 3.1628e-09 -5.295e-08"/>
        <body name="Head" pos="0 0 0">
          <joint name="HeadPitch" class="m3_173" axis="0 1 0" range="-0.6720 0.5149"/>
          <inertial pos="0.00109 0.00146 0.05719" mass="0.65973" fullinertia="0.0010438 0.00089024 0.0010735 9.5779e-06 5.8166e-06 -3.265e-05"/>
          <geom name="head_col" type="sphere" pos="0 0 0.053" size="0.062"/>
          <site name="head_top" pos="0 0 0.1145"/>
          <site name="gaze" pos="0.05871 0 0.06364"/>
        </body>
      </body>
      <body name="LShoulder" pos="0 0.098 0.1">
        <joint name="LShoulderPitch" class="m4_150" axis="0 1 0" range="-2.0857 2.0857"/>
        <inertial pos="-0.00165 -0.02663 0.00014" mass="0.09304" fullinertia="1.8302e-05 1.3901e-05 2.0186e-05 2.0601e-06 1.8878e-09 -3.6659e-07"/>
        <body name="LBicep" pos="0 0 0">
          <joint name="LShoulderRoll" class="m3_173" axis="0 0 1" range="-0.3142 1.3265"/>
          <inertial pos="0.02455 0.00563 0.0033" mass="0.15777" fullinertia="8.7181e-05 0.00027471 0.00024181 -2.5338e-05 -1.4213e-05 4.7144e-07"/>
          <geom name="l_upper_arm_col" type="capsule" fromto="0.015 0.004 0 0.09 0.013 0" size="0.025"/>
          <body name="LElbow" pos="0.105 0.015 0">
            <joint name="LElbowYaw" class="m3_150" axis="1 0 0" range="-2.0857 2.0857"/>
            <inertial pos="-0.02744 0 -0.00014" mass="0.06483" fullinertia="5.5959e-06 2.6618e-05 2.7629e-05 4.21e-09 2.9224e-07 -1.84e-09"/>
            <body name="LForeArm" pos="0 0 0">
              <joint name="LElbowRoll" class="m3_173" axis="0 0 1" range="-1.5446 -0.0349"/>
              <inertial pos="0.0711877 0.000209135 0.00239386" mass="0.26296" fullinertia="9.4383e-05 0.0004037 0.00039921 1.6413e-05 -9.487e-06 3.2828e-06"/>  <!-- + l_wrist -->
              <geom name="l_forearm_col" type="capsule" fromto="0.01 0 0 0.06 0 0" size="0.024"/>
              <geom name="l_hand_col" type="capsule" fromto="0.07 0 -0.004 0.125 0 -0.012" size="0.02"/>
              <site name="l_wrist" pos="0.05595 0 0"/>
              <site name="l_hand" pos="0.1137 0 -0.01231"/>
            </body>
          </body>
        </body>
      </body>
      <body name="RShoulder" pos="0 -0.098 0.1">
        <joint name="RShoulderPitch" class="m4_150" axis="0 1 0" range="-2.0857 2.0857"/>
        <inertial pos="-0.00165 0.02663 0.00014" mass="0.09304" fullinertia="1.8302e-05 1.3901e-05 2.0186e-05 -2.0601e-06 1.8878e-09 3.6659e-07"/>
        <body name="RBicep" pos="0 0 0">
          <joint name="RShoulderRoll" class="m3_173" axis="0 0 1" range="-1.3265 0.3142"/>
          <inertial pos="0.02455 -0.00563 0.0033" mass="0.15777" fullinertia="0.0001034 0.00027077 0.00025453 5.4885e-05 -1.3264e-05 9.1671e-06"/>
          <geom name="r_upper_arm_col" type="capsule" fromto="0.015 -0.004 0 0.09 -0.013 0" size="0.025"/>
          <body name="RElbow" pos="0.105 -0.015 0">
            <joint name="RElbowYaw" class="m3_150" axis="1 0 0" range="-2.0857 2.0857"/>
            <inertial pos="-0.02744 0 -0.00014" mass="0.06483" fullinertia="5.5959e-06 2.6618e-05 2.7629e-05 4.21e-09 2.9224e-07 -1.84e-09"/>
            <body name="RForeArm" pos="0 0 0">
              <joint name="RElbowRoll" class="m3_173" axis="0 0 1" range="0.0349 1.5446"/>
              <inertial pos="0.0711877 -0.000209135 0.00239386" mass="0.26296" fullinertia="9.4441e-05 0.00040379 0.00039917 -4.9914e-06 -1.0163e-05 3.073e-06"/>  <!-- + r_wrist -->
              <geom name="r_forearm_col" type="capsule" fromto="0.01 0 0 0.06 0 0" size="0.024"/>
              <geom name="r_hand_col" type="capsule" fromto="0.07 0 -0.004 0.125 0 -0.012" size="0.02"/>
              <site name="r_wrist" pos="0.05595 0 0"/>
              <site name="r_hand" pos="0.1137 0 -0.01231"/>
            </body>
          </body>
        </body>
      </body>
      <body name="LPelvis" pos="0 0.05 -0.085">
        <joint name="LHipYawPitch" class="m1_201" axis="0 0.707107 -0.707107" range="-1.1453 0.7407"/>
        <inertial pos="-0.00781 -0.01114 0.02661" mass="0.06981" fullinertia="2.3407e-05 4.7636e-05 4.9702e-05 1.0792e-06 -1.76e-06 2.7606e-06"/>
        <body name="LHip" pos="0 0 0">
          <joint name="LHipRoll" class="m1_201" axis="1 0 0" range="-0.3794 0.7905"/>
          <inertial pos="-0.01549 0.00029 -0.00515" mass="0.14053" fullinertia="2.3844e-05 6.0825e-05 5.4369e-05 -6.5361e-07 7.1289e-06 -2.1407e-07"/>
          <body name="LThigh" pos="0 0 0">
            <joint name="LHipPitch" class="m5_131" axis="0 1 0" range="-1.5359 0.4840"/>
            <inertial pos="0.00138 0.00221 -0.05373" mass="0.38968" fullinertia="0.00050984 0.00046536 0.0003011 2.113e-06 5.6413e-05 -7.9103e-06"/>
            <geom name="l_thigh_col" class="leg" type="capsule" fromto="0 0 -0.015 0 0 -0.085" size="0.034"/>
            <body name="LTibia" pos="0 0 -0.1">
              <joint name="LKneePitch" class="m5_131" axis="0 1 0" range="-0.0923 2.1125"/>
              <inertial pos="0.00453 0.00225 -0.04936" mass="0.30142" fullinertia="0.00044617 0.00038808 0.00018552 3.7058e-06 -3.0901e-05 6.0195e-06"/>
              <geom name="l_shin_col" class="leg" type="capsule" fromto="0 0 -0.01 0 0 -0.075" size="0.03"/>
              <body name="LAnklePitch_link" pos="0 0 -0.1029">
                <joint name="LAnklePitch" class="m5_131" axis="0 1 0" range="-1.1894 0.9226"/>
                <inertial pos="0.00045 0.00029 0.00685" mass="0.13416" fullinertia="3.2203e-05 6.7943e-05 5.4827e-05 -8.8321e-09 4.2755e-06 2.8485e-07"/>
                <body name="l_ankle" pos="0 0 0">
                  <joint name="LAnkleRoll" class="m1_201" axis="1 0 0" range="-0.3978 0.7690"/>
                  <inertial pos="0.0254198 0.00330005 -0.0323906" mass="0.17185" fullinertia="8.7302e-05 0.00035305 0.00041288 8.7197e-06 -2.1062e-06 3.7357e-07"/>
                  <geom name="l_sole_col" class="sole" type="box" pos="0.02 0.0034 -0.03761" size="0.08 0.03 0.0075"/>
                  <site name="l_sole" pos="0 0 -0.04511"/>
                  <site name="l_toe" pos="0.1 0 -0.04511"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="RPelvis" pos="0 -0.05 -0.085">
        <joint name="RHipYawPitch" class="m1_201" axis="0 0.707107 0.707107" range="-1.1453 0.7407"/>
        <inertial pos="-0.00781 0.01114 0.02661" mass="0.06981" fullinertia="3.1877e-05 5.1836e-05 5.3966e-05 -1.0715e-06 -1.7729e-06 -7.0066e-06"/>
        <body name="RHip" pos="0 0 0">
          <joint name="RHipRoll" class="m1_201" axis="1 0 0" range="-0.7905 0.3794"/>
          <inertial pos="-0.01549 -0.00029 -0.00515" mass="0.14053" fullinertia="2.3848e-05 6.0824e-05 5.4373e-05 6.1209e-07 7.1023e-06 2.1239e-07"/>
          <body name="RThigh" pos="0 0 0">
            <joint name="RHipPitch" class="m5_131" axis="0 1 0" range="-1.5359 0.4840"/>
            <inertial pos="0.00138 -0.00221 -0.05373" mass="0.38968" fullinertia="0.00051061 0.0004665 0.00030133 -2.028e-06 5.6989e-05 7.0956e-06"/>
            <geom name="r_thigh_col" class="leg" type="capsule" fromto="0 0 -0.015 0 0 -0.085" size="0.034"/>
            <body name="RTibia" pos="0 0 -0.1">
              <joint name="RKneePitch" class="m5_131" axis="0 1 0" range="-0.1030 2.1201"/>
              <inertial pos="0.00453 -0.00225 -0.04936" mass="0.30142" fullinertia="0.00044692 0.00038771 0.00018374 -3.9687e-06 -3.9401e-05 -5.0003e-06"/>
              <geom name="r_shin_col" class="leg" type="capsule" fromto="0 0 -0.01 0 0 -0.075" size="0.03"/>
              <body name="RAnklePitch_link" pos="0 0 -0.1029">
                <joint name="RAnklePitch" class="m5_131" axis="0 1 0" range="-1.1863 0.9320"/>
                <inertial pos="0.00045 -0.00029 0.00685" mass="0.13416" fullinertia="3.2202e-05 6.7988e-05 5.4875e-05 4.6832e-08 4.2882e-06 -2.7109e-07"/>
                <body name="r_ankle" pos="0 0 0">
                  <joint name="RAnkleRoll" class="m1_201" axis="1 0 0" range="-0.7690 0.3979"/>
                  <inertial pos="0.0254198 -0.00330005 -0.0323906" mass="0.17185" fullinertia="8.7162e-05 0.00035218 0.00041215 -8.5403e-06 -2.3524e-06 -4.8182e-07"/>
                  <geom name="r_sole_col" class="sole" type="box" pos="0.02 -0.0034 -0.03761" size="0.08 0.03 0.0075"/>
                  <site name="r_sole" pos="0 0 -0.04511"/>
                  <site name="r_toe" pos="0.1 0 -0.04511"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- LHipYawPitch and RHipYawPitch share one motor: the two hinges turn together. -->
  <equality>
    <joint name="hip_yaw_pitch_coupling" joint1="RHipYawPitch" joint2="LHipYawPitch" polycoef="0 1 0 0 0"/>
  </equality>
</mujoco>
