"""Write a drema demo from Python with foxglove-sdk, following docs/format.md.

    python docs/examples/write_demo.py demo.mcap

Any recorder can produce drema demos: this script uses only the Foxglove SDK and the standard
library. It records a two-keyframe push of a block, seen by one static camera, and the test
suite checks that drema reads back exactly the values written here.
"""

from __future__ import annotations

import json
import math
import struct
import sys

import foxglove
from foxglove.channels import (
    CameraCalibrationChannel,
    FrameTransformsChannel,
    JointStatesChannel,
    RawImageChannel,
)
from foxglove.messages import (
    CameraCalibration,
    FrameTransform,
    FrameTransforms,
    JointState,
    JointStates,
    Quaternion,
    RawImage,
    Timestamp,
    Vector3,
)

WIDTH, HEIGHT = 8, 6
K = [50.0, 0.0, 3.25, 0.0, 52.0, 2.5, 0.0, 0.0, 1.0]  # fx, fy, cx, cy: off-centre on purpose
DISTORTION = [-0.1, 0.01, 0.0005, -0.0002, 0.0]  # plumb_bob k1 k2 p1 p2 k3
JOINTS = [f"panda_joint{i}" for i in range(1, 8)] + ["panda_finger_joint1", "panda_finger_joint2"]

# JSON Schemas of drema's own records (docs/format.md lists the fields).
POSE_SCHEMA = {
    "type": "object",
    "properties": {
        "position": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
        "orientation": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4},
    },
    "required": ["position", "orientation"],
}
KEYFRAME_SCHEMA = {
    "title": "drema.Keyframe",
    "type": "object",
    "properties": {
        "index": {"type": "integer", "minimum": 0},
        "ee_pose": POSE_SCHEMA,
        "gripper_open": {"type": "boolean"},
        "ignore_collisions": {"type": "boolean"},
    },
    "required": ["index", "ee_pose", "gripper_open", "ignore_collisions"],
}
OBJECT_STATES_SCHEMA = {
    "title": "drema.ObjectStates",
    "type": "object",
    "properties": {"objects": {"type": "object", "additionalProperties": POSE_SCHEMA}},
    "required": ["objects"],
}


def pose(position, yaw=0.0):
    """A pose record: position in metres, quaternion x, y, z, w (a yaw about world z)."""
    return {
        "position": list(position),
        "orientation": [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)],
    }


def tcp_down(position):
    """The TCP pointing straight down (180° about x): quaternion x, y, z, w = 1, 0, 0, 0."""
    return {"position": list(position), "orientation": [1.0, 0.0, 0.0, 0.0]}


def build_demo() -> dict:
    """Every value the demo holds, in the shape drema's test dump uses."""
    camera_pose = {
        "position": [1.0, 0.0, 0.5],
        "orientation": [-0.6532815, 0.6532815, -0.2705981, 0.2705981],
    }
    rgb = [
        (x * 30 + c * 7 + y) % 256 for y in range(HEIGHT) for x in range(WIDTH) for c in range(3)
    ]
    depth = [
        0.0 if (x, y) == (0, 0) else 0.8 + 0.01 * x + 0.02 * y
        for y in range(HEIGHT)
        for x in range(WIDTH)
    ]
    depth = [struct.unpack("<f", struct.pack("<f", d))[0] for d in depth]  # as stored (f32)
    mask = [1 if 2 <= x <= 4 and 2 <= y <= 3 else 0 for y in range(HEIGHT) for x in range(WIDTH)]
    block = [(0.55, -0.05, 0.02), (0.55, 0.08, 0.02)]
    keyframes = []
    steps = []
    for i, (tcp, gripper_open) in enumerate(
        [((0.52, -0.05, 0.03), False), ((0.52, 0.08, 0.03), False)]
    ):
        t = 2_000_000_000 + i * 500_000_000
        objects = {"block": pose(block[i], yaw=0.1 * i), "goal_zone": pose((0.55, 0.08, 0.0))}
        keyframes.append(
            {
                "index": i,
                "time_ns": t,
                "ee_pose": tcp_down(tcp),
                "gripper_open": gripper_open,
                "ignore_collisions": i == 0,
                "objects": objects,
            }
        )
        steps.append(
            {
                "time_ns": t,
                "joints": {
                    "names": JOINTS,
                    "positions": [0.1 * j + 0.05 * i for j in range(7)] + [0.01, 0.01],
                    "velocities": [],
                    "efforts": [],
                },
                "links": {"panda_hand": tcp_down((tcp[0], tcp[1], tcp[2] + 0.1034))},
                "objects": objects,
            }
        )
    cameras = {
        "front": [
            {
                "time_ns": k["time_ns"],
                "t_world_camera": camera_pose,
                "width": WIDTH,
                "height": HEIGHT,
                "k": K,
                "distortion_model": "plumb_bob",
                "d": DISTORTION,
                "rgb": rgb,
                "depth": depth,
                "mask": mask,
            }
            for k in keyframes
        ]
    }
    metadata = {
        "task": "push_block",
        "instruction": "push the block into the goal zone",
        "variation": 1,
        "source_demo": None,
        "transform": None,
        "verification_error": None,
        "format_version": "1.0",
    }
    return {
        "metadata": metadata,
        "robot_urdf": None,
        "keyframes": keyframes,
        "steps": steps,
        "cameras": cameras,
    }


def stamp(t: int) -> Timestamp:
    return Timestamp(sec=t // 1_000_000_000, nsec=t % 1_000_000_000)


def transform(t: int, child: str, p: dict, parent: str = "world") -> FrameTransform:
    x, y, z = p["position"]
    qx, qy, qz, qw = p["orientation"]
    return FrameTransform(
        timestamp=stamp(t),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=Vector3(x=x, y=y, z=z),
        rotation=Quaternion(x=qx, y=qy, z=qz, w=qw),
    )


def write_demo(path: str) -> dict:
    """Write the demo to ``path``; returns the values written (see ``build_demo``)."""
    demo = build_demo()
    meta = demo["metadata"]
    ctx = foxglove.Context()
    with foxglove.open_mcap(path, allow_overwrite=True, context=ctx) as writer:
        writer.write_metadata(
            "drema.episode",
            {
                "format_version": meta["format_version"],
                "task": meta["task"],
                "instruction": meta["instruction"],
                "variation": str(meta["variation"]),
            },
        )
        tf = FrameTransformsChannel("/tf", context=ctx)
        joints = JointStatesChannel("/robot/joint_states", context=ctx)
        keyframe = foxglove.Channel(
            "/drema/keyframe",
            schema=foxglove.Schema(
                name="drema.Keyframe",
                encoding="jsonschema",
                data=json.dumps(KEYFRAME_SCHEMA).encode(),
            ),
            message_encoding="json",
            context=ctx,
        )
        objects = foxglove.Channel(
            "/drema/objects",
            schema=foxglove.Schema(
                name="drema.ObjectStates",
                encoding="jsonschema",
                data=json.dumps(OBJECT_STATES_SCHEMA).encode(),
            ),
            message_encoding="json",
            context=ctx,
        )
        image = RawImageChannel("/camera/front/image", context=ctx)
        depth = RawImageChannel("/camera/front/depth", context=ctx)
        mask = RawImageChannel("/camera/front/mask", context=ctx)
        calibration = CameraCalibrationChannel("/camera/front/calibration", context=ctx)

        for step, k, obs in zip(demo["steps"], demo["keyframes"], demo["cameras"]["front"]):
            t = step["time_ns"]
            transforms = [transform(t, f"robot/{n}", p) for n, p in step["links"].items()]
            transforms += [transform(t, f"object/{n}", p) for n, p in step["objects"].items()]
            transforms.append(transform(t, "camera/front", obs["t_world_camera"]))
            # Frames outside drema's robot/, object/ and camera/ namespaces (a ROS tf tree,
            # say) may be logged too; drema ignores them.
            transforms.append(transform(t, "base_link", pose((0.0, 0.0, 0.0)), parent="odom"))
            tf.log(FrameTransforms(transforms=transforms), log_time=t)
            j = step["joints"]
            joints.log(
                JointStates(
                    timestamp=stamp(t),
                    joints=[
                        JointState(name=n, position=p) for n, p in zip(j["names"], j["positions"])
                    ],
                ),
                log_time=t,
            )
            keyframe.log(
                {key: k[key] for key in ("index", "ee_pose", "gripper_open", "ignore_collisions")},
                log_time=t,
            )
            objects.log({"objects": k["objects"]}, log_time=t)
            calibration.log(
                CameraCalibration(
                    timestamp=stamp(t),
                    frame_id="camera/front",
                    width=WIDTH,
                    height=HEIGHT,
                    distortion_model="plumb_bob",
                    D=DISTORTION,
                    K=K,
                ),
                log_time=t,
            )
            image.log(
                RawImage(
                    timestamp=stamp(t),
                    frame_id="camera/front",
                    width=WIDTH,
                    height=HEIGHT,
                    encoding="rgb8",
                    step=WIDTH * 3,
                    data=bytes(obs["rgb"]),
                ),
                log_time=t,
            )
            depth.log(
                RawImage(
                    timestamp=stamp(t),
                    frame_id="camera/front",
                    width=WIDTH,
                    height=HEIGHT,
                    encoding="32FC1",
                    step=WIDTH * 4,
                    data=struct.pack(f"<{WIDTH * HEIGHT}f", *obs["depth"]),
                ),
                log_time=t,
            )
            mask.log(
                RawImage(
                    timestamp=stamp(t),
                    frame_id="camera/front",
                    width=WIDTH,
                    height=HEIGHT,
                    encoding="16UC1",
                    step=WIDTH * 2,
                    data=struct.pack(f"<{WIDTH * HEIGHT}H", *obs["mask"]),
                ),
                log_time=t,
            )
    return demo


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python write_demo.py OUT.mcap")
    write_demo(sys.argv[1])
