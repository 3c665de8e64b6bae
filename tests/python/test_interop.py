"""drema's episode files against MCAP readers and writers that drema did not write."""

from __future__ import annotations

import json
import struct
from collections import defaultdict

import jsonschema
from conftest import assert_close_lists, assert_pose, drema_cli, dump_with_drema
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def read_with_python_mcap(path):
    """Decode every message with the Python mcap + mcap-protobuf-support packages."""
    by_topic = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        schemas = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: a.data for a in reader.iter_attachments()}
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                decoded = json.loads(message.data)
                jsonschema.validate(decoded, json.loads(schema.data))
            else:
                decoded = DecoderFactory().decoder_for(channel.message_encoding, schema)(
                    message.data
                )
            by_topic[channel.topic].append((message.log_time, decoded))
    return metadata, attachments, schemas, by_topic


def test_python_mcap_decodes_every_value_drema_wrote(reference_episode):
    path, expected = reference_episode
    metadata, attachments, schemas, topics = read_with_python_mcap(path)

    meta = metadata["drema.episode"]
    want = expected["metadata"]
    assert meta["format_version"] == "1.3"
    assert meta["kind"] == "episode"
    assert json.loads(meta["mask_labels"]) == want["mask_labels"] == {"1": "red_block"}
    assert (meta["task"], meta["instruction"]) == (want["task"], want["instruction"])
    assert int(meta["variation"]) == want["variation"]
    assert meta["source_demo"] == want["source_demo"]
    assert json.loads(meta["transform"]) == want["transform"]
    assert float(meta["verification_error"]) == want["verification_error"]
    assert attachments["robot.urdf"].decode() == expected["robot_urdf"]

    assert schemas["/tf"].name == "foxglove.FrameTransforms"
    assert schemas["/drema/keyframe"].encoding == "jsonschema"

    keyframes = topics["/drema/keyframe"]
    objects = dict(topics["/drema/objects"])
    assert len(keyframes) == len(expected["keyframes"])
    for (t, k), e in zip(keyframes, expected["keyframes"]):
        assert t == e["time_ns"] and k["index"] == e["index"]
        assert (k["gripper_open"], k["ignore_collisions"]) == (
            e["gripper_open"],
            e["ignore_collisions"],
        )
        assert_pose(k["ee_pose"], e["ee_pose"])
        assert set(objects[t]["objects"]) == set(e["objects"])
        for name, p in e["objects"].items():
            assert_pose(objects[t]["objects"][name], p)

    tf = defaultdict(dict)
    for t, msg in topics["/tf"]:
        for tr in msg.transforms:
            assert tr.parent_frame_id == "world"
            tf[t][tr.child_frame_id] = {
                "position": [tr.translation.x, tr.translation.y, tr.translation.z],
                "orientation": [tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w],
            }
    joint_msgs = dict(topics["/robot/joint_states"])
    assert len(joint_msgs) == len(expected["steps"])
    for step in expected["steps"]:
        t = step["time_ns"]
        msg = joint_msgs[t]
        assert [j.name for j in msg.joints] == step["joints"]["names"]
        assert_close_lists([j.position for j in msg.joints], step["joints"]["positions"], 1e-12)
        assert_close_lists([j.velocity for j in msg.joints], step["joints"]["velocities"], 1e-12)
        for link, p in step["links"].items():
            assert_pose(tf[t][f"robot/{link}"], p)
        for name, p in step["objects"].items():
            assert_pose(tf[t][f"object/{name}"], p)

    for camera, observations in expected["cameras"].items():
        images = dict(topics[f"/camera/{camera}/image"])
        depths = dict(topics[f"/camera/{camera}/depth"])
        masks = dict(topics[f"/camera/{camera}/mask"])
        calibrations = topics[f"/camera/{camera}/calibration"]
        for o in observations:
            t = o["time_ns"]
            assert_pose(tf[t][f"camera/{camera}"], o["t_world_camera"])
            calib = [c for ct, c in calibrations if ct <= t][-1]
            assert (calib.width, calib.height) == (o["width"], o["height"])
            assert_close_lists(list(calib.K), o["k"], 1e-12)
            assert calib.distortion_model == o["distortion_model"]
            assert_close_lists(list(calib.D), o["d"], 1e-12)
            img = images[t]
            assert (img.encoding, img.width, img.height) == ("rgb8", o["width"], o["height"])
            assert list(img.data) == o["rgb"]
            depth = depths[t]
            assert depth.encoding == "32FC1"
            values = struct.unpack(f"<{o['width'] * o['height']}f", depth.data)
            assert_close_lists(values, o["depth"], 1e-6)
            mask = masks[t]
            assert mask.encoding == "16UC1"
            assert list(struct.unpack(f"<{o['width'] * o['height']}H", mask.data)) == o["mask"]


def test_drema_reads_a_demo_written_with_foxglove_sdk(tmp_path):
    import write_demo

    path = tmp_path / "python_demo.mcap"
    expected = write_demo.write_demo(str(path))
    got = dump_with_drema(path)

    for key in (
        "task",
        "instruction",
        "variation",
        "source_demo",
        "transform",
        "verification_error",
        "format_version",
    ):
        assert got["metadata"][key] == expected["metadata"][key], key
    assert got["robot_urdf"] is None
    assert len(got["keyframes"]) == len(expected["keyframes"])
    for g, e in zip(got["keyframes"], expected["keyframes"]):
        for key in ("index", "time_ns", "gripper_open", "ignore_collisions"):
            assert g[key] == e[key], key
        assert_pose(g["ee_pose"], e["ee_pose"])
        assert set(g["objects"]) == set(e["objects"])
        for name in e["objects"]:
            assert_pose(g["objects"][name], e["objects"][name])
    assert len(got["steps"]) == len(expected["steps"])
    for g, e in zip(got["steps"], expected["steps"]):
        assert g["time_ns"] == e["time_ns"]
        assert g["joints"]["names"] == e["joints"]["names"]
        assert_close_lists(g["joints"]["positions"], e["joints"]["positions"], 1e-12)
        for kind in ("links", "objects"):
            assert set(g[kind]) == set(e[kind])
            for name in e[kind]:
                assert_pose(g[kind][name], e[kind][name])
    assert set(got["cameras"]) == {"front"}
    for g, e in zip(got["cameras"]["front"], expected["cameras"]["front"]):
        assert (g["time_ns"], g["width"], g["height"]) == (e["time_ns"], e["width"], e["height"])
        assert_pose(g["t_world_camera"], e["t_world_camera"], tol=1e-6)
        assert_close_lists(g["k"], e["k"], 1e-12)
        assert g["distortion_model"] == "plumb_bob"
        assert_close_lists(g["d"], e["d"], 1e-12)
        assert g["rgb"] == e["rgb"] and g["mask"] == e["mask"]
        assert_close_lists(g["depth"], e["depth"], 1e-6)

    inspected = drema_cli("inspect", str(path))
    assert inspected.returncode == 0, inspected.stderr
    assert "push_block" in inspected.stdout and "keyframes (2):" in inspected.stdout
