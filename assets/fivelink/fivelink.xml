<!--
  fivelink: a planar five-link biped with point feet, modelled on RABBIT.

  Link parameters (RABBIT, as published in
    C. Chevallereau et al., "RABBIT: a testbed for advanced control theory",
    IEEE Control Systems Magazine 23(5):57-79, 2003, and
    E. R. Westervelt, J. W. Grizzle, C. Chevallereau, J. H. Choi, B. Morris,
    "Feedback Control of Dynamic Bipedal Robot Locomotion", CRC Press 2007, ch. 6
    (RABBIT model parameters table)):

    link   mass    length   COM offset                 inertia about COM (about y)
    torso  12 kg   0.625 m  0.24 m above the hip       1.33 kg m^2
    femur  6.8 kg  0.4 m    0.11 m below the hip       0.47 kg m^2
    tibia  3.2 kg  0.4 m    0.24 m below the knee      0.20 kg m^2
    total mass 12 + 2 (6.8 + 3.2) = 32 kg.

  Actuators: RABBIT drives hips and knees through gear ratio 50; rotor inertia ~3.32e-4 kg m^2
  (same sources), reflected to the joint as armature = I_rotor * gear^2 = 3.32e-4 * 2500 = 0.83 kg m^2,
  included on the four actuated joints. Motors here are joint-torque motors (gear 1, ctrl in Nm)
  with ctrlrange +-150 Nm (RABBIT's published joint-torque limit).

  Only the y component of each inertia matters (planar model); Ixx and Izz are set equal to Iyy
  so the tensor is valid.

  Conventions:
    * Motion in the x-z plane (x forward, z up). The torso body frame is at the hip; its first three
      joints are base_x (slide x), base_z (slide z), base_pitch (hinge y) = hzdjax `base: planar`.
      The torso body sits at pos 0 0 0, so base_z qpos IS the hip height (keyframe `stand`).
    * All hinges are about +y: a positive angle moves a link's -z end towards -x (backwards).
      base_pitch > 0 tilts the torso top forward; hip > 0 swings the leg backwards;
      knee > 0 bends the knee like a human knee (shank folds backwards), range 0..2.5 rad.
    * Femur and tibia hang along -z at zero angle; knee 0.4 m below the hip; foot site at the
      tibia end 0.4 m below the knee, identity orientation (z up when standing).
    * Point feet: a sphere of radius 0.015 m centred on each foot site. The floor plane is lowered
      by that radius (at z = -0.015) so that a foot touching the ground has its site at z = 0,
      i.e. the foot site behaves as a point foot on ground level z = 0. Contacts are the explicit
      pairs foot sphere vs floor only (condim 3, friction 0.8, solref 0.004: a stiff contact, time
      constant 4 ms, so a landing foot neither sinks nor slides much); every geom has contype/
      conaffinity 0.
    * Damping 0, no springs, no joint friction: the model is conservative apart from contacts and
      joint limits.
-->
<mujoco model="fivelink">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" gravity="0 0 -9.81"/>

  <default>
    <geom contype="0" conaffinity="0" group="0"/>
    <joint damping="0" stiffness="0" frictionloss="0"/>
    <default class="leg">
      <joint type="hinge" axis="0 1 0" armature="0.83"/>
      <geom type="capsule" size="0.03"/>
    </default>
  </default>

  <visual>
    <global offwidth="1280" offheight="720"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.3 0.4 0.5"
             width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.1"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0 -2 3" dir="0 1 -1.5" directional="true"/>
    <geom name="floor" type="plane" pos="0 0 -0.015" size="0 0 0.05" material="grid"/>

    <body name="torso" pos="0 0 0">
      <joint name="base_x" type="slide" axis="1 0 0"/>
      <joint name="base_z" type="slide" axis="0 0 1"/>
      <joint name="base_pitch" type="hinge" axis="0 1 0"/>
      <inertial pos="0 0 0.24" mass="12" diaginertia="1.33 1.33 1.33"/>
      <geom name="torso" type="capsule" fromto="0 0 0 0 0 0.625" size="0.05" rgba="0.7 0.7 0.7 1"/>
      <site name="torso" pos="0 0 0.24" size="0.02"/>

      <body name="left_femur" pos="0 0 0">
        <joint name="left_hip" class="leg" range="-1.5 1.5"/>
        <inertial pos="0 0 -0.11" mass="6.8" diaginertia="0.47 0.47 0.47"/>
        <geom name="left_femur" class="leg" fromto="0 0 0 0 0 -0.4" rgba="0.2 0.4 0.8 1"/>
        <body name="left_tibia" pos="0 0 -0.4">
          <joint name="left_knee" class="leg" range="0 2.5"/>
          <inertial pos="0 0 -0.24" mass="3.2" diaginertia="0.2 0.2 0.2"/>
          <geom name="left_tibia" class="leg" fromto="0 0 0 0 0 -0.4" size="0.025"
                rgba="0.2 0.4 0.8 1"/>
          <geom name="left_foot" type="sphere" pos="0 0 -0.4" size="0.015" rgba="0.1 0.1 0.1 1"/>
          <site name="left_foot" pos="0 0 -0.4" size="0.01"/>
        </body>
      </body>

      <body name="right_femur" pos="0 0 0">
        <joint name="right_hip" class="leg" range="-1.5 1.5"/>
        <inertial pos="0 0 -0.11" mass="6.8" diaginertia="0.47 0.47 0.47"/>
        <geom name="right_femur" class="leg" fromto="0 0 0 0 0 -0.4" rgba="0.8 0.3 0.2 1"/>
        <body name="right_tibia" pos="0 0 -0.4">
          <joint name="right_knee" class="leg" range="0 2.5"/>
          <inertial pos="0 0 -0.24" mass="3.2" diaginertia="0.2 0.2 0.2"/>
          <geom name="right_tibia" class="leg" fromto="0 0 0 0 0 -0.4" size="0.025"
                rgba="0.8 0.3 0.2 1"/>
          <geom name="right_foot" type="sphere" pos="0 0 -0.4" size="0.015" rgba="0.1 0.1 0.1 1"/>
          <site name="right_foot" pos="0 0 -0.4" size="0.01"/>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <pair name="left_foot_floor" geom1="left_foot" geom2="floor" condim="3"
          friction="0.8 0.8 0.005 0.0001 0.0001" solref="0.004 1"/>
    <pair name="right_foot_floor" geom1="right_foot" geom2="floor" condim="3"
          friction="0.8 0.8 0.005 0.0001 0.0001" solref="0.004 1"/>
  </contact>

  <actuator>
    <motor name="left_hip" joint="left_hip" gear="1" ctrlrange="-150 150"/>
    <motor name="left_knee" joint="left_knee" gear="1" ctrlrange="-150 150"/>
    <motor name="right_hip" joint="right_hip" gear="1" ctrlrange="-150 150"/>
    <motor name="right_knee" joint="right_knee" gear="1" ctrlrange="-150 150"/>
  </actuator>

  <keyframe>
    <!-- qpos: base_x base_z(hip height) base_pitch left_hip left_knee right_hip right_knee.
         Both knees at 0.4 rad; left foot 0.1 m ahead of the hip, right foot 0.1 m behind, both
         foot sites at z = 0 (hip height 0.8 cos(0.2) projected: sqrt((0.8 cos 0.2)^2 - 0.1^2)). -->
    <key name="stand" qpos="0 0.7776499971586982 0 -0.32789070134095755 0.4 -0.07210929865904245 0.4"/>
  </keyframe>
</mujoco>
