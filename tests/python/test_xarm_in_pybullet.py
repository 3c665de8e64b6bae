"""drema's imagined xArm episodes in another simulator: the episodes `generate` accepted for
slide_block and place_cube, executed in PyBullet (`pybullet_xarm.replay`: pybullet_data's xArm
URDF, the true 5 cm cubes, the same commands, efforts and friction pairs), must succeed there
too, and a grasped cube must end where drema's physics left it. Also checked in drema's own
recordings: the gripper's five mimic joints stay with the drive joint while it holds a cube."""

from __future__ import annotations

import json
import statistics

import drema
import numpy as np
import pytest
from pybullet_xarm import replay


@pytest.fixture(scope="module", params=["slide_block", "place_cube"])
def imagined(request, xarm_task_world):
    """(task, two xArm demos, the accepted imagined episodes) for a scan → build → generate."""
    task = request.param
    out = xarm_task_world(task)
    dataset = json.loads((out / "generated" / "dataset.json").read_text())
    accepted = [
        drema.read_episode(out / "generated" / c["file"])
        for c in dataset["candidates"]
        if c["accepted"]
    ]
    demos = [drema.read_episode(p) for p in sorted((out / "demos").glob("*.mcap"))]
    return task, demos, accepted


def test_the_xarm_mimic_joints_stay_with_the_drive_joint_while_it_grasps(imagined):
    task, demos, _ = imagined
    for demo in demos:
        names = list(demo.joint_names)
        q = np.asarray(demo.joint_positions)
        drive = q[:, names.index("drive_joint")]
        followers = [
            i for i, n in enumerate(names) if n.endswith(("knuckle_joint", "finger_joint"))
        ]
        assert len(followers) == 5, names
        # Measured: at most 0.3 mrad. A coupling held in velocity only (the bug this test
        # guards) drifted by 0.2 rad while the fingers squeezed a cube.
        gap = float(np.abs(q[:, followers] - drive[:, None]).max())
        print(f"{task}: mimic joints within {gap * 1000:.2f} mrad of the drive joint")
        assert gap < 0.01, gap


def test_accepted_xarm_episodes_succeed_in_pybullet(imagined):
    task, _, accepted = imagined
    assert len(accepted) >= 4, len(accepted)
    results = [replay(episode) for episode in accepted]
    solved = sum(r["success"] for r in results)
    # How far PyBullet leaves the moved object from where drema's physics left it.
    off = [max(r["off_drema"].values()) for r in results]
    print(
        f"{task}: {solved}/{len(results)} succeed in PyBullet; to the target "
        f"{[round(r['distance'] * 1000, 1) for r in results]} mm; from drema's end "
        f"{[round(o * 1000, 1) for o in off]} mm"
    )
    # Measured: slide_block 10/10, place_cube 8/8.
    assert solved >= 0.8 * len(results), results
    if task == "place_cube":
        # A grasped cube goes where the arm takes it in both engines: measured median 6.0 mm
        # (19.4 mm while the mimic couplings drifted). A pushed block slides on by engine-
        # specific amounts (2-30 mm), within the task's 35 mm.
        assert statistics.median(off) < 0.01, off
