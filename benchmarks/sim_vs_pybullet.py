"""drema's simulator and PyBullet side by side on the same pick-and-place.

    python benchmarks/sim_vs_pybullet.py [--runs 10]

Both run the bundled Panda (crates/drema-sim/assets/panda.urdf) on a table with five 5 cm,
100 g cubes, picking one and placing it elsewhere through the same six keyframes, with the same
controller: a minimum-jerk Cartesian path at 0.3 m/s, IK at 60 Hz, physics at 240 Hz, a keyframe
counted as reached within 1.5 cm once the arm has settled, the gripper closing with 20 N per
finger. drema is run through `drema-cli bench sim --json` (release build); PyBullet in this
process, headless (DIRECT). Prints the median wall time per waypoint of each and the ratio.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import pybullet as pb

ROOT = Path(__file__).resolve().parents[1]
URDF = ROOT / "crates" / "drema-sim" / "assets" / "panda.urdf"
REST = [0.0, 0.1745, 0.0, -0.8727, 0.0, 1.2217, 0.7854]
CUBES = [(0.5, 0.0), (0.4, 0.2), (0.4, -0.2), (0.6, 0.15), (0.6, -0.15)]
PLACE = (0.45, -0.05)
DT, STEPS_PER_CONTROL = 1.0 / 240.0, 4
DOWN = pb.getQuaternionFromEuler([math.pi, 0.0, 0.0])


def plan():
    (px, py), (qx, qy) = CUBES[0], PLACE
    return [
        ((px, py, 0.15), True),
        ((px, py, 0.025), False),
        ((px, py, 0.15), False),
        ((qx, qy, 0.15), False),
        ((qx, qy, 0.03), True),
        ((qx, qy, 0.15), True),
    ]


def min_jerk(t):
    t = min(max(t, 0.0), 1.0)
    return t * t * t * (10 - 15 * t + 6 * t * t)


def pybullet_urdf() -> str:
    """The bundled URDF with a negligible inertial on its empty frame links: PyBullet would
    otherwise give each of them 1 kg (rapier drops such links)."""
    text = URDF.read_text()
    tiny = (
        '<inertial><mass value="1e-6"/><inertia ixx="1e-9" ixy="0" ixz="0" iyy="1e-9" '
        'iyz="0" izz="1e-9"/></inertial>'
    )
    text = re.sub(r'<link name="(\w+)"/>', rf'<link name="\1">{tiny}</link>', text)
    text = re.sub(r'(<link name="(panda_link8|panda_tcp)">)\s*</link>', rf"\1{tiny}</link>", text)
    path = Path(tempfile.gettempdir()) / "drema_panda_pybullet.urdf"
    path.write_text(text)
    return str(path)


class PyBulletScene:
    def __init__(self):
        self.c = pb.connect(pb.DIRECT)
        pb.setTimeStep(DT, physicsClientId=self.c)
        pb.setGravity(0, 0, -9.81, physicsClientId=self.c)
        table = pb.createCollisionShape(
            pb.GEOM_BOX, halfExtents=[0.6, 0.6, 0.025], physicsClientId=self.c
        )
        pb.createMultiBody(0, table, basePosition=[0.5, 0, -0.025], physicsClientId=self.c)
        box = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.025] * 3, physicsClientId=self.c)
        self.cubes = [
            pb.createMultiBody(0.1, box, basePosition=[x, y, 0.025], physicsClientId=self.c)
            for x, y in CUBES
        ]
        self.robot = pb.loadURDF(pybullet_urdf(), useFixedBase=True, physicsClientId=self.c)
        joints = [
            pb.getJointInfo(self.robot, i, physicsClientId=self.c)
            for i in range(pb.getNumJoints(self.robot, physicsClientId=self.c))
        ]
        self.arm = [j[0] for j in joints if j[2] == pb.JOINT_REVOLUTE]
        self.fingers = [j[0] for j in joints if j[2] == pb.JOINT_PRISMATIC]
        self.movable = self.arm + self.fingers
        self.lower = [joints[i][8] for i in self.movable]
        self.upper = [joints[i][9] for i in self.movable]
        self.effort = [joints[i][10] for i in self.arm]
        self.tcp = next(j[0] for j in joints if j[12] == b"panda_tcp")
        for i, q in zip(self.arm, REST):
            pb.resetJointState(self.robot, i, q, physicsClientId=self.c)
        for i in self.fingers:
            pb.resetJointState(self.robot, i, 0.04, physicsClientId=self.c)
        self.q_cmd = list(REST)
        self.command(self.q_cmd)
        self.gripper(0.04)
        self.steps = 0

    def command(self, q):
        pb.setJointMotorControlArray(
            self.robot,
            self.arm,
            pb.POSITION_CONTROL,
            targetPositions=q,
            forces=self.effort,
            physicsClientId=self.c,
        )

    def gripper(self, width):
        pb.setJointMotorControlArray(
            self.robot,
            self.fingers,
            pb.POSITION_CONTROL,
            targetPositions=[width] * 2,
            forces=[20.0] * 2,
            physicsClientId=self.c,
        )

    def step(self, n=1):
        for _ in range(n):
            pb.stepSimulation(physicsClientId=self.c)
        self.steps += n

    def tcp_pose(self):
        s = pb.getLinkState(
            self.robot, self.tcp, computeForwardKinematics=1, physicsClientId=self.c
        )
        return s[4], s[5]

    def ik(self, pos, orn):
        rest = self.q_cmd + [0.04, 0.04]
        q = pb.calculateInverseKinematics(
            self.robot,
            self.tcp,
            pos,
            orn,
            lowerLimits=self.lower,
            upperLimits=self.upper,
            jointRanges=[u - lo for lo, u in zip(self.lower, self.upper)],
            restPoses=rest,
            maxNumIterations=100,
            residualThreshold=1e-4,
            physicsClientId=self.c,
        )
        return list(q[: len(self.arm)])

    def joint_speeds(self, joints):
        return [abs(s[1]) for s in pb.getJointStates(self.robot, joints, physicsClientId=self.c)]

    def execute(self, target, gripper_open, was_open):
        start_pos, start_orn = self.tcp_pose()
        distance = math.dist(start_pos, target)
        angle = 2 * math.acos(min(1.0, abs(sum(a * b for a, b in zip(start_orn, DOWN)))))
        duration = max(distance / 0.3, angle / 1.2, 0.25)
        ticks = math.ceil(duration / (DT * STEPS_PER_CONTROL))
        for tick in range(1, ticks + 1):
            s = min_jerk(tick / ticks)
            pos = [a + (b - a) * s for a, b in zip(start_pos, target)]
            orn = pb.getQuaternionSlerp(start_orn, DOWN, s)
            self.q_cmd = self.ik(pos, orn)
            self.command(self.q_cmd)
            self.step(STEPS_PER_CONTROL)
        reached = False
        for _ in range(int(2.0 / DT) + 1):
            pos, _ = self.tcp_pose()
            if math.dist(pos, target) < 0.015 and max(self.joint_speeds(self.arm)) < 0.05:
                reached = True
                break
            self.step()
        if reached and gripper_open != was_open:
            self.gripper(0.04 if gripper_open else 0.0)
            still = 0
            for i in range(int(1.0 / DT)):
                self.step()
                moving = any(v > 1e-3 for v in self.joint_speeds(self.fingers))
                still = 0 if moving else still + 1
                if i > 24 and still > 12:
                    break
        return reached


def run_pybullet(runs):
    times, steps, reached_all, place_error = [], [], True, math.nan
    for _ in range(runs):
        scene = PyBulletScene()
        was_open = True
        for target, gripper_open in plan():
            before = scene.steps
            t0 = time.perf_counter()
            reached_all &= scene.execute(target, gripper_open, was_open)
            times.append(time.perf_counter() - t0)
            steps.append(scene.steps - before)
            was_open = gripper_open
        (x, y, z), _ = pb.getBasePositionAndOrientation(scene.cubes[0], physicsClientId=scene.c)
        place_error = math.dist((x, y, z), (*PLACE, 0.025))
        pb.disconnect(scene.c)
    return {
        "median_waypoint_s": statistics.median(times),
        "median_steps_per_waypoint": statistics.median(steps),
        "all_reached": reached_all,
        "place_error_m": place_error,
    }


def run_drema(runs):
    out = subprocess.run(
        [
            "cargo",
            "run",
            "--release",
            "-q",
            "-p",
            "drema-cli",
            "--",
            "bench",
            "sim",
            "--runs",
            str(runs),
            "--json",
        ],
        cwd=ROOT,
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10)
    args = parser.parse_args()
    drema = run_drema(args.runs)
    bullet = run_pybullet(args.runs)
    ratio = bullet["median_waypoint_s"] / drema["median_waypoint_s"]
    print(f"pick-and-place with 5 cubes, {args.runs} runs x 6 waypoints, median per waypoint:")
    for name, r in (("drema (rapier)", drema), ("PyBullet", bullet)):
        print(
            f"  {name:<15} {r['median_waypoint_s'] * 1e3:8.2f} ms  "
            f"({r['median_steps_per_waypoint']:.0f} steps, all reached: {r['all_reached']}, "
            f"place error {r['place_error_m'] * 1e3:.1f} mm)"
        )
    print(f"  PyBullet / drema = {ratio:.2f}")


if __name__ == "__main__":
    main()
