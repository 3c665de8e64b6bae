"""Issue [17] point 1: a camera's clock offset against the joint states, measured from motion.

Wrist-camera scan bags as a real rig records them (`mcap-ros2-support`): the arm sweeps
continuously; `/joint_states` and robot_state_publisher's `/tf` at 100 Hz, logged within 1 ms;
a RealSense on the hand at 30 Hz whose depth is the analytic depth of a table and three boxes
at each frame's true capture time, stamped off that time by the offset under test, and logged
10–40 ms after it (transport latency). The import must measure the offset within 2 ms from the
frames alone, apply it only when asked, and warn only when it is confidently away from the
mapping's value — never reading the latency as a clock offset."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from conftest import drema_cli
from ros2msgs import (
    SCAN_MAP,
    PyBulletRobot,
    _matrix,
    _tf,
    identity_tf,
    register_all,
    stamp,
    write_rgbd,
)

URDF = Path(__file__).resolve().parents[2] / "crates/drema-sim/assets/panda.urdf"
NAMES = [f"panda_joint{i}" for i in range(1, 8)]
REST = np.array([0.0, 0.1745, 0.0, -1.8, 0.0, 2.0, 0.7854])
W, H, K = 64, 48, (50.0, 50.0, 31.5, 23.5)
# The scene: a table (z = 0) and three boxes (min corner, max corner), metres.
BOXES = [
    ((0.40, -0.10, 0.0), (0.46, -0.04, 0.06)),
    ((0.52, 0.02, 0.0), (0.60, 0.10, 0.09)),
    ((0.35, 0.08, 0.0), (0.39, 0.14, 0.12)),
]


def joints_at(t: float) -> np.ndarray:
    """A continuous sweep of the hand over the table."""
    wave = np.array(
        [
            0.35 * np.sin(2 * np.pi * 0.40 * t),
            0.15 * np.sin(2 * np.pi * 0.30 * t + 1.0),
            0.0,
            0.20 * np.sin(2 * np.pi * 0.35 * t),
            0.0,
            0.20 * np.sin(2 * np.pi * 0.45 * t + 0.5),
            0.30 * np.sin(2 * np.pi * 0.50 * t),
        ]
    )
    return REST + wave


def render_depth(t_world_camera: np.ndarray, size=None) -> np.ndarray:
    """The scene's z-depth (metres, 0 = nothing) seen from an optical frame at the pose, at
    `size` = (width, height, (fx, fy, cx, cy)), the wrist camera's by default."""
    w, h, (fx, fy, cx, cy) = size or (W, H, K)
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays_c = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u, dtype=float)], -1)
    r, o = t_world_camera[:3, :3], t_world_camera[:3, 3]
    d = rays_c.reshape(-1, 3) @ r.T  # world directions; the parameter along them is z-depth
    best = np.full(d.shape[0], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_table = -o[2] / d[:, 2]
        best = np.where(t_table > 0, np.minimum(best, t_table), best)
        for lo, hi in BOXES:
            t1 = (np.array(lo) - o) / d
            t2 = (np.array(hi) - o) / d
            near = np.nanmax(np.minimum(t1, t2), axis=1)
            far = np.nanmin(np.maximum(t1, t2), axis=1)
            hit = (far >= near) & (near > 0)
            best = np.where(hit, np.minimum(best, near), best)
    best[~np.isfinite(best)] = 0.0
    return best.reshape(h, w)


def write_sweep_bag(path, folder, offset_s, seed, statics, render, size) -> None:
    """3 s of the arm's sweep: /joint_states and robot_state_publisher's /tf at 100 Hz, logged
    within 1 ms; `statics` (besides world → panda_link0) on /tf_static; 80 depth frames at
    30 Hz, `render(robot)` with the robot at each frame's true capture time t, at `size` =
    (width, height, (fx, fy, cx, cy)), stamped t − offset_s and logged 10–40 ms after t."""
    from mcap_ros2.writer import Writer

    rng = np.random.default_rng(seed)
    robot = PyBulletRobot(URDF.read_text(), folder)
    w, h, k = size
    t0 = 10**9
    with open(path, "wb") as f:
        wr = Writer(f)
        s = register_all(wr)
        statics = [identity_tf("world", "panda_link0", t0)] + [
            _tf(parent, child, pose, t0) for parent, child, pose in statics
        ]
        wr.write_message(
            "/tf_static", s["tf2_msgs/TFMessage"], {"transforms": statics}, log_time=t0
        )
        events = []
        for i in range(301):
            t = i * 0.01
            q = joints_at(t)
            robot.set(NAMES, q)
            t_ns = t0 + int(round(t * 1e9))
            log = t_ns + int(rng.uniform(0, 1e6))
            js = {
                "header": {**stamp(t_ns), "frame_id": ""},
                "name": NAMES,
                "position": [float(x) for x in q],
                "velocity": [],
                "effort": [],
            }
            events.append((log, "/joint_states", s["sensor_msgs/JointState"], js))
            tf = {"transforms": robot.transforms(t_ns)}
            events.append((log, "/tf", s["tf2_msgs/TFMessage"], tf))
        frames = []
        for _ in range(80):
            taken = 0.2 + len(frames) / 30.0 + rng.uniform(-0.002, 0.002)
            robot.set(NAMES, joints_at(taken))
            frames.append((taken, render(robot)))
        for e in sorted(events, key=lambda e: e[0]):
            wr.write_message(e[1], e[2], e[3], log_time=e[0])
        for taken, depth in frames:
            st = t0 + int(round((taken - offset_s) * 1e9))
            log = t0 + int(round(taken * 1e9)) + int(rng.uniform(10e6, 40e6))
            rgb = np.full((h, w, 3), 128, np.uint8)
            write_rgbd(wr, s, "/camera", "cam", st, rgb, depth, k, log_ns=max(log, st))
        wr.finish()
    robot.close()


def write_wrist_bag(path, folder, offset_s: float, seed: int) -> None:
    """A RealSense on the hand (`write_sweep_bag`); the camera's stamp of a frame taken at t is
    t − offset_s (the mapping's `stamp_offset_s = offset_s` corrects it)."""
    # The optical frame 5 cm beside the hand, looking along its z (down at the table).
    hand_eye = _matrix((0.05, 0.0, 0.04), (0.0, 0.0, 0.0, 1.0))
    write_sweep_bag(
        path,
        folder,
        offset_s,
        seed,
        [("panda_hand", "cam", hand_eye)],
        lambda robot: render_depth(robot.link_pose("panda_hand") @ hand_eye),
        (W, H, K),
    )


MEASURED = re.compile(
    r"camera wrist: clock offset measured from motion: "
    r"stamp_offset_s = ([+-]\d+\.\d+) ± (\d+\.\d+) s"
)


@pytest.mark.parametrize("offset_ms", [-40, -15, 0, 5, 15, 40])
def test_the_clock_offset_is_measured_from_motion_within_2_ms(tmp_path, offset_ms):
    bag = tmp_path / "scan.mcap"
    write_wrist_bag(bag, tmp_path, offset_ms / 1000.0, seed=offset_ms + 100)
    (tmp_path / "map.toml").write_text(SCAN_MAP.replace("{task}", "place_cube"))
    args = ["import", "ros2", str(bag), "--map", str(tmp_path / "map.toml"), "--scan"]
    # Measured, not applied: a warning only when the offset is away from zero.
    r = drema_cli(*args, "-o", str(tmp_path / "plain.mcap"))
    assert r.returncode == 0, r.stderr
    warned = "warning: camera wrist: measured from motion" in r.stderr
    assert warned == (abs(offset_ms) >= 5), r.stderr
    assert "behind the joint states' clock" not in r.stderr  # no latency read as an offset
    # Applied with --estimate-clock-offset.
    r = drema_cli(*args, "--estimate-clock-offset", "-o", str(tmp_path / "auto.mcap"))
    assert r.returncode == 0, r.stderr
    m = MEASURED.search(r.stderr)
    assert m, r.stderr
    estimate, sigma = float(m.group(1)), float(m.group(2))
    print(f"offset {offset_ms} ms: measured {estimate * 1e3:+.2f} ± {sigma * 1e3:.2f} ms")
    assert abs(estimate - offset_ms / 1000.0) <= 0.002, (estimate, offset_ms)


FIXED_EYE, FIXED_TARGET = np.array([1.1, 0.35, 0.75]), np.array([0.25, 0.0, 0.35])
# PyBullet's TinyRenderer puts the image centre half a pixel right of and above OpenCV's
# (W − 1)/2, (H − 1)/2: an on-axis sphere's silhouette centres on pixel (48.0, 35.0) at 96 × 72.
# With (47.5, 35.5) the arm sat half a pixel off in every frame and read as 2.8 ms of clock.
FW, FH, FK = 96, 72, (80.0, 80.0, 48.0, 35.0)


def fixed_camera_pose() -> np.ndarray:
    """T_world_camera (optical: z forward, x right, y down) of a still camera watching the arm."""
    z = FIXED_TARGET - FIXED_EYE
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, y, z, FIXED_EYE
    return t


def render_arm_depth(robot, pose: np.ndarray) -> np.ndarray:
    """z-depth (metres, 0 = nothing) of the arm, the table and the boxes from the still camera:
    PyBullet's TinyRenderer for the arm, the analytic scene behind it."""
    pb = robot.pb
    near, far = 0.05, 4.0
    fy = FK[1]
    eye, forward, down = pose[:3, 3], pose[:3, 2], pose[:3, 1]
    view = pb.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), (-down).tolist())
    fov = np.degrees(2 * np.arctan(FH / (2 * fy)))
    proj = pb.computeProjectionMatrixFOV(fov, FW / FH, near, far)
    _, _, _, buffer, _ = pb.getCameraImage(
        FW, FH, view, proj, renderer=pb.ER_TINY_RENDERER, physicsClientId=robot.client
    )
    buffer = np.asarray(buffer, dtype=float).reshape(FH, FW)
    arm = far * near / (far - (far - near) * buffer)
    arm[buffer >= 1.0] = np.inf
    scene = render_depth(pose, (FW, FH, FK))
    scene[scene == 0.0] = np.inf
    depth = np.minimum(arm, scene)
    depth[~np.isfinite(depth)] = 0.0
    return depth


def write_fixed_bag(path, folder, offset_s: float, seed: int) -> None:
    """The arm's sweep seen by a still camera on a tripod (a static tf, `write_sweep_bag`): its
    stamp of a frame taken at t is t − offset_s."""
    pose = fixed_camera_pose()
    write_sweep_bag(
        path,
        folder,
        offset_s,
        seed,
        [("world", "cam", pose)],
        lambda robot: render_arm_depth(robot, pose),
        (FW, FH, FK),
    )


@pytest.mark.parametrize("offset_ms", [-40, 0, 15])
def test_a_still_cameras_clock_offset_is_measured_from_the_arm(tmp_path, offset_ms):
    """A still camera watching the arm sweep: the offset that puts the arm's depth on the
    URDF's surface at the joint states, within 2 ms."""
    bag = tmp_path / "fixed.mcap"
    write_fixed_bag(bag, tmp_path, offset_ms / 1000.0, seed=offset_ms + 300)
    (tmp_path / "map.toml").write_text(SCAN_MAP.replace("{task}", "place_cube"))
    args = ["import", "ros2", str(bag), "--map", str(tmp_path / "map.toml"), "--scan"]
    # Measured, not applied: a warning only when the offset is away from zero.
    r = drema_cli(*args, "-o", str(tmp_path / "plain.mcap"))
    assert r.returncode == 0, r.stderr
    assert ("warning: camera wrist: measured from motion" in r.stderr) == (offset_ms != 0)
    r = drema_cli(*args, "--estimate-clock-offset", "-o", str(tmp_path / "auto.mcap"))
    assert r.returncode == 0, r.stderr
    m = MEASURED.search(r.stderr)
    assert m, r.stderr
    assert "the arm's depth on the URDF's surface" in r.stderr, r.stderr
    estimate, sigma = float(m.group(1)), float(m.group(2))
    print(f"still camera, {offset_ms} ms: measured {estimate * 1e3:+.2f} ± {sigma * 1e3:.2f} ms")
    assert abs(estimate - offset_ms / 1000.0) <= 0.002, (estimate, offset_ms)
