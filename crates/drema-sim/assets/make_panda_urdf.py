"""Generate panda.urdf, the Franka Emika Panda bundled with drema.

    python crates/drema-sim/assets/make_panda_urdf.py [--primitive-visuals OUT]

Kinematics and joint limits are franka_description / franka_ros public facts (shared PANDA.md);
masses and inertias of links 1-7, hand and fingers come from franka_description's
robots/fer/inertials.yaml. Collision geometry is primitives fitted to each link; the visual
geometry is the Panda's own meshes (`package://drema_panda/meshes/`, written by
make_panda_meshes.py from franka_description's meshes as pybullet_data ships them). The TCP frame
`panda_tcp` sits 0.1034 m along the hand's z axis.

``--primitive-visuals OUT`` writes, to OUT instead, the bundled Panda as it was before
2026-12-25: visual geometry repeating the collision primitives (white links, dark fingers), for
benchmarks/bundled_panda.py's comparison.
"""

import argparse
import math
from pathlib import Path

PI2 = repr(math.pi / 2)
NPI2 = repr(-math.pi / 2)
NPI4 = repr(-math.pi / 4)

# link: (centre of mass xyz, mass kg, (ixx, ixy, ixz, iyy, iyz, izz) kg m^2)
INERTIALS = {
    "panda_link1": (
        "0.00033 -0.02204 -0.04762",
        2.7907,
        (
            0.01564782655,
            0.00000531236,
            -0.00003676721,
            0.01439883526,
            -0.00248480843,
            0.00500443991,
        ),
    ),
    "panda_link2": (
        "0.00038 -0.09211 0.01908",
        2.5420,
        (0.01662427728, 0.00003086077, 0.00000835940, 0.00462501261, 0.00355899830, 0.01545124526),
    ),
    "panda_link3": (
        "0.05152 0.01696 -0.02971",
        2.2513,
        (0.00631741992, 0.00097309955, 0.00292525834, 0.00866285493, 0.00093469224, 0.00657804051),
    ),
    "panda_link4": (
        "-0.05113 0.05825 0.01698",
        2.2037,
        (
            0.00784585566,
            -0.00339591957,
            0.00158704074,
            0.00649543136,
            -0.00181477884,
            0.01003079917,
        ),
    ),
    "panda_link5": (
        "-0.00005 0.03730 -0.09280",
        2.2855,
        (
            0.02297014781,
            -0.00000949345,
            -0.00002063156,
            0.02095060919,
            0.00382345782,
            0.00430606551,
        ),
    ),
    "panda_link6": (
        "0.06572 -0.00371 0.00153",
        1.353,
        (
            0.00087964522,
            -0.00021487814,
            -0.00011911662,
            0.00277796968,
            0.00001274322,
            0.00286701969,
        ),
    ),
    "panda_link7": (
        "0.00089 -0.00044 0.05491",
        0.35973,
        (0.00019541063, 0.00000165231, 0.00000148826, 0.00019210361, -0.00000131132, 0.00017936256),
    ),
    "panda_hand": ("-0.01 0 0.03", 0.73, (0.001, 0, 0, 0.0025, 0, 0.0017)),
    "panda_leftfinger": ("0 0 0", 0.015, (2.375e-06, 0, 0, 2.375e-06, 0, 7.5e-07)),
    "panda_rightfinger": ("0 0 0", 0.015, (2.375e-06, 0, 0, 2.375e-06, 0, 7.5e-07)),
    # The base is fixed to the world; its inertial only matters to simulators that want one.
    "panda_link0": ("-0.04 0 0.06", 2.8142, (0.013, 0, 0, 0.0165, 0, 0.0203)),
}

# link: [(primitive, attributes, origin xyz, origin rpy)] in the link's frame, metres.
COLLISIONS = {
    "panda_link0": [("cylinder", 'radius="0.09" length="0.14"', "-0.04 0 0.07", "0 0 0")],
    "panda_link1": [("capsule", 'radius="0.06" length="0.2"', "0 0 -0.1", "0 0 0")],
    "panda_link2": [("capsule", 'radius="0.06" length="0.12"', "0 -0.06 0", f"{PI2} 0 0")],
    "panda_link3": [
        ("capsule", 'radius="0.06" length="0.14"', "0 0 -0.07", "0 0 0"),
        ("sphere", 'radius="0.055"', "0.0825 0 0", "0 0 0"),
    ],
    "panda_link4": [("capsule", 'radius="0.055" length="0.1"', "0 0.05 0", f"{PI2} 0 0")],
    "panda_link5": [
        ("capsule", 'radius="0.05" length="0.16"', "0 0.03 -0.13", "0 0 0"),
        ("sphere", 'radius="0.055"', "0 0 0", "0 0 0"),
    ],
    "panda_link6": [("capsule", 'radius="0.05" length="0.088"', "0.044 0 0", f"0 {PI2} 0")],
    "panda_link7": [("cylinder", 'radius="0.045" length="0.08"', "0 0 0.05", "0 0 0")],
    "panda_hand": [("box", 'size="0.06 0.2 0.06"', "0 0 0.03", "0 0 0")],
    # Finger pads: inner faces on the finger frame's y = 0 plane, tips at 0.1084 m on the hand.
    "panda_leftfinger": [("box", 'size="0.02 0.012 0.044"', "0 0.006 0.028", "0 0 0")],
    "panda_rightfinger": [("box", 'size="0.02 0.012 0.044"', "0 -0.006 0.028", "0 0 0")],
}

LINKS = [
    "panda_link0",
    "panda_link1",
    "panda_link2",
    "panda_link3",
    "panda_link4",
    "panda_link5",
    "panda_link6",
    "panda_link7",
    "panda_link8",
    "panda_hand",
    "panda_leftfinger",
    "panda_rightfinger",
    "panda_tcp",
]

# name, parent, child, xyz, rpy, (lower, upper, effort, velocity)
ARM_JOINTS = [
    (
        "panda_joint1",
        "panda_link0",
        "panda_link1",
        "0 0 0.333",
        "0 0 0",
        (-2.8973, 2.8973, 87, 2.175),
    ),
    (
        "panda_joint2",
        "panda_link1",
        "panda_link2",
        "0 0 0",
        f"{NPI2} 0 0",
        (-1.7628, 1.7628, 87, 2.175),
    ),
    (
        "panda_joint3",
        "panda_link2",
        "panda_link3",
        "0 -0.316 0",
        f"{PI2} 0 0",
        (-2.8973, 2.8973, 87, 2.175),
    ),
    (
        "panda_joint4",
        "panda_link3",
        "panda_link4",
        "0.0825 0 0",
        f"{PI2} 0 0",
        (-3.0718, -0.0698, 87, 2.175),
    ),
    (
        "panda_joint5",
        "panda_link4",
        "panda_link5",
        "-0.0825 0.384 0",
        f"{NPI2} 0 0",
        (-2.8973, 2.8973, 12, 2.61),
    ),
    (
        "panda_joint6",
        "panda_link5",
        "panda_link6",
        "0 0 0",
        f"{PI2} 0 0",
        (-0.0175, 3.7525, 12, 2.61),
    ),
    (
        "panda_joint7",
        "panda_link6",
        "panda_link7",
        "0.088 0 0",
        f"{PI2} 0 0",
        (-2.8973, 2.8973, 12, 2.61),
    ),
]


# link: (mesh file in drema_panda/meshes/, rpy of the visual) — franka_description's visual
# origins are identity except the right finger's, the left finger's mesh turned about z.
VISUALS = {
    **{f"panda_link{k}": (f"link{k}.obj", "0 0 0") for k in range(8)},
    "panda_hand": ("hand.obj", "0 0 0"),
    "panda_leftfinger": ("finger.obj", "0 0 0"),
    "panda_rightfinger": ("finger.obj", f"0 0 {math.pi!r}"),
}


def link(name: str, primitive_visuals: bool = False) -> str:
    out = [f'  <link name="{name}">']
    if name in INERTIALS:
        xyz, m, (ixx, ixy, ixz, iyy, iyz, izz) = INERTIALS[name]
        out += [
            "    <inertial>",
            f'      <origin xyz="{xyz}" rpy="0 0 0"/>',
            f'      <mass value="{m}"/>',
            f'      <inertia ixx="{ixx}" ixy="{ixy}" ixz="{ixz}" iyy="{iyy}" iyz="{iyz}" '
            f'izz="{izz}"/>',
            "    </inertial>",
        ]
    if name in VISUALS and not primitive_visuals:
        mesh, rpy = VISUALS[name]
        # No URDF material: the mesh's own (MTL) colours are the link's.
        out += [
            "    <visual>",
            f'      <origin xyz="0 0 0" rpy="{rpy}"/>',
            f'      <geometry><mesh filename="package://drema_panda/meshes/{mesh}"/></geometry>',
            "    </visual>",
        ]
    for kind, attrs, xyz, rpy in COLLISIONS.get(name, []):
        tags = ("visual", "collision") if primitive_visuals else ("collision",)
        for tag in tags:
            out += [
                f"    <{tag}>",
                f'      <origin xyz="{xyz}" rpy="{rpy}"/>',
                f"      <geometry><{kind} {attrs}/></geometry>",
            ]
            if tag == "visual":
                material = "panda_dark" if "finger" in name else "panda_white"
                out.append(f'      <material name="{material}"/>')
            out.append(f"    </{tag}>")
    out.append("  </link>")
    return "\n".join(out)


def joint(name, kind, parent, child, xyz, rpy, axis=None, limit=None, extra=""):
    out = [
        f'  <joint name="{name}" type="{kind}">',
        f'    <parent link="{parent}"/>',
        f'    <child link="{child}"/>',
        f'    <origin xyz="{xyz}" rpy="{rpy}"/>',
    ]
    if axis:
        out.append(f'    <axis xyz="{axis}"/>')
    if limit:
        lo, hi, effort, velocity = limit
        out.append(
            f'    <limit lower="{lo}" upper="{hi}" effort="{effort}" velocity="{velocity}"/>'
        )
    if extra:
        out.append(extra)
    out.append("  </joint>")
    return "\n".join(out)


PRIMITIVE_NOTE = [
    "     Collision (and visual) geometry are primitives fitted to each link; the TCP frame",
]
MESH_NOTE = [
    "     Collision geometry is primitives fitted to each link; visual geometry is the",
    "     Panda's own meshes (franka_description, Apache-2.0, as pybullet_data ships",
    "     them), decimated: package://drema_panda/meshes/ (built into drema). The TCP frame",
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--primitive-visuals", type=Path, default=None, metavar="OUT")
    a = ap.parse_args()
    primitive = a.primitive_visuals is not None
    parts = [
        '<?xml version="1.0"?>',
        "<!-- Franka Emika Panda bundled with drema. Kinematics and joint limits:",
        "     franka_description and franka_ros (public facts, see shared PANDA.md); masses and",
        "     inertias of links 1-7, hand and fingers: franka_description fer/inertials.yaml.",
        *(PRIMITIVE_NOTE if primitive else MESH_NOTE),
        "     panda_tcp sits 0.1034 m along the hand z axis, between the fingertips.",
        "     Generated by crates/drema-sim/assets/make_panda_urdf.py. -->",
        '<robot name="panda">',
    ]
    if primitive:
        parts += [
            '  <material name="panda_white"><color rgba="0.92 0.92 0.92 1"/></material>',
            '  <material name="panda_dark"><color rgba="0.2 0.2 0.2 1"/></material>',
        ]
    parts += [link(n, primitive) for n in LINKS]
    for name, parent, child, xyz, rpy, limit in ARM_JOINTS:
        parts.append(joint(name, "revolute", parent, child, xyz, rpy, "0 0 1", limit))
    parts.append(joint("panda_joint8", "fixed", "panda_link7", "panda_link8", "0 0 0.107", "0 0 0"))
    parts.append(
        joint("panda_hand_joint", "fixed", "panda_link8", "panda_hand", "0 0 0", f"0 0 {NPI4}")
    )
    parts.append(
        joint(
            "panda_finger_joint1",
            "prismatic",
            "panda_hand",
            "panda_leftfinger",
            "0 0 0.0584",
            "0 0 0",
            "0 1 0",
            (0.0, 0.04, 20, 0.2),
        )
    )
    parts.append(
        joint(
            "panda_finger_joint2",
            "prismatic",
            "panda_hand",
            "panda_rightfinger",
            "0 0 0.0584",
            "0 0 0",
            "0 -1 0",
            (0.0, 0.04, 20, 0.2),
            '    <mimic joint="panda_finger_joint1"/>',
        )
    )
    parts.append(
        joint("panda_tcp_joint", "fixed", "panda_hand", "panda_tcp", "0 0 0.1034", "0 0 0")
    )
    parts.append("</robot>\n")
    out = a.primitive_visuals or Path(__file__).parent / "panda.urdf"
    out.write_text("\n".join(parts))


if __name__ == "__main__":
    main()
