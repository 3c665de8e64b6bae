"""Keyframe discovery on bags whose true keyframes are known: the reference tasks' scripted
experts record demos (keyframes and every joint state), which are rewritten as keyframe-less
ROS 2 bags with a gripper command topic, as a real robot records them. Discovery must find the
experts' keyframes — one per gripper change (not one at the command and another at the rest
around it), the rests after motion and the end — including a push whose gripper stays closed."""

from __future__ import annotations

import drema
import numpy as np
import pytest
from conftest import drema_cli
from ros2msgs import write_demo_bag

MAP = """
task = "{task}"
world_frame = "world"
joint_states = "/joint_states"

[tcp]
link = "panda_tcp"

{gripper}
"""
GRIPPER = {
    # The driver's command topic, as a real robot's gripper is commanded…
    "command": '[gripper]\ntopic = "/gripper/open"',
    # … or the finger joint's position, with joint noise on the arm.
    "finger joint": '[gripper]\njoint = "panda_finger_joint1"\nopen_above = 0.039',
}


@pytest.mark.parametrize("gripper", list(GRIPPER))
@pytest.mark.parametrize("task", ["pick_cup", "place_cube", "slide_block", "put_in_box"])
def test_discovered_keyframes_are_the_experts(tmp_path, task, gripper):
    demos = tmp_path / "demos"
    r = drema_cli(
        "tasks", "record", "--task", task, "--episodes", "2", "--size", "16", "--out", str(demos)
    )
    assert r.returncode == 0, r.stderr
    for mcap in sorted(demos.glob("*.mcap")):
        truth = drema.read_episode(mcap)
        bag = tmp_path / f"{mcap.stem}_bag.mcap"
        write_demo_bag(truth, bag, noise_rad=2e-4 if gripper == "finger joint" else 0.0)
        mapping = MAP.replace("{task}", task).replace("{gripper}", GRIPPER[gripper])
        (tmp_path / "map.toml").write_text(mapping)
        out = tmp_path / "imported"
        r = drema_cli(
            "import", "ros2", str(bag), "--map", str(tmp_path / "map.toml"), "-o", str(out)
        )
        assert r.returncode == 0, r.stderr
        got = drema.read_episode(out / bag.name)
        n_true, n_got = len(truth.keyframe_time_ns), len(got.keyframe_time_ns)
        assert n_got == n_true, (mcap.name, n_got, n_true, r.stdout)
        t0 = int(truth.step_time_ns[0])
        for k in range(n_true):
            # The same action: gripper state, TCP target within 5 mm and 3°.
            assert got.keyframe_gripper_open[k] == truth.keyframe_gripper_open[k], (mcap.name, k)
            a, b = got.keyframe_t_world_tcp[k], truth.keyframe_t_world_tcp[k]
            assert np.linalg.norm(a[:3, 3] - b[:3, 3]) < 0.005, (mcap.name, k, a, b)
            cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2
            assert np.degrees(np.arccos(np.clip(cos, -1, 1))) < 3.0, (mcap.name, k)
            # At about the same time (the expert marks a keyframe when its action is done).
            dt = abs((int(got.keyframe_time_ns[k]) - 10**9) - (int(truth.keyframe_time_ns[k]) - t0))
            assert dt < 0.5e9, (mcap.name, k, dt / 1e9)
        # `inspect` says why each keyframe was chosen.
        r = drema_cli("inspect", str(out / bag.name))
        assert r.returncode == 0, r.stderr
        assert r.stdout.count(" — ") == n_true, r.stdout
        assert "last state" in r.stdout
        if task == "slide_block":
            assert "rest after motion" in r.stdout
        if task == "pick_cup":
            assert "gripper closed" in r.stdout
