"""The PyBullet reality (drema.pybullet_reality): drema's reference tasks laid out in PyBullet
with pybullet_data's Panda, its physics and its TinyRenderer. The scripted experts solve every
task there, in and out of distribution, also through the heatmap policy's action coding; its
cameras are calibrated (depth back-projects onto PyBullet's own geometry); a demo recorded
there as a ROS 2 bag imports with the expert's keyframes and all four policy cameras."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("pybullet")
pytest.importorskip("mcap_ros2")
torch = pytest.importorskip("torch")

import drema  # noqa: E402
import drema.tasks  # noqa: E402
from drema.experiment import GRID  # noqa: E402
from drema.pybullet_reality import PyBulletReality, Scene  # noqa: E402
from drema.reality import ExpertPolicy  # noqa: E402

TASKS = ("slide_block", "place_cube", "pick_cup", "put_in_box")


@pytest.mark.parametrize("task", TASKS)
def test_the_expert_solves_the_task_in_pybullet_as_it_is_and_through_the_action_coding(task):
    reality = PyBulletReality(size=64)
    for placement, coded in (("ood", False), ("ood", True), ("id", True)):
        grid = GRID if coded else None
        policy = ExpertPolicy(task, 500, placement, grid)
        r = reality.evaluate(policy, task, 2, 500, placement, max_keyframes=8, size=32)
        # Measured: 8 of 8 per task and placement (seeds 100-107), coded or not.
        assert all(o["success"] for o in r["outcomes"]), (placement, coded, r["outcomes"])


def test_the_objects_are_where_the_task_puts_them_and_the_check_is_the_tasks():
    inst = PyBulletReality.instance("place_cube", 1, 7, "ood")
    scene = Scene(inst)
    try:
        poses = scene.object_poses()
        for o in inst["objects"]:
            assert np.allclose(poses[o["name"]], o["pose"], atol=1e-6), o["name"]
        # At the start nothing is solved: the check names the unmet condition.
        assert "from its target" in scene.check()
    finally:
        scene.close()


def test_the_pybullet_cameras_are_calibrated():
    """Depth from TinyRenderer, back-projected with the reported intrinsics and pose (drema's
    integer pixel-centre convention), lands on PyBullet's table and cubes."""
    inst = PyBulletReality.instance("place_cube", 0, 3, "id")
    scene = Scene(inst)
    try:
        for cam in drema.tasks.rig(128)[:3]:
            pose = np.asarray(cam["t_world_camera"])
            rgb, depth, mask, k = scene.render(pose, 128, 128, cam["fov_y"])
            assert rgb.shape == (128, 128, 3) and depth.dtype == np.float32
            points = drema.back_project(depth, np.asarray(k), pose)
            table = (mask == 0) & (depth > 0)
            assert table.sum() > 2000
            z = points[table][:, 2]
            # On the table top (z = 0): measured median 0.05 mm, 95th percentile 0.44 mm (with
            # the image centre as principal point instead: 2.4-2.8 mm and 3.3-3.8 mm).
            assert np.median(np.abs(z)) < 0.0005 and np.percentile(np.abs(z), 95) < 0.001, cam
            for o in inst["objects"][:3]:  # the cubes: 5 cm, yawed
                own = mask == o["label"]
                if own.sum() < 20:
                    continue
                local = (points[own] - np.asarray(o["pose"])[:3, 3]) @ np.asarray(o["pose"])[:3, :3]
                # Measured: 0.04-0.11 mm outside the faces on average (0.5-1.1 mm with the
                # image centre as principal point).
                outside = np.clip(np.abs(local) - 0.025, 0, None).max(axis=1)
                assert outside.mean() < 0.0003, (cam["name"], o["name"], outside.mean())
    finally:
        scene.close()


@pytest.fixture(scope="module")
def pybullet_demo(tmp_path_factory):
    """One place_cube demo recorded in PyBullet (seed 4) and imported: its folder and file."""
    out = tmp_path_factory.mktemp("pybullet_demo")
    files = PyBulletReality(size=64).record("place_cube", out, 1, seed=4)
    assert len(files) == 1
    return out, files


def test_a_demo_recorded_in_pybullet_imports_with_the_experts_keyframes(pybullet_demo):
    _, files = pybullet_demo
    inst = PyBulletReality.instance("place_cube", 0, 4, "id")
    episode = drema.read_episode(files[0])
    info = drema.inspect(files[0])
    keys = info["keyframes"]
    assert len(keys) == len(inst["expert"]) == 6
    for got, want in zip(keys, inst["expert"]):
        target = np.asarray(want["t_world_tcp"])[:3, 3]
        # The recorded keyframe is where the arm got to: within the controller's 1.5 cm.
        assert np.linalg.norm(np.asarray(got["ee_pose"]["position"]) - target) < 0.015
        assert got["gripper_open"] == want["gripper_open"]
        assert got["reason"] == "a message on /keyframes"
    assert sorted(episode.cameras) == ["front", "left_shoulder", "right_shoulder", "wrist"]
    for cam in episode.cameras.values():
        assert len(cam.rgb) == len(keys) + 1  # the start and after every keyframe
    assert episode.instruction == inst["instruction"]
    # The wrist camera rides on the hand: its poses differ between observations.
    wrist = np.asarray(episode.cameras["wrist"].t_world_camera)
    assert np.linalg.norm(wrist[0, :3, 3] - wrist[2, :3, 3]) > 0.05


def test_a_checkpoint_trained_on_a_folder_drives_the_pybullet_panda_through_act(
    pybullet_demo, tmp_path
):
    """`python -m drema.train` on a folder of demos, then the checkpoint on a robot's loop:
    `load_policy(...).act(observation)` with one frame per camera (no leading axis) gives a
    keyframe the controller executes; `python -m drema.eval --reality pybullet` runs it."""
    from drema.eval import load_policy

    folder, _ = pybullet_demo
    ckpt = tmp_path / "policy.pt"
    run = subprocess.run(
        [sys.executable, "-m", "drema.train", "--dataset", str(folder), "--policy", "heatmap",
         "--steps", "5", "--workspace", "0.15,0.85,-0.35,0.35", "--cells", "48",
         "--workers", "0", "--out", str(ckpt)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    policy = load_policy(ckpt)
    assert policy.config["grid"]["cells"] == 48
    reality = PyBulletReality(size=64)
    inst = PyBulletReality.instance("place_cube", 0, 11, "id")
    scene = Scene(inst)
    try:
        rig = drema.tasks.rig(64)
        for k in range(2):
            obs = reality.observe(scene, rig, k)
            live = {n: {key: v[0] for key, v in c.items()} for n, c in obs["cameras"].items()}
            keyframe = policy.act({**obs, "cameras": live})
            m = keyframe["t_world_tcp"]
            assert m.shape == (4, 4) and np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-6)
            assert isinstance(keyframe["gripper_open"], bool)
            scene.execute(keyframe)
        with pytest.raises(KeyError, match="wrist"):
            policy.act({**obs, "cameras": {n: c for n, c in live.items() if n != "wrist"}})
    finally:
        scene.close()
    run = subprocess.run(
        [sys.executable, "-m", "drema.eval", "--checkpoint", str(ckpt), "--task", "place_cube",
         "--episodes", "1", "--reality", "pybullet", "--placement", "ood"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    assert "place_cube: success rate" in run.stdout
