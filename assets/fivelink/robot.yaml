# Planar five-link walker with point feet, modelled on RABBIT (sources in fivelink.xml).
name: fivelink
mjcf: fivelink.xml
base: planar                # base_x (slide x), base_z (slide z), base_pitch (hinge y)
torso_site: torso           # at the torso COM, 0.24 m above the hip
nominal_keyframe: stand
springs: []
locked: []
loops: []
contacts:
  left: {site: left_foot, type: point}
  right: {site: right_foot, type: point}
mirror:
  base_sign_y: false        # planar base: nothing to mirror across the sagittal plane
  joints:
    - [left_hip, right_hip, 1]
    - [left_knee, right_knee, 1]
limits:
  velocity:                 # assumed (not a published RABBIT figure): 10 rad/s at every joint
    left_hip: 10.0
    left_knee: 10.0
    right_hip: 10.0
    right_knee: 10.0
friction: 0.8
