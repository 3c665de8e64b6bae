"""An xArm 6 scene from another simulator, as a new user brings one: PyBullet renders
pybullet_data's xArm 6 with its gripper (its own meshes, its own TinyRenderer shading) standing
on a table among three boxes, from twelve fixed cameras that drema's recorder does not take.
The RGB-D frames, the cameras' tf and the arm's joint states go into a ROS 2 bag; `import ros2
--scan --urdf --robot` and `build` must remove the xArm — posed mid-reach above the boxes, its
gripper half closed — and find exactly the three boxes, where PyBullet put them, at their size.
drema wrote none of it: not the scene, not the images, not the URDF."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest
from conftest import PYBULLET_DATA as DATA
from conftest import ROOT, drema_cli
from pybullet_xarm import FOLLOWERS, URDF
from ros2msgs import rig_map

ROBOT = ROOT / "docs/examples/xarm6/robot.toml"
W, H, FOV, NEAR, FAR = 320, 240, 55.0, 0.05, 4.0
# The arm reaches down beside the red box (its fingertips a few cm above the table, 7 cm from
# the box), the gripper half closed.
ARM = {"joint1": 0.25, "joint2": 0.0, "joint3": -0.6, "joint4": 0.3, "joint5": 1.0}
ARM.update({"joint6": -0.4, "drive_joint": 0.4})
# name: (centre x, y in the world [m], half extents [m], yaw [rad], RGBA)
BOXES = {
    "red": ((0.42, 0.12), (0.025, 0.025, 0.025), 0.3, (0.85, 0.12, 0.1, 1)),
    "green": ((0.50, -0.14), (0.03, 0.02, 0.02), -0.5, (0.15, 0.7, 0.2, 1)),
    "blue": ((0.30, -0.05), (0.02, 0.02, 0.035), 0.0, (0.1, 0.25, 0.85, 1)),
}


def render_scene():
    """PyBullet's scene, its twelve cameras' RGB, metric z-depth and T_world_camera (OpenCV
    optical frames), the intrinsics (fx, fy, cx, cy; pixel centres at integers), and the
    boxes' true poses."""
    c = pb.connect(pb.DIRECT)
    try:
        # A 1.2 m x 1.2 m table, its top at z = 0 (drema's world: z up, base at the origin).
        top = pb.createVisualShape(
            pb.GEOM_BOX, halfExtents=[0.6, 0.6, 0.02], rgbaColor=[0.72, 0.6, 0.45, 1],
            physicsClientId=c,
        )  # fmt: skip
        pb.createMultiBody(0, -1, top, basePosition=[0.3, 0, -0.02], physicsClientId=c)
        robot = pb.loadURDF(str(URDF), useFixedBase=True, physicsClientId=c)
        index = {
            pb.getJointInfo(robot, j, physicsClientId=c)[1].decode(): j
            for j in range(pb.getNumJoints(robot, physicsClientId=c))
        }
        # The knuckles and fingers follow the drive joint as the URDF's mimic tags say (all
        # with multiplier 1).
        q = dict(ARM)
        q.update({name: ARM["drive_joint"] for name in FOLLOWERS})
        for name, value in q.items():
            pb.resetJointState(robot, index[name], value, physicsClientId=c)
        truth = {}
        for name, ((x, y), half, yaw, rgba) in BOXES.items():
            shape = pb.createVisualShape(
                pb.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=c
            )
            orn = pb.getQuaternionFromEuler([0, 0, yaw])
            pb.createMultiBody(
                0, -1, shape, basePosition=[x, y, half[2]], baseOrientation=orn,
                physicsClientId=c,
            )  # fmt: skip
            truth[name] = (np.array([x, y, half[2]]), np.array(half))
        proj = pb.computeProjectionMatrixFOV(FOV, W / H, NEAR, FAR)
        p = np.reshape(proj, (4, 4)).T
        fx, fy = p[0, 0] * W / 2, p[1, 1] * H / 2
        k = (fx, fy, W / 2 - 0.5, H / 2 - 0.5)
        views = []
        for i in range(12):
            a = 2 * math.pi * i / 12 + 0.2
            r, z = (0.55, 0.4) if i % 2 else (0.45, 0.65)
            eye = [0.38 + r * math.cos(a), r * math.sin(a), z]
            target = [0.4, 0.0, 0.03]
            view = pb.computeViewMatrix(eye, target, [0, 0, 1])
            _, _, rgba, depth, _ = pb.getCameraImage(
                W, H, view, proj, renderer=pb.ER_TINY_RENDERER, shadow=0, physicsClientId=c
            )
            rgb = np.reshape(np.asarray(rgba, dtype=np.uint8), (H, W, 4))[..., :3]
            d = np.reshape(np.asarray(depth, dtype=np.float64), (H, W))
            z_m = FAR * NEAR / (FAR - (FAR - NEAR) * d)
            z_m[d >= 0.9999] = 0.0  # nothing there: no depth, as a RealSense reports it
            t_world_gl = np.linalg.inv(np.reshape(view, (4, 4)).T)
            t_world_cam = t_world_gl @ np.diag([1.0, -1.0, -1.0, 1.0])  # OpenGL -> OpenCV
            views.append((rgb.copy(), z_m, t_world_cam))
        return views, k, q, truth
    finally:
        pb.disconnect(c)


def write_bag(path: Path, views, k, q: dict) -> None:
    """The rig's recording: /tf_static with every camera's optical frame in the world and the
    robot's base at the origin, /joint_states at 10 Hz while the arm holds still, and each
    camera's RealSense-style colour, aligned depth and camera_info."""
    from mcap_ros2.writer import Writer
    from ros2msgs import _tf, identity_tf, register_all, stamp, write_rgbd

    t0 = 10**9
    with open(path, "wb") as f:
        w = Writer(f)
        s = register_all(w)
        statics = [identity_tf("world", "link_base", t0)]
        statics += [_tf("world", f"cam{i}_optical", v[2], t0) for i, v in enumerate(views)]
        w.write_message("/tf_static", s["tf2_msgs/TFMessage"], {"transforms": statics}, log_time=t0)
        for j in range(21):
            js = {
                "header": {**stamp(t0 + j * 10**8), "frame_id": ""},
                "name": list(q),
                "position": [float(x) for x in q.values()],
                "velocity": [],
                "effort": [],
            }
            w.write_message(
                "/joint_states", s["sensor_msgs/JointState"], js, log_time=t0 + j * 10**8
            )
        for i, (rgb, depth, _) in enumerate(views):
            t = t0 + 5 * 10**7 + i * 10**6
            write_rgbd(w, s, f"/cam{i}", f"cam{i}_optical", t, rgb, depth, k)
        w.finish()


@pytest.fixture(scope="module")
def pybullet_world(tmp_path_factory):
    out = tmp_path_factory.mktemp("pybullet_xarm")
    views, k, q, truth = render_scene()
    write_bag(out / "rig.mcap", views, k, q)
    (out / "map.toml").write_text(rig_map(len(views)))
    run = drema_cli(
        "import", "ros2", "--scan", str(out / "rig.mcap"), "--map", str(out / "map.toml"),
        "-o", str(out / "scan.mcap"), "--urdf", str(URDF), "--robot", str(ROBOT),
        "--package-path", str(DATA / "xarm"),
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    run = drema_cli(
        "build", str(out / "scan.mcap"), "-o", str(out / "world"),
        "--package-path", str(DATA / "xarm"),
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    print(run.stdout)
    return out, truth


def test_build_removes_the_pybullet_xarm_and_finds_its_three_boxes(pybullet_world):
    out, truth = pybullet_world
    manifest = json.loads((out / "world" / "world.json").read_text())
    assert manifest["robot"]["description"]["name"] == "UFACTORY xArm 6 with gripper"
    objects = manifest["objects"]
    found = [(o["name"], np.array(o["pose"]["position"]), o["volume"]) for o in objects]
    print("objects:", [(n, p.round(4).tolist(), round(v * 1e6, 1)) for n, p, v in found])
    # Exactly the three boxes: no piece of the arm, its gripper or its shadowless base.
    assert len(found) == 3, found
    for name, (centre, half) in truth.items():
        dist = [np.linalg.norm(p - centre) for _, p, _ in found]
        i = int(np.argmin(dist))
        volume = 8 * np.prod(half)
        print(
            f"{name}: centre off by {dist[i] * 1000:.1f} mm, "
            f"volume {found[i][2] * 1e6:.1f} cm3 (true {volume * 1e6:.1f})"
        )
        # Measured: 1.7-1.9 mm (the fitted table lies 1.1 mm above PyBullet's, the boxes' closed
        # bottoms with it) and volumes 7-9 % small (a 2 mm TSDF of 320 x 240 views).
        assert dist[i] < 0.003, (name, found[i], centre)
        assert abs(found[i][2] / volume - 1) < 0.15, (name, found[i][2], volume)
    # Nothing of the arm is left in the background: every background Gaussian lies on the table
    # (no floor or wall was rendered), none where the arm stood or hovered.
    from plyfile import PlyData

    z = np.asarray(PlyData.read(out / "world" / "background.ply")["vertex"]["z"])
    plane = manifest["table"]["plane"]
    assert abs(plane[2]) > 0.999 and abs(plane[3]) < 0.002, plane
    print(f"background: {len(z)} Gaussians, highest {z.max() * 1000:.1f} mm")
    assert len(z) > 10_000 and z.max() < 0.01, z.max()
