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
from ros2msgs import write_scan_bag

MAP = """
task = "place_cube"
world_frame = "world"
joint_states = "/joint_states"
tolerance_s = 0.02

[[cameras]]
name = "wrist"
image = "/camera/color/image_raw/compressed"
depth = "/camera/aligned_depth_to_color/image_raw"
camera_info = "/camera/color/camera_info"
"""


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
