"""Beyond the Panda: arms from pybullet_data's URDFs (files drema did not write) driven by a
robot description — the xArm 6 with its gripper (its drive joint and five mimic joints) and
the KUKA iiwa with a pusher the description mounts — through the scripted experts, IK,
keyframe execution and grasping in physics, and the xArm through scan → build → generate."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import PYBULLET_DATA as DATA
from conftest import ROOT, XARM, drema_cli
from mcap.reader import make_reader

IIWA = [
    "--robot",
    str(ROOT / "docs/examples/iiwa/robot.toml"),
    "--robot-urdf",
    str(DATA / "kuka_iiwa/model.urdf"),
]


def expert(task: str, robot: list[str], episodes: int = 50) -> dict:
    run = drema_cli("tasks", "check", "--task", task, "--episodes", str(episodes), "--json", *robot)
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout)[0]


# put_in_box guards the passive mimic joints (`mimic_effort = 0`): six drives squeezed the pads
# through its 4.4 cm cylinder (0/50); measured 49/50.
@pytest.mark.parametrize("task", ["slide_block", "place_cube", "put_in_box"])
def test_the_xarm_experts_solve_at_least_95_percent_of_50_seeds(task):
    result = expert(task, XARM)
    rate = result["solved"] / result["episodes"]
    print(f"xArm 6 {task}: {result['solved']}/{result['episodes']}")
    assert result["episodes"] == 50
    assert rate >= 0.95, result["failures"]


def test_the_iiwa_pushes_with_the_tool_its_description_mounts():
    result = expert("slide_block", IIWA, episodes=20)
    print(f"iiwa + pusher slide_block: {result['solved']}/{result['episodes']}")
    # The iiwa's joint 4 (±120°) cannot fold the arm enough for some pushes close to its base
    # (measured: 40/50, every failure an IK refusal naming lbr_iiwa_joint_4); every reachable
    # push succeeds.
    assert result["solved"] >= 14, result["failures"]
    for _, _, reason in result["failures"]:
        assert "lbr_iiwa_joint_4" in reason, reason


def attachments(path: Path) -> dict[str, bytes]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        return {a.name: a.data for a in reader.iter_attachments()}


@pytest.fixture(scope="module")
def xarm_world(xarm_task_world, tmp_path_factory):
    """An xArm slide_block scan and two demos, the world built from the scan."""
    out = xarm_task_world("slide_block")
    # Without the package root the embedded URDF's meshes cannot be found: say how to give it.
    elsewhere = tmp_path_factory.mktemp("xarm_no_package") / "world"
    run = drema_cli("build", str(out / "scan.mcap"), "-o", str(elsewhere))
    assert run.returncode != 0
    assert "--package-path" in run.stderr and "xarm_description" in run.stderr, run.stderr
    return out


def test_an_xarm_scan_and_demos_carry_its_urdf_and_description(xarm_world):
    for path in [xarm_world / "scan.mcap", *sorted((xarm_world / "demos").glob("*.mcap"))]:
        a = attachments(path)
        assert b'<robot name="xarm6_with_gripper"' in a["robot.urdf"] or b"xarm" in a["robot.urdf"]
        assert b'link = "xarm_gripper_base_link"' in a["robot.toml"], a["robot.toml"]


def test_the_xarm_world_is_self_contained_and_driven_by_its_description(xarm_world):
    world = xarm_world / "world"
    manifest = json.loads((world / "world.json").read_text())
    robot = manifest["robot"]
    assert robot["description"]["tcp"]["link"] == "xarm_gripper_base_link"
    assert robot["description"]["gripper"]["joints"] == ["drive_joint"]
    assert "left_finger" in robot["links"] and "link6" in robot["links"]
    # The meshes it needs were copied in, named by relative paths.
    urdf = (world / "robot/robot.urdf").read_text()
    assert "package://" not in urdf and "meshes/" in urdf
    for name in ("base_vhacd.obj", "left_finger.STL"):
        assert list(world.glob(f"robot/meshes/*/{name}")), name


def test_generate_imagines_verified_xarm_episodes(xarm_world):
    out = xarm_world / "generated"
    dataset = json.loads((out / "dataset.json").read_text())
    accepted = [c for c in dataset["candidates"] if c["accepted"]]
    print(f"xArm generate: {len(accepted)} accepted of {len(dataset['candidates'])}")
    assert accepted, dataset["candidates"]
    episode = out / accepted[0]["file"]
    a = attachments(episode)
    assert b"xarm_gripper_base_link" in a["robot.toml"]
    assert b"drive_joint" in a["robot.urdf"]


def test_demos_of_another_robot_are_refused_naming_both(xarm_world, tmp_path):
    run = drema_cli(
        "tasks", "record", "--task", "slide_block", "--episodes", "1", "--out", str(tmp_path)
    )
    assert run.returncode == 0, run.stderr
    run = drema_cli(
        "generate",
        "--world",
        str(xarm_world / "world"),
        "--demos",
        str(tmp_path),
        "--out",
        str(tmp_path / "gen"),
    )
    assert run.returncode != 0
    for needle in ("panda_joint1", "joint1", "UFACTORY xArm 6", "Franka", "same robot"):
        assert needle in run.stderr, (needle, run.stderr)


XARM_DEMO_MAP = """
task = "slide_block"
instruction = "{instruction}"
world_frame = "world"
joint_states = "/joint_states"

[tcp]
link = "xarm_gripper_base_link"

[gripper]
topic = "/gripper/open"
"""


def test_a_real_xarm_recording_imports_with_its_urdf_and_description(tmp_path):
    """An xArm demo as its driver records it (/joint_states of the arm and the gripper's six
    joints, a gripper command topic): `import ros2 --urdf --robot` attaches both, and the
    keyframe TCP poses from FK are the description's TCP (link + offset)."""
    import drema
    from ros2msgs import write_demo_bag

    run = drema_cli(
        "tasks",
        "record",
        "--task",
        "place_cube",
        "--episodes",
        "1",
        "--out",
        str(tmp_path / "d"),
        *XARM,
    )
    assert run.returncode == 0, run.stderr
    demo = drema.read_episode(next((tmp_path / "d").glob("*.mcap")))
    bag = tmp_path / "xarm_demo.mcap"
    write_demo_bag(
        demo, bag, finger="drive_joint", closing=1.0, base_frame="link_base", arm_joints=6
    )
    mapping = tmp_path / "map.toml"
    mapping.write_text(XARM_DEMO_MAP.replace("{instruction}", demo.instruction))
    # Without the URDF the bag's joints are not the bundled Panda's: refused, saying so.
    run = drema_cli("import", "ros2", str(bag), "--map", str(mapping), "-o", str(tmp_path / "no"))
    assert run.returncode != 0
    for needle in ("joint1", "panda_joint1", "--urdf"):
        assert needle in run.stderr, (needle, run.stderr)
    run = drema_cli(
        "import", "ros2", str(bag), "--map", str(mapping), "-o", str(tmp_path / "out"),
        "--urdf", str(DATA / "xarm/xarm6_with_gripper.urdf"),
        "--robot", str(ROOT / "docs/examples/xarm6/robot.toml"),
        "--package-path", str(DATA / "xarm"),
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    imported = tmp_path / "out/xarm_demo.mcap"
    a = attachments(imported)
    assert b"drive_joint" in a["robot.urdf"] and b"xyz = [0.0, 0.0, 0.16]" in a["robot.toml"]
    ep = drema.read_episode(imported)
    # The grasp and the release are discovered (gripper command flips); each keyframe's TCP is
    # where the expert put it.
    assert list(ep.keyframe_gripper_open).count(False) >= 1
    import numpy as np

    truth = np.asarray(demo.keyframe_t_world_tcp)[:, :3, 3]
    for pose in np.asarray(ep.keyframe_t_world_tcp):
        nearest = np.min(np.linalg.norm(truth - pose[:3, 3], axis=1))
        assert nearest < 0.01, (pose[:3, 3], truth)
