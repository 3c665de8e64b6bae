"""`drema-cli import ros2 --scan` on a wrist-camera scan bag written the way a real robot with a
RealSense on its hand records one (`ros2msgs.write_scan_bag`): joint states and
robot_state_publisher's /tf from PyBullet, the hand–eye calibration and realsense2_camera's
frames on /tf_static, JPEG colour and millimetre depth, two frames per scan pose and a
motion-blurred one between poses. The importer must choose one sharp frame per pose, place it
by the tf chain at its stamp, give it the arm's joint state, and `build` on the result must
find the scene's objects where a build of drema's own scan of the same scene finds them."""

from __future__ import annotations

import json

import drema
import numpy as np
from conftest import drema_cli
from ros2msgs import SCAN_MAP, write_scan_bag

MAP = SCAN_MAP.replace("{task}", "place_cube")


def positions(world):
    manifest = json.loads((world / "world.json").read_text())
    return [np.array(o["pose"]["position"]) for o in manifest["objects"]]


def test_a_wrist_scan_bag_imports_and_builds_like_the_reference_scan(tmp_path):
    reference = tmp_path / "reference.mcap"
    r = drema_cli(
        "tasks", "scan", "--task", "place_cube", "--wrist", "--views", "40",
        "--width", "160", "--height", "120", "--out", str(reference),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    scan = drema.read_episode(reference)
    n = len(scan.cameras["wrist"].time_ns)
    assert n >= 36, n  # a few poses may be out of the arm's reach
    bag = tmp_path / "scan_bag.mcap"
    truth = write_scan_bag(scan, bag, tmp_path)
    (tmp_path / "map.toml").write_text(MAP)
    out = tmp_path / "scan.mcap"
    r = drema_cli(
        "import", "ros2", "--scan", str(bag), "--map", str(tmp_path / "map.toml"), "-o", str(out)
    )
    assert r.returncode == 0, r.stderr
    # One sharp frame per pose: the second frame of each pose is redundant, the moving one
    # blurred.
    assert f"wrist: {3 * n - 1} frames, {n} kept, {n - 1} blurred, {n} redundant" in r.stdout, (
        r.stdout
    )
    got = drema.read_episode(out)
    assert got.metadata["kind"] == "scan"
    cam = got.cameras["wrist"]
    assert len(cam.time_ns) == n and len(got.step_time_ns) == n
    stamps = [int(t) for t in cam.time_ns]
    for i, t in enumerate(stamps):
        # The kept frame of pose i is one of its two sharp frames…
        k = int(np.argmin([abs(t - s) for s in truth["stamps"]]))
        assert t - truth["stamps"][k] in (0, 40_000_000), (i, t)
        # … placed by the tf chain (base → hand → camera_link → optical) within 1e-6 …
        assert np.allclose(np.asarray(cam.t_world_camera)[i], truth["poses"][k], atol=1e-6)
        # … with the arm's joint state at that instant.
        assert np.allclose(got.joint_positions[i], truth["joints"][k], atol=1e-9)
    # The depth survived millimetres; the colour survived JPEG.
    assert (
        np.nanmax(np.abs(np.asarray(cam.depth)[0] - np.asarray(scan.cameras["wrist"].depth)[0]))
        < 6e-4
    )
    # `build` on it (no masks: objects by clustering) finds the objects where the reference
    # build (drema's own scan, with masks) does.
    ours, theirs = tmp_path / "from_bag", tmp_path / "from_reference"
    r = drema_cli("build", str(out), "-o", str(ours))
    assert r.returncode == 0, r.stderr
    assert f"with the robot moving: each posed at its own joint state, {n} postures" in r.stdout
    r = drema_cli("build", str(reference), "-o", str(theirs))
    assert r.returncode == 0, r.stderr
    a, b = positions(ours), positions(theirs)
    cubes = [p for p in b if p[2] > 0.01]  # the target spot is flat: clustering leaves it
    for p in cubes:
        nearest = min(np.linalg.norm(q - p) for q in a)
        assert nearest < 0.004, (p, a)
    assert len(a) <= len(b), (a, b)  # no spurious objects


def test_fixed_cameras_keep_their_sharp_frames_and_build_merges_them(tmp_path):
    """A scan from twelve fixed cameras (as a multi-camera rig records one): each publishes its
    view three times, the robot stands still; each camera keeps its three sharp frames, and
    `build` merges each camera's frames into one view (issue [17] point 4)."""
    from mcap_ros2.writer import Writer
    from ros2msgs import _tf, identity_tf, register_all, rig_map, stamp, write_rgbd

    reference = tmp_path / "reference.mcap"
    r = drema_cli(
        "tasks", "scan", "--task", "place_cube", "--views", "12", "--robot-views", "0",
        "--width", "160", "--height", "120", "--out", str(reference),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    scan = drema.read_episode(reference)
    cam = scan.cameras["scan"]
    poses = np.asarray(cam.t_world_camera)
    k = np.asarray(cam.intrinsics).reshape(len(poses), -1)[0]
    bag = tmp_path / "rig.mcap"
    t0 = 10**9
    with open(bag, "wb") as f:
        w = Writer(f)
        s = register_all(w)
        statics = [identity_tf("world", "panda_link0", t0)] + [
            _tf("world", f"cam{i}_optical", poses[i], t0) for i in range(len(poses))
        ]
        w.write_message("/tf_static", s["tf2_msgs/TFMessage"], {"transforms": statics}, log_time=t0)
        for j in range(31):  # the robot stands still: 10 Hz for 3 s
            js = {
                "header": {**stamp(t0 + j * 10**8), "frame_id": ""},
                "name": list(scan.joint_names),
                "position": [float(x) for x in scan.joint_positions[0]],
                "velocity": [],
                "effort": [],
            }
            w.write_message(
                "/joint_states", s["sensor_msgs/JointState"], js, log_time=t0 + j * 10**8
            )
        for i in range(len(poses)):
            for n in range(3):
                t = t0 + 5 * 10**7 + n * 10**9 + i * 10**6
                write_rgbd(w, s, f"/cam{i}", f"cam{i}_optical", t, cam.rgb[i], cam.depth[i], k)
        w.finish()
    (tmp_path / "map.toml").write_text(rig_map(len(poses)))
    out = tmp_path / "scan.mcap"
    r = drema_cli(
        "import", "ros2", "--scan", str(bag), "--map", str(tmp_path / "map.toml"), "-o", str(out)
    )
    assert r.returncode == 0, r.stderr
    for i in range(len(poses)):
        assert (
            f"cam{i}: 3 frames, 3 kept (a still camera: build merges them into one view), "
            "0 blurred, 0 redundant" in r.stdout
        ), r.stdout
    got = drema.read_episode(out)
    assert sorted(got.cameras) == sorted(f"cam{i}" for i in range(len(poses)))
    for i in range(len(poses)):
        assert np.allclose(
            np.asarray(got.cameras[f"cam{i}"].t_world_camera)[0], poses[i], atol=1e-9
        )
    # One posture: the robot did not move; one view per camera.
    r = drema_cli("build", str(out), "-o", str(tmp_path / "world"))
    assert r.returncode == 0, r.stderr
    assert "robot moving" not in r.stdout
    for i in range(len(poses)):
        assert f"camera cam{i}: 3 frames from 1 still pose merged into 1 view" in r.stdout, r.stdout
    manifest = json.loads((tmp_path / "world" / "world.json").read_text())
    assert manifest["build"]["views"] == len(poses)
    assert len(positions(tmp_path / "world")) >= 3


def test_a_segmenter_mask_topic_gives_the_build_its_masks(tmp_path):
    reference = tmp_path / "reference.mcap"
    r = drema_cli(
        "tasks", "scan", "--task", "place_cube", "--wrist", "--views", "24",
        "--width", "160", "--height", "120", "--out", str(reference),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    scan = drema.read_episode(reference)
    bag = tmp_path / "scan_bag.mcap"
    write_scan_bag(scan, bag, tmp_path, masks=True)
    labels = "".join(f'{k} = "{v}"\n' for k, v in scan.metadata["mask_labels"].items())
    mapping = MAP + 'mask = "/camera/mask"\n\n[mask_labels]\n' + labels
    (tmp_path / "map.toml").write_text(mapping)
    out = tmp_path / "scan.mcap"
    r = drema_cli(
        "import", "ros2", "--scan", str(bag), "--map", str(tmp_path / "map.toml"), "-o", str(out)
    )
    assert r.returncode == 0, r.stderr
    got = drema.read_episode(out)
    assert got.metadata["mask_labels"] == scan.metadata["mask_labels"]
    assert all(m is not None for m in got.cameras["wrist"].mask)
    r = drema_cli("build", str(out), "-o", str(tmp_path / "world"))
    assert r.returncode == 0, r.stderr
    assert "objects from instance masks" in r.stdout
    manifest = json.loads((tmp_path / "world" / "world.json").read_text())
    names = sorted(o["name"] for o in manifest["objects"])
    assert names == ["blue_cube", "green_cube", "red_cube", "target_spot"], names
