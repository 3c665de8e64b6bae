"""ROS 2 message definitions and bag writers for the tests of `drema-cli import ros2`: bags
written by `mcap-ros2-support` with the real ROS 2 (Humble) definitions, as `ros2 bag record -s
mcap` writes them."""

from __future__ import annotations

SEP = "\n" + "=" * 80 + "\n"

# The ROS 2 (Humble) message definitions, in the concatenated form rosbag2 stores.
DEFS = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "sensor_msgs/Image": "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
    "uint8 is_bigendian\nuint32 step\nuint8[] data",
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data",
    "sensor_msgs/RegionOfInterest": "uint32 x_offset\nuint32 y_offset\nuint32 height\n"
    "uint32 width\nbool do_rectify",
    "sensor_msgs/CameraInfo": "std_msgs/Header header\nuint32 height\nuint32 width\n"
    "string distortion_model\nfloat64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\n"
    "uint32 binning_x\nuint32 binning_y\nsensor_msgs/RegionOfInterest roi",
    "sensor_msgs/JointState": "std_msgs/Header header\nstring[] name\nfloat64[] position\n"
    "float64[] velocity\nfloat64[] effort",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    "geometry_msgs/Transform": "Vector3 translation\nQuaternion rotation",
    "geometry_msgs/TransformStamped": "std_msgs/Header header\nstring child_frame_id\n"
    "Transform transform",
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Pose": "Point position\nQuaternion orientation",
    "geometry_msgs/PoseStamped": "std_msgs/Header header\nPose pose",
    "std_msgs/Empty": "",
    "diagnostic_msgs/KeyValue": "string key\nstring value",
    "std_msgs/Bool": "bool data",
}
DEPS = {
    "sensor_msgs/Image": ["std_msgs/Header", "builtin_interfaces/Time"],
    "sensor_msgs/CompressedImage": ["std_msgs/Header", "builtin_interfaces/Time"],
    "sensor_msgs/CameraInfo": [
        "std_msgs/Header",
        "builtin_interfaces/Time",
        "sensor_msgs/RegionOfInterest",
    ],
    "sensor_msgs/JointState": ["std_msgs/Header", "builtin_interfaces/Time"],
    "tf2_msgs/TFMessage": [
        "geometry_msgs/TransformStamped",
        "std_msgs/Header",
        "builtin_interfaces/Time",
        "geometry_msgs/Transform",
        "geometry_msgs/Vector3",
        "geometry_msgs/Quaternion",
    ],
    "geometry_msgs/PoseStamped": [
        "std_msgs/Header",
        "builtin_interfaces/Time",
        "geometry_msgs/Pose",
        "geometry_msgs/Point",
        "geometry_msgs/Quaternion",
    ],
    "std_msgs/Empty": [],
    "diagnostic_msgs/KeyValue": [],
    "std_msgs/Bool": [],
}


def msgdef(name: str) -> str:
    text = DEFS[name]
    for dep in DEPS[name]:
        text += SEP + f"MSG: {dep}\n" + DEFS[dep]
    return text


def stamp(t_ns: int) -> dict:
    return {"stamp": {"sec": t_ns // 10**9, "nanosec": t_ns % 10**9}}


def register_all(writer) -> dict:
    """Every definition above registered with an `mcap_ros2.writer.Writer`, by type name."""
    return {n: writer.register_msgdef(n.replace("/", "/msg/"), msgdef(n)) for n in DEPS}


def identity_tf(parent: str, child: str, t_ns: int = 0) -> dict:
    return {
        "header": {**stamp(t_ns), "frame_id": parent},
        "child_frame_id": child,
        "transform": {
            "translation": {"x": 0.0, "y": 0.0, "z": 0.0},
            "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        },
    }


def write_demo_bag(episode, path, *, t0_ns: int = 10**9, noise_rad: float = 0.0) -> list[float]:
    """A drema demo's joint states as a real robot's recording: `/joint_states` (positions
    only, as many drivers publish them), `/tf_static` placing the robot's base in the world and
    a `/gripper/open` `std_msgs/Bool` command that flips when the fingers start to move — no
    keyframe topic, no object poses. `noise_rad`: Gaussian noise on the published arm joint
    positions (encoder and filter noise). Returns the times (s after the first state) at which
    the command flips."""
    import numpy as np
    from mcap_ros2.writer import Writer

    times = [int(t) for t in episode.step_time_ns]
    q = episode.joint_positions
    finger = episode.joint_names.index("panda_finger_joint1")
    flips = []
    noise = np.random.default_rng(0)
    with open(path, "wb") as f:
        w = Writer(f)
        s = register_all(w)
        w.write_message(
            "/tf_static",
            s["tf2_msgs/TFMessage"],
            {"transforms": [identity_tf("world", "panda_link0")]},
            log_time=t0_ns,
        )
        command = True  # the demos start open
        for i, t in enumerate(times):
            t_ns = t0_ns + t - times[0]
            if i > 0:
                dq = q[i, finger] - q[i - 1, finger]
                if command and dq < -1e-3 or not command and dq > 1e-3:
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
                        float(x + (noise.normal(0.0, noise_rad) if j < 7 else 0.0))
                        for j, x in enumerate(q[i])
                    ],
                    "velocity": [],
                    "effort": [],
                },
                log_time=t_ns,
            )
        w.finish()
    return flips
