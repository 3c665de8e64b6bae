"""`drema-cli import ros2` on bags drema did not write: written here by `mcap-ros2-support`
(profile ros2, CDR, ros2msg schemas) with the real ROS 2 message definitions — JPEG and raw
colour, depth in millimetres (16UC1) and in metres (32FC1), a static camera transform, joint
states with a gripper joint, a keyframe-less recording and one with a keyframe topic."""

from __future__ import annotations

import io
from pathlib import Path

import drema
import numpy as np
import pytest
from conftest import drema_cli
from mcap_ros2.writer import Writer
from PIL import Image
from ros2msgs import DEPS, msgdef, stamp

JOINTS = [f"panda_joint{i}" for i in range(1, 8)] + ["panda_finger_joint1"]
FX, FY, CX, CY, W, H = 40.0, 41.0, 15.5, 11.0, 32, 24
# The camera's optical frame in the world (static transform): 1 m up, looking down.
CAM_T = (0.5, 0.1, 1.0)
CAM_Q = (1.0, 0.0, 0.0, 0.0)  # x, y, z, w: 180° about x
# The robot's base (the URDF root, panda_link0) in the world.
BASE_T = (0.1, 0.2, 0.0)


# The joints other than joint 1 stay at DreMa's rest posture (shared/PANDA.md).
REST = [0.0, 0.1745, 0.0, -0.8727, 0.0, 1.2217, 0.7854]
# panda_link0 → panda_link7 joint origins (xyz, rpy), then the flange, hand and TCP (PANDA.md).
CHAIN = [
    ((0, 0, 0.333), (0, 0, 0)),
    ((0, 0, 0), (-np.pi / 2, 0, 0)),
    ((0, -0.316, 0), (np.pi / 2, 0, 0)),
    ((0.0825, 0, 0), (np.pi / 2, 0, 0)),
    ((-0.0825, 0.384, 0), (-np.pi / 2, 0, 0)),
    ((0, 0, 0), (np.pi / 2, 0, 0)),
    ((0.088, 0, 0), (np.pi / 2, 0, 0)),
]


def _origin(xyz, rpy) -> np.ndarray:
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    t = np.eye(4)
    t[:3, :3] = rz @ ry @ rx
    t[:3, 3] = xyz
    return t


def joints_at(t: float) -> list[float]:
    """The arm's joint positions at t: joint 1 moves in [0, 1.5) s and [2.52, 3.5) s."""
    q1 = min(t, 1.5) + max(0.0, min(t, 3.5) - 2.52)
    return [q1, *REST[1:]]


def tcp_pose_at(t: float) -> np.ndarray:
    """`T_world_tcp` at t: the bundled Panda's forward kinematics of `joints_at(t)` at its TCP
    (between the fingertips), its base at BASE_T — what a real rig's tf would publish."""
    m = _origin(BASE_T, (0, 0, 0))
    for (xyz, rpy), q in zip(CHAIN, joints_at(t)):
        m = m @ _origin(xyz, rpy) @ _origin((0, 0, 0), (0, 0, q))
    return m @ _origin((0, 0, 0.107), (0, 0, -np.pi / 4)) @ _origin((0, 0, 0.1034), (0, 0, 0))


def tcp_at(t: float) -> tuple[float, float, float]:
    return tuple(float(v) for v in tcp_pose_at(t)[:3, 3])


def _quaternion(r: np.ndarray) -> dict:
    """x, y, z, w of the rotation matrix `r` (Shepperd's method)."""
    w = np.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = np.sqrt(max(0.0, 1 + r[0, 0] - r[1, 1] - r[2, 2])) / 2
    y = np.sqrt(max(0.0, 1 - r[0, 0] + r[1, 1] - r[2, 2])) / 2
    z = np.sqrt(max(0.0, 1 - r[0, 0] - r[1, 1] + r[2, 2])) / 2
    x = np.copysign(x, r[2, 1] - r[1, 2])
    y = np.copysign(y, r[0, 2] - r[2, 0])
    z = np.copysign(z, r[1, 0] - r[0, 1])
    return {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}


def write_bag(
    path,
    *,
    keyframe_topic: bool,
    skipped: bool = True,
    chunk_size: int = 1 << 20,
    camera_lag_ns: int = 0,
    tcp_frame_shift: float = 0.0,
) -> dict:
    """A 4 s recording at 50 Hz: the arm moves, rests at 1.5 s, the gripper closes at 2 s, it
    moves again at 2.52 s and rests from 3.5 s to the end. `camera_lag_ns`: the camera's
    header stamps run this far behind the recorder's clock (another machine's clock). Returns
    the ground truth. `tcp_frame_shift`: the tf's panda_hand_tcp sits this far along the TCP's
    z from where the joint states put the bundled Panda's TCP (a bag recorded at another
    TCP)."""
    truth = {"images": {}, "depths": {}}
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size)
        s = {n: w.register_msgdef(n.replace("/", "/msg/"), msgdef(n)) for n in DEPS}
        static = {
            "transforms": [
                {
                    "header": {**stamp(0), "frame_id": "world"},
                    "child_frame_id": "cam_optical",
                    "transform": {
                        "translation": dict(zip("xyz", CAM_T)),
                        "rotation": dict(zip("xyzw", CAM_Q)),
                    },
                },
                {
                    "header": {**stamp(0), "frame_id": "world"},
                    "child_frame_id": "panda_link0",
                    "transform": {
                        "translation": dict(zip("xyz", BASE_T)),
                        "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                    },
                },
            ]
        }
        w.write_message("/tf_static", s["tf2_msgs/TFMessage"], static, log_time=1)
        for i in range(201):
            t = i * 0.02
            t_ns = int(round(t * 1e9)) + 10**9
            # Joint 1 moves in [0, 1.5) s and [2.52, 3.5) s, at rest otherwise.
            moving = t < 1.5 or 2.52 - 1e-9 <= t < 3.5
            finger = 0.04 if t < 2.0 else 0.01
            js = {
                "header": {**stamp(t_ns), "frame_id": ""},
                "name": JOINTS,
                "position": [*joints_at(t), finger],
                "velocity": [1.0 if moving else 0.0] + [0.0] * 7,
                "effort": [],
            }
            w.write_message("/joint_states", s["sensor_msgs/JointState"], js, log_time=t_ns)
            tcp = tcp_pose_at(t) @ _origin((0, 0, tcp_frame_shift), (0, 0, 0))
            x, y, z = (float(v) for v in tcp[:3, 3])
            r_world_tcp = tcp[:3, :3]
            tf = {
                "transforms": [
                    {
                        "header": {**stamp(t_ns), "frame_id": "world"},
                        "child_frame_id": "panda_hand_tcp",
                        "transform": {
                            "translation": {"x": x, "y": y, "z": z},
                            "rotation": _quaternion(r_world_tcp),
                        },
                    }
                ]
            }
            w.write_message("/tf", s["tf2_msgs/TFMessage"], tf, log_time=t_ns)
            # The same TCP as a PoseStamped in the camera frame (resolved through /tf_static).
            cx, cy, cz = x - CAM_T[0], -(y - CAM_T[1]), -(z - CAM_T[2])
            pose = {
                "header": {**stamp(t_ns), "frame_id": "cam_optical"},
                "pose": {
                    "position": {"x": cx, "y": cy, "z": cz},
                    # The camera's optical frame is the world turned 180° about x.
                    "orientation": _quaternion(np.diag([1.0, -1.0, -1.0]) @ r_world_tcp),
                },
            }
            w.write_message("/tcp_pose", s["geometry_msgs/PoseStamped"], pose, log_time=t_ns)
            if i % 5 == 0:  # camera at 10 Hz, 3 ms after the joint state
                ct = t_ns + 3_000_000
                rgb = np.zeros((H, W, 3), np.uint8)
                rgb[..., 0] = i % 256
                rgb[..., 1] = np.arange(W)[None, :] * 7 % 256
                rgb[..., 2] = np.arange(H)[:, None] * 9 % 256
                buf = io.BytesIO()
                Image.fromarray(rgb).save(buf, format="JPEG", quality=95)
                w.write_message(
                    "/cam/color/compressed",
                    s["sensor_msgs/CompressedImage"],
                    {
                        "header": {**stamp(ct - camera_lag_ns), "frame_id": "cam_optical"},
                        "format": "rgb8; jpeg compressed bgr8",
                        "data": list(buf.getvalue()),
                    },
                    log_time=ct,
                )
                depth_mm = (800 + np.arange(W * H, dtype=np.uint16).reshape(H, W) + i).astype("<u2")
                w.write_message(
                    "/cam/depth/image_rect_raw",
                    s["sensor_msgs/Image"],
                    {
                        "header": {**stamp(ct - camera_lag_ns), "frame_id": "cam_optical"},
                        "height": H,
                        "width": W,
                        "encoding": "16UC1",
                        "is_bigendian": 0,
                        "step": 2 * W,
                        "data": list(depth_mm.tobytes()),
                    },
                    log_time=ct,
                )
                truth["images"][ct] = rgb
                truth["depths"][ct] = depth_mm.astype(np.float64) / 1000.0
                info = {
                    "header": {**stamp(ct - camera_lag_ns), "frame_id": "cam_optical"},
                    "height": H,
                    "width": W,
                    "distortion_model": "plumb_bob",
                    "d": [0.0] * 5,
                    "k": [FX, 0, CX, 0, FY, CY, 0, 0, 1],
                    "r": [1, 0, 0, 0, 1, 0, 0, 0, 1],
                    "p": [FX, 0, CX, 0, 0, FY, CY, 0, 0, 0, 1, 0],
                    "binning_x": 0,
                    "binning_y": 0,
                    "roi": {
                        "x_offset": 0,
                        "y_offset": 0,
                        "height": 0,
                        "width": 0,
                        "do_rectify": False,
                    },
                }
                w.write_message(
                    "/cam/color/camera_info", s["sensor_msgs/CameraInfo"], info, log_time=ct
                )
        if keyframe_topic:
            for t in (1.0, 3.0, 4.0):
                t_ns = int(round(t * 1e9)) + 10**9
                w.write_message("/keyframes", s["std_msgs/Empty"], {}, log_time=t_ns)
        if skipped:
            for i in range(3):
                w.write_message(
                    "/diagnostics_kv",
                    s["diagnostic_msgs/KeyValue"],
                    {"key": "k", "value": str(i)},
                    log_time=10**9 + i,
                )
        w.finish()
    return truth


MAP = """
task = "slide_block"
instruction = "slide the block to the target"
world_frame = "world"
tolerance_s = 0.02
joint_states = "/joint_states"

[tcp]
frame = "panda_hand_tcp"

[gripper]
joint = "panda_finger_joint1"
open_above = 0.03

[keyframes]
velocity_threshold = 0.05
min_gap_s = 0.3
{extra}

[[cameras]]
name = "front"
image = "/cam/color/compressed"
depth = "/cam/depth/image_rect_raw"
camera_info = "/cam/color/camera_info"
"""


def run_import(tmp_path, bag, mapping: str, out: str = "demos"):
    (tmp_path / "map.toml").write_text(mapping)
    return drema_cli(
        "import", "ros2", str(bag), "--map", str(tmp_path / "map.toml"), "-o", str(tmp_path / out)
    )


def test_a_bag_recorded_at_another_tcp_is_refused_with_the_tcp_that_fixes_it(tmp_path):
    """Issue [17] point 5: keyframe TCP poses 6 cm beyond where the bag's own joint states put
    the description's TCP are refused, naming both poses and the `[tcp]` that fixes them."""
    bag = tmp_path / "demo.mcap"
    write_bag(bag, keyframe_topic=False, tcp_frame_shift=0.06)
    r = run_import(tmp_path, bag, MAP.replace("{extra}", ""))
    assert r.returncode != 0
    assert "disagrees with itself" in r.stderr and "mm apart" in r.stderr, r.stderr
    assert '[tcp] link = "panda_tcp", xyz = [0.0000, 0.0000, 0.0600]' in r.stderr, r.stderr
    assert not (tmp_path / "demos" / "demo.mcap").exists()


def test_a_keyframe_less_bag_becomes_an_episode_with_discovered_keyframes(tmp_path):
    bag = tmp_path / "demo.mcap"
    truth = write_bag(bag, keyframe_topic=False)
    r = run_import(tmp_path, bag, MAP.replace("{extra}", ""))
    assert r.returncode == 0, r.stderr
    assert "skipped 3 message(s) of type diagnostic_msgs/msg/KeyValue" in r.stderr
    ep = drema.read_episode(tmp_path / "demos" / "demo.mcap")
    # No --urdf: nothing is attached (build and generate take the bundled Panda for Panda
    # joint names, and say so).
    assert ep.task == "slide_block" and ep.robot_urdf is None and ep.robot_description is None
    secs = [(int(t) - 10**9) / 1e9 for t in ep.keyframe_time_ns]
    # The rest 1.5–2.5 s with the gripper closing at 2.0 s is one keyframe (the grasp), at the
    # rest's last state; the rest from 3.5 s is the end at 4.0 s.
    assert [round(x, 2) for x in secs] == [2.5, 4.0], secs
    assert list(ep.keyframe_gripper_open) == [False, False]
    # Each keyframe's TCP pose is /tf's panda_hand_tcp at that time.
    for x, pose in zip(secs, ep.keyframe_t_world_tcp):
        assert np.allclose(pose[:3, 3], tcp_at(x), atol=1e-9)
        assert np.allclose(pose[:3, :3], tcp_pose_at(x)[:3, :3], atol=1e-9)
    # Every joint state is a step, with its values.
    assert len(ep.step_time_ns) == 201 and ep.joint_names == JOINTS
    assert np.isclose(ep.joint_positions[-1, 0], 2.48)
    assert np.isclose(ep.joint_positions[-1, 7], 0.01)
    # The camera: the start and 2 keyframes, each paired with the frame 3 ms later.
    front = ep.cameras["front"]
    assert len(front.time_ns) == 3
    for t, rgb, depth in zip(front.time_ns, front.rgb, front.depth):
        match = min(truth["depths"], key=lambda c: abs(c - int(t)))
        assert abs(match - int(t)) <= 3_000_000
        assert np.allclose(depth, truth["depths"][match], atol=1e-6)  # millimetres → metres
        assert np.abs(rgb.astype(int) - truth["images"][match]).mean() < 3.0  # JPEG
    k = np.asarray(front.intrinsics).reshape(len(front.time_ns), -1)[0]
    assert np.allclose(k[:4], [FX, FY, CX, CY])
    cam = np.asarray(front.t_world_camera)[0]
    assert np.allclose(cam[:3, 3], CAM_T) and np.allclose(cam[:3, :3], np.diag([1.0, -1.0, -1.0]))


def test_a_keyframe_topic_overrides_discovery(tmp_path):
    bag = tmp_path / "explicit.mcap"
    write_bag(bag, keyframe_topic=True)
    r = run_import(tmp_path, bag, MAP.replace("{extra}", 'topic = "/keyframes"'))
    assert r.returncode == 0, r.stderr
    assert "from the keyframe topic" in r.stdout
    ep = drema.read_episode(tmp_path / "demos" / "explicit.mcap")
    secs = [(int(t) - 10**9) / 1e9 for t in ep.keyframe_time_ns]
    assert [round(x, 2) for x in secs] == [1.0, 3.0, 4.0]


def test_a_tcp_pose_topic_in_another_frame_is_resolved_through_tf(tmp_path):
    bag = tmp_path / "pose.mcap"
    write_bag(bag, keyframe_topic=False)
    mapping = MAP.replace("{extra}", "").replace('frame = "panda_hand_tcp"', 'topic = "/tcp_pose"')
    r = run_import(tmp_path, bag, mapping)
    assert r.returncode == 0, r.stderr
    ep = drema.read_episode(tmp_path / "demos" / "pose.mcap")
    secs = [(int(t) - 10**9) / 1e9 for t in ep.keyframe_time_ns]
    for x, pose in zip(secs, ep.keyframe_t_world_tcp):
        assert np.allclose(pose[:3, 3], tcp_at(x), atol=1e-9)
        # Resolved through the camera's static transform back to the world's rotation.
        assert np.allclose(pose[:3, :3], tcp_pose_at(x)[:3, :3], atol=1e-9)


def test_a_tcp_link_is_placed_by_forward_kinematics_through_the_urdf(tmp_path):
    import pybullet as pb

    bag = tmp_path / "fk.mcap"
    write_bag(bag, keyframe_topic=False)
    mapping = MAP.replace("{extra}", "").replace('frame = "panda_hand_tcp"', 'link = "panda_tcp"')
    r = run_import(tmp_path, bag, mapping)
    assert r.returncode == 0, r.stderr
    ep = drema.read_episode(tmp_path / "demos" / "fk.mcap")
    # PyBullet's FK of the same URDF (the bundled Panda's, which the import used without
    # --urdf) at the same joint states, base at BASE_T.
    # Loaded where it lies: PyBullet finds its package://drema_panda/ meshes beside it.
    bundled = Path(__file__).resolve().parents[2] / "crates/drema-sim/assets/panda.urdf"
    client = pb.connect(pb.DIRECT)
    try:
        robot = pb.loadURDF(
            str(bundled),
            basePosition=BASE_T,
            useFixedBase=True,
            physicsClientId=client,
        )
        joints = {
            pb.getJointInfo(robot, j, physicsClientId=client)[1].decode(): j
            for j in range(pb.getNumJoints(robot, physicsClientId=client))
        }
        tcp = next(
            j
            for j in range(pb.getNumJoints(robot, physicsClientId=client))
            if pb.getJointInfo(robot, j, physicsClientId=client)[12].decode() == "panda_tcp"
        )
        steps = list(ep.step_time_ns)
        for t, pose in zip(ep.keyframe_time_ns, ep.keyframe_t_world_tcp):
            q = ep.joint_positions[steps.index(t)]
            for name, v in zip(ep.joint_names, q):
                pb.resetJointState(robot, joints[name], v, physicsClientId=client)
            state = pb.getLinkState(
                robot, tcp, computeForwardKinematics=True, physicsClientId=client
            )
            assert np.allclose(pose[:3, 3], state[4], atol=1e-6), (pose[:3, 3], state[4])
            rot = np.asarray(pb.getMatrixFromQuaternion(state[5])).reshape(3, 3)
            assert np.allclose(pose[:3, :3], rot, atol=1e-6)
    finally:
        pb.disconnect(client)


def test_frames_without_a_match_are_reported_not_paired(tmp_path):
    bag = tmp_path / "tight.mcap"
    write_bag(bag, keyframe_topic=False)
    # 2 ms is tighter than the camera's 3 ms offset: nothing may be paired.
    r = run_import(tmp_path, bag, MAP.replace("{extra}", "").replace("0.02\n", "0.002\n"))
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("no colour frame within 0.002 s") == 3, r.stderr
    ep = drema.read_episode(tmp_path / "demos" / "tight.mcap")
    assert "front" not in ep.cameras or len(ep.cameras["front"].time_ns) == 0


@pytest.mark.parametrize(
    "change, to",
    [
        ('joint_states = "/joint_states"', 'joint_states = "/nope"'),
        ('frame = "panda_hand_tcp"', 'frame = "panda_hand_tcp"\ntopic = "/x"'),
        ('frame = "panda_hand_tcp"', 'frame = "not_a_frame"'),
    ],
)
def test_bad_mappings_are_refused_naming_the_file(tmp_path, change, to):
    bag = tmp_path / "demo.mcap"
    write_bag(bag, keyframe_topic=False, skipped=False)
    r = run_import(tmp_path, bag, MAP.replace("{extra}", "").replace(change, to), out="x")
    assert r.returncode == 2, r.stderr
    assert "error:" in r.stderr and ("map.toml" in r.stderr or "demo.mcap" in r.stderr), r.stderr
    assert not (tmp_path / "x" / "demo.mcap").exists()


def test_an_mcap_that_is_not_a_ros2_bag_is_refused(tmp_path):
    sample = tmp_path / "sample"
    assert drema_cli("sample", "--out", str(sample)).returncode == 0
    demo = sorted(sample.glob("**/*.mcap"))[0]
    r = run_import(tmp_path, demo, MAP.replace("{extra}", ""), out="y")
    assert r.returncode == 2 and 'not "ros2"' in r.stderr, r.stderr


def split_into_rosbag2_folder(bag, folder, parts=2, metadata=True):
    """Rewrites a one-file bag as a rosbag2 folder: `parts` MCAP files split by log time (as
    `ros2 bag record --max-bag-duration` splits), each with the schemas and channels it uses,
    and a metadata.yaml listing them in order."""
    from mcap.reader import make_reader
    from mcap.writer import Writer as RawWriter

    with open(bag, "rb") as f:
        reader = make_reader(f)
        messages = list(reader.iter_messages())
    t0, t1 = messages[0][2].log_time, messages[-1][2].log_time
    folder.mkdir()
    names = [f"{folder.name}_{k}.mcap" for k in range(parts)]
    for k, name in enumerate(names):
        lo = t0 + (t1 - t0 + 1) * k // parts
        hi = t0 + (t1 - t0 + 1) * (k + 1) // parts
        with open(folder / name, "wb") as out:
            w = RawWriter(out)
            w.start(profile="ros2", library="test")
            schemas, channels = {}, {}
            for schema, channel, message in messages:
                if not lo <= message.log_time < hi:
                    continue
                if schema.id not in schemas:
                    schemas[schema.id] = w.register_schema(
                        schema.name, schema.encoding, schema.data
                    )
                if channel.id not in channels:
                    channels[channel.id] = w.register_channel(
                        channel.topic, channel.message_encoding, schemas[schema.id]
                    )
                w.add_message(
                    channels[channel.id], message.log_time, message.data, message.publish_time
                )
            w.finish()
    if metadata:
        listed = "".join(f"    - {n}\n" for n in names)
        (folder / "metadata.yaml").write_text(
            "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n"
            f"  relative_file_paths:\n{listed}  duration:\n    nanoseconds: {t1 - t0}\n"
        )
    return names


@pytest.mark.parametrize("metadata", [True, False])
def test_a_rosbag2_folder_of_split_files_imports_like_the_single_file(tmp_path, metadata):
    bag = tmp_path / "demo.mcap"
    write_bag(bag, keyframe_topic=False)
    folder = tmp_path / "demo_bag"
    # Three parts named _0, _1, _2 … read by metadata.yaml, or by their numeric suffix.
    split_into_rosbag2_folder(bag, folder, parts=3, metadata=metadata)
    mapping = MAP.replace("{extra}", "")
    one = run_import(tmp_path, bag, mapping, out="one")
    assert one.returncode == 0, one.stderr
    many = run_import(tmp_path, folder, mapping, out="many")
    assert many.returncode == 0, many.stderr
    a = drema.read_episode(tmp_path / "one" / "demo.mcap")
    b = drema.read_episode(tmp_path / "many" / "demo_bag.mcap")
    assert np.array_equal(a.keyframe_time_ns, b.keyframe_time_ns)
    assert np.array_equal(a.keyframe_t_world_tcp, b.keyframe_t_world_tcp)
    assert np.array_equal(a.joint_positions, b.joint_positions)
    assert np.array_equal(a.cameras["front"].rgb, b.cameras["front"].rgb)
    assert np.array_equal(a.cameras["front"].depth, b.cameras["front"].depth)


def test_a_rosbag2_folder_that_is_not_readable_says_why(tmp_path):
    bag = tmp_path / "demo.mcap"
    write_bag(bag, keyframe_topic=False)
    mapping = MAP.replace("{extra}", "")
    folder = tmp_path / "gone"
    names = split_into_rosbag2_folder(bag, folder)
    (folder / names[1]).unlink()
    r = run_import(tmp_path, folder, mapping)
    assert r.returncode != 0 and f"{names[1]}, which is not there" in r.stderr, r.stderr
    sqlite = tmp_path / "sqlite_bag"
    sqlite.mkdir()
    (sqlite / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n"
        "  relative_file_paths:\n    - sqlite_bag_0.db3\n"
    )
    r = run_import(tmp_path, sqlite, mapping)
    assert r.returncode != 0 and "sqlite3 storage" in r.stderr and "-s mcap" in r.stderr
    empty = tmp_path / "empty_bag"
    empty.mkdir()
    r = run_import(tmp_path, empty, mapping)
    assert r.returncode != 0 and "not a rosbag2 bag" in r.stderr


def top_level_records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, offset, length with its 9-byte prefix) of every top-level MCAP record."""
    import struct

    out, pos = [], 8
    while pos + 9 <= len(data):
        op, n = struct.unpack_from("<BQ", data, pos)
        out.append((op, pos, 9 + n))
        pos += 9 + n
    return out


def test_a_bag_cut_off_mid_chunk_is_read_up_to_its_last_complete_chunk(tmp_path):
    from mcap.exceptions import McapError
    from mcap.stream_reader import StreamReader

    whole = tmp_path / "whole.mcap"
    write_bag(whole, keyframe_topic=False, skipped=False, chunk_size=16_000)
    data = whole.read_bytes()
    chunks = [(at, n) for op, at, n in top_level_records(data) if op == 0x06]
    assert len(chunks) >= 6, len(chunks)
    # The battery died 60 % into a chunk two thirds of the way through the recording.
    at, n = chunks[len(chunks) * 2 // 3]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: at + n * 6 // 10])
    # What the Python mcap reader gets from the same file before it stops.
    survived = {"/joint_states": 0}
    with open(cut, "rb") as f:
        try:
            for record in StreamReader(f).records:
                if type(record).__name__ == "Channel":
                    survived.setdefault(record.id, record.topic)
                if type(record).__name__ == "Message":
                    if survived.get(record.channel_id) == "/joint_states":
                        survived["/joint_states"] += 1
        except (McapError, EOFError, ValueError):
            pass
    kept = survived["/joint_states"]
    assert 0 < kept < 201
    r = run_import(tmp_path, cut, MAP.replace("{extra}", ""))
    assert r.returncode == 0, r.stderr
    assert "cut.mcap was cut off (no footer)" in r.stderr, r.stderr
    assert "lost: the cut chunk, log times" in r.stderr and "decoded from its" in r.stderr, r.stderr
    ep = drema.read_episode(tmp_path / "demos" / "cut.mcap")
    assert len(ep.step_time_ns) == kept
    # Keyframes are discovered in what was recovered; the last one is its last joint state.
    assert int(ep.keyframe_time_ns[-1]) == int(ep.step_time_ns[-1])
    # The complete file reads without a warning.
    r = run_import(tmp_path, whole, MAP.replace("{extra}", ""))
    assert r.returncode == 0 and "cut off" not in r.stderr, r.stderr


def test_cameras_sharing_topics_each_get_their_observations(tmp_path):
    bag = tmp_path / "shared.mcap"
    write_bag(bag, keyframe_topic=False, skipped=False)
    # A second camera naming the same colour, depth and camera_info topics (as two consumers
    # of one RealSense stream do).
    second = MAP.split("[[cameras]]")[1].replace('name = "front"', 'name = "front_copy"')
    r = run_import(tmp_path, bag, MAP.replace("{extra}", "") + "[[cameras]]" + second)
    assert r.returncode == 0, r.stderr
    ep = drema.read_episode(tmp_path / "demos" / "shared.mcap")
    a, b = ep.cameras["front"], ep.cameras["front_copy"]
    assert len(a.time_ns) == len(b.time_ns) == 3
    assert np.array_equal(a.depth, b.depth) and np.array_equal(a.rgb, b.rgb)
    # Two cameras sharing a depth topic must agree on its scale.
    clash = second + "depth_scale = 0.0001\n"
    r = run_import(tmp_path, bag, MAP.replace("{extra}", "") + "[[cameras]]" + clash, out="x")
    assert r.returncode == 2 and "different depth_scale" in r.stderr, r.stderr


def test_a_fixed_cameras_clock_offset_is_not_guessed_from_log_times_and_is_correctable(tmp_path):
    """A fixed camera's stamps 40 ms behind: its depth (a synthetic ramp, no arm in it) cannot
    measure that — the camera does not move, and what changes in it is not the arm on the
    URDF's surface (tests/python/test_ros2_clock.py measures wrist and still cameras that see
    the arm) — and the log times cannot tell a clock offset from transport latency: so no
    value is suggested."""
    bag = tmp_path / "lag.mcap"
    write_bag(bag, keyframe_topic=False, skipped=False, camera_lag_ns=40_000_000)
    r = run_import(tmp_path, bag, MAP.replace("{extra}", ""))
    assert r.returncode == 0, r.stderr
    assert "clock" not in r.stderr and "stamp_offset_s =" not in r.stderr, r.stderr
    # 40 ms off: with a 20 ms tolerance the frames are not paired (and it says so) …
    assert "no colour frame within 0.02 s" in r.stderr
    # … with the offset set they are, and the warning is gone.
    fixed = MAP.replace("{extra}", "") + "stamp_offset_s = 0.04\n"
    r = run_import(tmp_path, bag, fixed, out="fixed")
    assert r.returncode == 0 and "behind" not in r.stderr, r.stderr
    ep = drema.read_episode(tmp_path / "fixed" / "lag.mcap")
    assert len(ep.cameras["front"].time_ns) == 3
    # A bag with synchronised clocks warns of nothing.
    synced = tmp_path / "synced.mcap"
    write_bag(synced, keyframe_topic=False, skipped=False)
    r = run_import(tmp_path, synced, MAP.replace("{extra}", ""), out="synced")
    assert r.returncode == 0 and "clock" not in r.stderr, r.stderr
