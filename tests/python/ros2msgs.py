"""ROS 2 message definitions and bag writers for the tests of `drema-cli import ros2`: bags
written by `mcap-ros2-support` with the real ROS 2 (Humble) definitions, as `ros2 bag record -s
mcap` writes them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from drema.ros2bag import (  # noqa: F401  (re-exported for the tests)
    DEFS,
    DEPS,
    SEP,
    identity_tf,
    msgdef,
    register_all,
    stamp,
    write_rgbd,
)
from drema.ros2bag import matrix as _matrix
from drema.ros2bag import quat as _quat  # noqa: F401  (re-exported for the tests)
from drema.ros2bag import tf as _tf


def write_demo_bag(
    episode,
    path,
    *,
    t0_ns: int = 10**9,
    noise_rad: float = 0.0,
    cameras=(),
    finger: str = "panda_finger_joint1",
    closing: float = -1.0,
    base_frame: str = "panda_link0",
    arm_joints: int = 7,
) -> list[float]:
    """A drema demo's joint states as a real robot's recording: `/joint_states` (positions
    only, as many drivers publish them), `/tf_static` placing the robot's base in the world and
    a `/gripper/open` `std_msgs/Bool` command that flips when the fingers start to move — no
    keyframe topic, no object poses. `noise_rad`: Gaussian noise on the published arm joint
    positions (encoder and filter noise). `cameras`: fixed cameras of the episode (recorded with
    `tasks record --stream`) published as `/<name>/color/image_raw/compressed` (JPEG),
    `/<name>/aligned_depth_to_color/image_raw` (16UC1 mm) and `/<name>/color/camera_info`, their
    optical frames `<name>_optical` on /tf_static. Returns the times (s after the first state)
    at which the command flips. `finger` is the gripper joint watched for the flips (`closing`:
    the sign of its motion when it closes), `base_frame` the robot's base tf frame, the first
    `arm_joints` joints the noisy ones: the Panda's by default."""
    import numpy as np
    from mcap_ros2.writer import Writer

    times = [int(t) for t in episode.step_time_ns]
    q = episode.joint_positions
    finger = episode.joint_names.index(finger)
    flips = []
    noise = np.random.default_rng(0)
    with open(path, "wb") as f:
        w = Writer(f)
        s = register_all(w)
        statics = [identity_tf("world", base_frame)]
        for name in cameras:
            pose = np.asarray(episode.cameras[name].t_world_camera)[0]
            statics.append(_tf("world", f"{name}_optical", pose, 0))
        w.write_message(
            "/tf_static", s["tf2_msgs/TFMessage"], {"transforms": statics}, log_time=t0_ns
        )
        for name in cameras:
            cam = episode.cameras[name]
            for t, rgb, depth, k in zip(cam.time_ns, cam.rgb, cam.depth, cam.intrinsics):
                t_ns = t0_ns + int(t) - times[0]
                write_rgbd(w, s, f"/{name}", f"{name}_optical", t_ns, rgb, depth, k)
        command = True  # the demos start open
        for i, t in enumerate(times):
            t_ns = t0_ns + t - times[0]
            if i > 0:
                dq = closing * (q[i, finger] - q[i - 1, finger])
                if command and dq > 1e-3 or not command and dq < -1e-3:
                    command = not command
                    flips.append((t - times[0]) / 1e9)
            if i == 0 or flips and flips[-1] == (t - times[0]) / 1e9:
                w.write_message(
                    "/gripper/open", s["std_msgs/Bool"], {"data": command}, log_time=t_ns
                )
            w.write_message(
                "/joint_states",
                s["sensor_msgs/JointState"],
                {
                    "header": {**stamp(t_ns), "frame_id": ""},
                    "name": list(episode.joint_names),
                    "position": [
                        float(x + (noise.normal(0.0, noise_rad) if j < arm_joints else 0.0))
                        for j, x in enumerate(q[i])
                    ],
                    "velocity": [],
                    "effort": [],
                },
                log_time=t_ns,
            )
        w.finish()
    return flips


# The mapping of the wrist-scan bags `write_scan_bag` writes (`{task}` to fill in).
SCAN_MAP = """
task = "{task}"
world_frame = "world"
joint_states = "/joint_states"
tolerance_s = 0.02

[[cameras]]
name = "wrist"
image = "/camera/color/image_raw/compressed"
depth = "/camera/aligned_depth_to_color/image_raw"
camera_info = "/camera/color/camera_info"
"""

# realsense2_camera's frames: camera_link (x forward, z up) → camera_color_frame (15 mm to the
# side) → camera_color_optical_frame (z forward, x right, y down).
LINK_TO_COLOR = ((0.0, 0.015, 0.0), (0.0, 0.0, 0.0, 1.0))
COLOR_TO_OPTICAL = ((0.0, 0.0, 0.0), (-0.5, 0.5, -0.5, 0.5))


BUNDLED_MESHES = Path(__file__).resolve().parents[2] / "crates/drema-sim/assets/drema_panda"


class PyBulletRobot:
    """A URDF in PyBullet: per-joint parent → child transforms, as robot_state_publisher
    publishes them on /tf, and link poses in the base frame."""

    def __init__(self, urdf_text: str, folder):
        import pybullet as pb

        self.pb = pb
        path = folder / "robot_for_tf.urdf"
        path.write_text(urdf_text)
        # The bundled Panda's meshes are package://drema_panda/…, which PyBullet looks for
        # beside the URDF.
        package = folder / "drema_panda"
        if "package://drema_panda/" in urdf_text and not package.exists():
            package.symlink_to(BUNDLED_MESHES, target_is_directory=True)
        self.client = pb.connect(pb.DIRECT)
        self.body = pb.loadURDF(str(path), useFixedBase=True, physicsClientId=self.client)
        self.base = pb.getBodyInfo(self.body, physicsClientId=self.client)[0].decode()
        n = pb.getNumJoints(self.body, physicsClientId=self.client)
        self.joints = [pb.getJointInfo(self.body, j, physicsClientId=self.client) for j in range(n)]
        self.index = {j[1].decode(): j[0] for j in self.joints}
        self.link_names = [j[12].decode() for j in self.joints]

    def set(self, names, positions):
        for name, q in zip(names, positions):
            if name in self.index:
                self.pb.resetJointState(
                    self.body, self.index[name], float(q), physicsClientId=self.client
                )

    def link_pose(self, link: str):
        """T_base_link (4×4)."""
        if link == self.base:
            return np.eye(4)
        j = self.link_names.index(link)
        s = self.pb.getLinkState(
            self.body, j, computeForwardKinematics=True, physicsClientId=self.client
        )
        return _matrix(s[4], s[5])

    def transforms(self, t_ns: int) -> list[dict]:
        """Every joint's T_parent_child at the current positions (robot_state_publisher)."""
        out = []
        for j in self.joints:
            parent = self.base if j[16] < 0 else self.link_names[j[16]]
            child = j[12].decode()
            m = np.linalg.inv(self.link_pose(parent)) @ self.link_pose(child)
            out.append(_tf(parent, child, m, t_ns))
        return out

    def close(self):
        self.pb.disconnect(self.client)


def write_scan_bag(scan, path, folder, *, t0_ns: int = 10**9, masks: bool = False) -> dict:
    """A drema wrist-camera scan as a real robot records one with a RealSense on its hand:

    - the arm dwells 0.2 s at each scan pose and moves on in 0.3 s; `/joint_states` at 100 Hz
      (linear between poses) and `/tf` of every joint at the same rate (robot_state_publisher,
      computed by PyBullet), `/tf_static` for the world → base and the hand–eye calibration
      (panda_hand → camera_link) with realsense2_camera's camera_link → camera_color_frame →
      camera_color_optical_frame;
    - per pose, two sharp colour + aligned-depth frames 40 ms apart (the second redundant) and,
      in the middle of the move to the next pose, one motion-blurred frame (Gaussian blur,
      radius 2 px): JPEG CompressedImage colour, 16UC1 depth in millimetres, CameraInfo, and
      with `masks` the scan's instance masks on `/camera/mask` (16UC1), as a segmenter node
      would publish them.

    Returns the ground truth: per pose, the stamp of its first frame, the camera pose and the
    joint positions."""
    from mcap_ros2.writer import Writer
    from PIL import Image, ImageFilter

    cam = scan.cameras["wrist"]
    poses = np.asarray(cam.t_world_camera)
    rgbs, depths = np.asarray(cam.rgb), np.asarray(cam.depth)
    k = np.asarray(cam.intrinsics).reshape(len(poses), -1)[0]
    h, w = rgbs.shape[1:3]
    names = list(scan.joint_names)
    q = np.asarray(scan.joint_positions)
    robot = PyBulletRobot(scan.robot_urdf, folder)
    robot.set(names, q[0])
    hand_eye = np.linalg.inv(robot.link_pose("panda_hand")) @ poses[0]
    link_to_optical = _matrix(*LINK_TO_COLOR) @ _matrix(*COLOR_TO_OPTICAL)
    hand_to_link = hand_eye @ np.linalg.inv(link_to_optical)
    truth = {"stamps": [], "poses": poses, "joints": q}
    period, dwell = 500_000_000, 200_000_000

    def joints_at(t):
        i, r = divmod(t, period)
        i = min(int(i), len(q) - 1)
        if r <= dwell or i + 1 >= len(q):
            return q[i]
        s = (r - dwell) / (period - dwell)
        return q[i] + s * (q[i + 1] - q[i])

    with open(path, "wb") as f:
        wr = Writer(f)
        s = register_all(wr)

        labels = np.asarray(cam.mask) if masks else None

        def frame(t_ns, rgb, depth_m, i):
            mask = None if labels is None else labels[i]
            write_rgbd(wr, s, "/camera", "camera_color_optical_frame", t_ns, rgb, depth_m, k, mask)

        statics = [
            identity_tf("world", "panda_link0", t0_ns),
            _tf("panda_hand", "camera_link", hand_to_link, t0_ns),
            _tf("camera_link", "camera_color_frame", _matrix(*LINK_TO_COLOR), t0_ns),
            _tf(
                "camera_color_frame",
                "camera_color_optical_frame",
                _matrix(*COLOR_TO_OPTICAL),
                t0_ns,
            ),
        ]
        wr.write_message(
            "/tf_static", s["tf2_msgs/TFMessage"], {"transforms": statics}, log_time=t0_ns
        )
        end = len(q) * period
        for t in range(0, end, 10_000_000):
            qt = joints_at(t)
            robot.set(names, qt)
            js = {
                "header": {**stamp(t0_ns + t), "frame_id": ""},
                "name": names,
                "position": [float(x) for x in qt],
                "velocity": [],
                "effort": [],
            }
            wr.write_message("/joint_states", s["sensor_msgs/JointState"], js, log_time=t0_ns + t)
            tf = {"transforms": robot.transforms(t0_ns + t)}
            wr.write_message("/tf", s["tf2_msgs/TFMessage"], tf, log_time=t0_ns + t)

        for i in range(len(q)):
            t = t0_ns + i * period + 55_000_000  # between two joint states: interpolated
            truth["stamps"].append(t)
            frame(t, rgbs[i], depths[i], i)
            frame(t + 40_000_000, rgbs[i], depths[i], i)
            if i + 1 < len(q):
                blurred = np.asarray(Image.fromarray(rgbs[i]).filter(ImageFilter.GaussianBlur(2)))
                frame(t0_ns + i * period + 350_000_000, blurred, depths[i], i)
        wr.finish()
    robot.close()
    return truth


def rig_map(cameras: int, task: str = "place_cube") -> str:
    """The import mapping of a fixed-camera rig: cameras `cam0` … as `write_rgbd` publishes
    them under `/cam<i>`, the world frame `world`, joint states on `/joint_states`."""
    mapping = f'task = "{task}"\nworld_frame = "world"\njoint_states = "/joint_states"\n'
    for i in range(cameras):
        mapping += (
            f'\n[[cameras]]\nname = "cam{i}"\nimage = "/cam{i}/color/image_raw/compressed"\n'
            f'depth = "/cam{i}/aligned_depth_to_color/image_raw"\n'
            f'camera_info = "/cam{i}/color/camera_info"\n'
        )
    return mapping
