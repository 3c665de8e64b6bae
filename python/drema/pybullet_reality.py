"""PyBullet as reality: drema's reference tasks laid out in a simulator drema did not write.

The robot is pybullet_data's Franka Panda (``franka_panda/panda.urdf``, its own OBJ meshes
behind ``package://meshes/…``), the physics PyBullet's at 240 Hz, every image PyBullet's own
TinyRenderer (headless, ``ER_TINY_RENDERER``). A task instance — objects, sizes, colours,
placements, the expert's keyframes and the success check — comes from
:func:`drema.tasks.instance`, so the same seed gives the same scene as in the reference suite.

- :meth:`PyBulletReality.record`: the scripted expert executes its keyframes here (PyBullet's
  IK, position control) and the run is written as a ROS 2 bag the way a robot records one —
  ``/joint_states`` and robot_state_publisher's ``/tf`` at 60 Hz, a ``/gripper/open`` command,
  ``/keyframes``, the four policy cameras (front, shoulders, the wrist camera on
  ``panda_hand``) as RealSense-style JPEG colour + millimetre depth — and imported with
  ``drema-cli import ros2``: drema sees only that file, the URDF and its robot.toml.
- :meth:`PyBulletReality.scan`: the reference scan's 120 orbit + 24 robot views (320 × 240,
  55°) rendered here, with PyBullet's segmentation as a segmenter's masks, as a scan bag →
  ``import ros2 --scan``.
- :meth:`PyBulletReality.evaluate`: closed loop. Each step PyBullet renders the policy cameras,
  the policy picks the next keyframe, PyBullet's IK and position control execute it; success
  is the task's own check on PyBullet's object poses.

The controller (per keyframe): a minimum-jerk Cartesian path from the current TCP pose at
0.3 m/s (1.2 rad/s), IK at 60 Hz, then up to 2 s until the TCP is within 1.5 cm and the arm
still, then the gripper (20 N a finger) when it changes — the same rule as drema's executor.
``ignore_collisions`` is not used (PyBullet has no planner here: every path is the straight
one). Needs the ``pybullet`` extra (pybullet, mcap-ros2-support, pillow) and ``drema-cli``
(``DREMA_CLI``, on ``PATH``, or this checkout's ``target/release`` or ``target/debug``).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as pb
import pybullet_data

import drema.tasks
from drema import ros2bag
from drema.tasks import VARIATIONS

PANDA_DIR = Path(pybullet_data.getDataPath()) / "franka_panda"
URDF = PANDA_DIR / "panda.urdf"
ROBOT_TOML = Path(__file__).parent / "assets" / "panda_pybullet.robot.toml"
ARM = [f"panda_joint{i}" for i in range(1, 8)]
FINGERS = ["panda_finger_joint1", "panda_finger_joint2"]
REST = [0.0, 0.1745, 0.0, -0.8727, 0.0, 1.2217, math.pi / 4]
T_HAND_TCP = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.1034], [0, 0, 0, 1.0]])
DT, CONTROL_STEPS = 1.0 / 240.0, 4  # physics at 240 Hz, IK and joint states at 60 Hz
SPEED, TURN = 0.3, 1.2  # m/s and rad/s along the path
REACHED_M, STILL = 0.015, 0.05  # keyframe reached: TCP within 1.5 cm, joints below 0.05 rad/s
FINGER_FORCE = 20.0
SETTLE_S = 0.5  # drema_tasks::evaluate's: solved means still solved once settled
TABLE = ((0.45, 0.0), (0.55, 0.6), 0.025)  # centre xy, half extents xy, half thickness (m)
TABLE_RGB = (150, 120, 90)
ROBOT_LABEL = 1000  # drema's robot label in masks
NEAR, FAR = 0.02, 5.0
# The reference scan (drema_tasks::record::ScanOptions's defaults).
SCAN_VIEWS, SCAN_ROBOT_VIEWS, SCAN_W, SCAN_H, SCAN_FOV = 120, 24, 320, 240, 55.0
TASKS = ("slide_block", "place_cube", "pick_cup", "put_in_box")


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_camera (OpenCV optical frame: x right, y down, z forward) from ``eye`` to
    ``target``, as drema_sim::rig::look_at."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    m = np.eye(4)
    m[:3, :3] = np.stack([right, down, forward], axis=1)
    m[:3, 3] = eye
    return m


def scan_poses() -> list[np.ndarray]:
    """The reference scan's camera poses: 120 views orbiting the table twice while rising
    (0.75 m out, 0.35–0.8 m up), then 24 around the robot."""
    poses = []
    for i in range(SCAN_VIEWS):
        s = i / SCAN_VIEWS
        a = 2 * math.tau * s
        eye = (0.45 + 0.75 * math.cos(a), 0.75 * math.sin(a), 0.35 + 0.45 * s)
        poses.append(look_at(eye, (0.45, 0.0, 0.05)))
    for i in range(SCAN_ROBOT_VIEWS):
        s = i / (max(SCAN_ROBOT_VIEWS, 2) - 1)
        a = math.radians(-100.0 + 200.0 * s)
        poses.append(look_at((math.cos(a), math.sin(a), 0.6 + 0.5 * s), (0.2, 0.0, 0.5)))
    return poses


def _cli() -> str:
    found = os.environ.get("DREMA_CLI") or shutil.which("drema-cli")
    if found:
        return found
    # A checkout's own build (an editable install): the newest of release and debug.
    root = Path(__file__).resolve().parents[2]
    built = [root / "target" / p / "drema-cli" for p in ("release", "debug")]
    built = [p for p in built if p.is_file()]
    if built:
        return str(max(built, key=lambda p: p.stat().st_mtime))
    raise RuntimeError(
        "the PyBullet reality imports its bags with drema-cli, which was not found: set "
        "DREMA_CLI, put drema-cli on PATH (cargo install --path crates/drema-cli) or build it "
        "here (cargo build --release -p drema-cli)"
    )


def import_ros2(
    bag: Path,
    mapping: str,
    out: Path,
    scan: bool,
    robot: tuple[Path, Path] | None = (URDF, ROBOT_TOML),
) -> str:
    """``drema-cli import ros2 [--scan] BAG --map MAP -o OUT --urdf … --robot …`` with
    ``robot``'s URDF and robot.toml (pybullet_data's Panda by default); returns its output.
    With ``robot=None`` the bag is imported with no URDF nor description, as by a user who
    passes none: drema takes its bundled Panda (same joint names). Raises RuntimeError with
    drema's message when it fails."""
    map_file = bag.with_suffix(".map.toml")
    map_file.write_text(mapping)
    given = [] if robot is None else ["--urdf", str(robot[0]), "--robot", str(robot[1])]
    cmd = [_cli(), "import", "ros2", *(["--scan"] if scan else []), str(bag), "--map",
           str(map_file), "-o", str(out), *given, "--package-path", str(PANDA_DIR)]  # fmt: skip
    run = subprocess.run(cmd, capture_output=True, text=True)
    if run.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{run.stderr}")
    return run.stdout + run.stderr


def _quat(m: np.ndarray) -> tuple[float, float, float, float]:
    return tuple(float(v) for v in ros2bag.quat(m[:3, :3]))


def _box_mesh(half, pose):
    """A cuboid's triangles (flat-shaded: 4 vertices a face, counter-clockwise from outside)."""
    verts, normals, idx = [], [], []
    h = np.asarray(half, dtype=np.float64)
    e = np.eye(3)
    for axis in range(3):
        u, v = e[(axis + 1) % 3] * h, e[(axis + 2) % 3] * h  # u × v points along +axis
        for sign in (1.0, -1.0):
            n = e[axis] * sign
            c = n * h
            base = len(verts)
            verts += [c - u - v, c + u - v, c + u + v, c - u + v]
            normals += [n] * 4
            tri = (0, 1, 2, 0, 2, 3) if sign > 0 else (0, 2, 1, 0, 3, 2)
            idx += [base + k for k in tri]
    return _posed(verts, normals, idx, pose)


def _cylinder_mesh(radius, half_height, pose, n=24):
    verts, normals, idx = [], [], []
    for k in range(n):
        a0, a1 = 2 * math.pi * k / n, 2 * math.pi * (k + 1) / n
        p0 = np.array([radius * math.cos(a0), radius * math.sin(a0), 0.0])
        p1 = np.array([radius * math.cos(a1), radius * math.sin(a1), 0.0])
        lo, hi = np.array([0, 0, -half_height]), np.array([0, 0, half_height])
        nm = np.array([math.cos((a0 + a1) / 2), math.sin((a0 + a1) / 2), 0.0])
        base = len(verts)
        verts += [p0 + lo, p1 + lo, p1 + hi, p0 + hi]
        normals += [nm] * 4
        idx += [base, base + 1, base + 2, base, base + 2, base + 3]
        for z, sign in ((hi, 1.0), (lo, -1.0)):
            base = len(verts)
            verts += [z, p0 + z, p1 + z]
            normals += [np.array([0, 0, sign])] * 3
            idx += [base, base + 1, base + 2] if sign > 0 else [base, base + 2, base + 1]
    return _posed(verts, normals, idx, pose)


def _posed(verts, normals, idx, pose):
    r, t = pose[:3, :3], pose[:3, 3]
    return [r @ v + t for v in verts], [r @ n for n in normals], idx


def _flat_mesh(shape, pose=None):
    """Triangles of a primitive or compound shape (drema.tasks.instance's dicts) in the object
    frame: vertices, normals, indices."""
    pose = np.eye(4) if pose is None else pose
    kind = shape["kind"]
    if kind == "cuboid":
        return _box_mesh(shape["half_extents"], pose)
    if kind == "cylinder":
        return _cylinder_mesh(shape["radius"], shape["half_height"], pose)
    if kind == "compound":
        verts, normals, idx = [], [], []
        for part in shape["parts"]:
            v, n, i = _flat_mesh(part["shape"], pose @ np.asarray(part["pose"]))
            idx += [len(verts) + k for k in i]
            verts += v
            normals += n
        return verts, normals, idx
    raise ValueError(f"no PyBullet visual for a {kind} shape")


class Scene:
    """One task instance in a fresh PyBullet world (DIRECT, no GUI): the table, the Panda at
    rest at the origin, the objects."""

    def __init__(self, inst: dict[str, Any]) -> None:
        self.inst = inst
        c = self.c = pb.connect(pb.DIRECT)
        pb.setTimeStep(DT, physicsClientId=c)
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        (tx, ty), (hx, hy), hz = TABLE
        rgba = [v / 255 for v in TABLE_RGB] + [1.0]
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[hx, hy, hz], physicsClientId=c)
        vis = pb.createVisualShape(
            pb.GEOM_BOX, halfExtents=[hx, hy, hz], rgbaColor=rgba, physicsClientId=c
        )
        self.table = pb.createMultiBody(0, col, vis, [tx, ty, -hz], physicsClientId=c)
        pb.changeDynamics(self.table, -1, lateralFriction=1.0, physicsClientId=c)
        self.robot = pb.loadURDF(
            str(URDF), useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c
        )
        n = pb.getNumJoints(self.robot, physicsClientId=c)
        info = [pb.getJointInfo(self.robot, j, physicsClientId=c) for j in range(n)]
        self.joint = {i[1].decode(): i[0] for i in info}
        self.link = {i[12].decode(): i[0] for i in info}
        self.parent = {i[12].decode(): i[16] for i in info}
        self.link_names = [i[12].decode() for i in info]
        self.arm = [self.joint[j] for j in ARM]
        self.fingers = [self.joint[j] for j in FINGERS]
        self.movable = self.arm + self.fingers
        self.lower = [info[j][8] for j in self.movable]
        self.upper = [info[j][9] for j in self.movable]
        self.effort = [info[j][10] for j in self.arm]
        self.hand = self.link["panda_hand"]
        for j in self.fingers:
            pb.changeDynamics(self.robot, j, lateralFriction=1.0, physicsClientId=c)
        for j, q in zip(self.arm, REST):
            pb.resetJointState(self.robot, j, q, physicsClientId=c)
        for j in self.fingers:
            pb.resetJointState(self.robot, j, 0.04, physicsClientId=c)
        # IK on a kinematic copy: iterate PyBullet's IK from the true state until the hand is
        # on target (one call leaves millimetres; three reach 0.1 mm).
        self.ik_c = pb.connect(pb.DIRECT)
        self.ik_robot = pb.loadURDF(str(URDF), useFixedBase=True, physicsClientId=self.ik_c)
        self.objects: dict[str, int] = {}
        self.labels: dict[int, int] = {}
        for o in inst["objects"]:
            body = self._add(o)
            self.objects[o["name"]] = body
            self.labels[body] = o["label"]
        self.q_cmd = list(REST)
        self.gripper_open = True
        self._command(self.q_cmd)
        self._fingers(True)
        self.steps = 0

    def _add(self, o: dict[str, Any]) -> int:
        c, shape = self.c, o["shape"]
        rgba = [v / 255 for v in o["color"]] + [1.0]
        kind = shape["kind"]
        col = -1
        if o["collidable"]:
            if kind == "cuboid":
                col = pb.createCollisionShape(
                    pb.GEOM_BOX, halfExtents=shape["half_extents"], physicsClientId=c
                )
            elif kind == "cylinder":
                col = pb.createCollisionShape(
                    pb.GEOM_CYLINDER, radius=shape["radius"], height=2 * shape["half_height"],
                    physicsClientId=c,
                )  # fmt: skip
            elif kind == "compound":
                parts = shape["parts"]
                if any(p["shape"]["kind"] not in ("cuboid", "cylinder") for p in parts):
                    raise ValueError(f"{o['name']}: compound parts must be cuboids or cylinders")
                col = pb.createCollisionShapeArray(
                    shapeTypes=[pb.GEOM_BOX if p["shape"]["kind"] == "cuboid" else
                                pb.GEOM_CYLINDER for p in parts],
                    halfExtents=[p["shape"].get("half_extents", [0, 0, 0]) for p in parts],
                    radii=[p["shape"].get("radius", 0.0) for p in parts],
                    lengths=[2 * p["shape"].get("half_height", 0.0) for p in parts],
                    collisionFramePositions=[list(np.asarray(p["pose"])[:3, 3]) for p in parts],
                    collisionFrameOrientations=[_quat(np.asarray(p["pose"])) for p in parts],
                    physicsClientId=c,
                )  # fmt: skip
            else:
                raise ValueError(f"{o['name']}: no PyBullet collider for a {kind} shape")
        verts, normals, idx = _flat_mesh(shape)
        vis = pb.createVisualShape(
            pb.GEOM_MESH,
            vertices=[list(map(float, v)) for v in verts],
            normals=[list(map(float, n)) for n in normals],
            indices=idx,
            rgbaColor=rgba,
            physicsClientId=c,
        )
        pose = np.asarray(o["pose"])
        mass = 0.0 if o["fixed"] else o.get("mass_kg", 0.1)
        body = pb.createMultiBody(mass, col, vis, list(pose[:3, 3]), _quat(pose), physicsClientId=c)
        if col >= 0:
            pb.changeDynamics(
                body, -1, lateralFriction=o["friction"], restitution=o["restitution"],
                physicsClientId=c,
            )  # fmt: skip
        return body

    def close(self) -> None:
        pb.disconnect(self.c)
        pb.disconnect(self.ik_c)

    # -- state ------------------------------------------------------------------------------

    def joint_positions(self) -> list[float]:
        states = pb.getJointStates(self.robot, self.movable, physicsClientId=self.c)
        return [s[0] for s in states]

    def _speeds(self, joints) -> list[float]:
        return [abs(s[1]) for s in pb.getJointStates(self.robot, joints, physicsClientId=self.c)]

    def link_pose(self, link: int) -> np.ndarray:
        """T_world_link (URDF link frame), or the base for -1."""
        if link < 0:
            p, q = pb.getBasePositionAndOrientation(self.robot, physicsClientId=self.c)
        else:
            s = pb.getLinkState(
                self.robot, link, computeForwardKinematics=1, physicsClientId=self.c
            )
            p, q = s[4], s[5]
        return ros2bag.matrix(p, q)

    def tcp(self) -> np.ndarray:
        return self.link_pose(self.hand) @ T_HAND_TCP

    def object_poses(self) -> dict[str, np.ndarray]:
        out = {}
        for name, body in self.objects.items():
            p, q = pb.getBasePositionAndOrientation(body, physicsClientId=self.c)
            out[name] = ros2bag.matrix(p, q)
        return out

    def check(self) -> str | None:
        i = self.inst
        return drema.tasks.check(
            i["task"], i["variation"], i["seed"], i["placement"], self.object_poses()
        )

    # -- control ----------------------------------------------------------------------------

    def _command(self, q) -> None:
        pb.setJointMotorControlArray(
            self.robot, self.arm, pb.POSITION_CONTROL, targetPositions=q, forces=self.effort,
            physicsClientId=self.c,
        )  # fmt: skip

    def _fingers(self, open_: bool) -> None:
        pb.setJointMotorControlArray(
            self.robot, self.fingers, pb.POSITION_CONTROL,
            targetPositions=[0.04 if open_ else 0.0] * 2, forces=[FINGER_FORCE] * 2,
            physicsClientId=self.c,
        )  # fmt: skip

    def ik(self, t_world_tcp: np.ndarray) -> list[float]:
        """Arm joint positions putting the TCP at ``t_world_tcp`` (PyBullet's IK, null space
        pulled to the current command)."""
        target = t_world_tcp @ np.linalg.inv(T_HAND_TCP)
        pos, orn = list(target[:3, 3]), _quat(target)
        q = self.q_cmd
        for j, v in zip(self.arm, q):
            pb.resetJointState(self.ik_robot, j, v, physicsClientId=self.ik_c)
        for _ in range(3):
            sol = pb.calculateInverseKinematics(
                self.ik_robot, self.hand, pos, orn,
                lowerLimits=self.lower, upperLimits=self.upper,
                jointRanges=[u - lo for lo, u in zip(self.lower, self.upper)],
                restPoses=list(q) + [0.04, 0.04], maxNumIterations=100,
                residualThreshold=1e-5, physicsClientId=self.ik_c,
            )  # fmt: skip
            q = list(sol[: len(self.arm)])
            for j, v in zip(self.arm, q):
                pb.resetJointState(self.ik_robot, j, v, physicsClientId=self.ik_c)
            s = pb.getLinkState(
                self.ik_robot, self.hand, computeForwardKinematics=1, physicsClientId=self.ik_c
            )
            if math.dist(s[4], pos) < 1e-4:
                break
        return q

    def step(self, n: int = 1, on_step: Callable[[], None] | None = None) -> None:
        for _ in range(n):
            pb.stepSimulation(physicsClientId=self.c)
            self.steps += 1
            if on_step is not None and self.steps % CONTROL_STEPS == 0:
                on_step()

    def execute(self, action: dict[str, Any], on_step: Callable[[], None] | None = None) -> bool:
        """Moves to ``action["t_world_tcp"]`` along a minimum-jerk Cartesian path, waits until
        it is reached (≤ 2 s), then opens or closes the gripper if asked; True when reached."""
        start, target = self.tcp(), np.asarray(action["t_world_tcp"], dtype=np.float64)
        q0, q1 = _quat(start), _quat(target)
        dist = float(np.linalg.norm(target[:3, 3] - start[:3, 3]))
        angle = 2 * math.acos(min(1.0, abs(sum(a * b for a, b in zip(q0, q1)))))
        duration = max(dist / SPEED, angle / TURN, 0.25)
        ticks = math.ceil(duration / (DT * CONTROL_STEPS))
        for tick in range(1, ticks + 1):
            s = min(tick / ticks, 1.0)
            s = s * s * s * (10 - 15 * s + 6 * s * s)
            m = np.eye(4)
            m[:3, 3] = start[:3, 3] + s * (target[:3, 3] - start[:3, 3])
            m[:3, :3] = ros2bag.matrix((0, 0, 0), pb.getQuaternionSlerp(q0, q1, s))[:3, :3]
            self.q_cmd = self.ik(m)
            self._command(self.q_cmd)
            self.step(CONTROL_STEPS, on_step)
        reached = False
        for _ in range(int(2.0 / DT) + 1):
            err = float(np.linalg.norm(self.tcp()[:3, 3] - target[:3, 3]))
            if err < REACHED_M and max(self._speeds(self.arm)) < STILL:
                reached = True
                break
            self.step(1, on_step)
        want = bool(action["gripper_open"])
        if want != self.gripper_open:
            self.gripper_open = want
            self._fingers(want)
            still = 0
            for i in range(int(1.0 / DT)):
                self.step(1, on_step)
                moving = any(v > 1e-3 for v in self._speeds(self.fingers))
                still = 0 if moving else still + 1
                if i > 24 and still > 12:
                    break
        return reached

    def settle(self, on_step: Callable[[], None] | None = None) -> None:
        self.step(round(SETTLE_S / DT), on_step)

    # -- sensing ----------------------------------------------------------------------------

    def render(
        self, t_world_camera: np.ndarray, width: int, height: int, fov_y: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[float]]:
        """TinyRenderer's RGB [H, W, 3] uint8, metric z-depth [H, W] float32 (metres, 0 where
        nothing is seen) and instance labels [H, W] uint16 (objects 1…, robot 1000, table and
        background 0) from a camera at ``t_world_camera`` (OpenCV optical frame), and its
        intrinsics (fx, fy, cx, cy) in drema's convention (pixel centres at integers).

        TinyRenderer samples each pixel at its corner, not its centre, and flips the rows: its
        principal point is at (W/2, H/2 − 1), half a pixel right of and above the image
        centre (W/2 − 0.5, H/2 − 0.5). Measured (tests/python/test_pybullet_reality.py):
        with the centre, the table back-projects 2.4–2.8 mm high; with (W/2, H/2 − 1),
        within 0.05 mm and the cubes' points within 0.1 mm of their faces."""
        t_gl = t_world_camera @ np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV → OpenGL camera
        view = np.linalg.inv(t_gl).T.reshape(-1).tolist()
        proj = pb.computeProjectionMatrixFOV(math.degrees(fov_y), width / height, NEAR, FAR)
        _, _, rgba, depth, seg = pb.getCameraImage(
            width, height, view, proj, renderer=pb.ER_TINY_RENDERER, shadow=0,
            flags=pb.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX, physicsClientId=self.c,
        )  # fmt: skip
        rgb = np.reshape(np.asarray(rgba, dtype=np.uint8), (height, width, 4))[..., :3].copy()
        d = np.reshape(np.asarray(depth, dtype=np.float64), (height, width))
        z = FAR * NEAR / (FAR - (FAR - NEAR) * d)
        z[d >= 0.99999] = 0.0
        z = np.round(z * 1000.0) / 1000.0  # a depth camera's millimetres
        seg = np.reshape(np.asarray(seg, dtype=np.int64), (height, width))
        body = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
        mask = np.zeros((height, width), dtype=np.uint16)
        for b, label in self.labels.items():
            mask[body == b] = label
        mask[body == self.robot] = ROBOT_LABEL
        fy = 0.5 * height / math.tan(0.5 * fov_y)
        return rgb, z.astype(np.float32), mask, [fy, fy, width / 2, height / 2 - 1.0]

    def cameras(self, rig: list[dict[str, Any]]) -> list[tuple[str, np.ndarray]]:
        """The rig's camera poses now: fixed ones as they stand, the wrist one on the hand."""
        hand = self.link_pose(self.hand)
        return [
            (c["name"], np.asarray(c["t_world_camera"]) if "t_world_camera" in c
             else hand @ np.asarray(c["t_hand_camera"]))
            for c in rig
        ]  # fmt: skip

    def tf_messages(self, t_ns: int) -> list[dict]:
        """Every joint's T_parent_child now (what robot_state_publisher publishes)."""
        out = []
        for name in self.link_names:
            parent = self.parent[name]
            pname = "panda_link0" if parent < 0 else self.link_names[parent]
            m = np.linalg.inv(self.link_pose(parent)) @ self.link_pose(self.link[name])
            out.append(ros2bag.tf(pname, name, m, t_ns))
        return out


def _demo_mapping(inst: dict[str, Any], rig: list[dict[str, Any]], tcp_link: str) -> str:
    """The import map of a demo bag; ``tcp_link`` is the description's TCP link (whose pose,
    with the description's offset, is the TCP): ``panda_hand`` for pybullet_data's Panda,
    ``panda_tcp`` for drema's bundled one."""
    text = (
        f'task = "{inst["task"]}"\ninstruction = "{inst["instruction"]}"\n'
        f'variation = {inst["variation"]}\nworld_frame = "world"\ntolerance_s = 0.01\n'
        f'joint_states = "/joint_states"\n\n[tcp]\nlink = "{tcp_link}"\n\n'
        '[gripper]\ntopic = "/gripper/open"\n\n[keyframes]\ntopic = "/keyframes"\n'
    )
    for c in rig:
        n = c["name"]
        text += (
            f'\n[[cameras]]\nname = "{n}"\nimage = "/{n}/color/image_raw/compressed"\n'
            f'depth = "/{n}/aligned_depth_to_color/image_raw"\n'
            f'camera_info = "/{n}/color/camera_info"\n'
        )
    return text


class PyBulletReality:
    """drema's reference tasks in PyBullet (see the module's documentation). ``name`` is
    ``"pybullet"``; the experiment calls :meth:`record`, :meth:`scan` and :meth:`evaluate`."""

    name = "pybullet"
    tasks = TASKS
    package_path = (PANDA_DIR,)

    def __init__(
        self,
        size: int = 128,
        bundled_robot: bool = False,
        robot_files: tuple[Path, Path] | None = None,
    ) -> None:
        """``bundled_robot``: import bags without a URDF, so that drema's world models use its
        bundled Panda (what a user who passes no URDF gets); else with ``robot_files`` (a URDF
        and its robot.toml of the same robot), by default pybullet_data's own. PyBullet itself
        always simulates and renders pybullet_data's Panda."""
        self.size = size
        self.bundled_robot = bundled_robot
        self.robot_files = None if bundled_robot else (robot_files or (URDF, ROBOT_TOML))

    @staticmethod
    def instance(task: str, variation: int, seed: int, placement: str) -> dict[str, Any]:
        inst = drema.tasks.instance(task, variation, seed, placement)
        inst["placement"] = placement
        return inst

    def run_expert(self, inst: dict[str, Any]) -> tuple[bool, Scene]:
        scene = Scene(inst)
        for k in inst["expert"]:
            scene.execute(k)
        scene.settle()
        return scene.check() is None, scene

    def record(
        self, task: str, out: Path, episodes: int, seed: int = 0, size: int | None = None
    ) -> list[Path]:
        """``episodes`` expert demos (seeds ``seed``…, variations cycling, in distribution)
        recorded as ROS 2 bags and imported into ``out``; runs the expert did not solve are
        left out (as drema's recorder does). Returns the episodes written."""
        size = size or self.size
        out.mkdir(parents=True, exist_ok=True)
        rig = drema.tasks.rig(size)
        files = []
        with tempfile.TemporaryDirectory() as tmp:
            for i in range(episodes):
                s = seed + i
                inst = self.instance(task, i % VARIATIONS[task], s, "id")
                bag = Path(tmp) / f"{task}_{s:06d}.mcap"
                if self._record_bag(inst, rig, bag):
                    import_ros2(
                        bag,
                        _demo_mapping(
                            inst, rig, "panda_tcp" if self.bundled_robot else "panda_hand"
                        ),
                        out,
                        scan=False,
                        robot=self.robot_files,
                    )
                    files.append(out / bag.name)
        return files

    def _record_bag(self, inst: dict[str, Any], rig: list[dict[str, Any]], path: Path) -> bool:
        from mcap_ros2.writer import Writer

        scene = Scene(inst)
        t0 = 10**9
        with open(path, "wb") as f:
            w = Writer(f)
            s = ros2bag.register_all(w)

            def now() -> int:
                return t0 + round(scene.steps * DT * 1e9)

            def joint_state() -> None:
                t = now()
                js = {
                    "header": {**ros2bag.stamp(t), "frame_id": ""},
                    "name": ARM + FINGERS,
                    "position": [float(v) for v in scene.joint_positions()],
                    "velocity": [], "effort": [],
                }  # fmt: skip
                w.write_message("/joint_states", s["sensor_msgs/JointState"], js, log_time=t)
                w.write_message(
                    "/tf", s["tf2_msgs/TFMessage"], {"transforms": scene.tf_messages(t)},
                    log_time=t,
                )  # fmt: skip

            def frames() -> None:
                t = now()
                for (name, pose), c in zip(scene.cameras(rig), rig):
                    rgb, depth, _, k = scene.render(pose, c["width"], c["height"], c["fov_y"])
                    ros2bag.write_rgbd(w, s, f"/{name}", f"{name}_optical", t, rgb, depth, k)

            hand_eye = [
                ros2bag.tf("panda_hand", "wrist_optical", np.asarray(c["t_hand_camera"]), t0)
                for c in rig if "t_hand_camera" in c
            ]  # fmt: skip
            statics = [ros2bag.identity_tf("world", "panda_link0", t0)] + hand_eye
            statics += [
                ros2bag.tf("world", f"{c['name']}_optical", np.asarray(c["t_world_camera"]), t0)
                for c in rig if "t_world_camera" in c
            ]  # fmt: skip
            w.write_message(
                "/tf_static", s["tf2_msgs/TFMessage"], {"transforms": statics}, log_time=t0
            )
            w.write_message("/gripper/open", s["std_msgs/Bool"], {"data": True}, log_time=t0)
            joint_state()
            frames()
            for k in inst["expert"]:
                was = scene.gripper_open
                scene.execute(k, joint_state)
                if scene.gripper_open != was:
                    w.write_message(
                        "/gripper/open", s["std_msgs/Bool"], {"data": scene.gripper_open},
                        log_time=now(),
                    )  # fmt: skip
                joint_state()
                w.write_message("/keyframes", s["std_msgs/Empty"], {}, log_time=now())
                frames()
                scene.step(CONTROL_STEPS, joint_state)
            scene.settle()
            ok = scene.check() is None
            w.finish()
        scene.close()
        return ok

    def scan(self, task: str, out: Path, seed: int = 0, variation: int = 0) -> str:
        """The reference scan's 144 views of the instance's scene rendered by PyBullet (its
        segmentation as the masks a segmenter would give), as a scan bag imported into the
        scan episode ``out``. Returns the importer's summary."""
        from mcap_ros2.writer import Writer

        inst = self.instance(task, variation, seed, "id")
        scene = Scene(inst)
        try:
            fy = 0.5 * SCAN_H / math.tan(0.5 * math.radians(SCAN_FOV))
            k = [fy, fy, SCAN_W / 2, SCAN_H / 2 - 1.0]  # TinyRenderer's (see render)
            labels = {o["label"]: o["name"] for o in inst["objects"]} | {ROBOT_LABEL: "robot"}
            with tempfile.TemporaryDirectory() as tmp:
                bag = Path(tmp) / "scan.mcap"
                t0, period = 10**9, 100_000_000
                with open(bag, "wb") as f:
                    w = Writer(f)
                    s = ros2bag.register_all(w)
                    statics = {"transforms": [ros2bag.identity_tf("world", "panda_link0", t0)]}
                    w.write_message("/tf_static", s["tf2_msgs/TFMessage"], statics, log_time=t0)
                    poses = scan_poses()
                    q = [float(v) for v in scene.joint_positions()]
                    for i in range(4 * len(poses) + 1):  # at 40 Hz: the robot holds still
                        t = t0 + i * period // 4
                        js = {"header": {**ros2bag.stamp(t), "frame_id": ""},
                              "name": ARM + FINGERS, "position": q, "velocity": [],
                              "effort": []}  # fmt: skip
                        w.write_message("/joint_states", s["sensor_msgs/JointState"], js,
                                        log_time=t)  # fmt: skip
                    for i, pose in enumerate(poses):
                        t = t0 + i * period + period // 2
                        # A tracked hand-held camera: its pose on /tf just before and after.
                        for dt in (-5_000_000, 5_000_000):
                            msg = {"transforms": [ros2bag.tf("world", "scan_optical", pose,
                                                             t + dt)]}  # fmt: skip
                            w.write_message("/tf", s["tf2_msgs/TFMessage"], msg, log_time=t + dt)
                        rgb, depth, mask, _ = scene.render(
                            pose, SCAN_W, SCAN_H, math.radians(SCAN_FOV)
                        )
                        ros2bag.write_rgbd(w, s, "/scan", "scan_optical", t, rgb, depth, k, mask)
                    w.finish()
                mapping = (
                    f'task = "{task}"\nworld_frame = "world"\njoint_states = "/joint_states"\n'
                    'tolerance_s = 0.02\n\n[[cameras]]\nname = "scan"\n'
                    'image = "/scan/color/image_raw/compressed"\n'
                    'depth = "/scan/aligned_depth_to_color/image_raw"\n'
                    'camera_info = "/scan/color/camera_info"\nmask = "/scan/mask"\n\n'
                    "[mask_labels]\n" + "".join(f'{n} = "{v}"\n' for n, v in labels.items())
                )
                return import_ros2(bag, mapping, out, scan=True, robot=self.robot_files)
        finally:
            scene.close()

    def evaluate(
        self,
        policy: Callable[[dict[str, Any]], dict[str, Any] | None],
        task: str,
        episodes: int = 10,
        seed: int = 1000,
        placement: str = "id",
        max_keyframes: int = 12,
        size: int | None = None,
    ) -> dict[str, Any]:
        """Runs ``policy`` closed-loop on ``episodes`` instances (seeds ``seed``…, variations
        cycling), as :func:`drema.tasks.evaluate` does in the reference suite and with the
        same observation dict; returns ``success_rate`` and every episode's outcome."""
        size = size or self.size
        rig = drema.tasks.rig(size)
        outcomes = []
        for i in range(episodes):
            s = seed + i
            inst = self.instance(task, i % VARIATIONS[task], s, placement)
            scene = Scene(inst)
            try:
                keyframes = 0
                while keyframes < max_keyframes:
                    observation = self.observe(scene, rig, keyframes)
                    action = policy(observation)
                    if action is None:
                        break
                    keyframes += 1
                    scene.execute(action)
                    if scene.check() is None:
                        break
                scene.settle()
                reason = scene.check()
            finally:
                scene.close()
            outcomes.append({
                "seed": s, "variation": inst["variation"], "success": reason is None,
                "keyframes": keyframes, "reason": reason,
            })  # fmt: skip
        solved = sum(o["success"] for o in outcomes)
        return {
            "task": task,
            "placement": placement,
            "success_rate": solved / episodes if episodes else 0.0,
            "outcomes": outcomes,
        }

    def observe(self, scene: Scene, rig: list[dict[str, Any]], keyframe: int) -> dict[str, Any]:
        """The policy's observation now (the dict of :mod:`drema.tasks`)."""
        cameras = {}
        for (name, pose), c in zip(scene.cameras(rig), rig):
            rgb, depth, mask, k = scene.render(pose, c["width"], c["height"], c["fov_y"])
            cameras[name] = {
                "rgb": rgb[None], "depth": depth[None], "mask": mask[None],
                "intrinsics": np.asarray([k], dtype=np.float64), "t_world_camera": pose[None],
            }  # fmt: skip
        return {
            "keyframe_index": keyframe,
            "instruction": scene.inst["instruction"],
            "cameras": cameras,
            "joint_names": ARM + FINGERS,
            "joint_positions": np.asarray(scene.joint_positions()),
            "t_world_tcp": scene.tcp(),
        }


def main(argv: list[str] | None = None) -> None:
    """``python -m drema.pybullet_reality --task slide_block --episodes 10``: the scripted
    expert's success rate in PyBullet (in and out of distribution)."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m drema.pybullet_reality", description=main.__doc__)
    p.add_argument("--task", default="slide_block", choices=TASKS)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--placement", default="id", choices=["id", "ood"])
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    r = PyBulletReality()
    results = []
    for i in range(a.episodes):
        inst = r.instance(a.task, i % VARIATIONS[a.task], a.seed + i, a.placement)
        ok, scene = r.run_expert(inst)
        results.append(ok)
        print(f"seed {a.seed + i}: {'solved' if ok else scene.check()}", flush=True)
        scene.close()
    print(json.dumps({"task": a.task, "solved": sum(results), "episodes": a.episodes}))


if __name__ == "__main__":
    main()
