"""The real-robot path from bags only: a wrist-camera scan bag and demo bags, written with
`mcap-ros2-support` from a reference scene seen through the realistic sensor model (RealSense-
like depth noise, holes and flying pixels, a 3 mm / 0.3° hand–eye error, exposure and white-
balance shifts; `drema_tasks::sensor`) →
`import ros2 --scan` and `import ros2` → `build` → `generate` → verified episodes. Nothing but
the bags reaches drema: the demos carry no keyframes and no object poses, the scan no masks."""

from __future__ import annotations

import json

import drema
from conftest import drema_cli
from ros2msgs import SCAN_MAP, write_demo_bag, write_scan_bag

DEMO_MAP = """
task = "{task}"
instruction = "{instruction}"
world_frame = "world"
joint_states = "/joint_states"

[tcp]
link = "panda_tcp"

[gripper]
topic = "/gripper/open"

[[cameras]]
name = "front"
image = "/front/color/image_raw/compressed"
depth = "/front/aligned_depth_to_color/image_raw"
camera_info = "/front/color/camera_info"
"""


def test_bags_only_to_verified_imagined_episodes(tmp_path):
    task = "slide_block"
    reference = tmp_path / "reference_scan.mcap"
    r = drema_cli(
        "tasks", "scan", "--task", task, "--wrist", "--views", "40", "--width", "160",
        "--height", "120", "--sensor", "realistic", "--out", str(reference),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    scan_bag = tmp_path / "scan_bag.mcap"
    write_scan_bag(drema.read_episode(reference), scan_bag, tmp_path)
    demos = tmp_path / "recorded"
    r = drema_cli(
        "tasks", "record", "--task", task, "--episodes", "1", "--size", "64", "--stream", "4",
        "--sensor", "realistic", "--out", str(demos),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    demo = drema.read_episode(next(demos.glob("*.mcap")))
    demo_bag = tmp_path / "demo_000.mcap"
    write_demo_bag(demo, demo_bag, cameras=("front",))

    # From here on, only the bags.
    (tmp_path / "scan.toml").write_text(SCAN_MAP.replace("{task}", task))
    scan = tmp_path / "scan.mcap"
    r = drema_cli(
        "import",
        "ros2",
        "--scan",
        str(scan_bag),
        "--map",
        str(tmp_path / "scan.toml"),
        "-o",
        str(scan),
    )
    assert r.returncode == 0, r.stderr
    mapping = DEMO_MAP.replace("{task}", task).replace("{instruction}", demo.instruction)
    (tmp_path / "demo.toml").write_text(mapping)
    r = drema_cli(
        "import",
        "ros2",
        str(demo_bag),
        "--map",
        str(tmp_path / "demo.toml"),
        "-o",
        str(tmp_path / "demos"),
    )
    assert r.returncode == 0, r.stderr
    world = tmp_path / "world"
    r = drema_cli("build", str(scan), "-o", str(world))
    assert r.returncode == 0, r.stderr
    out = tmp_path / "dataset"
    r = drema_cli(
        "generate", "--world", str(world), "--demos", str(tmp_path / "demos"),
        "--random", "6", "--out", str(out),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    manifest = json.loads((out / "dataset.json").read_text())
    accepted = [c for c in manifest["candidates"] if c["accepted"]]
    assert len(accepted) >= 2, manifest["candidates"]
    ep = drema.read_episode(out / accepted[0]["file"])
    assert ep.metadata["source_demo"] == "demo_000.mcap"
    assert len(ep.keyframe_time_ns) == len(demo.keyframe_time_ns)
