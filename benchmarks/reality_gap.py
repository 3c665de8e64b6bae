"""Where the PyBullet experiment loses against the reference suite: the rendering gap and the
physics gap between drema's world models and PyBullet.

    python benchmarks/reality_gap.py --results results-pybullet [--tasks place_cube,...]

Reads a finished (or partly finished) `python -m drema.experiment --reality pybullet` folder:

- **Rendering.** For every demo, its identity replay in its world model (the imagined episode
  with no transform): at each of its observations PyBullet is put in the same state — the
  imagined robot's joint positions at that instant, each object at the world model's pose for
  it (mapped from the world model's object frame to the task's by their poses at the start) —
  and TinyRenderer renders the same camera. Reported per task: colour PSNR on the pixels both
  images cover (also split: the table's interior, and the table within 3 pixels of the far
  field — where sub-pixel edge placement and drema's antialiased edge over nothing against
  TinyRenderer's aliased one over its sky decide), object-mask and robot-mask IoU (also per
  camera), median depth difference.
- **Remnants.** PyBullet renders every scan view of each world's scan state; the fraction of
  its robot pixels where a background Gaussian's centre lies within 1 cm of the robot's
  surface: robot the removal left in the background (drawn where the arm no longer is).
- **Physics.** Every accepted imagined episode (grid and random transforms) is executed in
  PyBullet from its transformed scene: the task's objects moved by the episode's transform, its
  keyframes run by PyBullet's IK and position control; success is the task's own check on the
  final poses mapped back by the inverse transform. Reported: the fraction drema's verifier
  accepted that also succeed in PyBullet.

Prints a Markdown table and writes `gap.json` into the results folder.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import drema
import drema.tasks
import numpy as np
from drema.pybullet_reality import ARM, FINGERS, PyBulletReality, Scene
from drema.tasks import VARIATIONS


def transform_matrix(t: dict) -> np.ndarray:
    """dataset.json's transform record → the world-frame isometry T (poses map as T · P)."""

    def about(yaw: float, p) -> np.ndarray:
        c, s = math.cos(yaw), math.sin(yaw)
        r = np.eye(4)
        r[:2, :2] = [[c, -s], [s, c]]
        px, py = p[0], p[1]
        r[0, 3] = px - (c * px - s * py)
        r[1, 3] = py - (s * px + c * py)
        return r

    kind = t["kind"]
    if kind == "identity":
        return np.eye(4)
    if kind == "environment":
        m = about(t["yaw"], t["pivot"])
        m[:3, 3] += np.asarray(t["translation"])
        return m
    if kind in ("object_rotation", "object"):
        return about(t["yaw"], t["center"])
    raise ValueError(f"unknown transform kind {kind!r}")


def pose_matrix(p: dict) -> np.ndarray:
    from drema.torch import quaternion_to_matrix

    return quaternion_to_matrix(np.asarray(p["orientation"]), np.asarray(p["position"]))


def accepted(task_dir: Path, kinds=("imagined_grid", "imagined_random")):
    for kind in kinds:
        for manifest in sorted((task_dir / kind).glob("*/dataset.json")):
            for r in json.loads(manifest.read_text())["candidates"]:
                if r["accepted"]:
                    yield manifest.parent, r


def set_state(scene: Scene, names, q, objects: dict[str, np.ndarray]) -> None:
    import pybullet as pb

    index = dict(zip(ARM + FINGERS, scene.arm + scene.fingers))
    for n, v in zip(names, q):
        if n in index:
            pb.resetJointState(scene.robot, index[n], float(v), physicsClientId=scene.c)
    for name, m in objects.items():
        if name in scene.objects:
            from drema.ros2bag import quat

            pb.resetBasePositionAndOrientation(
                scene.objects[name], list(m[:3, 3]), quat(m[:3, :3]), physicsClientId=scene.c
            )


def rendering_gap(task: str, task_dir: Path) -> dict:
    psnr, obj_iou, robot_iou, depth_err = [], [], [], []
    per_camera: dict[str, list[float]] = {}
    # Squared colour error and channel count: the table's interior, its far-field edge.
    regions = {"table_interior": [0.0, 0], "table_far_edge": [0.0, 0]}
    for folder, r in accepted(task_dir, ("imagined_grid", "imagined_random")):
        if r["transform"]["kind"] != "identity":
            continue
        seed = int(Path(r["demo"]).stem.rsplit("_", 1)[1])
        world = json.loads((task_dir / "worlds" / f"{seed:06d}" / "world.json").read_text())
        inst = PyBulletReality.instance(task, seed % VARIATIONS[task], seed, "id")
        truth0 = {o["name"]: np.asarray(o["pose"]) for o in inst["objects"]}
        wm0 = {o["name"]: pose_matrix(o["pose"]) for o in world["objects"]}
        offset = {n: np.linalg.inv(wm0[n]) @ truth0[n] for n in wm0 if n in truth0}
        ep = drema.read_episode(folder / r["file"])
        scene = Scene(inst)
        try:
            for cam_name, cam in ep.cameras.items():
                for i in range(len(cam.rgb)):
                    t = cam.time_ns[i]
                    step = int(np.argmin(np.abs(ep.step_time_ns.astype(np.int64) - int(t))))
                    if i == 0:
                        objects = {n: wm0[n] @ offset[n] for n in offset}
                    else:
                        objects = {
                            n: ep.keyframe_objects[n][i - 1] @ offset[n]
                            for n in offset
                            if n in ep.keyframe_objects
                        }
                    set_state(scene, ep.joint_names, ep.joint_positions[step], objects)
                    h, w = cam.rgb.shape[1:3]
                    fy = cam.intrinsics[i][1]
                    fov = 2 * math.atan(0.5 * h / fy)
                    rgb, depth, mask, _ = scene.render(cam.t_world_camera[i], w, h, fov)
                    both = (depth > 0) & (np.nan_to_num(cam.depth[i]) > 0)
                    if both.sum() == 0:
                        continue
                    diff = rgb[both].astype(np.float64) - cam.rgb[i][both].astype(np.float64)
                    mse = float(np.mean(diff**2))
                    psnr.append(10 * math.log10(255**2 / max(mse, 1e-9)))
                    if cam.mask is not None:
                        table = (mask == 0) & (depth > 0)
                        inner = erode(table, 3)
                        far = ~erode(depth > 0, 3)
                        ours = both & (cam.mask[i] == 0)
                        err = ((rgb.astype(np.float64) - cam.rgb[i]) ** 2).sum(-1)
                        for name, sel in (
                            ("table_interior", inner & ours),
                            ("table_far_edge", table & ~inner & far & ours),
                        ):
                            regions[name][0] += float(err[sel].sum())
                            regions[name][1] += 3 * int(sel.sum())
                    depth_err.append(float(np.median(np.abs(depth[both] - cam.depth[i][both]))))
                    if cam.mask is not None:
                        m = cam.mask[i]
                        for sel, out in (
                            (lambda x: (x > 0) & (x < 1000), obj_iou),
                            (lambda x: x == 1000, robot_iou),
                        ):
                            a, b = sel(mask), sel(m)
                            if (a | b).sum() > 0:
                                out.append(float((a & b).sum() / (a | b).sum()))
                                if out is robot_iou:
                                    per_camera.setdefault(cam_name, []).append(out[-1])
        finally:
            scene.close()
    mean = lambda v: round(float(np.mean(v)), 4) if v else None  # noqa: E731
    return {
        "frames": len(psnr),
        "psnr_db": mean(psnr),
        "object_iou": mean(obj_iou),
        "robot_iou": mean(robot_iou),
        "depth_median_abs_m": mean(depth_err),
        "robot_iou_per_camera": {c: mean(v) for c, v in per_camera.items()},
        **{
            f"psnr_{name}_db": round(10 * math.log10(255**2 / max(e / n, 1e-9)), 2) if n else None
            for name, (e, n) in regions.items()
        },
    }


def erode(m: np.ndarray, steps: int) -> np.ndarray:
    """``m`` eroded ``steps`` times by the 4-neighbourhood."""
    m = m.copy()
    for _ in range(steps):
        e = m.copy()
        e[1:] &= m[:-1]
        e[:-1] &= m[1:]
        e[:, 1:] &= m[:, :-1]
        e[:, :-1] &= m[:, 1:]
        m = e
    return m


def world_remnants(world_dir: Path, inst: dict) -> tuple[int, int]:
    """How much of the scan-pose robot the removal left in a world's background: PyBullet
    renders every scan view of the scan's state (``inst``, robot at its scan posture); a robot
    pixel is a remnant when a background Gaussian's centre projects into it within 1 cm of the
    robot's depth there and more than 1 cm above the table plane (the table filled up to the
    base is not robot). Returns (robot pixels, remnant pixels) over all scan views."""
    from plyfile import PlyData

    world = json.loads((world_dir / "world.json").read_text())
    v = PlyData.read(str(world_dir / world["background"]))["vertex"]
    means = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
    plane = np.asarray(world["table"]["plane"])
    means = means[means @ plane[:3] + plane[3] > 0.01]
    robot_px = remnant_px = 0
    scene = Scene(inst)
    try:
        for cam in world["scan_cameras"]:
            w, h = cam["width"], cam["height"]
            pose = pose_matrix(cam["pose"])
            _, depth, mask, _ = scene.render(pose, w, h, 2 * math.atan(0.5 * h / cam["fy"]))
            local = (means - pose[:3, 3]) @ pose[:3, :3]
            local = local[local[:, 2] > 0.05]
            z = local[:, 2]
            u = np.round(cam["fx"] * local[:, 0] / z + cam["cx"]).astype(int)
            r = np.round(cam["fy"] * local[:, 1] / z + cam["cy"]).astype(int)
            ok = (u >= 0) & (u < w) & (r >= 0) & (r < h)
            u, r, z = u[ok], r[ok], z[ok]
            robot = mask == 1000
            on = robot[r, u] & (np.abs(z - depth[r, u]) < 0.01)
            hit = np.zeros((h, w), bool)
            hit[r[on], u[on]] = True
            robot_px += int(robot.sum())
            remnant_px += int(hit.sum())
    finally:
        scene.close()
    return robot_px, remnant_px


def remnants(task: str, task_dir: Path) -> dict:
    """:func:`world_remnants` over every world of a task: the fraction of the scan-pose
    robot's pixels that are remnants."""
    robot_px = remnant_px = 0
    for world_dir in sorted((task_dir / "worlds").iterdir()):
        seed = int(world_dir.name)
        inst = PyBulletReality.instance(task, seed % VARIATIONS[task], seed, "id")
        a, b = world_remnants(world_dir, inst)
        robot_px, remnant_px = robot_px + a, remnant_px + b
    return {
        "robot_pixels": robot_px,
        "remnant_fraction": round(remnant_px / robot_px, 4) if robot_px else None,
    }


def physics_gap(task: str, task_dir: Path, limit: int) -> dict:
    successes = episodes = 0
    reasons: dict[str, int] = {}
    for folder, r in accepted(task_dir):
        if episodes >= limit:
            break
        seed = int(Path(r["demo"]).stem.rsplit("_", 1)[1])
        inst = PyBulletReality.instance(task, seed % VARIATIONS[task], seed, "id")
        t = transform_matrix(r["transform"])
        moved = dict(inst)
        moved["objects"] = [dict(o, pose=t @ np.asarray(o["pose"])) for o in inst["objects"]]
        ep = drema.read_episode(folder / r["file"])
        scene = Scene(moved)
        try:
            for k in range(len(ep.keyframe_t_world_tcp)):
                scene.execute(
                    {
                        "t_world_tcp": ep.keyframe_t_world_tcp[k],
                        "gripper_open": bool(ep.keyframe_gripper_open[k]),
                    }
                )
            scene.settle()
            back = {n: np.linalg.inv(t) @ p for n, p in scene.object_poses().items()}
            reason = drema.tasks.check(task, inst["variation"], seed, "id", back)
        finally:
            scene.close()
        episodes += 1
        if reason is None:
            successes += 1
        else:
            key = reason.split(" (")[0].split(" at ")[0][:60]
            reasons[key] = reasons.get(key, 0) + 1
    return {"accepted": episodes, "succeed_in_pybullet": successes, "failures": reasons}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--results", required=True, help="a --reality pybullet experiment folder")
    p.add_argument("--tasks", default=None, help="comma-separated (default: every task there)")
    p.add_argument("--limit", type=int, default=60, help="imagined episodes per task (physics)")
    a = p.parse_args()
    root = Path(a.results)
    tasks = a.tasks.split(",") if a.tasks else [t for t in VARIATIONS if (root / t).is_dir()]
    out = {}
    for task in tasks:
        out[task] = {
            "rendering": rendering_gap(task, root / task) | remnants(task, root / task),
            "physics": physics_gap(task, root / task, a.limit),
        }
        print(task, json.dumps(out[task]), flush=True)
    (root / "gap.json").write_text(json.dumps(out, indent=1))
    print(
        "\n| task | frames | PSNR | object IoU | robot IoU (lowest camera) | remnants | "
        "depth, median | imagined episodes that succeed in PyBullet |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for task, g in out.items():
        r, ph = g["rendering"], g["physics"]
        fmt = lambda v, f: "–" if v is None else f.format(v)  # noqa: E731
        print(
            f"| {task} | {r['frames']} | {fmt(r['psnr_db'], '{:.1f} dB')} | "
            f"{fmt(r['object_iou'], '{:.2f}')} | {fmt(r['robot_iou'], '{:.2f}')} "
            f"({fmt(min(r['robot_iou_per_camera'].values(), default=None), '{:.2f}')}) | "
            f"{fmt(r['remnant_fraction'] and 100 * r['remnant_fraction'], '{:.1f} %')} | "
            f"{fmt(r['depth_median_abs_m'] and r['depth_median_abs_m'] * 1000, '{:.1f} mm')} | "
            f"{ph['succeed_in_pybullet']}/{ph['accepted']} |"
        )


if __name__ == "__main__":
    main()
