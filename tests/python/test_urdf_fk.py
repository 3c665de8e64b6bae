"""A URDF drema did not write (pybullet_data's Franka Panda, OBJ meshes behind package://
URIs) loads into drema, and its forward kinematics matches PyBullet's."""

from __future__ import annotations

import json
import math
import random
from pathlib import Path

import pybullet as pb
import pybullet_data
from conftest import cargo

URDF = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
TOLERANCE = 1e-5  # metres; quaternions to the same order


def pybullet_fk(configs):
    client = pb.connect(pb.DIRECT)
    try:
        robot = pb.loadURDF(str(URDF), useFixedBase=True, physicsClientId=client)
        joints = [
            pb.getJointInfo(robot, i, physicsClientId=client)
            for i in range(pb.getNumJoints(robot, physicsClientId=client))
        ]
        arm = [j[0] for j in joints if j[2] == pb.JOINT_REVOLUTE]
        fingers = [j[0] for j in joints if j[2] == pb.JOINT_PRISMATIC]
        limits = [(joints[i][8], joints[i][9]) for i in arm]
        results = []
        for q in configs:
            for i, qi in zip(arm, q):
                pb.resetJointState(robot, i, qi, physicsClientId=client)
            for i in fingers:
                pb.resetJointState(robot, i, 0.02, physicsClientId=client)
            links = {}
            for j in joints:
                state = pb.getLinkState(
                    robot, j[0], computeForwardKinematics=1, physicsClientId=client
                )
                links[j[12].decode()] = list(state[4]) + list(state[5])
            results.append(links)
        return results, limits
    finally:
        pb.disconnect(client)


def close(a, b):
    dp = math.dist(a[:3], b[:3])
    dot = abs(sum(x * y for x, y in zip(a[3:], b[3:])))
    return dp < TOLERANCE and 1 - dot < TOLERANCE


def test_fk_matches_pybullet_for_100_random_configurations(tmp_path):
    _, limits = pybullet_fk([])
    rng = random.Random(0)
    configs = [[rng.uniform(lo, hi) for lo, hi in limits] for _ in range(100)]
    expected, _ = pybullet_fk(configs)
    path = tmp_path / "configs.json"
    path.write_text(json.dumps(configs))
    run = cargo(
        "run",
        "-q",
        "-p",
        "drema-sim",
        "--example",
        "urdf_fk",
        "--",
        str(URDF),
        str(URDF.parent),
        "panda_grasptarget",
        str(path),
    )
    assert run.returncode == 0, run.stderr
    got = json.loads(run.stdout)
    assert len(got) == 100
    worst = {"chain": 0.0, "rapier": 0.0}
    for drema, bullet in zip(got, expected):
        # Every link on the chain, and every link rapier simulates, sits where PyBullet has it.
        assert {"panda_link7", "panda_hand", "panda_grasptarget"} <= set(drema["chain"])
        assert {"panda_hand", "panda_leftfinger", "panda_rightfinger"} <= set(drema["rapier"])
        for kind in ("chain", "rapier"):
            for link, pose in drema[kind].items():
                if link == "panda_link0":
                    continue
                assert close(pose, bullet[link]), (kind, link, pose, bullet[link])
                worst[kind] = max(worst[kind], math.dist(pose[:3], bullet[link][:3]))
    print(
        f"largest position difference: chain {worst['chain']:.2e} m, rapier {worst['rapier']:.2e} m"
    )
