"""Generate ``digit.xml``, our primitive-geometry MJCF of Agility Digit v3.

The physical figures (masses, COMs, inertias, body frames, joint axes/ranges, springs, armature,
gears, torque limits, loop anchors) are those of the public Digit v3 model; the layout, names and
geometry are ours. Only the LEFT side is tabulated; the right side follows by mirroring across
the sagittal plane (x-z):

* positions, COMs and connect anchors: y -> -y
* full inertia (Ixx Iyy Izz Ixy Ixz Iyz): Ixy and Iyz change sign
* Euler angles (intrinsic xyz, degrees): (a, b, c) -> (-a, b, -c)
* hinge axes unchanged, so the mirrored angle is q_right = -q_left and [lo, hi] -> [-hi, -lo]

Run ``python assets/digit/build_digit.py`` to rewrite ``assets/digit/digit.xml``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

OUT = Path(__file__).with_name("digit.xml")

# Armatures: rotor inertia x gear^2.
ARM_HR, ARM_HY, ARM_PK, ARM_TOE = 0.173823936, 0.067899975, 0.1204731904, 0.036089475

# name: (parent, pos, euler, mass, com, fullinertia (Ixx Iyy Izz Ixy Ixz Iyz)). Left side.
BODIES = {
    "hip_roll": ("torso", (-0.001, 0.091, 0), (21.49994484, -90, 0), 0.915088,
                 (-0.001967, 0.000244, 0.031435),
                 (0.001017, 0.001148, 0.000766, -3e-06, 1.3e-05, -4e-06)),
    "hip_yaw": ("hip_roll", (-0.0505, 0, 0.044), (0, -90, 0), 0.818753,
                (1e-05, -0.001945, 0.042033),
                (0.001627, 0.001929, 0.00077, -1e-06, 2e-06, 5.3e-05)),
    "hip_pitch": ("hip_yaw", (0, 0.004, 0.068), (90, 0, 134.9999776), 6.244279,
                  (0.060537, 0.000521, -0.038857),
                  (0.011533, 0.033345, 0.033958, -0.000171, 0.000148, 0.000178)),
    "achilles_rod": ("hip_pitch", (0, 0, 0.046), (4.089984946, 0.05002908482, -82.27004088),
                     0.178148, (0.2506, 0, 0), (3e-06, 0.004501, 0.004501, 0, 0, 0)),
    "knee": ("hip_pitch", (0.12, 0, 0.0045), (0, 0, -90), 1.227077,
             (0.045641, 0.042154, 0.001657),
             (0.002643, 0.005098, 0.007019, -0.001832, 6.6e-05, 4.5e-05)),
    "shin": ("knee", (0.060677, 0.047406, 0), (0, 0, 0), 0.895793,
             (0.174265, 0.010265, 0.00107),
             (0.001128, 0.022492, 0.022793, 0.001098, 0.000196, -3e-06)),
    "tarsus": ("shin", (0.434759, 0.02, 0), (0, 0, 102.9999562), 1.322865,
               (0.100777, -0.029183, 0.000678),
               (0.000932, 0.016409, 0.016501, 0.00061, 0.000102, 9e-06)),
    "heel_spring": ("tarsus", (-0.01766, -0.029456, 0.00104),
                    (4.470028555, 0.3199786449, 155.799968), 0.230018,
                    (0.049086, 0.004739, -4.5e-05),
                    (5.5e-05, 0.00074, 0.000701, 1.5e-05, 1e-06, 0)),
    "toe_a": ("tarsus", (0.059, -0.034, -0.0276), (180, 0, 88.9599851), 0.139557,
              (0.005161, 1e-06, -0.002248), (2.9e-05, 5.8e-05, 7.4e-05, 0, -4e-06, 0)),
    "toe_a_rod": ("toe_a", (0.057, 0, -0.008), (0.3399877019, 2.140028166, -88.44995297),
                  0.090983, (0.171071, 0, 0), (1e-06, 0.001182, 0.001182, 0, 0, 0)),
    "toe_b": ("tarsus", (0.111, -0.034, 0.0276), (0, 0, -88.9599851), 0.139557,
              (0.005161, 1e-06, -0.002248), (2.9e-05, 5.8e-05, 7.4e-05, 0, -4e-06, 0)),
    "toe_b_rod": ("toe_b", (0.057, 0, -0.008), (-0.220057762, -3.079997902, 88.34004019),
                  0.079507, (0.142991, 0, 0), (1e-06, 0.000768, 0.000768, 0, 0, 0)),
    "toe_pitch": ("tarsus", (0.408, -0.04, 0), (0, 0, 71.75004157), 0.043881,
                  (-0.000141, 2e-06, 3e-06), (5e-06, 8e-06, 4e-06, 0, 0, 0)),
    "toe_roll": ("toe_pitch", (0, 0, 0), (0, 90, 0), 0.531283, (9e-06, -0.028084, -0.023204),
                 (0.00187, 0.001616, 0.000843, 0, 0, 0.000566)),
    "shoulder_roll": ("torso", (-0.001, 0.12, 0.4), (-9.999933098, -90, 0), 0.535396,
                      (-0.000819, -0.003158, 0.023405),
                      (0.000704, 0.00075, 0.000298, 1.4e-05, 1.2e-05, 3.5e-05)),
    "shoulder_pitch": ("shoulder_roll", (-0.00317, -0.011055, 0.0555),
                       (89.99999034, -16.0000415, -44.99997193), 1.440357,
                       (-4.2e-05, -0.061882, -0.073788),
                       (0.006761, 0.002087, 0.005778, -6e-06, -3e-06, -0.002046)),
    "shoulder_yaw": ("shoulder_pitch", (0, -0.165, -0.1), (90, 0, 0), 1.065387,
                     (-3e-05, 0.001937, 0.11407),
                     (0.006967, 0.007003, 0.000673, -1e-06, -1e-06, -1.5e-05)),
    "elbow": ("shoulder_yaw", (0, -0.0385, 0.185), (90, 0, 22.50004688), 0.550582,
              (0.107996, 0.000521, -0.017765),
              (0.000476, 0.009564, 0.009437, -2.9e-05, 0.001403, 9e-06)),
}  # fmt: skip

# name: (type, axis, range deg or None, stiffness, damping, armature, frictionloss). Left side.
JOINTS = {
    "hip_roll": ("hinge", (0, 0, 1), (-60, 60), 0, 1, ARM_HR, 1),
    "hip_yaw": ("hinge", (0, 0, 1), (-40, 40), 0, 1, ARM_HY, 1),
    "hip_pitch": ("hinge", (0, 0, -1), (-60, 90), 0, 1, ARM_PK, 0.5),
    "achilles_rod": ("ball", None, None, 0, 0.01, 0, 0),
    "knee": ("hinge", (0, 0, 1), (-80, 58.4), 0, 1, ARM_PK, 0.5),
    "shin": ("hinge", (0, 0, 1), None, 6000, 0, 0, 0),  # leaf spring, rest at 0
    "tarsus": ("hinge", (0, 0, 1), (-50.3, 71.6), 0, 0.1, 0, 0),
    "heel_spring": ("hinge", (0, 0, 1), (-6, 6), 4375, 0, 0, 0),  # leaf spring, rest at 0
    "toe_a": ("hinge", (0, 0, 1), (-46.2755, 44.9815), 0, 1, ARM_TOE, 1),
    "toe_a_rod": ("ball", None, None, 0, 0.01, 0, 0),
    "toe_b": ("hinge", (0, 0, 1), (-45.8918, 45.5476), 0, 1, ARM_TOE, 1),
    "toe_b_rod": ("ball", None, None, 0, 0.01, 0, 0),
    "toe_pitch": ("hinge", (0, 0, 1), (-44, 34), 0, 0.1, 0, 0),
    "toe_roll": ("hinge", (0, 0, 1), (-37, 33), 0, 0.1, 0, 0),
    "shoulder_roll": ("hinge", (0, 0, 1), (-75, 75), 0, 2, ARM_HR, 2),
    "shoulder_pitch": ("hinge", (0, 0, -1), (-145, 145), 0, 2, ARM_HR, 2),
    "shoulder_yaw": ("hinge", (0, 0, 1), (-100, 100), 0, 2, ARM_HY, 2),
    "elbow": ("hinge", (0, 0, 1), (-77.5, 77.5), 0, 2, ARM_HR, 2),
}

# body: [(geom name or None, type, size, pos, euler)]. Left side; torso geoms are symmetric.
ROD_EULER = (4.000053495, 90, 0)
GEOMS = {
    "torso": [(None, "box", (0.0975, 0.087, 0.245), (0.008, 0, 0.21), (0, 0, 0)),
              (None, "cylinder", (0.05, 0.0325), (0.02, 0, 0.49), (0, 0, 0))],
    "hip_pitch": [(None, "cylinder", (0.05, 0.072), (0, 0, -0.04), (0, 0, 0)),
                  (None, "cylinder", (0.05, 0.072), (0.12, 0, -0.04), (0, 0, 0)),
                  (None, "box", (0.06, 0.05, 0.072), (0.06, 0, -0.04), (0, 0, 0))],
    "achilles_rod": [(None, "capsule", (0.007, 0.25), (0.25, 0, 0), ROD_EULER)],
    "shin": [(None, "cylinder", (0.03, 0.1715), (0.23, 0, 0), (0, 90, 0)),
             (None, "cylinder", (0.05, 0.1), (0.125, 0.009, 0), (90, 83.99999778, 0))],
    "tarsus": [(None, "capsule", (0.02, 0.18), (0.21, -0.03, 0), (0, 90, 0)),
               (None, "box", (0.007, 0.07, 0.03), (-0.07, -0.012, 0),
                (4.999998056, -4.600265621e-05, 64.9999639))],
    "toe_a_rod": [(None, "capsule", (0.007, 0.17), (0.17, 0, 0), ROD_EULER)],
    "toe_b_rod": [(None, "capsule", (0.007, 0.144), (0.144, 0, 0), ROD_EULER)],
    "toe_roll": [("foot", "box", (0.04, 0.1175, 0.0115), (0, -0.0437, -0.0255),
                  (-60.00002314, 0, 0))],
    "shoulder_pitch": [(None, "cylinder", (0.038, 0.07), (0, -0.093, -0.1), (90, 0, 0))],
    "shoulder_yaw": [(None, "cylinder", (0.038, 0.0675), (0, 0, 0.092558), (0, 0, 0)),
                     (None, "cylinder", (0.03, 0.04), (0, 0.0035, 0.185), (90, 0, 22.50004688))],
    "elbow": [(None, "cylinder", (0.013, 0.1565), (0.184, 0.01, -0.026),
               (169.9999264, 78.00000889, -179.9999524)),
              (None, "sphere", (0.015,), (0.37937, 0, -0.061912), (0, 0, 0))],
}  # fmt: skip

TORSO = ((0.001636612541, 0.0002001180789, 0.2593064529), 15.028392,
         (0.3759052548, 0.3441935, 0.09873232746, -8.776732849e-05, 0.008498611229,
          6.621611757e-05))  # fmt: skip

# Loop closures (left): connect name -> (body1, body2 = rod on a ball joint, anchor in body1).
CONNECTS = {
    "achilles": ("heel_spring", "achilles_rod", (0.113789, -0.011056, 0)),
    "toe_a": ("toe_roll", "toe_a_rod", (0.0179, -0.009551, -0.054164)),
    "toe_b": ("toe_roll", "toe_b_rod", (-0.0181, -0.009551, -0.054164)),
}

# Actuators, tree order per side: joint -> (gear, ctrlrange half-width in motor-side Nm).
LEG_MOTORS = {"hip_roll": (80, 1.4125), "hip_yaw": (50, 1.5835307242068533),
              "hip_pitch": (16, 13.557993638726353), "knee": (16, 14.457309387714753),
              "toe_a": (50, 0.8395188473154137), "toe_b": (50, 0.8395188473154137)}  # fmt: skip
ARM_MOTORS = {"shoulder_roll": (80, 1.4125), "shoulder_pitch": (80, 1.4125),
              "shoulder_yaw": (50, 1.5835307242068533), "elbow": (80, 1.4125)}  # fmt: skip

# Standing keyframe (61 numbers, tree order; free base: xyz + quat wxyz). The base height is
# lowered from the reference's 1.03170505 by 4.583 mm, so that both foot-sole sites sit at
# z = 0 (found with mj_forward; tests/test_digit_asset.py checks it).
STAND_Z = 1.02712172
STAND = [
    -1.15798411e-07, -1.47167403e-04, None, 1, 0, 0, 0,
    3.65328531e-01, -4.81742801e-03, 3.26600822e-01, 9.85216950e-01,
    -3.59700630e-05, 3.40017379e-03, 1.71277548e-01, 3.44922327e-01,
    -1.40027780e-03, -3.21033104e-01, -2.45992764e-02, -1.40734801e-01,
    9.97388526e-01, -1.97527213e-04, -2.50431143e-03, 7.21790602e-02,
    1.33677573e-01, 9.97629207e-01, -7.29199205e-05, 3.53712182e-03,
    -6.87273571e-02, 1.42414470e-01, -1.11578104e-02, -1.49942104e-01,
    1.09088992e00, 2.56747509e-03, -1.38794548e-01,
    -3.65328531e-01, 4.81742801e-03, -3.26600822e-01, 9.85216950e-01,
    3.59700630e-05, 3.40017379e-03, -1.71277548e-01, -3.44922327e-01,
    1.40027780e-03, 3.21033104e-01, 2.45992764e-02, 1.40734801e-01,
    9.97388526e-01, 1.97527213e-04, -2.50431143e-03, -7.21790602e-02,
    -1.33677573e-01, 9.97629207e-01, 7.29199205e-05, 3.53712182e-03,
    6.87273571e-02, -1.42414470e-01, 1.11578104e-02, 1.49942104e-01,
    -1.09088992e00, -2.56747509e-03, 1.38794548e-01,
]  # fmt: skip
STAND[2] = STAND_Z


def fmt(*xs: float) -> str:
    """Shortest round-trip repr of each number, no trailing '.0', no '-0'."""
    out = []
    for x in xs:
        s = repr(float(x) + 0.0)
        out.append(s[:-2] if s.endswith(".0") else s)
    return " ".join(out)


def mirror_vec(v):
    return (v[0], -v[1], v[2])


def mirror_euler(e):
    return (-e[0], e[1], -e[2])


def mirror_inertia(i):
    return (i[0], i[1], i[2], -i[3], i[4], -i[5])


def side_tables(side: str):
    """(bodies, joints, geoms, connects) for one side, names prefixed with the side."""
    m = side == "right"
    name = lambda n: n if n == "torso" else f"{side}_{n}"  # noqa: E731
    bodies, joints, geoms, connects = {}, {}, {}, {}
    for n, (parent, pos, euler, mass, com, inertia) in BODIES.items():
        if m:
            pos, euler, com, inertia = (mirror_vec(pos), mirror_euler(euler), mirror_vec(com),
                                        mirror_inertia(inertia))  # fmt: skip
        bodies[name(n)] = (name(parent), pos, euler, mass, com, inertia)
    for n, (jtype, axis, rng, stiff, damp, arm, fric) in JOINTS.items():
        if m and rng is not None:
            rng = (-rng[1], -rng[0])
        joints[name(n)] = (jtype, axis, rng, stiff, damp, arm, fric)
    for n, gl in GEOMS.items():
        if n == "torso":
            continue
        geoms[name(n)] = [
            (gname and f"{side}_{gname}", t, size, mirror_vec(p) if m else p,
             mirror_euler(e) if m else e)
            for gname, t, size, p, e in gl
        ]  # fmt: skip
    for n, (b1, b2, anchor) in CONNECTS.items():
        connects[f"{side}_{n}"] = (name(b1), name(b2), mirror_vec(anchor) if m else anchor)
    return bodies, joints, geoms, connects


def foot_site(side: str):
    """Sole-centre site of the foot box, in toe_roll coordinates: (pos, euler).

    The foot box (half-sizes 0.04 wide, 0.1175 long, 0.0115 thick) is rolled about toe_roll x
    by -60 deg (left). Standing, its +z points up and its -y (left) points forward, so the site
    sits at the bottom-face centre, pos - 0.0115 * z_box, with axes (x, y, z) = (-y_box, x_box,
    z_box), i.e. euler = box euler followed by Rz(-90). The right side is the mirror image.
    """
    _, _, size, pos, euler = GEOMS["toe_roll"][0]
    c, s = np.cos(np.radians(euler[0])), np.sin(np.radians(euler[0]))
    z_box = np.array([0.0, -s, c])  # third column of Rx(euler[0])
    site_pos = np.round(np.asarray(pos, dtype=float) - size[2] * z_box, 10)
    site_euler = (euler[0], 0, -90)
    if side == "right":
        return mirror_vec(site_pos), mirror_euler(site_euler)
    return site_pos, site_euler


def body_xml(bodies, joints, geoms, name, depth, children, sites):
    parent, pos, euler, mass, com, inertia = bodies[name]
    ind = "  " * depth
    lines = [f'{ind}<body name="{name}" pos="{fmt(*pos)}" euler="{fmt(*euler)}">']
    lines.append(f'{ind}  <inertial pos="{fmt(*com)}" mass="{fmt(mass)}" '
                 f'fullinertia="{fmt(*inertia)}"/>')  # fmt: skip
    jtype, axis, rng, stiff, damp, arm, fric = joints[name]
    attrs = f'name="{name}" type="{jtype}"'
    if jtype == "hinge":
        attrs += f' axis="{fmt(*axis)}"'
    if rng is not None:
        attrs += f' range="{fmt(*rng)}"'
    for key, val in (("stiffness", stiff), ("damping", damp), ("armature", arm),
                     ("frictionloss", fric)):  # fmt: skip
        if val:
            attrs += f' {key}="{fmt(val)}"'
    lines.append(f"{ind}  <joint {attrs}/>")
    for gname, t, size, p, e in geoms.get(name, []):
        nm = f'name="{gname}" ' if gname else ""
        cls = "foot" if gname else "visual"
        lines.append(f'{ind}  <geom {nm}class="{cls}" type="{t}" size="{fmt(*size)}" '
                     f'pos="{fmt(*p)}" euler="{fmt(*e)}"/>')  # fmt: skip
    for s in sites.get(name, []):
        lines.append(f"{ind}  {s}")
    for child in children.get(name, []):
        lines += body_xml(bodies, joints, geoms, child, depth + 1, children, sites)
    lines.append(f"{ind}</body>")
    return lines


def build() -> str:
    bodies, joints, geoms, connects, sites = {}, {}, {}, {}, {}
    for side in ("left", "right"):
        for acc, new in zip((bodies, joints, geoms, connects), side_tables(side), strict=True):
            acc.update(new)
        spos, seul = foot_site(side)
        sites[f"{side}_toe_roll"] = [f'<site name="{side}_foot" pos="{fmt(*spos)}" '
                                     f'euler="{fmt(*seul)}" size="0.01"/>']  # fmt: skip
    children = {}
    for n, b in bodies.items():  # dict order = tree order: left leg, left arm, right leg, ...
        children.setdefault(b[0], []).append(n)
    tcom, tmass, tinertia = TORSO
    L = [
        '<mujoco model="digit">',
        "  <!-- Generated by build_digit.py; edit that script, not this file. -->",
        '  <compiler angle="degree" eulerseq="xyz" autolimits="true"/>',
        '  <option timestep="0.001" gravity="0 0 -9.806" solver="Newton" iterations="50" '
        'cone="pyramidal"/>',
        "  <default>",
        '    <joint solreflimit="0.001 1"/>',
        '    <geom contype="0" conaffinity="0" condim="1" friction="0.7 0.01 0.005"/>',
        '    <equality solref="0.002 1" solimp="0.9 0.95 0.001 0.1 2"/>',
        '    <pair condim="3" friction="0.7 0.7 0.005 0.0001 0.0001" solref="0.005 1"/>',
        '    <site group="4" rgba="0.9 0.2 0.1 1"/>',
        '    <default class="visual"><geom group="1" rgba="0.5 0.5 0.5 1"/></default>',
        '    <default class="foot"><geom group="1" rgba="0.3 0.3 0.35 1"/></default>',
        "  </default>",
        "  <asset>",
        '    <texture name="grid" type="2d" builtin="checker" width="512" height="512" '
        'rgb1="0.2 0.2 0.2" rgb2="0.3 0.3 0.3"/>',
        '    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true"/>',
        "  </asset>",
        "  <worldbody>",
        '    <light pos="0 0 4" dir="0 0 -1" directional="true"/>',
        '    <geom name="floor" type="plane" size="0 0 0.05" material="grid"/>',
        f'    <body name="torso" pos="0 0 {fmt(STAND_Z)}">',
        '      <joint name="base" type="free"/>',
        f'      <inertial pos="{fmt(*tcom)}" mass="{fmt(tmass)}" fullinertia="{fmt(*tinertia)}"/>',
        '      <site name="torso" pos="0 0 0" size="0.01"/>',
    ]
    for _, t, size, p, e in GEOMS["torso"]:
        L.append(f'      <geom class="visual" type="{t}" size="{fmt(*size)}" pos="{fmt(*p)}" '
                 f'euler="{fmt(*e)}"/>')  # fmt: skip
    for child in children["torso"]:
        L += body_xml(bodies, joints, geoms, child, 3, children, sites)
    L += ["    </body>", "  </worldbody>", "  <equality>"]
    for n, (b1, b2, anchor) in connects.items():
        L.append(f'    <connect name="{n}" body1="{b1}" body2="{b2}" anchor="{fmt(*anchor)}"/>')
    L += ["  </equality>", "  <contact>"]
    for side in ("left", "right"):
        L.append(f'    <pair name="{side}_foot_floor" geom1="{side}_foot" geom2="floor"/>')
    L += ["  </contact>", "  <actuator>"]
    for side in ("left", "right"):
        for n, (gear, lim) in (LEG_MOTORS | ARM_MOTORS).items():
            j = f"{side}_{n}"
            L.append(f'    <motor name="{j}" joint="{j}" gear="{fmt(gear)}" '
                     f'ctrlrange="{fmt(-lim, lim)}"/>')  # fmt: skip
    L += [
        "  </actuator>",
        "  <keyframe>",
        f'    <key name="stand" qpos="{fmt(*STAND)}" ctrl="{fmt(*[0] * 20)}"/>',
        "  </keyframe>",
        "</mujoco>",
    ]
    return "\n".join(L) + "\n"


if __name__ == "__main__":
    OUT.write_text(build())
    print(f"wrote {OUT}")
