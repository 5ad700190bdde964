# Digit v3: how hzdjax uses digit.xml (schema: assets/README.md).
name: digit
mjcf: digit.xml
base: free
torso_site: torso
nominal_keyframe: stand
springs:                    # leaf springs (stiffness 6000 / 4375 Nm/rad, rest at 0)
  - left_shin
  - left_heel_spring
  - right_shin
  - right_heel_spring
locked:                     # arms held at the stand pose while walking
  - left_shoulder_roll
  - left_shoulder_pitch
  - left_shoulder_yaw
  - left_elbow
  - right_shoulder_roll
  - right_shoulder_pitch
  - right_shoulder_yaw
  - right_elbow
loops:
  - connect: left_achilles
    rod: left_achilles_rod
  - connect: left_toe_a
    rod: left_toe_a_rod
  - connect: left_toe_b
    rod: left_toe_b_rod
  - connect: right_achilles
    rod: right_achilles_rod
  - connect: right_toe_a
    rod: right_toe_a_rod
  - connect: right_toe_b
    rod: right_toe_b_rod
contacts:
  left: {site: left_foot, type: flat, half_length: 0.1175, half_width: 0.04}
  right: {site: right_foot, type: flat, half_length: 0.1175, half_width: 0.04}
mirror:
  base_sign_y: true
  # Every hinge: the right frames are the mirror images of the left ones with unchanged axes,
  # so q_right = -q_left. Ball joints (the rods): sign -1 means the quaternion
  # (w, x, y, z) -> (w, -x, y, -z).
  joints:
    - [left_hip_roll, right_hip_roll, -1]
    - [left_hip_yaw, right_hip_yaw, -1]
    - [left_hip_pitch, right_hip_pitch, -1]
    - [left_achilles_rod, right_achilles_rod, -1]    # ball
    - [left_knee, right_knee, -1]
    - [left_shin, right_shin, -1]
    - [left_tarsus, right_tarsus, -1]
    - [left_heel_spring, right_heel_spring, -1]
    - [left_toe_a, right_toe_a, -1]
    - [left_toe_a_rod, right_toe_a_rod, -1]    # ball
    - [left_toe_b, right_toe_b, -1]
    - [left_toe_b_rod, right_toe_b_rod, -1]    # ball
    - [left_toe_pitch, right_toe_pitch, -1]
    - [left_toe_roll, right_toe_roll, -1]
    - [left_shoulder_roll, right_shoulder_roll, -1]
    - [left_shoulder_pitch, right_shoulder_pitch, -1]
    - [left_shoulder_yaw, right_shoulder_yaw, -1]
    - [left_elbow, right_elbow, -1]
limits:
  base:                     # rad, torso orientation while walking (gait design; the mirror
    yaw: 0.05               # flips yaw and roll, so they are symmetric): without them the
    roll: 0.05              # torque-optimal gaits swing the torso +-13 deg in yaw, 16 in roll
  velocity:                 # rad/s: max motor rpm / gear (hip roll and yaw uncertain)
    left_hip_roll: 4.58
    left_hip_yaw: 7.33
    left_hip_pitch: 8.51
    left_knee: 8.51
    left_toe_a: 11.52
    left_toe_b: 11.52
    left_shoulder_roll: 4.58
    left_shoulder_pitch: 4.58
    left_shoulder_yaw: 7.33
    left_elbow: 4.58
    right_hip_roll: 4.58
    right_hip_yaw: 7.33
    right_hip_pitch: 8.51
    right_knee: 8.51
    right_toe_a: 11.52
    right_toe_b: 11.52
    right_shoulder_roll: 4.58
    right_shoulder_pitch: 4.58
    right_shoulder_yaw: 7.33
    right_elbow: 4.58
friction: 0.7
