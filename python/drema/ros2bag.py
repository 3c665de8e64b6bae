"""ROS 2 bags as robots record them, written with `mcap-ros2-support` and the real ROS 2 (Humble)
message definitions (as `ros2 bag record -s mcap` stores them): what the PyBullet reality
(:mod:`drema.pybullet_reality`) hands to `drema-cli import ros2`, and what the importer's tests
write. Needs the ``pybullet`` extra (``mcap-ros2-support``, ``pillow``).

Conventions: times in nanoseconds; poses as 4×4 matrices (metres); quaternions x, y, z, w;
depth in metres, written as 16UC1 millimetres; intrinsics fx, fy, cx, cy in pixels.
"""

from __future__ import annotations

import io

import numpy as np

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


def matrix(t, q):
    """4×4 from a translation and a unit quaternion x, y, z, w."""
    x, y, z, w = q
    m = np.eye(4)
    m[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    m[:3, 3] = t
    return m


def quat(r):
    """Unit quaternion x, y, z, w of a rotation matrix (Shepperd's method)."""
    tr = np.trace(r)
    if tr > 0:
        s = 2 * np.sqrt(tr + 1)
        return ((r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4)
    i = int(np.argmax(np.diag(r)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2 * np.sqrt(1 + r[i, i] - r[j, j] - r[k, k])
    q = [0.0] * 3
    q[i] = s / 4
    q[j] = (r[j, i] + r[i, j]) / s
    q[k] = (r[k, i] + r[i, k]) / s
    return (q[0], q[1], q[2], (r[k, j] - r[j, k]) / s)


def tf(parent: str, child: str, m, t_ns: int) -> dict:
    x, y, z, w = quat(m[:3, :3])
    return {
        "header": {**stamp(t_ns), "frame_id": parent},
        "child_frame_id": child,
        "transform": {
            "translation": dict(zip("xyz", map(float, m[:3, 3]))),
            "rotation": {"x": float(x), "y": float(y), "z": float(z), "w": float(w)},
        },
    }


def write_rgbd(writer, schemas, prefix, frame_id, t_ns, rgb, depth_m, k, mask=None, log_ns=None):
    """One RealSense-style frame: `<prefix>/color/image_raw/compressed` (JPEG),
    `<prefix>/aligned_depth_to_color/image_raw` (16UC1, mm) and `<prefix>/color/camera_info`
    (k = fx, fy, cx, cy), all stamped `t_ns` in `frame_id` and logged at `log_ns` (default
    `t_ns`: no transport latency); with `mask`, a segmenter's labels on `<prefix>/mask`
    (16UC1)."""
    log_ns = t_ns if log_ns is None else log_ns
    from PIL import Image

    h, w = rgb.shape[:2]
    header = {**stamp(t_ns), "frame_id": frame_id}
    buf = io.BytesIO()
    Image.fromarray(np.asarray(rgb)).save(buf, format="JPEG", quality=95)
    image = {"header": header, "format": "jpeg", "data": list(buf.getvalue())}
    writer.write_message(
        f"{prefix}/color/image_raw/compressed",
        schemas["sensor_msgs/CompressedImage"],
        image,
        log_time=log_ns,
    )
    mm = np.nan_to_num(np.asarray(depth_m) * 1000.0).round().astype("<u2")
    dep = {
        "header": header, "height": h, "width": w, "encoding": "16UC1",
        "is_bigendian": 0, "step": 2 * w, "data": list(mm.tobytes()),
    }  # fmt: skip
    writer.write_message(
        f"{prefix}/aligned_depth_to_color/image_raw",
        schemas["sensor_msgs/Image"],
        dep,
        log_time=log_ns,
    )
    fx, fy, cx, cy = (float(v) for v in k[:4])
    info = {
        "header": header, "height": h, "width": w, "distortion_model": "plumb_bob",
        "d": [0.0] * 5, "k": [fx, 0, cx, 0, fy, cy, 0, 0, 1],
        "r": [1, 0, 0, 0, 1, 0, 0, 0, 1],
        "p": [fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0],
        "binning_x": 0, "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }  # fmt: skip
    writer.write_message(
        f"{prefix}/color/camera_info", schemas["sensor_msgs/CameraInfo"], info, log_time=log_ns
    )
    if mask is not None:
        labels = np.asarray(mask).astype("<u2")
        msg = {
            "header": header, "height": h, "width": w, "encoding": "16UC1",
            "is_bigendian": 0, "step": 2 * w, "data": list(labels.tobytes()),
        }  # fmt: skip
        writer.write_message(f"{prefix}/mask", schemas["sensor_msgs/Image"], msg, log_time=log_ns)
