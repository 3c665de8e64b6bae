"""drema's xArm episodes replayed in another simulator: PyBullet, with pybullet_data's
xarm6_with_gripper.urdf, on the true task objects.

What is matched to drema's scene, and how:

- *The arm* follows the episode's joint trajectory (its 60 Hz steps) by PyBullet's position
  control with the trajectory's velocities fed forward, physics at 240 Hz.
- *The gripper* gets drema's commands: closed (0.85 rad) or open (0) from the moment the
  episode reached each keyframe, with the description's effort (1.5 N·m) as the force limit.
  PyBullet ignores `<mimic>`, so the right outer knuckle follows the drive by a gear
  constraint. The URDF is a tree and cannot say
  that each finger is also held by its inner knuckle, so the two parallelograms are closed by
  point-to-point constraints (the real mechanism's pins; without them PyBullet's fingers swing
  and drop the cube).
- *Friction*: drema's rapier scene averages the pair's coefficients (cube 0.5, table 0.5,
  robot 1.0); PyBullet multiplies them, so cube 1.0, table 0.5 and robot 0.75 give the same
  pairs: cube–table 0.5, cube–finger 0.75.
- *Objects*: the reference task's 5 cm, 100 g cubes at the episode's first keyframe poses; the
  flat target markers are not bodies.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as pb
import pybullet_data
from ros2msgs import _quat

URDF = Path(pybullet_data.getDataPath()) / "xarm/xarm6_with_gripper.urdf"
DRIVE_EFFORT = 1.5  # N·m, docs/examples/xarm6/robot.toml
CLOSED = 0.85  # rad, the drive joint's closed position there
FOLLOWERS = [
    "left_finger_joint",
    "left_inner_knuckle_joint",
    "right_outer_knuckle_joint",
    "right_finger_joint",
    "right_inner_knuckle_joint",
]
# The parallelogram's fourth pin, from the URDF's joint origins (gripper base frame, y mirrored
# on the right): outer knuckle pivot A = (0, 0.035, 0.0591), finger pivot B = A + (0, 0.0355,
# 0.0420), inner knuckle pivot C = (0, 0.02, 0.0741); the pin D = C + (B − A) lies at B − A in
# the inner knuckle's frame and at C − A in the finger's.
PIN_IN_INNER = (0.0, 0.035465, 0.042039)
PIN_IN_FINGER = (0.0, -0.015, 0.015)


def _task_goal(episode) -> tuple[str, str, float]:
    """(the object to move, the marker it must reach, the task's tolerance in m)."""
    words = episode.metadata["instruction"].split()
    if episode.metadata["task"] == "place_cube":  # "put the red cube on the target spot"
        return f"{words[2]}_cube", "target_spot", 0.02
    if episode.metadata["task"] == "slide_block":  # "slide the block to the red target"
        return "block", f"{words[-2]}_target", 0.035
    raise ValueError(f"no PyBullet replay for task {episode.metadata['task']}")


def replay(episode) -> dict:
    """Runs `episode` (a drema.Episode of the xArm) in PyBullet. Returns the task's success in
    the episode's own (transformed) frame, the moved object's distance to its target (m), and
    each object's distance from where drema's physics left it (m)."""
    c = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        pb.setTimeStep(1 / 240, physicsClientId=c)
        top = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.6, 0.6, 0.025], physicsClientId=c)
        table = pb.createMultiBody(0, top, basePosition=[0.35, 0, -0.025], physicsClientId=c)
        pb.changeDynamics(table, -1, lateralFriction=0.5, physicsClientId=c)
        robot = pb.loadURDF(str(URDF), useFixedBase=True, physicsClientId=c)
        n = pb.getNumJoints(robot, physicsClientId=c)
        index = {pb.getJointInfo(robot, j, physicsClientId=c)[1].decode(): j for j in range(n)}
        for j in range(-1, n):
            pb.changeDynamics(robot, j, lateralFriction=0.75, physicsClientId=c)
        names = list(episode.joint_names)
        q = np.asarray(episode.joint_positions)
        for name, value in zip(names, q[0]):
            pb.resetJointState(robot, index[name], float(value), physicsClientId=c)
        for side, y in (("left", 1.0), ("right", -1.0)):
            inner, finger = index[f"{side}_inner_knuckle_joint"], index[f"{side}_finger_joint"]
            com_inner = np.array(pb.getDynamicsInfo(robot, inner, physicsClientId=c)[3])
            com_finger = np.array(pb.getDynamicsInfo(robot, finger, physicsClientId=c)[3])
            mirror = np.array([1.0, y, 1.0])
            pin = pb.createConstraint(
                robot, inner, robot, finger, pb.JOINT_POINT2POINT, [0, 0, 0],
                (np.array(PIN_IN_INNER) * mirror - com_inner).tolist(),
                (np.array(PIN_IN_FINGER) * mirror - com_finger).tolist(),
                physicsClientId=c,
            )  # fmt: skip
            pb.changeConstraint(pin, maxForce=1000, physicsClientId=c)
        gear = pb.createConstraint(
            robot, index["drive_joint"], robot, index["right_outer_knuckle_joint"],
            pb.JOINT_GEAR, [0, 1, 0], [0, 0, 0], [0, 0, 0], physicsClientId=c,
        )  # fmt: skip
        pb.changeConstraint(gear, gearRatio=-1, maxForce=100, erp=1, physicsClientId=c)
        for name in FOLLOWERS:
            pb.setJointMotorControl2(
                robot, index[name], pb.VELOCITY_CONTROL, force=0, physicsClientId=c
            )
        box = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.025] * 3, physicsClientId=c)
        bodies = {}
        for name, poses in episode.keyframe_objects.items():
            if not (name.endswith("_cube") or name == "block"):
                continue
            first = np.asarray(poses)[0]
            position = [float(first[0, 3]), float(first[1, 3]), 0.025]
            body = pb.createMultiBody(
                0.1, box, basePosition=position, baseOrientation=_quat(first[:3, :3]),
                physicsClientId=c,
            )  # fmt: skip
            pb.changeDynamics(body, -1, lateralFriction=1.0, physicsClientId=c)
            bodies[name] = body
        arm = [index[name] for name in names[:6]]
        # The gripper command after each keyframe is reached (open before the first).
        reached = np.asarray(episode.keyframe_time_ns)
        opens = np.asarray(episode.keyframe_gripper_open)
        steps = np.asarray(episode.step_time_ns)
        dt = float(np.diff(np.asarray(episode.step_time_ns)).mean()) * 1e-9
        velocity = np.gradient(q[:, :6], dt, axis=0)
        substeps = max(1, round(dt * 240))

        def command_open(t: int) -> bool:
            k = np.searchsorted(reached, steps[t], side="right") - 1
            return True if k < 0 else bool(opens[k])

        for t in range(len(q)):
            pb.setJointMotorControlArray(
                robot, arm, pb.POSITION_CONTROL, targetPositions=q[t, :6].tolist(),
                targetVelocities=velocity[t].tolist(), forces=[200.0] * 6,
                positionGains=[0.5] * 6, velocityGains=[1.0] * 6, physicsClientId=c,
            )  # fmt: skip
            pb.setJointMotorControl2(
                robot, index["drive_joint"], pb.POSITION_CONTROL,
                targetPosition=0.0 if command_open(t) else CLOSED, force=DRIVE_EFFORT,
                physicsClientId=c,
            )  # fmt: skip
            for _ in range(substeps):
                pb.stepSimulation(physicsClientId=c)
        for _ in range(120):  # settle for 0.5 s
            pb.stepSimulation(physicsClientId=c)
        final = {
            name: np.array(pb.getBasePositionAndOrientation(b, physicsClientId=c)[0])
            for name, b in bodies.items()
        }
    finally:
        pb.disconnect(c)
    moved, marker, tolerance = _task_goal(episode)
    target = np.asarray(episode.keyframe_objects[marker])[-1][:3, 3]
    distance = float(np.linalg.norm((final[moved] - target)[:2]))
    off = {
        name: float(np.linalg.norm(p - np.asarray(episode.keyframe_objects[name])[-1][:3, 3]))
        for name, p in final.items()
    }
    return {
        "success": distance < tolerance and final[moved][2] < 0.05,
        "distance": distance,
        "off_drema": off,
    }
