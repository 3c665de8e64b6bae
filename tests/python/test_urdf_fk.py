"""Every arm URDF shipped in pybullet_data (files drema did not write: OBJ/STL meshes behind
package:// URIs and relative paths, mimic joints) loads into drema with the robot description
it infers, and the forward kinematics of every link matches PyBullet's at the zero
configuration and 50 seeded ones: drema's f64 kinematics within 1e-6 m / 1e-5 rad, the rapier
multibody (f32) within 1e-4 m."""

from __future__ import annotations

import json
import math
import random
import xml.etree.ElementTree as ET
from contextlib import contextmanager
from pathlib import Path

import pybullet as pb
import pybullet_data
import pytest
from conftest import cargo

DATA = Path(pybullet_data.getDataPath())
# Every arm in pybullet_data (the rest are legged robots, cars and grippers) but
# kuka_iiwa/model_for_sdf.urdf, whose meshes are not shipped (see the last test).
ARMS = [
    "franka_panda/panda.urdf",
    "kuka_iiwa/model.urdf",
    "kuka_iiwa/model_free_base.urdf",
    "kuka_iiwa/model_vr_limits.urdf",
    "xarm/xarm6_robot.urdf",
    "xarm/xarm6_robot_white.urdf",
    "xarm/xarm6_with_gripper.urdf",
]
CONFIGS = 50
POSITION = 1e-6  # metres, drema's f64 kinematics
ANGLE = 1e-5  # radians
RAPIER_POSITION = 1e-4  # metres, the f32 multibody


def mimics(urdf: Path) -> dict[str, tuple[str, float, float]]:
    """Joint → (leader, multiplier, offset) for every <mimic> (PyBullet ignores them)."""
    out = {}
    for joint in ET.parse(urdf).getroot().iter("joint"):
        m = joint.find("mimic")
        if m is not None:
            out[joint.get("name")] = (
                m.get("joint"),
                float(m.get("multiplier", 1.0)),
                float(m.get("offset", 0.0)),
            )
    return out


@contextmanager
def loaded(urdf: Path):
    """A PyBullet client with `urdf` loaded on a fixed base: (client, body, joint infos)."""
    client = pb.connect(pb.DIRECT)
    try:
        robot = pb.loadURDF(str(urdf), useFixedBase=True, physicsClientId=client)
        n = pb.getNumJoints(robot, physicsClientId=client)
        yield client, robot, [pb.getJointInfo(robot, i, physicsClientId=client) for i in range(n)]
    finally:
        pb.disconnect(client)


def seeded_configs(urdf: Path, seed: int) -> list[dict[str, float]]:
    """The zero configuration and CONFIGS random ones within the joint limits, every mimic joint
    at its leader's value times its multiplier plus its offset."""
    with loaded(urdf) as (_, _, joints):
        pass
    movable = [
        (j[1].decode(), j[8], j[9])
        for j in joints
        if j[2] in (pb.JOINT_REVOLUTE, pb.JOINT_PRISMATIC)
    ]
    follow = mimics(urdf)
    rng = random.Random(seed)
    # The zero configuration, even where it lies outside a joint's limits (model_vr_limits'
    # joint 4): drema's kinematics does not clamp, as PyBullet's reset does not.
    configs = [{name: 0.0 for name, _, _ in movable}]
    for _ in range(CONFIGS):
        q = {}
        for name, lo, hi in movable:
            if hi < lo:  # continuous
                lo, hi = -math.pi, math.pi
            q[name] = rng.uniform(lo, hi)
        configs.append(q)
    for q in configs:
        for name, (leader, a, b) in follow.items():
            q[name] = a * q[leader] + b
    return configs


def within_limits(urdf: Path, q: dict[str, float]) -> bool:
    for joint in ET.parse(urdf).getroot().iter("joint"):
        limit = joint.find("limit")
        name = joint.get("name")
        if joint.get("type") in ("revolute", "prismatic") and limit is not None and name in q:
            if not float(limit.get("lower", 0)) <= q[name] <= float(limit.get("upper", 0)):
                return False
    return True


def pybullet_fk(urdf: Path, configs: list[dict[str, float]]) -> list[dict[str, list[float]]]:
    with loaded(urdf) as (client, robot, joints):
        results = []
        for q in configs:
            for j in joints:
                if j[1].decode() in q:
                    pb.resetJointState(robot, j[0], q[j[1].decode()], physicsClientId=client)
            links = {}
            for j in joints:
                state = pb.getLinkState(
                    robot, j[0], computeForwardKinematics=1, physicsClientId=client
                )
                links[j[12].decode()] = list(state[4]) + list(state[5])
            results.append(links)
        return results


def errors(a: list[float], b: list[float]) -> tuple[float, float]:
    """Position distance (m) and rotation angle (rad) between two [x, y, z, qx, qy, qz, qw]."""
    x1, y1, z1, w1 = a[3:]
    x2, y2, z2, w2 = b[3:]
    # conj(qa) · qb; its vector part's norm is sin(θ/2), well conditioned near zero (acos of
    # the dot product is not).
    w = w1 * w2 + x1 * x2 + y1 * y2 + z1 * z2
    v = (
        w1 * x2 - x1 * w2 - y1 * z2 + z1 * y2,
        w1 * y2 - y1 * w2 - z1 * x2 + x1 * z2,
        w1 * z2 - z1 * w2 - x1 * y2 + y1 * x2,
    )
    return math.dist(a[:3], b[:3]), 2.0 * math.atan2(math.hypot(*v), abs(w))


@pytest.fixture(scope="module")
def built_example():
    run = cargo("build", "-q", "-p", "drema-sim", "--example", "urdf_fk")
    assert run.returncode == 0, run.stderr


def drema_fk(urdf: Path, configs, tmp_path: Path, *extra: str) -> dict:
    path = tmp_path / "configs.json"
    path.write_text(json.dumps(configs))
    run = cargo(
        "run", "-q", "-p", "drema-sim", "--example", "urdf_fk", "--", str(urdf), str(path), *extra
    )
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout) | {"stderr": run.stderr}


@pytest.mark.parametrize("arm", ARMS)
def test_fk_of_every_link_matches_pybullet(arm, tmp_path, built_example):
    urdf = DATA / arm
    configs = seeded_configs(urdf, seed=len(arm))
    expected = pybullet_fk(urdf, configs)
    # No package root given: the meshes are found beside the URDF, as PyBullet finds them,
    # and drema says so; the description is inferred, and drema says what it assumed.
    got = drema_fk(urdf, configs, tmp_path)
    assert "no robot description" in got["stderr"], got["stderr"]
    if "package://" in urdf.read_text():
        assert "URDF's own folder" in got["stderr"], got["stderr"]
    assert len(got["arm_joints"]) in (6, 7), got["arm_joints"]
    if arm == "xarm/xarm6_with_gripper.urdf":
        # The drive joint and its five mimic joints make up the gripper.
        assert got["gripper_joints"][0] == "drive_joint"
        assert len(got["gripper_joints"]) == 6, got["gripper_joints"]
    worst = {"links": [0.0, 0.0], "chain": [0.0, 0.0], "rapier": [0.0, 0.0]}
    for q, drema, bullet in zip(configs, got["configs"], expected):
        # Every link PyBullet places (all but the root) is one drema places.
        assert set(bullet) <= set(drema["links"]), set(bullet) - set(drema["links"])
        assert set(drema["chain"]) - {"tcp"} <= set(drema["links"])
        # The simulated multibody clamps positions to their limits, as a motor would.
        kinds = ("links", "chain", "rapier") if within_limits(urdf, q) else ("links", "chain")
        for kind in kinds:
            for link, pose in drema[kind].items():
                if link not in bullet:
                    continue  # the root (identity) and the TCP
                dp, da = errors(pose, bullet[link])
                limit = RAPIER_POSITION if kind == "rapier" else POSITION
                assert dp < limit, (kind, link, dp, pose, bullet[link])
                assert da < (10 * RAPIER_POSITION if kind == "rapier" else ANGLE), (
                    kind,
                    link,
                    da,
                )
                worst[kind] = [max(worst[kind][0], dp), max(worst[kind][1], da)]
        # rapier simulates every link with a body.
        assert len(drema["rapier"]) >= len(got["arm_joints"]), drema["rapier"].keys()
    print(
        f"{arm}: largest error over {len(configs)} configurations: "
        + ", ".join(f"{k} {p:.1e} m / {a:.1e} rad" for k, (p, a) in worst.items())
    )


def test_the_xarm_example_description_drives_the_pybullet_xarm(tmp_path, built_example):
    """docs/examples/xarm6/robot.toml: the TCP between the xArm's fingertips, its gripper from
    the drive joint (open at 0, closed at 0.85 rad) and its rest posture."""
    description = Path(__file__).resolve().parents[2] / "docs/examples/xarm6/robot.toml"
    urdf = DATA / "xarm/xarm6_with_gripper.urdf"
    configs = seeded_configs(urdf, seed=7)[:5]
    expected = pybullet_fk(urdf, configs)
    got = drema_fk(
        urdf, configs, tmp_path, "--robot", str(description), "--package-path", str(urdf.parent)
    )
    assert "no robot description" not in got["stderr"]
    assert "own folder" not in got["stderr"], got["stderr"]
    for drema, bullet in zip(got["configs"], expected):
        # The TCP lies between the fingertip pads: midway between the two finger links'
        # frames in y, ahead of them along the approach axis.
        left, right = bullet["left_finger"], bullet["right_finger"]
        base = bullet["xarm_gripper_base_link"]
        tcp = drema["chain"]["tcp"]
        mid = [(a + b) / 2 for a, b in zip(left[:3], right[:3])]
        assert math.dist(tcp[:3], base[:3]) > math.dist(mid, base[:3])
        for link, pose in drema["links"].items():
            if link in bullet:
                dp, da = errors(pose, bullet[link])
                assert dp < POSITION and da < ANGLE, (link, dp, da)


def test_an_arm_whose_meshes_are_missing_is_refused_as_pybullet_refuses_it(tmp_path, built_example):
    """kuka_iiwa/model_for_sdf.urdf names meshes/coarse/*.stl, which pybullet_data lacks."""
    urdf = DATA / "kuka_iiwa/model_for_sdf.urdf"
    client = pb.connect(pb.DIRECT)
    try:
        with pytest.raises(pb.error):
            pb.loadURDF(str(urdf), useFixedBase=True, physicsClientId=client)
    finally:
        pb.disconnect(client)
    path = tmp_path / "configs.json"
    path.write_text("[]")
    run = cargo("run", "-q", "-p", "drema-sim", "--example", "urdf_fk", "--", str(urdf), str(path))
    assert run.returncode != 0
    # A relative mesh path is looked for beside the URDF only.
    for needle in ("meshes/coarse/link_0.stl", "not found", str(urdf.parent / "meshes/coarse")):
        assert needle in run.stderr, run.stderr
