"""Whether a user who passes no URDF gets what one who passes the real Panda's: the same
PyBullet scan (pybullet_data's Panda with its real meshes, TinyRenderer, the reference scan's
144 views) imported three ways and built:

- ``bundled``: no URDF, so drema takes its bundled Panda (its built-in real meshes);
- ``primitives``: the bundled Panda as it was before 2026-12-25, visuals repeating its
  collision primitives (``make_panda_urdf.py --primitive-visuals``);
- ``pybullet_data``: pybullet_data's own URDF and robot.toml, as the PyBullet reality does.

    python benchmarks/bundled_panda.py [--tasks pick_cup,place_cube] [--out DIR]

Reported per task and way, against PyBullet's renders of the scan's state:

- **Remnants**: the fraction of the scan-pose robot's pixels, over all 144 scan views, where
  the removal left a background Gaussian on the robot's surface (reality_gap.world_remnants).
- **Robot-mask IoU** in each policy camera (drema.tasks.rig: front, shoulders, wrist): the
  world model rendered at its scan state (labels) against PyBullet's segmentation of the same
  state and camera.

Prints a Markdown table and writes ``bundled_panda.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import drema
import drema.pybullet_reality as pr
import drema.tasks

sys.path.insert(0, str(Path(__file__).parent))
from reality_gap import world_remnants  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ASSETS = ROOT / "crates" / "drema-sim" / "assets"
WAYS = ("bundled", "primitives", "pybullet_data")


def pr_package_path():
    """pybullet_data's folder as a package root (its URDF names ``package://meshes/…``)."""
    from drema.experiment import package_path

    return package_path(pr.PyBulletReality.package_path)


def scan_and_build(way: str, task: str, folder: Path) -> Path:
    """The scan of ``task`` (seed 0, variation 0) imported the ``way`` way, built into
    ``folder/world``."""
    scan = folder / "scan"
    if way == "primitives":
        urdf = folder / "panda_primitives.urdf"
        subprocess.run(
            [sys.executable, str(ASSETS / "make_panda_urdf.py"), "--primitive-visuals", str(urdf)],
            check=True,
        )
        pr.PyBulletReality(robot_files=(urdf, ASSETS / "panda.robot.toml")).scan(task, scan)
    else:
        pr.PyBulletReality(bundled_robot=way == "bundled").scan(task, scan)
    world = folder / "world"
    with pr_package_path():
        drema.build(str(scan), str(world))
    return world


def robot_iou(world_dir: Path, inst: dict) -> dict[str, float]:
    """Robot-mask IoU per policy camera at the scan state: drema's render against PyBullet's."""
    world = drema.WorldModel.load(str(world_dir))
    scene = pr.Scene(inst)
    try:
        rig = drema.tasks.rig(128)
        out = {}
        for (name, pose), cam in zip(scene.cameras(rig), rig):
            w, h = cam["width"], cam["height"]
            _, _, mask, k = scene.render(pose, w, h, cam["fov_y"])
            ours = world.render(
                [{"t_world_camera": pose, "intrinsics": k, "width": w, "height": h}]
            )[0]["labels"]
            a, b = mask == pr.ROBOT_LABEL, ours == pr.ROBOT_LABEL
            out[name] = round(float((a & b).sum() / max((a | b).sum(), 1)), 4)
        return out
    finally:
        scene.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", default="pick_cup,place_cube")
    p.add_argument("--out", type=Path, default=Path("bundled_panda"))
    a = p.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    results: dict = {}
    for task in a.tasks.split(","):
        inst = pr.PyBulletReality.instance(task, 0, 0, "id")
        for way in WAYS:
            with tempfile.TemporaryDirectory() as tmp:
                world = scan_and_build(way, task, Path(tmp))
                robot_px, remnant_px = world_remnants(world, inst)
                r = {
                    "remnant_fraction": round(remnant_px / robot_px, 4),
                    "robot_pixels": robot_px,
                    "robot_iou": robot_iou(world, inst),
                }
            results.setdefault(task, {})[way] = r
            print(task, way, json.dumps(r), flush=True)
    (a.out / "bundled_panda.json").write_text(json.dumps(results, indent=1))
    cams = [c["name"] for c in drema.tasks.rig(128)]
    print(f"\n| task | robot | remnants | robot IoU: {', '.join(cams)} |")
    print("|---|---|---|---|")
    for task, ways in results.items():
        for way, r in ways.items():
            ious = " / ".join(f"{r['robot_iou'][c]:.3f}" for c in cams)
            frac = 100 * r["remnant_fraction"]
            print(f"| {task} | {way} | {frac:.2f} % | {ious} |")


if __name__ == "__main__":
    main()
